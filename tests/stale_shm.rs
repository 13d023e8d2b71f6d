//! A child killed while iceoryx2 was creating one of its shared-memory files leaves an empty,
//! write-only file in /dev/shm; iceoryx2's cleanup of the dead node then retries opening it
//! forever, and every later `supervisor start` hung before spawning anything (seen once in six
//! runs with 30 random kills). This test makes the file as a dying creator leaves it — a real
//! run is SIGKILLed whole, then one of its connection files is emptied and made write-only — and
//! checks that the next `start` removes it, says so naming the file, cleans the rest and
//! completes. The test's processes use a prefix of their own for their iceoryx2 files
//! (`PREFHRL_IOX_PREFIX`), so the damage touches no other run on the machine.
//! (Before the fix the same `start` was still hanging when a 40 s timeout killed it.)

use prefhrl_tests::*;
use std::os::unix::fs::PermissionsExt as _;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

fn ours(prefix: &str) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir("/dev/shm")
        .map(|rd| rd.flatten().filter(|e| e.file_name().to_string_lossy().starts_with(prefix)).map(|e| e.path()).collect())
        .unwrap_or_default();
    v.sort();
    v
}

/// `supervisor start CONFIG --run-dir RUN` with the test's iceoryx2 prefix, stderr to a file.
fn start(config: &Path, run: &Path, prefix: &str, stderr: &Path) -> Child {
    Command::new(supervisor_bin())
        .args(["start", config.to_str().unwrap(), "--run-dir", run.to_str().unwrap()])
        .env(prefhrl_runtime::ipc::IOX_PREFIX_ENV, prefix)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(stderr).unwrap())
        .spawn()
        .unwrap()
}

#[test]
fn a_half_created_file_of_a_killed_run_is_removed_and_start_completes() {
    let dir = temp_dir("stale-shm");
    let prefix = format!("phst{}_", std::process::id());
    let long = small_config(&dir, 1500, "");
    let run = dir.join("killed");
    let mut sup = start(&long, &run, &prefix, &dir.join("killed.stderr"));
    let info = wait_run_info(&run);
    wait_until("the killed run has outcomes", || outcomes_so_far(&run) > 3);
    // Kill the whole run at once: nobody cleans up.
    signal(sup.id(), libc::SIGKILL);
    for p in info.processes.values() {
        signal(p.pid, libc::SIGKILL);
    }
    let _ = sup.wait();
    wait_until("the children are gone", || info.processes.values().all(|p| !alive(p.pid)));

    let connections: Vec<PathBuf> = ours(&prefix).into_iter().filter(|p| p.extension().is_some_and(|e| e == "connection")).collect();
    assert!(!connections.is_empty(), "the killed run left no connection file with prefix {prefix}");
    let damaged = connections[0].clone();
    std::fs::write(&damaged, b"").unwrap();
    std::fs::set_permissions(&damaged, std::fs::Permissions::from_mode(0o200)).unwrap();
    // Older than the age below which a file may still be in the making.
    std::thread::sleep(prefhrl_runtime::ipc::HALF_CREATED_MIN_AGE + Duration::from_millis(500));

    std::fs::create_dir_all(dir.join("tiny")).unwrap();
    let tiny = small_config(&dir.join("tiny"), 2, "");
    let next = dir.join("next");
    let mut again = start(&tiny, &next, &prefix, &dir.join("next.stderr"));
    let status = wait_exit(&mut again, "start after the damage");
    let stderr = std::fs::read_to_string(dir.join("next.stderr")).unwrap();
    assert!(status.success(), "start failed: {stderr}");
    let name = damaged.file_name().unwrap().to_string_lossy().into_owned();
    assert!(stderr.contains("half-created") && stderr.contains(&name), "no message naming {name}: {stderr}");
    assert!(!damaged.exists(), "the half-created file is still there");
    // iceoryx2's one global management file per prefix stays, as it does for the default prefix.
    let left: Vec<PathBuf> = ours(&prefix).into_iter().filter(|p| !p.to_string_lossy().ends_with(".global_mgmt")).collect();
    assert!(left.is_empty(), "files of the killed run are left: {left:?}");
    for p in ours(&prefix) {
        let _ = std::fs::remove_file(p);
    }
}
