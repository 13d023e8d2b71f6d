//! What the per-message MAC costs: `mac()` of every topic's message, empty (a zeroed sample:
//! only the header is covered) and full (every byte non-zero: the whole message is hashed).
//! `cargo run --release -p prefhrl-runtime --example mac_cost`

use prefhrl_protocol::Topic;
use prefhrl_runtime::mac::{RunSecret, mac};
use std::time::Instant;

fn main() {
    let secret = RunSecret([0x0123_4567_89ab_cdef, 0xfedc_ba98_7654_3210]);
    println!("{:<14} {:>8} {:>12} {:>12}", "topic", "bytes", "empty µs", "full µs");
    for &t in Topic::ALL.iter() {
        let n = t.payload_size();
        let empty = vec![0u8; n];
        let full = vec![0xa5u8; n];
        let reps = (50_000_000 / n).clamp(100, 200_000);
        let time = |b: &[u8]| {
            let t0 = Instant::now();
            let mut x = 0u64;
            for _ in 0..reps {
                x ^= mac(secret, std::hint::black_box(b));
            }
            std::hint::black_box(x);
            t0.elapsed().as_secs_f64() * 1e6 / reps as f64
        };
        println!("{:<14} {:>8} {:>12.3} {:>12.3}", t.name(), n, time(&empty), time(&full));
    }
}
