//! The oracle attaches to a running run: while none is attached, rollouts go on and queries
//! wait in the bounded queue (none dropped); an oracle without the run's token, or with a wrong
//! one, is refused with a message and counted by the supervisor (run.json, `status`); when
//! `oracle synthetic --run DIR --token T` (the token `start` printed) attaches it answers the
//! queued queries (replayed from the journal) and the run completes.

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

    // The token as printed; then two oracles that do not present it.
    let token = printed_token(|| supervisor_stderr(&run_dir));
    let refused = |extra: &[&str]| {
        let out = Command::new(bin_dir().join("oracle"))
            .args(["synthetic", "--run"])
            .arg(&run_dir)
            .args(extra)
            .env_remove(prefhrl_runtime::mac::TOKEN_ENV)
            .stdin(Stdio::null())
            .output()
            .expect("an oracle without the token");
        (out.status.code(), String::from_utf8_lossy(&out.stderr).into_owned())
    };
    let (code, why) = refused(&[]);
    assert_eq!(code, Some(2), "{why}");
    assert!(why.contains("must present the run's token"), "{why}");
    let mut wrong = token.clone().into_bytes();
    wrong[0] = if wrong[0] == b'0' { b'1' } else { b'0' };
    let (code, why) = refused(&["--token", std::str::from_utf8(&wrong).unwrap()]);
    assert_eq!(code, Some(2), "{why}");
    assert!(why.contains("wrong token"), "{why}");
    let (code, why) = refused(&["--token", "not-a-token"]);
    assert_eq!(code, Some(2), "{why}");
    assert!(why.contains("not a run token"), "{why}");
    // Each refused oracle's one heartbeat (signed under what it was given) is refused by the run
    // and counted.
    wait_until("the refused attempts counted in run.json", || run_info(&run_dir).is_some_and(|i| i.refused_oracle >= 3));
    let status_out = supervisor(&["status", run_dir.to_str().unwrap()]);
    let status_text = String::from_utf8_lossy(&status_out.stdout);
    assert!(status_text.contains("refused from an oracle without the run's token"), "{status_text}");
    assert!(supervisor_stderr(&run_dir).contains("did not present the run's token"), "{}", supervisor_stderr(&run_dir));
    assert_eq!(count(Topic::Preference), 0, "a refused oracle answered");

    let mut oracle = Command::new(bin_dir().join("oracle"))
        .args(["synthetic", "--run"])
        .arg(&run_dir)
        .args(["--token", &token])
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

/// An attached oracle killed with SIGKILL is not the supervisor's child, yet its iceoryx2 node
/// is cleaned up once its process is gone (before, its subscribers kept counting as receivers
/// and their full buffers would have held the publishers, RetryUntilDelivered, for good); a
/// second oracle then finishes the run.
#[test]
fn a_killed_attached_oracle_is_cleaned_up_and_another_finishes_the_run() {
    let dir = temp_dir("attach-kill");
    let cfg = small_config(&dir, 30, "\n[orm]\nmax_pending_queries = 2\n\n[oracle]\nmode = \"attach\"\n");
    let run_dir = dir.join("run");
    let mut sup = start_supervisor(&cfg, &run_dir, &[]);
    let info = wait_run_info(&run_dir);
    let token = printed_token(|| supervisor_stderr(&run_dir));
    let attach = || {
        Command::new(bin_dir().join("oracle"))
            .args(["synthetic", "--run"])
            .arg(&run_dir)
            .args(["--token", &token])
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("attaching the oracle")
    };
    let mut first = attach();
    let first_pid = first.id();
    let count = |t: Topic| read_journal(&run_dir).per_topic.get(&t).copied().unwrap_or(0);
    wait_until("the first oracle answers", || count(Topic::Preference) >= 2);
    signal(first_pid, libc::SIGKILL);
    let _ = first.wait();
    let oracle_nodes = || {
        prefhrl_runtime::ipc::run_nodes(info.run_id).into_iter().filter(|(n, _)| n.ends_with("-oracle") || n.ends_with("-oracle-hb")).collect::<Vec<_>>()
    };
    // (The supervisor logs it once the cleanup is done: the nodes may be gone a moment before.)
    let said = || std::fs::read_to_string(run_dir.join("logs/supervisor.log")).unwrap_or_default().contains("the attached oracle left");
    wait_until("the killed oracle's nodes removed, and the supervisor saying so", || oracle_nodes().is_empty() && said());
    assert!(sup.try_wait().unwrap().is_none(), "the run goes on without an oracle");

    let mut second = attach();
    let status = wait_exit(&mut sup, "supervisor");
    assert!(status.success(), "{}", supervisor_stderr(&run_dir));
    let total = prefhrl_config::Config::load(&cfg).unwrap().total_episodes();
    assert_complete_journal(&run_dir, total);
    let after = run_info(&run_dir).unwrap();
    assert!(after.processes.values().all(|p| p.restarts == 0), "a process had to be restarted: {:?}", after.processes);
    let _ = second.kill();
    let _ = second.wait();
}
