//! A child SIGKILLed mid-run is restarted, rebuilds itself from the journal, and the run still
//! completes with every episode recorded exactly once.

use prefhrl_tests::*;

fn kill_mid_run(victims: &[&str]) {
    let dir = temp_dir(&format!("restart-{}", victims.join("-")));
    let total = 6 + 300;
    let cfg = small_config(&dir, 300, "");
    let run_dir = dir.join("run");
    let mut sup = start_supervisor(&cfg, &run_dir, &[]);
    let before = wait_run_info(&run_dir);
    let mut at = 5;
    for victim in victims {
        wait_until(&format!("{at} outcomes before killing {victim}"), || outcomes_so_far(&run_dir) >= at);
        let pid = run_info(&run_dir).unwrap().processes[*victim].pid;
        assert!(sup.try_wait().unwrap().is_none(), "the run ended before {victim} could be killed mid-run");
        signal(pid, libc::SIGKILL);
        wait_until(&format!("{victim} restarted"), || {
            run_info(&run_dir).map(|i| i.processes[*victim].pid != pid && i.processes[*victim].pid != 0).unwrap_or(false)
        });
        at += 20;
    }
    let status = wait_exit(&mut sup, "supervisor");
    assert!(status.success(), "run failed after the kill: {status}\n{}", supervisor_stderr(&run_dir));
    let after = run_info(&run_dir).unwrap();
    for victim in victims {
        assert_eq!(after.processes[*victim].restarts, 1, "{victim} restarted once");
        assert_ne!(after.processes[*victim].pid, before.processes[*victim].pid);
    }
    assert_complete_journal(&run_dir, total);
    let log = std::fs::read_to_string(run_dir.join("trace").join(format!("{}.jsonl", victims[0]))).unwrap();
    assert!(log.contains("rebuilt from the journal"), "the restarted process did not replay the journal");
}

#[test]
fn killed_gating_is_restarted_and_every_episode_recorded_once() {
    kill_mid_run(&["gating"]);
}

#[test]
fn killed_orm_and_physics_are_restarted() {
    kill_mid_run(&["orm", "physics"]);
}
