//! A malformed message injected into a live run's service (an Outcome with a NaN, an Outcome
//! with an unknown option) is counted and dropped by every receiver (orm, gating), not a crash; the run
//! completes. The injector signs its messages with the run's secret (it reads `RUN_DIR/secret`),
//! so it is validation, not the MAC, that refuses them.

use prefhrl_protocol::*;
use prefhrl_runtime::ipc::Ipc;
use prefhrl_tests::*;

#[test]
fn malformed_messages_are_counted_and_dropped() {
    let dir = temp_dir("malformed");
    let total = 6 + 300;
    let cfg = small_config(&dir, 300, "");
    let run_dir = dir.join("run");
    let mut sup = start_supervisor(&cfg, &run_dir, &[]);
    let info = wait_run_info(&run_dir);
    wait_until("a few outcomes", || outcomes_so_far(&run_dir) >= 3);
    {
        let ipc = Ipc::open(info.run_id, "test-injector").expect("node");
        let mut p = ipc.publisher::<Outcome>().expect("publisher on the run's outcome service");
        let header = |seq| Header {
            run_id: info.run_id,
            episode: 2,
            sequence: seq,
            send_time_ns: 0,
            sender: ProcessId::Physics as u32,
            topic: Topic::Outcome as u32,
            mac: 0,
        };
        let secret = prefhrl_runtime::mac::RunSecret::load(&run_dir).expect("the run's secret");
        let sign = |o: &mut Outcome| o.header.mac = prefhrl_runtime::mac::mac(secret, as_bytes(&*o));
        p.publish_raw(|o: &mut Outcome| {
            o.header = header(1_000_000);
            o.option = 7; // unknown option
            o.context_len = 1;
            o.omega_len = 6;
            o.outcome_len = 2;
            sign(o);
        })
        .unwrap();
        p.publish_raw(|o: &mut Outcome| {
            o.header = header(1_000_001);
            o.option = 0;
            o.context_len = 1;
            o.omega_len = 6;
            o.outcome_len = 2;
            o.outcome[1] = f64::NAN;
            sign(o);
        })
        .unwrap();
        // Keep the injecting publisher alive until every receiver has seen both messages (a
        // subscriber connects to a new publisher on its next receive; a publisher that vanished
        // before that never delivered).
        wait_until("orm and gating to count both drops", || {
            let s = read_journal(&run_dir);
            ["orm", "gating"].iter().all(|r| s.dropped.get(r).copied().unwrap_or(0) >= 2) || sup.try_wait().unwrap().is_some()
        });
    }
    let status = wait_exit(&mut sup, "supervisor");
    assert!(status.success(), "run failed: {status}\n{}", supervisor_stderr(&run_dir));
    let s = assert_complete_journal(&run_dir, total);
    for receiver in ["orm", "gating"] {
        assert_eq!(s.dropped.get(receiver).copied(), Some(2), "{receiver}'s heartbeat must count both drops: {:?}", s.dropped);
    }
    let trace = std::fs::read_to_string(run_dir.join("trace/orm.jsonl")).unwrap();
    assert!(trace.contains("invalid message dropped"), "the drop is logged in the trace file");
    let after = run_info(&run_dir).unwrap();
    assert!(after.processes.values().all(|p| p.restarts == 0), "no process crashed: {:?}", after.processes);
}
