//! The Chrome trace of a process: message events are queued and formatted later (before the
//! next wait, at flush and at finish); none is lost, and their times are the ones taken when
//! the message was sent and received.

use prefhrl_protocol::{Header, ProcessId, Topic};
use prefhrl_runtime::trace;

#[test]
fn queued_message_events_reach_the_file_with_their_times() {
    let dir = std::env::temp_dir().join(format!("prefhrl-trace-file-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    trace::init("tracetest", Some(&dir));
    let n = 3000u64; // more than the queue holds before it writes on its own
    for i in 0..n {
        let mut h = Header::zeroed();
        h.episode = i;
        h.sequence = i;
        h.sender = ProcessId::Gating as u32;
        h.topic = Topic::Action as u32;
        h.send_time_ns = 1_700_000_000_000_000_000 + i * 1000;
        trace::message_sent(Topic::Action, &h);
        trace::message_received_at(Topic::Action, &h, h.send_time_ns + 250);
        // Heartbeats are never traced.
        trace::message_sent(Topic::Heartbeat, &h);
    }
    trace::finish();
    let events = trace::read_events(&dir.join("trace").join("tracetest.json")).unwrap();
    let sends: Vec<_> = events.iter().filter(|e| e["name"] == "send action").collect();
    let recvs: Vec<_> = events.iter().filter(|e| e["name"] == "recv action").collect();
    assert_eq!((sends.len() as u64, recvs.len() as u64), (n, n));
    assert!(!events.iter().any(|e| e["name"].as_str().is_some_and(|s| s.contains("heartbeat"))));
    for (i, r) in recvs.iter().enumerate() {
        assert_eq!(r["args"]["episode"].as_u64(), Some(i as u64), "written in the order recorded");
        assert_eq!(r["args"]["hop_ns"].as_i64(), Some(250));
        assert_eq!(r["args"]["recv_time_ns"].as_u64(), Some(1_700_000_000_000_000_000 + i as u64 * 1000 + 250));
    }
    // One flow start per send and one flow end per receive.
    assert_eq!(events.iter().filter(|e| e["ph"] == "s").count() as u64, n);
    assert_eq!(events.iter().filter(|e| e["ph"] == "f").count() as u64, n);
    let _ = std::fs::remove_dir_all(&dir);
}
