//! Liveness that means progress: the orm's main thread is frozen (test hook
//! `PREFHRL_TEST_FREEZE=orm:40:120000`: it sleeps 120 s before its first input of episode 40,
//! once per run) while its heartbeat thread beats on — SIGSTOP would stop both. The supervisor
//! sees the heartbeats report the main thread busy in one handling beyond the hang timeout
//! (3 s here), kills the orm and restarts it; the run completes with exactly the calm run's
//! episodes.

use prefhrl_protocol::{Input, ProcessId};
use prefhrl_runtime::Journal;
use prefhrl_tests::*;

#[test]
fn a_frozen_main_thread_is_restarted_and_the_run_equals_the_calm_run() {
    let dir = temp_dir("liveness");
    let cfg = small_config(&dir, 100, "");
    // The hang timeout of this run: 3 s (small_config's is 20 s).
    let text = std::fs::read_to_string(&cfg).unwrap().replace("heartbeat_timeout_ms = 20000", "heartbeat_timeout_ms = 3000");
    std::fs::write(&cfg, text).unwrap();
    let calm = calm_episodes(&cfg, 7, &dir.join("calm"));
    let run = dir.join("run");
    let mut sup = spawn_supervisor(
        &["start", cfg.to_str().unwrap(), "--run-dir", run.to_str().unwrap(), "--seed", "7"],
        &[(prefhrl_runtime::machine::FREEZE_ENV, "orm:40:120000")],
        &dir,
        "run",
    );
    let first = wait_run_info(&run).processes["orm"].pid;
    let status = wait_exit(&mut sup, "supervisor");
    assert!(status.success(), "{}", logged_stderr(&dir, "run"));
    assert!(run.join(".froze-orm").exists(), "the hook did not fire");
    let info = run_info(&run).unwrap();
    assert_eq!(info.processes["orm"].restarts, 1, "the frozen orm was restarted once");
    assert_ne!(info.processes["orm"].pid, first);
    // While frozen, the first orm's heartbeats went on and said so.
    let j = Journal::open(&run.join("journal.bin")).unwrap();
    let busiest = j
        .records()
        .filter_map(|r| match r.input() {
            Some(Input::Heartbeat(h)) if h.header.sender == ProcessId::Orm as u32 && h.pid == first => Some(h.busy_ms),
            _ => None,
        })
        .max()
        .unwrap_or(0);
    assert!(busiest >= 2000, "the frozen orm's heartbeats must report its main thread busy (max busy_ms {busiest})");
    let log = std::fs::read_to_string(run.join("logs/supervisor.log")).unwrap();
    assert!(log.contains("main thread stuck in one handling"), "the supervisor says why it killed the orm");
    let got = std::fs::read_to_string(run.join("episodes.csv")).unwrap();
    assert_same_episodes(&got, &calm, "orm frozen at episode 40");
}
