//! Prints the size of every message and its service settings.
//! `cargo run -p prefhrl-runtime --example message_sizes`

use prefhrl_protocol::Topic;

fn main() {
    println!("{:<14} {:>10} {:>8} {:>8}", "topic", "bytes", "buffer", "history");
    for t in Topic::ALL {
        let q = prefhrl_runtime::qos(t);
        println!("{:<14} {:>10} {:>8} {:>8}", t.name(), t.payload_size(), q.subscriber_buffer, q.history);
    }
}
