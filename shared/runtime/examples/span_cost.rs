//! What a `handle` span and a message receive event cost with the pipeline's subscriber
//! (stderr + JSON file + Chrome layers, as `trace::init` installs them).
//!
//! `cargo run --release -p prefhrl-runtime --example span_cost [-- DIR]`; `SPAN_GAP_US=G` sleeps G µs
//! before each message.
use std::time::Instant;

fn main() {
    let dir = std::env::args().nth(1).unwrap_or_else(|| "/tmp/span_cost".into());
    prefhrl_runtime::trace::init("span_cost", Some(std::path::Path::new(&dir)));
    // SPAN_GAP_US: idle time before each message (the pipeline's processes sleep milliseconds
    // between messages, and wake up with cold caches).
    let gap = std::time::Duration::from_micros(std::env::var("SPAN_GAP_US").ok().and_then(|s| s.parse().ok()).unwrap_or(0));
    let n: u64 = if gap.is_zero() { 20_000 } else { 2_000 };
    let mut h = prefhrl_protocol::Header::zeroed();
    let mut gaps = Vec::with_capacity(n as usize);
    let mut whole = Vec::with_capacity(n as usize);
    for e in 0..n {
        if !gap.is_zero() {
            std::thread::sleep(gap);
        }
        h.episode = e;
        h.sequence = e;
        h.send_time_ns = prefhrl_runtime::ipc::now_ns();
        let t0 = Instant::now();
        prefhrl_runtime::trace::message_received(prefhrl_protocol::Topic::Action, &h);
        let t1 = Instant::now();
        {
            let _span = tracing::info_span!("handle", topic = "action", episode = e).entered();
            gaps.push(t1.elapsed().as_secs_f64() * 1e6);
        }
        whole.push(t0.elapsed().as_secs_f64() * 1e6);
    }
    gaps.sort_by(f64::total_cmp);
    whole.sort_by(f64::total_cmp);
    let q = |v: &Vec<f64>, p: f64| v[((v.len() - 1) as f64 * p) as usize];
    println!("span create+enter: p50 {:.2} µs p90 {:.2} µs; receive event + span create/enter/close: p50 {:.2} µs p90 {:.2} µs", q(&gaps, 0.5), q(&gaps, 0.9), q(&whole, 0.5), q(&whole, 0.9));
    prefhrl_runtime::trace::finish();
}
