//! Helpers shared by the end-to-end tests (locating binaries, temporary run directories,
//! starting the supervisor, reading journals, checking for leftovers).
//!
//! The tests start the real binaries: build them first with
//! `cargo build --release --workspace --bins && cargo test --release --workspace` (any one
//! profile works: the binaries are looked up beside the test executable).

use prefhrl_protocol::{Input, ProcessId, Topic};
use prefhrl_runtime::{Journal, RunInfo};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Output, Stdio};
use std::time::{Duration, Instant};

/// Generous liveness timeout: no test passes or fails on a wall-clock threshold tighter than
/// this.
pub const LIVENESS: Duration = Duration::from_secs(120);

/// The directory holding the workspace's binaries (`target/debug` for `cargo test`): the
/// test executable lives in `target/debug/deps/`.
pub fn bin_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("current_exe");
    let deps = exe.parent().expect("test executable directory");
    let dir = if deps.ends_with("deps") { deps.parent().unwrap().to_path_buf() } else { deps.to_path_buf() };
    for name in ["supervisor", "physics", "perception", "gating", "orm", "learner", "oracle"] {
        let b = dir.join(name);
        assert!(
            b.is_file(),
            "binary {} is missing: build the binaries of the same profile first: `cargo build --release --workspace --bins` (then `cargo test --release --workspace`)",
            b.display()
        );
    }
    dir
}

pub fn supervisor_bin() -> PathBuf {
    bin_dir().join("supervisor")
}

