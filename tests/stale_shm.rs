//! A child killed while iceoryx2 was creating one of its shared-memory files leaves an empty,
//! write-only file in /dev/shm; iceoryx2's cleanup of the dead node then retries opening it
//! forever, and every later `supervisor start` hung before spawning anything (seen once in six
//! runs with 30 random kills). This test makes the file as a dying creator leaves it — a real
//! run is SIGKILLed whole, then one of its connection files is emptied and made write-only — and
//! checks that the next `start` removes it, says so naming the file, cleans the rest and
//! completes. The test's processes use a prefix of their own for their iceoryx2 files
//! (`PREFHRL_IOX_PREFIX`), so the damage touches no other run on the machine.
//! (Before the fix the same `start` was still hanging when a 40 s timeout killed it.)
//!
//! The second test covers what cannot be removed and what turns stale while iceoryx2 is
//! already stuck on it (`prefhrl_runtime::deadline`): a half-created file held open by a live
//! process (a creator stopped mid-creation) makes `start` and a process started on the run by
//! hand exit 1 within the deadline, naming the file and the holder; a file made just before
//! a `start` is removed by the watchdog while iceoryx2 spins on it, and the start completes.

use prefhrl_tests::*;
use std::os::unix::fs::PermissionsExt as _;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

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
        .env(prefhrl_runtime::deadline::DEADLINE_ENV, "6000")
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

