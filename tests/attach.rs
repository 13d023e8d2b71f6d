//! The oracle attaches to a running run: while none is attached, rollouts go on and queries
//! wait in the bounded queue (none dropped); when `oracle synthetic --run DIR` attaches it
//! answers the queued queries (replayed from the journal) and the run completes.

use prefhrl_protocol::Topic;
use prefhrl_tests::*;
use std::process::{Command, Stdio};

#[test]
fn detached_run_keeps_rolling_out_and_answers_once_an_oracle_attaches() {
    let dir = temp_dir("attach");
    let cfg = small_config(&dir, 20, "\n[orm]\nmax_pending_queries = 4\n\n[oracle]\nmode = \"attach\"\n");
    let run_dir = dir.join("run");
    let mut sup = start_supervisor(&cfg, &run_dir, &[]);
    wait_run_info(&run_dir);
    // Rollouts go on without an oracle until the queue of unanswered queries is full: 4 queries
    // may wait, the 5th holds the outcome model (and so the loop) until answers come.
    let count = |t: Topic| read_journal(&run_dir).per_topic.get(&t).copied().unwrap_or(0);
    wait_until("rollouts while detached until the queue is full", || count(Topic::Query) >= 5);
    std::thread::sleep(std::time::Duration::from_millis(1000));
    assert_eq!(count(Topic::Preference), 0, "nobody attached, yet preferences were recorded");
    assert_eq!(count(Topic::Query), 5, "the bounded queue holds 4 unanswered queries plus the blocking one");
    assert_eq!(outcomes_so_far(&run_dir), 6, "the loop must wait when the queue is full");

    let mut oracle = Command::new(bin_dir().join("oracle"))
        .args(["synthetic", "--run"])
        .arg(&run_dir)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("attaching the oracle");
    let status = wait_exit(&mut sup, "supervisor");
    assert!(status.success(), "{}", supervisor_stderr(&run_dir));
    let total = prefhrl_config::Config::load(&cfg).unwrap().total_episodes();
    let journal = assert_complete_journal(&run_dir, total);
    let answers = journal.per_topic.get(&Topic::Preference).copied().unwrap_or(0);
    // Every query but at most the last 4 (which may still wait when the budget is spent) is answered.
    assert!(answers as u64 + 4 >= total - 1, "only {answers} of {} queries answered", total - 1);
    let _ = oracle.kill();
    let _ = oracle.wait();
}
