//! A human oracle session driven through a pseudo-terminal: `oracle human --run DIR` (the token in PREFHRL_ORACLE_TOKEN) attaches to
//! a run, shows each query's two outcomes side by side, and the answers typed at the terminal
//! (a, b, skip, an invalid line, quit) become the run's preferences.

use prefhrl_tests::*;
use std::io::{Read, Write};
use std::os::fd::{FromRawFd, OwnedFd};
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};

/// Opens a pseudo-terminal: (master, slave).
fn openpty() -> (OwnedFd, OwnedFd) {
    let (mut master, mut slave) = (0, 0);
    // SAFETY: openpty writes two new file descriptors; null name/termios/winsize are allowed.
    let rc = unsafe { libc::openpty(&mut master, &mut slave, std::ptr::null_mut(), std::ptr::null(), std::ptr::null()) };
    assert_eq!(rc, 0, "openpty failed");
    // SAFETY: both descriptors are fresh and owned by nobody else.
    unsafe { (OwnedFd::from_raw_fd(master), OwnedFd::from_raw_fd(slave)) }
}

#[test]
fn a_person_answers_queries_in_a_terminal() {
    let dir = temp_dir("human");
    let cfg = small_config(&dir, 4, "\n[orm]\nmax_pending_queries = 2\n\n[oracle]\nmode = \"attach\"\n");
    let run_dir = dir.join("run");
    let mut sup = start_supervisor(&cfg, &run_dir, &[]);
    wait_run_info(&run_dir);

    let token = printed_token(|| supervisor_stderr(&run_dir));
    let (master, slave) = openpty();
    let mut oracle = Command::new(bin_dir().join("oracle"))
        .args(["human", "--run"])
        .arg(&run_dir)
        .env(prefhrl_runtime::mac::TOKEN_ENV, &token)
        .env("RUST_LOG", "off")
        .stdin(Stdio::from(slave.try_clone().unwrap()))
        .stdout(Stdio::from(slave))
        .stderr(Stdio::null())
        .spawn()
        .expect("starting the human oracle");
    let mut term_in = std::fs::File::from(master.try_clone().unwrap());
    let mut term_out = std::fs::File::from(master);
    let screen = Arc::new(Mutex::new(String::new()));
    let reader = {
        let screen = screen.clone();
        std::thread::spawn(move || {
            let mut buf = [0u8; 4096];
            while let Ok(n) = term_out.read(&mut buf) {
                if n == 0 {
                    break;
                }
                screen.lock().unwrap().push_str(&String::from_utf8_lossy(&buf[..n]));
            }
        })
    };
    let prompts = || screen.lock().unwrap().matches("Which rollout is better?").count();

    // Query 1: an invalid line first (asked again), then "a". Query 2: "b". Query 3: skip.
    // Every later query: "a".
    wait_until("the first query on the terminal", || prompts() >= 1);
    {
        let s = screen.lock().unwrap();
        assert!(s.contains("distance to goal") && s.contains("release speed") && s.contains("A: episode 1") && s.contains("B: episode 0"), "{s}");
    }
    term_in.write_all(b"maybe\n").unwrap();
    wait_until("the re-prompt after an invalid answer", || screen.lock().unwrap().contains("Please answer"));
    term_in.write_all(b"a\n").unwrap();
    let mut answered = 1;
    let scripted: [&[u8]; 2] = [b"b\n", b"s\n"];
    let mut done = false;
    while !done {
        wait_until("the next query or the end of the run", || prompts() > answered || sup.try_wait().unwrap().is_some());
        if prompts() > answered {
            let line = scripted.get(answered - 1).copied().unwrap_or(b"a\n");
            term_in.write_all(line).unwrap();
            answered += 1;
        } else {
            done = true;
        }
    }
    let status = wait_exit(&mut sup, "supervisor");
    assert!(status.success(), "{}", supervisor_stderr(&run_dir));
    term_in.write_all(b"q\n").unwrap();
    let ostatus = wait_exit(&mut oracle, "human oracle after quit");
    assert!(ostatus.success(), "the human oracle must exit cleanly on quit: {ostatus}");
    drop(term_in);
    let _ = reader.join();

    // The answers are in queries.csv: query_id,episode,first,second,gain,winner,loser,skipped.
    let csv = std::fs::read_to_string(run_dir.join("queries.csv")).unwrap();
    let rows: Vec<Vec<String>> = csv.lines().skip(1).map(|l| l.split(',').map(str::to_string).collect()).collect();
    let row = |id: &str| rows.iter().find(|r| r[0] == id).unwrap_or_else(|| panic!("query {id} missing: {csv}")).clone();
    let (q1, q2, q3) = (row("1"), row("2"), row("3"));
    assert_eq!((q1[5].as_str(), q1[6].as_str(), q1[7].as_str()), ("1", "0", "0"), "a → the first outcome wins");
    assert_eq!((q2[5].as_str(), q2[6].as_str(), q2[7].as_str()), ("1", "2", "0"), "b → the second outcome wins");
    assert_eq!(q3[7], "1", "s → skipped");
}
