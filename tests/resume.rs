//! `supervisor resume RUN_DIR` after the supervisor was SIGKILLed mid-run: `status` says the
//! supervisor died and how to resume; `resume` continues from the journal and the run ends with
//! exactly the episodes of an uninterrupted run of the same seed, no process and no /dev/shm
//! file of the run left. A journal damaged in the middle is refused (naming the byte offset)
//! unless `--salvage`, which continues from the intact prefix — and, the oracle being
//! synthetic, still ends with the calm run's episodes (everything after the damage is computed
//! again). The run's processes use an iceoryx2 prefix of their own, so "no file left" is
//! checked on exactly the run's files.

use prefhrl_runtime::Journal;
use prefhrl_tests::*;
use std::path::Path;

const SEED: &str = "5";

/// Starts a run, SIGKILLs its supervisor once the journal holds `at` outcomes, waits for its
/// children to die with it; returns the run directory.
fn killed_run(dir: &Path, cfg: &Path, prefix: &str, at: usize) -> std::path::PathBuf {
    let run = dir.join("run");
    let env = [(prefhrl_runtime::ipc::IOX_PREFIX_ENV, prefix)];
    let mut sup = spawn_supervisor(&["start", cfg.to_str().unwrap(), "--run-dir", run.to_str().unwrap(), "--seed", SEED], &env, dir, "start");
    wait_run_info(&run);
    wait_until(&format!("{at} outcomes"), || outcomes_so_far(&run) >= at);
    let info = run_info(&run).unwrap();
    assert!(sup.try_wait().unwrap().is_none(), "the run ended before the kill");
    signal(sup.id(), libc::SIGKILL);
    let _ = sup.wait();
    for (name, p) in &info.processes {
        wait_until(&format!("{name} to die with its supervisor"), || !alive(p.pid));
    }
    run
}

fn resume(dir: &Path, run: &Path, prefix: &str, label: &str, extra: &[&str]) -> (std::process::ExitStatus, String) {
    let env = [(prefhrl_runtime::ipc::IOX_PREFIX_ENV, prefix)];
    let mut args = vec!["resume", run.to_str().unwrap()];
    args.extend_from_slice(extra);
    let mut sup = spawn_supervisor(&args, &env, dir, label);
    let status = wait_exit(&mut sup, label);
    (status, logged_stderr(dir, label))
}

#[test]
fn killed_supervisor_resumes_to_the_calm_runs_episodes() {
    let dir = temp_dir("resume");
    let prefix = format!("phrs{}_", std::process::id());
    let cfg = small_config(&dir, 400, "");
    let calm = calm_episodes(&cfg, SEED.parse().unwrap(), &dir.join("calm"));
    let run = killed_run(&dir, &cfg, &prefix, 60);

    let status = supervisor(&["status", run.to_str().unwrap()]);
    let out = String::from_utf8_lossy(&status.stdout);
    let err = String::from_utf8_lossy(&status.stderr);
    assert!(out.contains(&format!("supervisor died — `supervisor resume {}`", run.display())), "{out}");
    // The kill may have cut the record being written: then status names it and exits 1.
    assert!(status.status.success() || err.contains("damaged at byte"), "{out}\n{err}");
    let again = supervisor(&["start", dir.join("config.toml").to_str().unwrap(), "--run-dir", run.to_str().unwrap()]);
    assert_eq!(again.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&again.stderr).contains("supervisor resume"), "start on a run directory points at resume");

    let (code, err) = resume(&dir, &run, &prefix, "resume", &[]);
    assert!(code.success(), "resume failed: {code}\n{err}");
    let got = std::fs::read_to_string(run.join("episodes.csv")).expect("episodes.csv after resume");
    assert_same_episodes(&got, &calm, "killed at 60 outcomes, resumed");
    let info = run_info(&run).unwrap();
    assert_eq!((info.state.as_str(), info.resumes), ("completed", 1));
    assert!(info.processes.values().all(|p| !alive(p.pid)), "a process of the resumed run is left: {:?}", info.processes);
    assert_complete_journal(&run, info.total_episodes);
    let left = shm_files(&prefix);
    assert!(left.is_empty(), "/dev/shm files of the run are left: {left:?}");
    remove_shm_files(&prefix);
}

#[test]
fn resume_refuses_a_damaged_journal_unless_told_to_salvage() {
    let dir = temp_dir("resume-damaged");
    let prefix = format!("phrd{}_", std::process::id());
    let cfg = small_config(&dir, 400, "");
    let calm = calm_episodes(&cfg, SEED.parse().unwrap(), &dir.join("calm"));
    let run = killed_run(&dir, &cfg, &prefix, 60);

    // Injected: one flipped bit in the payload of the record in the middle of the journal.
    let jpath = run.join("journal.bin");
    let (offset, len) = {
        let j = Journal::open(&jpath).unwrap();
        let recs: Vec<_> = j.records().map(|r| (r.offset, r.stored.len())).collect();
        recs[recs.len() / 2]
    };
    assert!(len > 0);
    let mut bytes = std::fs::read(&jpath).unwrap();
    bytes[offset + prefhrl_runtime::journal::RECORD_HEADER_LEN] ^= 0x10;
    std::fs::write(&jpath, &bytes).unwrap();

    let (code, err) = resume(&dir, &run, &prefix, "refused", &[]);
    assert_eq!(code.code(), Some(1), "{err}");
    assert!(err.contains(&format!("damaged at byte {offset}")) && err.contains("checksum mismatch") && err.contains("--salvage"), "{err}");
    assert_eq!(std::fs::read(&jpath).unwrap(), bytes, "a refused resume must leave the journal as it was");

    let (code, err) = resume(&dir, &run, &prefix, "salvage", &["--salvage"]);
    assert!(code.success(), "resume --salvage failed: {code}\n{err}");
    assert!(err.contains(&format!("damaged at byte {offset}")), "the salvage names what it cut: {err}");
    let got = std::fs::read_to_string(run.join("episodes.csv")).expect("episodes.csv after resume");
    assert_same_episodes(&got, &calm, "damaged journal salvaged");
    assert!(Journal::open(&jpath).unwrap().damage().is_none(), "the salvaged journal is intact");
    let left = shm_files(&prefix);
    assert!(left.is_empty(), "/dev/shm files of the run are left: {left:?}");
    remove_shm_files(&prefix);
}