/// A half-created file that cannot be removed because a live process holds it open (as a
/// creator stopped mid-creation would): `start` and a process started on the run fail within
/// the deadline, naming the file and the holder, instead of spinning forever; once the holder is
/// gone the next `start` removes it. A second half-created file made just before that start (too
/// young for the start-up check) is removed by the watchdog while iceoryx2 is stuck on it, and
/// the start completes.
#[test]
fn a_stuck_open_fails_within_the_deadline_naming_the_file_and_a_stale_one_is_removed_while_stuck() {
    const DEADLINE_MS: u64 = 6000;
    let deadline_env = (prefhrl_runtime::deadline::DEADLINE_ENV, DEADLINE_MS.to_string());
    let dir = temp_dir("stale-shm-held");
    let prefix = format!("phsh{}_", std::process::id());
    let long = small_config(&dir, 1500, "");
    let run = dir.join("killed");
    let mut sup = start(&long, &run, &prefix, &dir.join("killed.stderr"));
    let info = wait_run_info(&run);
    wait_until("the killed run has outcomes", || outcomes_so_far(&run) > 3);
    signal(sup.id(), libc::SIGKILL);
    for p in info.processes.values() {
        signal(p.pid, libc::SIGKILL);
    }
    let _ = sup.wait();
    wait_until("the children are gone", || info.processes.values().all(|p| !alive(p.pid)));

    let connections = || -> Vec<PathBuf> { ours(&prefix).into_iter().filter(|p| p.extension().is_some_and(|e| e == "connection")).collect() };
    assert!(connections().len() >= 2, "the killed run left fewer than 2 connection files with prefix {prefix}");
    let damage = |f: &Path| {
        std::fs::write(f, b"").unwrap();
        std::fs::set_permissions(f, std::fs::Permissions::from_mode(0o200)).unwrap();
    };
    let held = connections()[0].clone();
    damage(&held);
    let mut holder = Command::new("sleep")
        .arg("300")
        .stdout(std::fs::OpenOptions::new().write(true).open(&held).unwrap())
        .spawn()
        .unwrap();
    std::thread::sleep(prefhrl_runtime::ipc::HALF_CREATED_MIN_AGE + Duration::from_millis(500));
    let held_name = held.file_name().unwrap().to_string_lossy().into_owned();
    let limit = Duration::from_millis(DEADLINE_MS) + Duration::from_secs(30);

    // `start`: fails within the deadline, naming the file and its holder.
    std::fs::create_dir_all(dir.join("tiny")).unwrap();
    let tiny = small_config(&dir.join("tiny"), 2, "");
    let t0 = Instant::now();
    let mut first = start(&tiny, &dir.join("first"), &prefix, &dir.join("first.stderr"));
    let status = wait_exit(&mut first, "start while the file is held");
    let took = t0.elapsed();
    let stderr = std::fs::read_to_string(dir.join("first.stderr")).unwrap();
    assert!(took < limit, "start took {took:?}, beyond the deadline + margin {limit:?}: {stderr}");
    assert_eq!(status.code(), Some(1), "start must fail: {stderr}");
    assert!(stderr.contains("did not finish") && stderr.contains(&held_name), "no message naming {held_name}: {stderr}");
    assert!(stderr.contains(&format!("held open by pid {} (sleep)", holder.id())), "the holder is not named: {stderr}");
    assert!(held.exists(), "a file a live process holds must not be removed");

    // SIGTERM to a `start` stuck there (with a long deadline): it ends soon after, saying why.
    let mut stuck = Command::new(supervisor_bin())
        .args(["start", tiny.to_str().unwrap(), "--run-dir", dir.join("signalled").to_str().unwrap()])
        .env(prefhrl_runtime::ipc::IOX_PREFIX_ENV, &prefix)
        .env(prefhrl_runtime::deadline::DEADLINE_ENV, "600000")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(dir.join("signalled.stderr")).unwrap())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(1500));
    assert!(stuck.try_wait().unwrap().is_none(), "start did not get stuck on the held file");
    signal(stuck.id(), libc::SIGTERM);
    let t0 = Instant::now();
    let status = wait_exit(&mut stuck, "start after SIGTERM");
    let took = t0.elapsed();
    let stderr = std::fs::read_to_string(dir.join("signalled.stderr")).unwrap();
    let after_signal = prefhrl_runtime::deadline::STUCK_AFTER_SIGNAL + Duration::from_secs(30);
    assert!(took < after_signal, "start ended {took:?} after SIGTERM, beyond {after_signal:?}: {stderr}");
    assert_eq!(status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("termination requested while iceoryx2 was stuck") && stderr.contains(&held_name), "{stderr}");

    // `resume` of the killed run: the same, and its run.json records the failure and the cause.
    let t0 = Instant::now();
    let resumed = Command::new(supervisor_bin())
        .args(["resume", run.to_str().unwrap()])
        .env(prefhrl_runtime::ipc::IOX_PREFIX_ENV, &prefix)
        .env(&deadline_env.0, &deadline_env.1)
        .stdin(Stdio::null())
        .output()
        .unwrap();
    let took = t0.elapsed();
    let text = String::from_utf8_lossy(&resumed.stderr);
    assert!(took < limit, "resume took {took:?}: {text}");
    assert_eq!(resumed.status.code(), Some(1), "resume must fail: {text}");
    assert!(text.contains("run failed") && text.contains(&held_name), "resume names no file: {text}");
    let after = prefhrl_runtime::RunInfo::load(&run).unwrap();
    assert_eq!(after.state, "failed");
    assert!(after.cause.as_deref().is_some_and(|c| c.contains(&held_name) && c.contains("did not finish")), "cause: {:?}", after.cause);
    let status = supervisor(&["status", run.to_str().unwrap()]);
    let shown = String::from_utf8_lossy(&status.stdout);
    assert!(shown.contains("failed: iceoryx2 did not finish"), "{shown}");

    // A process of the run started by hand: the same within the deadline (its node's creation
    // cleans up the dead nodes and hits the file).
    let t0 = Instant::now();
    let physics = Command::new(bin_dir().join("physics"))
        .arg("--run")
        .arg(&run)
        .env(prefhrl_runtime::ipc::IOX_PREFIX_ENV, &prefix)
        .env(&deadline_env.0, &deadline_env.1)
        .stdin(Stdio::null())
        .output()
        .unwrap();
    let took = t0.elapsed();
    let text = String::from_utf8_lossy(&physics.stderr);
    assert!(took < limit, "physics took {took:?}: {text}");
    assert_eq!(physics.status.code(), Some(1), "physics must fail: {text}");
    assert!(text.contains("did not finish") && text.contains(&held_name), "physics names no file: {text}");

    // The holder goes; a second file is damaged just before the next start (younger than the
    // start-up check's minimum age).
    let _ = holder.kill();
    let _ = holder.wait();
    // (One the failed attempts above did not get to remove.)
    let young = connections().into_iter().find(|p| *p != held).expect("a second connection file of the killed run");
    damage(&young);
    let young_name = young.file_name().unwrap().to_string_lossy().into_owned();
    let mut next = start(&tiny, &dir.join("next"), &prefix, &dir.join("next.stderr"));
    let status = wait_exit(&mut next, "start after the holder is gone");
    let stderr = std::fs::read_to_string(dir.join("next.stderr")).unwrap();
    assert!(status.success(), "start failed: {stderr}");
    assert!(stderr.contains("half-created") && stderr.contains(&held_name), "no message naming {held_name}: {stderr}");
    assert!(stderr.contains(&young_name) && stderr.contains("was stuck on it"), "the watchdog did not remove {young_name}: {stderr}");
    assert!(!held.exists() && !young.exists(), "a half-created file is still there");
    let left: Vec<PathBuf> = ours(&prefix).into_iter().filter(|p| !p.to_string_lossy().ends_with(".global_mgmt")).collect();
    assert!(left.is_empty(), "files of the killed run are left: {left:?}");
    for p in ours(&prefix) {
        let _ = std::fs::remove_file(p);
    }
}
