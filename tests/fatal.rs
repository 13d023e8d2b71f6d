//! Fatal errors end honestly: run.json says `failed` with the cause, and the supervisor's last
//! line on stderr names it.
//!
//! * Disk full: the run directory on a 3 MB tmpfs (a private mount namespace: `unshare -m`, as
//!   root); where that cannot be mounted, the journal writer's test hook
//!   (`PREFHRL_TEST_JOURNAL_ENOSPC_AFTER`) fails its appends with ENOSPC instead. Checked: exit
//!   1, state `failed`, the cause and the last line name journal.bin and "No space left on
//!   device", no empty episodes.csv, no process left.
//! * A restart budget spent (`max_restarts = 0`, one child killed): the cause names the process.

use prefhrl_tests::*;
use std::path::Path;
use std::process::Command;

fn last_line(text: &str) -> &str {
    text.lines().rev().find(|l| !l.trim().is_empty()).unwrap_or("")
}

fn can_mount_tmpfs(dir: &Path) -> bool {
    let m = dir.join("probe");
    std::fs::create_dir_all(&m).unwrap();
    Command::new("unshare")
        .args(["-m", "sh", "-c", &format!("mount -t tmpfs -o size=64k tmpfs {0} && umount {0}", m.display())])
        .output()
        .is_ok_and(|o| o.status.success())
}

#[test]
fn a_full_disk_fails_the_run_with_the_cause_in_run_json_and_on_the_last_line() {
    let dir = temp_dir("disk-full");
    let prefix = format!("phdf{}_", std::process::id());
    let cfg = small_config(&dir, 1500, "");
    let out = dir.join("out");
    std::fs::create_dir_all(&out).unwrap();
    let sup = supervisor_bin();
    let (run, injected) = if can_mount_tmpfs(&dir) {
        // Inside the namespace: mount, run, copy the run directory out (the mount ends with it).
        let mnt = dir.join("small-disk");
        std::fs::create_dir_all(&mnt).unwrap();
        let script = format!(
            "mount -t tmpfs -o size=3m tmpfs {mnt} && {sup} start {cfg} --run-dir {mnt}/run >{out}/stdout 2>{out}/stderr; echo $? >{out}/rc; cp -a {mnt}/run {out}/run",
            mnt = mnt.display(),
            sup = sup.display(),
            cfg = cfg.display(),
            out = out.display()
        );
        let st = Command::new("unshare").args(["-m", "sh", "-c", &script]).env(prefhrl_runtime::ipc::IOX_PREFIX_ENV, &prefix).status().unwrap();
        assert!(st.success(), "the namespace script failed");
        (out.join("run"), "a 3 MB tmpfs")
    } else {
        let run = dir.join("run");
        let o = Command::new(&sup)
            .args(["start", cfg.to_str().unwrap(), "--run-dir", run.to_str().unwrap()])
            .env(prefhrl_runtime::ipc::IOX_PREFIX_ENV, &prefix)
            .env(prefhrl_runtime::journal::FAIL_AFTER_ENV, "300")
            .output()
            .unwrap();
        std::fs::write(out.join("stderr"), &o.stderr).unwrap();
        std::fs::write(out.join("rc"), format!("{}\n", o.status.code().unwrap_or(-1))).unwrap();
        (run, "the ENOSPC hook after 300 records")
    };
    let rc = std::fs::read_to_string(out.join("rc")).unwrap();
    let stderr = std::fs::read_to_string(out.join("stderr")).unwrap();
    assert_eq!(rc.trim(), "1", "{injected}: a failed run exits 1\n{stderr}");
    let info = run_info(&run).expect("run.json");
    assert_eq!(info.state, "failed", "{injected}: run.json state");
    let cause = info.cause.clone().unwrap_or_default();
    assert!(cause.contains("journal.bin") && cause.contains("No space left on device"), "{injected}: run.json cause: {cause:?}");
    let last = last_line(&stderr);
    assert!(last.starts_with("run failed:") && last.contains("No space left on device"), "{injected}: last line {last:?}\n{stderr}");
    let episodes = run.join("episodes.csv");
    assert!(!episodes.exists() || std::fs::metadata(&episodes).unwrap().len() > 0, "{injected}: an empty episodes.csv was left");
    assert!(info.processes.values().all(|p| !alive(p.pid)), "{injected}: processes left: {:?}", info.processes);
    let left = shm_files(&prefix);
    assert!(left.is_empty(), "{injected}: /dev/shm files left: {left:?}");
    remove_shm_files(&prefix);
}

#[test]
fn a_spent_restart_budget_names_the_process() {
    let dir = temp_dir("budget");
    let cfg = small_config(&dir, 1500, "max_restarts = 0\n");
    let run = dir.join("run");
    let mut sup = start_supervisor(&cfg, &run, &[]);
    wait_run_info(&run);
    wait_until("a few outcomes", || outcomes_so_far(&run) >= 5);
    let pid = run_info(&run).unwrap().processes["learner"].pid;
    signal(pid, libc::SIGKILL);
    let status = wait_exit(&mut sup, "supervisor");
    assert_eq!(status.code(), Some(1));
    let info = run_info(&run).unwrap();
    assert_eq!(info.state, "failed");
    let cause = info.cause.unwrap_or_default();
    assert!(cause.contains("restart budget spent") && cause.contains("learner"), "cause: {cause:?}");
    let stderr = supervisor_stderr(&run);
    let last = last_line(&stderr);
    assert!(last.starts_with("run failed:") && last.contains("learner"), "last line {last:?}");
    let status = supervisor(&["status", run.to_str().unwrap()]);
    assert!(String::from_utf8_lossy(&status.stdout).contains("failed: restart budget spent"), "status shows the cause");
}
