//! Kill storm: during one ball run, 30 SIGKILLs of random children at random moments and 3 of
//! the supervisor itself, each followed by `supervisor resume`. The run must end with exactly
//! the episodes of the calm run of the same seed, every episode journaled once, no process of
//! any of its supervisors left, and no /dev/shm file of the run left (the run's processes use
//! an iceoryx2 prefix of their own). The kill schedule comes from a seed printed on failure
//! (`KILL_STORM_SEED` replays one).

use prefhrl_tests::*;
use std::collections::BTreeSet;
use std::path::Path;
use std::process::Child;
use std::time::{Duration, Instant};

const CHILDREN: [&str; 6] = ["physics", "perception", "gating", "orm", "learner", "oracle"];
const CHILD_KILLS: usize = 30;
const SUPERVISOR_KILLS: usize = 3;
const SEED: &str = "9";


/// True if `pid` is alive and runs `name` (not a reused pid, not a zombie).
fn runs(pid: u32, name: &str) -> bool {
    alive(pid) && std::fs::read_to_string(format!("/proc/{pid}/comm")).is_ok_and(|c| c.trim_end() == name)
}

fn spawn(args: &[&str], prefix: &str, dir: &Path, label: &str) -> Child {
    spawn_supervisor(args, &[(prefhrl_runtime::ipc::IOX_PREFIX_ENV, prefix)], dir, label)
}

#[test]
fn thirty_child_kills_and_three_supervisor_kills_end_with_the_calm_runs_episodes() {
    let dir = temp_dir("kill-storm");
    let prefix = format!("phks{}_", std::process::id());
    let seed = std::env::var("KILL_STORM_SEED").ok().and_then(|s| s.parse().ok()).unwrap_or_else(|| {
        std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_nanos() as u64 | 1
    });
    let mut rng = XorShift64(seed);
    // Restarts are the point here: a budget no storm spends (the default is 5 a minute).
    let cfg = small_config(&dir, 700, "max_restarts = 1000\n");
    let calm = calm_episodes(&cfg, SEED.parse().unwrap(), &dir.join("calm"));
    let run = dir.join("run");
    let rs = run.to_str().unwrap();
    let mut sup = spawn(&["start", cfg.to_str().unwrap(), "--run-dir", rs, "--seed", SEED], &prefix, &dir, "start");
    wait_run_info(&run);

    // Supervisor kills fall among the child kills at random places.
    let mut sup_kill_at = BTreeSet::new();
    while sup_kill_at.len() < SUPERVISOR_KILLS {
        sup_kill_at.insert(3 + rng.below(CHILD_KILLS - 6));
    }
    let mut child_kills = 0;
    let mut sup_kills = 0;
    let mut resumes = 0;
    let mut pids: BTreeSet<(String, u32)> = BTreeSet::new();
    let mut log = Vec::new();
    let deadline = Instant::now() + LIVENESS;
    while child_kills < CHILD_KILLS || sup_kills < SUPERVISOR_KILLS {
        assert!(Instant::now() < deadline, "seed {seed}: the storm did not get its kills in ({child_kills} children, {sup_kills} supervisors): {log:?}");
        assert!(sup.try_wait().unwrap().is_none(), "seed {seed}: the run ended before the storm did ({child_kills} child kills, {sup_kills} supervisor kills): {log:?}\n{}", logged_stderr(&dir, &format!("resume{resumes}")));
        std::thread::sleep(Duration::from_millis(100 + rng.below(300) as u64));
        let Some(info) = run_info(&run) else { continue };
        for (n, p) in &info.processes {
            pids.insert((n.clone(), p.pid));
        }
        if sup_kill_at.contains(&child_kills) && sup_kills < SUPERVISOR_KILLS && info.supervisor_pid == sup.id() {
            signal(sup.id(), libc::SIGKILL);
            let _ = sup.wait();
            sup_kills += 1;
            log.push(format!("supervisor {}", sup.id()));
            for (n, p) in &info.processes {
                wait_until(&format!("{n} to die with its supervisor"), || !runs(p.pid, n));
            }
            resumes += 1;
            sup = spawn(&["resume", rs], &prefix, &dir, &format!("resume{resumes}"));
            // Let the resumed supervisor start its children before the next kill.
            wait_until("the resumed run's processes", || {
                run_info(&run).is_some_and(|i| i.supervisor_pid == sup.id() && i.state == "running")
                    || sup.try_wait().ok().flatten().is_some()
            });
            continue;
        }
        let name = CHILDREN[rng.below(CHILDREN.len())];
        let Some(p) = info.processes.get(name) else { continue };
        if runs(p.pid, name) {
            signal(p.pid, libc::SIGKILL);
            child_kills += 1;
            log.push(format!("{name} {}", p.pid));
        }
    }
    let status = wait_exit(&mut sup, "the last supervisor");
    assert!(status.success(), "seed {seed}: the run failed: {status}\n{}", logged_stderr(&dir, &format!("resume{resumes}")));
    let info = run_info(&run).unwrap();
    for (n, p) in &info.processes {
        pids.insert((n.clone(), p.pid));
    }
    assert_eq!((info.state.as_str(), info.resumes as usize), ("completed", SUPERVISOR_KILLS));
    let got = std::fs::read_to_string(run.join("episodes.csv")).expect("episodes.csv");
    assert_same_episodes(&got, &calm, &format!("seed {seed}, kills {log:?}"));
    assert_complete_journal(&run, info.total_episodes);
    let left: Vec<_> = pids.iter().filter(|(n, p)| runs(*p, n)).collect();
    assert!(left.is_empty(), "seed {seed}: processes of the run are left: {left:?}");
    let files = shm_files(&prefix);
    assert!(files.is_empty(), "seed {seed}: /dev/shm files of the run are left: {files:?}");
    remove_shm_files(&prefix);
    eprintln!("kill storm seed {seed}: {child_kills} child kills, {sup_kills} supervisor kills, {} processes seen", pids.len());
}