/// A fresh temporary directory for one test.
pub fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join("prefhrl-tests").join(format!("{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A small run: 2 options × 3 initial rollouts + `rollouts` learning rollouts.
pub fn small_config(dir: &Path, rollouts: u64, extra: &str) -> PathBuf {
    let text = format!(
        "[run]\nrollouts = {rollouts}\nruns_dir = \"{}\"\n\n[ball]\ninitial_rollouts_per_option = 3\n\n[supervisor]\nprogress_bar = false\nheartbeat_interval_ms = 50\nheartbeat_timeout_ms = 20000\nstop_grace_ms = 2000\nrestart_backoff_ms = 50\n{extra}",
        dir.join("runs").display()
    );
    let p = dir.join("config.toml");
    std::fs::write(&p, text).unwrap();
    p
}

/// Starts `supervisor start CONFIG --run-dir RUN_DIR`; output captured into files in the
/// run directory's parent.
pub fn start_supervisor(config: &Path, run_dir: &Path, args: &[&str]) -> Child {
    let log_dir = run_dir.parent().unwrap();
    std::fs::create_dir_all(log_dir).unwrap();
    let name = run_dir.file_name().unwrap().to_string_lossy().to_string();
    let out = std::fs::File::create(log_dir.join(format!("{name}.stdout"))).unwrap();
    let err = std::fs::File::create(log_dir.join(format!("{name}.stderr"))).unwrap();
    Command::new(supervisor_bin())
        .arg("start")
        .arg(config)
        .arg("--run-dir")
        .arg(run_dir)
        .args(args)
        .stdin(Stdio::null())
        .stdout(out)
        .stderr(err)
        .spawn()
        .expect("spawning the supervisor")
}

pub fn supervisor_stderr(run_dir: &Path) -> String {
    let name = run_dir.file_name().unwrap().to_string_lossy().to_string();
    std::fs::read_to_string(run_dir.parent().unwrap().join(format!("{name}.stderr"))).unwrap_or_default()
}

/// Runs the supervisor with `args` to completion and returns its output.
pub fn supervisor(args: &[&str]) -> Output {
    Command::new(supervisor_bin()).args(args).output().expect("running the supervisor")
}

/// Waits for a child with a liveness timeout (kills it and panics on timeout).
pub fn wait_exit(child: &mut Child, what: &str) -> ExitStatus {
    let end = Instant::now() + LIVENESS;
    loop {
        if let Some(s) = child.try_wait().unwrap() {
            return s;
        }
        if Instant::now() > end {
            let _ = child.kill();
            let _ = child.wait();
            panic!("{what}: still running after {LIVENESS:?}");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Polls until `cond` holds (panics after the liveness timeout).
pub fn wait_until(what: &str, mut cond: impl FnMut() -> bool) {
    let end = Instant::now() + LIVENESS;
    while !cond() {
        assert!(Instant::now() < end, "timed out waiting for: {what}");
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// True if any thread of process `pid` exists and is not a zombie.
///
/// The thread-group leader's `/proc/PID/stat` turns `Z` as soon as the main thread has exited,
/// while other threads may still be tearing down (and holding the process's files and locks,
/// e.g. iceoryx2's node-liveness lock) — so every task is checked, not only the leader.
pub fn alive(pid: u32) -> bool {
    fn task_alive(stat: &str) -> bool {
        // The state follows the parenthesised command name.
        let state = stat.rsplit_once(')').map(|(_, r)| r.trim_start().chars().next().unwrap_or('?')).unwrap_or('?');
        state != 'Z' && state != 'X'
    }
    let Ok(tasks) = std::fs::read_dir(format!("/proc/{pid}/task")) else {
        return false;
    };
    tasks.flatten().any(|t| std::fs::read_to_string(t.path().join("stat")).is_ok_and(|s| task_alive(&s)))
}

pub fn run_info(run_dir: &Path) -> Option<RunInfo> {
    RunInfo::load(run_dir).ok()
}

/// Waits for run.json to exist and list every process with a pid.
pub fn wait_run_info(run_dir: &Path) -> RunInfo {
    let mut info = None;
    wait_until("run.json with the process pids", || {
        info = run_info(run_dir).filter(|i| i.processes.len() >= 5 && i.processes.values().all(|p| p.pid != 0));
        info.is_some()
    });
    info.unwrap()
}

/// Number of Outcome records in the journal so far.
pub fn outcomes_so_far(run_dir: &Path) -> usize {
    match Journal::open(&run_dir.join("journal.bin")) {
        Ok(j) => j.records().filter(|r| r.topic == Topic::Outcome).count(),
        Err(_) => 0,
    }
}

/// Summary of a finished run's journal.
#[derive(Debug, Default)]
pub struct JournalSummary {
    pub run_ids: BTreeMap<u64, usize>,
    /// Outcome records per episode.
    pub outcomes: BTreeMap<u64, usize>,
    /// PolicySet records per episode.
    pub policies: BTreeMap<u64, usize>,
    /// Highest `dropped` reported by each process's heartbeats.
    pub dropped: BTreeMap<&'static str, u64>,
    pub records: usize,
    pub undecodable: usize,
    pub torn: bool,
    pub file_run_id: u64,
    /// Records per topic.
    pub per_topic: BTreeMap<Topic, usize>,
}

pub fn read_journal(run_dir: &Path) -> JournalSummary {
    let j = Journal::open(&run_dir.join("journal.bin")).expect("journal");
    let mut s = JournalSummary { torn: j.torn_tail(), file_run_id: j.run_id(), ..Default::default() };
    for r in j.records() {
        s.records += 1;
        let Some(input) = r.input() else {
            s.undecodable += 1;
            continue;
        };
        *s.run_ids.entry(input.header().run_id).or_default() += 1;
        *s.per_topic.entry(input.topic()).or_default() += 1;
        match input {
            Input::Outcome(o) => *s.outcomes.entry(o.header.episode).or_default() += 1,
            Input::PolicySet(p) => *s.policies.entry(p.header.episode).or_default() += 1,
            Input::Heartbeat(h) => {
                if let Some(p) = ProcessId::from_u32(h.header.sender) {
                    let e = s.dropped.entry(p.name()).or_default();
                    *e = (*e).max(h.dropped);
                }
            }
            _ => {}
        }
    }
    s
}

/// Asserts that the journal holds exactly one Outcome and one PolicySet per episode 0..total,
/// all of this run.
pub fn assert_complete_journal(run_dir: &Path, total: u64) -> JournalSummary {
    let info = run_info(run_dir).expect("run.json");
    let s = read_journal(run_dir);
    assert_eq!(s.file_run_id, info.run_id);
    assert_eq!(s.undecodable, 0, "undecodable journal records");
    assert_eq!(s.run_ids.keys().copied().collect::<Vec<_>>(), vec![info.run_id], "journal holds another run's messages");
    let want: Vec<u64> = (0..total).collect();
    assert_eq!(s.outcomes.keys().copied().collect::<Vec<_>>(), want, "episodes with an outcome");
    assert!(s.outcomes.values().all(|&n| n == 1), "an episode recorded more than once: {:?}", s.outcomes);
    assert_eq!(s.policies.keys().copied().collect::<Vec<_>>(), want, "episodes with a policy set");
    // Episode 0 has two: the learner's initial policies (sent on Start) and the first update.
    assert!(s.policies.iter().all(|(&e, &n)| n == 1 || (e == 0 && n == 2)), "a policy set recorded more than once: {:?}", s.policies);
    s
}

/// iceoryx2 nodes and services of a run that still exist.
pub fn leftovers(run_id: u64) -> (Vec<(String, bool)>, Vec<String>) {
    (prefhrl_runtime::ipc::run_nodes(run_id), prefhrl_runtime::ipc::run_services(run_id))
}

/// iceoryx2 files in /dev/shm and under the temp dir's iceoryx2/ folder.
pub fn iceoryx2_files() -> Vec<PathBuf> {
    let mut out = Vec::new();
    if let Ok(rd) = std::fs::read_dir("/dev/shm") {
        for e in rd.flatten() {
            if e.file_name().to_string_lossy().starts_with("iox2_") {
                out.push(e.path());
            }
        }
    }
    fn walk(p: &Path, out: &mut Vec<PathBuf>) {
        if let Ok(rd) = std::fs::read_dir(p) {
            for e in rd.flatten() {
                let path = e.path();
                if path.is_dir() {
                    walk(&path, out);
                } else {
                    out.push(path);
                }
            }
        }
    }
    walk(&std::env::temp_dir().join("iceoryx2"), &mut out);
    out.sort();
    out
}

pub fn signal(pid: u32, sig: i32) {
    // SAFETY: plain kill(2).
    unsafe {
        libc::kill(pid as libc::pid_t, sig);
    }
}

/// The rows of one section of the inspect output (the lines after `title` up to a blank line),
/// split on whitespace, header row skipped.
fn section<'a>(text: &'a str, title: &str) -> Vec<Vec<&'a str>> {
    text.lines()
        .skip_while(|l| !l.starts_with(title))
        .skip(2)
        .take_while(|l| !l.trim().is_empty())
        .map(|l| l.split_whitespace().collect())
        .collect()
}

/// `supervisor inspect RUN_DIR` on a completed run of `total` episodes: it succeeds, the
/// per-stage counts equal the episodes run, every hop latency is positive and finite, and the
/// critical path and the robot's idle share are there.
pub fn assert_inspect_counts_and_hops(run_dir: &Path, total: u64) {
    let out = supervisor(&["inspect", run_dir.to_str().unwrap()]);
    assert!(out.status.success(), "inspect failed: {}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8_lossy(&out.stdout).to_string();

    // Stages: one rollout, one Action selection, one reward-model update per episode.
    let stages = section(&text, "stages");
    let count = |process: &str, stage: &str| -> u64 {
        let r = stages
            .iter()
            .find(|r| r[0] == process && r[1..r.len() - 4].join(" ") == stage)
            .unwrap_or_else(|| panic!("no stage {process} {stage} in\n{text}"));
        r[r.len() - 4].parse().unwrap()
    };
    assert_eq!(count("physics", "rollout"), total, "{text}");
    assert_eq!(count("physics", "handle action"), total, "{text}");
    assert_eq!(count("gating", "select_action"), total, "{text}");
    assert_eq!(count("gating", "reward_models_update"), total, "{text}");
    assert_eq!(count("orm", "orm_outcome"), total, "{text}");
    assert_eq!(count("perception", "handle scene"), total, "{text}");
    assert_eq!(count("learner", "handle dataset"), total, "{text}");

    // Hops (message, sender, →, receiver, count, p50, p95, max, transport p50, transport p95):
    // positive and finite, one per message; the transport part (less the receiver's handling
    // of other messages) positive and at most the whole hop; the recorder's has none ("-").
    let hops = section(&text, "IPC hops");
    assert!(hops.len() >= 10, "{text}");
    for r in &hops {
        assert_eq!(r.len(), 10, "{r:?}\n{text}");
        let count: u64 = r[4].parse().unwrap();
        assert!(count > 0, "{r:?}");
        let num = |v: &str| -> f64 { v.parse().unwrap_or_else(|_| panic!("{r:?}")) };
        for v in &r[5..8] {
            let x = num(v);
            assert!(x.is_finite() && x > 0.0, "hop latency not positive and finite: {r:?}\n{text}");
        }
        if r[3] == "recorder" {
            assert_eq!(&r[8..], ["-", "-"], "{r:?}");
        } else {
            let (p50, p95) = (num(r[8]), num(r[9]));
            assert!(p50.is_finite() && p50 > 0.0 && p50 <= num(r[5]) + 1e-9, "transport p50: {r:?}\n{text}");
            assert!(p95.is_finite() && p95 > 0.0 && p95 <= num(r[6]) + 1e-9, "transport p95: {r:?}\n{text}");
        }
    }
    let action = hops.iter().find(|r| r[0] == "action" && r[1] == "gating" && r[3] == "physics").expect("action hop");
    assert_eq!(action[4], total.to_string(), "{text}");

    assert!(text.contains("critical path of the median episode"), "{text}");
    assert!(text.contains("physics idle waiting for an Action"), "{text}");
}

/// `supervisor ARGS…` as a child with extra environment, stdout/stderr into `DIR/NAME.stdout`
/// and `DIR/NAME.stderr` (DIR = the run directory's parent, NAME = `label`).
pub fn spawn_supervisor(args: &[&str], env: &[(&str, &str)], log_dir: &Path, label: &str) -> Child {
    std::fs::create_dir_all(log_dir).unwrap();
    let out = std::fs::File::create(log_dir.join(format!("{label}.stdout"))).unwrap();
    let err = std::fs::File::create(log_dir.join(format!("{label}.stderr"))).unwrap();
    let mut cmd = Command::new(supervisor_bin());
    cmd.args(args).stdin(Stdio::null()).stdout(out).stderr(err);
    for (k, v) in env {
        cmd.env(k, v);
    }
    cmd.spawn().expect("spawning the supervisor")
}

/// What `spawn_supervisor(…, label)` wrote to stderr.
pub fn logged_stderr(log_dir: &Path, label: &str) -> String {
    std::fs::read_to_string(log_dir.join(format!("{label}.stderr"))).unwrap_or_default()
}

/// The in-process runner's episodes.csv for `config` with `seed`: what the calm multi-process
/// run gives (tests/determinism.rs).
pub fn calm_episodes(config: &Path, seed: u64, out: &Path) -> String {
    let mut c = prefhrl_config::Config::load(config).expect("config");
    c.run.seed = seed;
    prefhrl_inproc::run_in_process(&c, 1, out).expect("in-process run");
    std::fs::read_to_string(out.join("episodes.csv")).expect("episodes.csv in-process")
}

/// Asserts two episodes.csv texts are equal, naming the first line that differs.
pub fn assert_same_episodes(got: &str, want: &str, what: &str) {
    for (i, (a, b)) in got.lines().zip(want.lines()).enumerate() {
        assert_eq!(a, b, "{what}: episodes.csv differs at line {}", i + 1);
    }
    assert_eq!(got.lines().count(), want.lines().count(), "{what}: episodes.csv has a different number of lines");
}

/// The files in /dev/shm whose names start with `prefix` (a test's own iceoryx2 prefix),
/// iceoryx2's one global management file per prefix excepted.
pub fn shm_files(prefix: &str) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir("/dev/shm")
        .map(|rd| {
            rd.flatten()
                .filter(|e| e.file_name().to_string_lossy().starts_with(prefix))
                .map(|e| e.path())
                .filter(|p| !p.to_string_lossy().ends_with(".global_mgmt"))
                .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

/// Removes every /dev/shm file with `prefix` (a test's own, at its end).
pub fn remove_shm_files(prefix: &str) {
    if let Ok(rd) = std::fs::read_dir("/dev/shm") {
        for e in rd.flatten() {
            if e.file_name().to_string_lossy().starts_with(prefix) {
                let _ = std::fs::remove_file(e.path());
            }
        }
    }
}

/// xorshift64*: a tiny deterministic generator for test schedules (kill times, fuzz bytes), so a
/// failing schedule is reproduced from its seed alone.
pub struct XorShift64(pub u64);

impl XorShift64 {
    pub fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }

    /// Uniform-ish in 0..n (`next() % n`).
    pub fn below(&mut self, n: usize) -> usize {
        (self.next() % n as u64) as usize
    }
}

/// The run's attach token from what `supervisor start` printed in attach mode (the line
/// `  oracle web --run DIR --token TOKEN`), read with `stderr` until it appears.
pub fn printed_token(mut stderr: impl FnMut() -> String) -> String {
    let mut token = None;
    wait_until("the attach token on the supervisor's stderr", || {
        // Complete lines only: the file may end in a line that is still being written.
        let text = stderr();
        let complete = text.rfind('\n').map_or("", |end| &text[..end]);
        token = complete.lines().find_map(|l| l.split_once("--token ").map(|(_, t)| t.trim().to_string()));
        token.is_some()
    });
    let t = token.unwrap();
    assert!(t.len() == 32 && t.bytes().all(|b| b.is_ascii_hexdigit()), "not a token: {t:?}");
    t
}
