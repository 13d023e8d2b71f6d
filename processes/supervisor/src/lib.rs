//! The supervisor: starts, watches, restarts and stops the pipeline; journal; reports.
//!
//! `start` creates `runs/<run-id>/` (config.toml, run.json, journal.bin, trace/, logs/),
//! removes stale iceoryx2 resources of dead runs, subscribes to every topic of the run (the
//! recorder) *before* it spawns the processes, waits for each one's first heartbeat, sends
//! `RunControl Start` and journals every message until the PolicySet and RewardTable of the last
//! episode are in. A child that exits or stops sending heartbeats is restarted with
//! exponential backoff (it rebuilds its state from the journal); after `max_restarts` restarts
//! of one process within `restart_window_ms` the run fails (`restart.rs`). The end, a Ctrl-C or a SIGTERM all shut down the same way:
//! Stop message, grace, SIGTERM to each process group, grace, SIGKILL, cleanup of dead
//! iceoryx2 nodes.

mod children;
pub mod inspect;
mod restart;
pub mod sweep;

use anyhow::{Context, anyhow};
use children::{Children, Health};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use prefhrl_config::{Config, OracleMode};
use prefhrl_protocol::*;
use prefhrl_runtime::ipc::{Event, Flow, Inbox, Ipc, Pub, Stamp, remove_stale_resources, validator};
use prefhrl_runtime::{Journal, JournalWriter, RunInfo, now_ns, signals};
use std::collections::{BTreeMap, BTreeSet};
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, Instant};

/// How a command failed: `Usage` exits 2 (bad command line or configuration), `Run` exits 1.
#[derive(Debug)]
pub enum Failure {
    Usage(anyhow::Error),
    Run(anyhow::Error),
}

fn usage(e: impl Into<anyhow::Error>) -> Failure {
    Failure::Usage(e.into())
}
fn failed(e: impl Into<anyhow::Error>) -> Failure {
    Failure::Run(e.into())
}

#[derive(Debug, Clone)]
pub struct StartOptions {
    pub config: PathBuf,
    pub seed: Option<u64>,
    pub rollouts: Option<u64>,
    pub run_dir: Option<PathBuf>,
    /// `-v`: INFO on stderr (default WARN; `RUST_LOG` wins over both).
    pub verbose: bool,
}

/// A random, non-zero run id (from /dev/urandom; time and pid if that fails).
pub fn new_run_id() -> u64 {
    let mut b = [0u8; 8];
    let ok = std::fs::File::open("/dev/urandom").and_then(|mut f| std::io::Read::read_exact(&mut f, &mut b)).is_ok();
    let mut id = u64::from_le_bytes(b);
    if !ok || id == 0 {
        id = now_ns() ^ ((std::process::id() as u64) << 32) ^ 0x9e37_79b9_7f4a_7c15;
    }
    id.max(1)
}

/// The processes the supervisor starts, in start order.
pub fn managed_processes(config: &Config) -> Vec<ProcessId> {
    let mut v = vec![ProcessId::Physics, ProcessId::Perception, ProcessId::Gating, ProcessId::Orm, ProcessId::Learner];
    if config.oracle.mode == OracleMode::Synthetic {
        v.push(ProcessId::Oracle);
    }
    v
}

/// `supervisor validate CONFIG`.
pub fn validate(path: &Path) -> Result<ExitCode, Failure> {
    let c = Config::load(path).map_err(|e| usage(anyhow!("{e}")))?;
    println!("{}: ok ({} episodes: {} initial + {} rollouts)", path.display(), c.total_episodes(), c.initial_episodes(), c.run.rollouts);
    Ok(ExitCode::SUCCESS)
}

/// How a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RunEnd {
    /// The rollout budget is spent: exit 0.
    Completed,
    /// Ctrl-C / SIGTERM / `supervisor stop` before the end: exit 1.
    Interrupted,
    /// A process exceeded its restart budget or the supervisor hit an error: exit 1.
    Failed,
}

impl RunEnd {
    fn state(self) -> &'static str {
        match self {
            RunEnd::Completed => "completed",
            RunEnd::Interrupted => "stopped",
            RunEnd::Failed => "failed",
        }
    }
}

/// The recorder side of the supervisor: journal + run recorder + progress.
struct Recording {
    journal: JournalWriter,
    recorder: prefhrl_record::Recorder,
    seen: u64,
    policy_episodes: BTreeSet<u64>,
    reward_episodes: BTreeSet<u64>,
    total: u64,
    /// Latest heartbeat counters per process name: (pid, handled, dropped).
    heartbeats: BTreeMap<&'static str, (u32, u64, u64)>,
    bar: ProgressBar,
}

impl Recording {
    fn record(&mut self, input: Input<'_>) -> anyhow::Result<()> {
        self.journal.append_input(&input, now_ns())?;
        self.recorder.record(input);
        self.seen += 1;
        match input {
            Input::PolicySet(p) => {
                self.policy_episodes.insert(p.header.episode);
                self.bar.set_position(self.policy_episodes.len() as u64);
            }
            Input::RewardTable(t) => {
                self.reward_episodes.insert(t.header.episode);
            }
            Input::Heartbeat(h) => {
                if let Some(p) = ProcessId::from_u32(h.header.sender) {
                    self.heartbeats.insert(p.name(), (h.pid, h.handled, h.dropped));
                }
            }
            _ => {}
        }
        Ok(())
    }

    fn complete(&self) -> bool {
        let last = self.total - 1;
        self.policy_episodes.contains(&last) && self.reward_episodes.contains(&last)
    }
}

struct Control {
    publisher: Pub<RunControl>,
    sequence: u64,
}

impl Control {
    fn send(&mut self, command: Command, value: u64, rec: &mut Recording) -> anyhow::Result<()> {
        let stamp = Stamp { sender: ProcessId::Supervisor, episode: 0, sequence: self.sequence };
        self.sequence += 1;
        let mut sent = RunControl::boxed_zeroed();
        let header = self.publisher.publish(stamp, |m: &mut RunControl| {
            m.command = command as u32;
            m.value = value;
        })?;
        sent.header = header;
        sent.command = command as u32;
        sent.value = value;
        rec.journal.append_message(&*sent, now_ns())?;
        Ok(())
    }
}

/// `supervisor start`.
pub fn start(opts: StartOptions) -> Result<ExitCode, Failure> {
    let mut config = Config::load(&opts.config).map_err(|e| usage(anyhow!("{e}")))?;
    if let Some(s) = opts.seed {
        config.run.seed = s;
    }
    if let Some(r) = opts.rollouts {
        config.run.rollouts = r;
    }
    if let Err((field, message)) = config.validate() {
        return Err(usage(anyhow!("{}: field `{field}` (from the command line): {message}", opts.config.display())));
    }
    let run_id = new_run_id();
    let run_dir = opts.run_dir.clone().unwrap_or_else(|| config.run.runs_dir.join(format!("{run_id:016x}")));
    if run_dir.join("journal.bin").exists() {
        return Err(usage(anyhow!("{} already holds a run (journal.bin exists)", run_dir.display())));
    }
    std::fs::create_dir_all(run_dir.join("logs")).with_context(|| format!("creating {}", run_dir.display())).map_err(failed)?;
    let run_dir = run_dir.canonicalize().map_err(failed)?;
    let stderr_log = if opts.verbose { prefhrl_runtime::trace::StderrLog::Verbose } else { prefhrl_runtime::trace::StderrLog::Quiet };
    prefhrl_runtime::trace::init_with("supervisor", Some(&run_dir), stderr_log, Some(&run_dir.join("logs").join("supervisor.log")));
    match supervise(&config, run_id, &run_dir) {
        Ok(end) => {
            println!("{}", run_dir.display());
            match end {
                RunEnd::Completed => Ok(ExitCode::SUCCESS),
                RunEnd::Interrupted => {
                    eprintln!("run interrupted before its budget was spent");
                    Ok(ExitCode::from(1))
                }
                RunEnd::Failed => {
                    eprintln!("run failed (see {}/logs and trace)", run_dir.display());
                    Ok(ExitCode::from(1))
                }
            }
        }
        Err(e) => {
            println!("{}", run_dir.display());
            Err(failed(e))
        }
    }
}

fn supervise(config: &Config, run_id: u64, run_dir: &Path) -> anyhow::Result<RunEnd> {
    std::fs::write(run_dir.join("config.toml"), config.to_toml()).context("writing config.toml")?;
    let total = config.total_episodes();
    let mut info = RunInfo {
        run_id,
        run_id_hex: format!("{run_id:016x}"),
        seed: config.run.seed,
        supervisor_pid: std::process::id(),
        start_time_ns: now_ns(),
        total_episodes: total,
        state: "starting".into(),
        processes: BTreeMap::new(),
    };
    info.save(run_dir)?;

    let (removed, failed_cleanups) = remove_stale_resources();
    if removed + failed_cleanups > 0 {
        tracing::info!(removed, failed = failed_cleanups, "removed stale iceoryx2 resources of dead nodes");
    }

    // The recorder's subscriptions exist before any child does.
    let ipc = Ipc::open(run_id, "supervisor")?;
    let mut inbox = Inbox::new(&ipc, &Topic::ALL, validator(config, run_id))?;
    let mut control = Control { publisher: ipc.publisher::<RunControl>()?, sequence: 0 };
    signals::install();

    let bar = if config.supervisor.progress_bar && std::io::stderr().is_terminal() {
        let b = ProgressBar::with_draw_target(Some(total), ProgressDrawTarget::stderr());
        b.set_style(
            ProgressStyle::with_template("{elapsed_precise} [{bar:40}] {pos}/{len} episodes ({per_sec}, eta {eta}) {msg}")
                .unwrap_or_else(|_| ProgressStyle::default_bar())
                .progress_chars("=> "),
        );
        b
    } else {
        ProgressBar::hidden()
    };
    // The journal exists before any child starts (a child replays it when it exists); the
    // recorder (whose ball ceiling table takes ~0.15 s to compute) is built while the children
    // start up, before the first message is read.
    let journal = JournalWriter::create(&run_dir.join("journal.bin"), run_id)?;
    let bin_dir = std::env::current_exe()?.parent().map(Path::to_path_buf).ok_or_else(|| anyhow!("no executable directory"))?;
    let mut kids = Children::new(config, run_dir, &bin_dir, &managed_processes(config))?;
    kids.spawn_all()?;
    let mut rec = Recording {
        journal,
        recorder: prefhrl_record::Recorder::new(run_dir, config)?,
        seen: 0,
        policy_episodes: BTreeSet::new(),
        reward_episodes: BTreeSet::new(),
        total,
        heartbeats: BTreeMap::new(),
        bar,
    };

    kids.write_info(&mut info, run_dir);
    tracing::info!(run = info.run_id_hex, dir = %run_dir.display(), total, "run starting");

    let attach = config.oracle.mode == OracleMode::Attach;
    let mut started = false;
    let mut end: Option<RunEnd> = None;
    let mut error: Option<anyhow::Error> = None;
    let tick = Duration::from_millis(config.supervisor.heartbeat_interval_ms.clamp(10, 100));
    let mut last_info_write = Instant::now();
    let mut attached_oracle = false;
    if attach {
        // Rollouts start at once; queries wait in the outcome model's bounded queue
        // (orm.max_pending_queries) until an oracle attaches.
        eprintln!(
            "no oracle attached yet: queries wait until one attaches with `oracle human --run {0}` or `oracle synthetic --run {0}`",
            run_dir.display()
        );
    }

    let signalled = inbox.serve(tick, |ev| {
        match ev {
            Event::Input(input) => {
                if let Input::Heartbeat(h) = input {
                    let from_child = kids.heartbeat(h);
                    if !from_child && h.header.sender == ProcessId::Oracle as u32 && !attached_oracle {
                        attached_oracle = true;
                        tracing::info!("an oracle attached");
                    }
                }
                if let Err(e) = rec.record(input) {
                    error = Some(e);
                    return Flow::Stop;
                }
                if started && rec.complete() {
                    end = Some(RunEnd::Completed);
                    return Flow::Stop;
                }
            }
            Event::Tick => {
                match kids.check(&ipc) {
                    Health::Ok => {}
                    Health::Changed => kids.write_info(&mut info, run_dir),
                    Health::OutOfRestarts(name) => {
                        tracing::error!(process = name, "restart budget spent; the run fails");
                        end = Some(RunEnd::Failed);
                        return Flow::Stop;
                    }
                }
                if last_info_write.elapsed() > Duration::from_secs(2) {
                    last_info_write = Instant::now();
                    rec.bar.set_message(format!("{} messages", rec.seen));
                }
            }
        }
        // The run starts as soon as every child has sent its first heartbeat: checked after
        // every message, not only on ticks (that cost up to a tick, 100 ms, of every run).
        if !started && kids.all_up() {
            if let Err(e) = control.send(Command::Start, total, &mut rec) {
                error = Some(e);
                return Flow::Stop;
            }
            started = true;
            info.state = "running".into();
            kids.write_info(&mut info, run_dir);
            tracing::info!(total, "all processes up; run started");
        }
        Flow::Continue
    });
    let end = match (signalled, error, end) {
        (Err(e), _, _) => {
            tracing::error!("supervisor loop: {e:#}");
            RunEnd::Failed
        }
        (Ok(_), Some(e), _) => {
            tracing::error!("supervisor: {e:#}");
            RunEnd::Failed
        }
        (Ok(true), None, _) => {
            tracing::warn!(signal = signals::last_signal(), "termination requested; stopping the run");
            RunEnd::Interrupted
        }
        (Ok(false), None, Some(end)) => end,
        (Ok(false), None, None) => RunEnd::Failed,
    };
    rec.bar.finish_and_clear();

    // Orderly stop: Stop message, grace, SIGTERM, grace, SIGKILL (whole process groups),
    // recording whatever still arrives.
    inbox.stop_on_signal = false;
    if let Err(e) = control.send(Command::Stop, 0, &mut rec) {
        tracing::warn!("cannot send stop: {e:#}");
    }
    let grace = Duration::from_millis(config.supervisor.stop_grace_ms);
    for step in [None, Some(libc::SIGTERM), Some(libc::SIGKILL)] {
        if let Some(sig) = step {
            if kids.alive() == 0 {
                break;
            }
            tracing::info!(signal = sig, alive = kids.alive(), "signalling process groups");
            kids.signal_all(sig);
        }
        let deadline = Instant::now() + grace;
        let _ = inbox.serve(Duration::from_millis(20), |ev| {
            if let Event::Input(input) = ev {
                let _ = rec.record(input);
            }
            kids.reap();
            if kids.alive() == 0 || Instant::now() > deadline { Flow::Stop } else { Flow::Continue }
        });
    }
    kids.wait_all();
    let supervisor_dropped = inbox.counters.dropped();
    let cleaned = ipc.cleanup_dead_nodes();
    if cleaned > 0 {
        tracing::info!(cleaned, "removed iceoryx2 resources of killed children");
    }
    drop(control);
    drop(inbox);
    drop(ipc);

    if let Err(e) = rec.journal.sync() {
        tracing::warn!("journal sync: {e:#}");
    }
    match rec.recorder.finish() {
        Ok(_) => {}
        Err(e) => tracing::warn!("recorder: {e:#}"),
    }
    info.state = end.state().into();
    kids.write_info(&mut info, run_dir);
    // Every child has exited (its Chrome trace is closed): merge them with ours.
    prefhrl_runtime::trace::finish();
    match prefhrl_runtime::trace::merge(run_dir) {
        Ok((path, n)) => tracing::debug!(events = n, path = %path.display(), "merged trace written"),
        Err(e) => tracing::warn!("merging the traces: {e:#}"),
    }
    for (name, (pid, handled, dropped)) in &rec.heartbeats {
        tracing::info!(process = name, pid, handled, dropped, "final counters");
    }
    tracing::info!(
        episodes = rec.policy_episodes.len(),
        total,
        records = rec.journal.records(),
        dropped = supervisor_dropped,
        state = end.state(),
        "run ended"
    );
    Ok(end)
}

/// `supervisor status RUN_DIR`.
pub fn status(run_dir: &Path) -> Result<ExitCode, Failure> {
    let info = RunInfo::load(run_dir).map_err(usage)?;
    let alive = |pid: u32| signals::pid_alive(pid);
    println!("run        {} ({})", info.run_id_hex, run_dir.display());
    println!("state      {}{}", info.state, if alive(info.supervisor_pid) { "" } else { " (supervisor not running)" });
    println!("supervisor pid {} {}", info.supervisor_pid, if alive(info.supervisor_pid) { "alive" } else { "gone" });
    let mut policy = BTreeSet::new();
    let mut outcomes = BTreeSet::new();
    let mut asked = BTreeSet::new();
    let mut answered = BTreeSet::new();
    let mut oracle_pid: Option<u32> = None;
    let mut records = 0u64;
    let mut dropped: BTreeMap<&'static str, u64> = BTreeMap::new();
    if let Ok(j) = Journal::open(&run_dir.join("journal.bin")) {
        for r in j.records() {
            records += 1;
            match r.input() {
                Some(Input::PolicySet(p)) => {
                    policy.insert(p.header.episode);
                }
                Some(Input::Outcome(o)) => {
                    outcomes.insert(o.header.episode);
                }
                Some(Input::Query(q)) => {
                    asked.insert(q.query_id);
                }
                Some(Input::Preference(p)) => {
                    answered.insert(p.query_id);
                }
                Some(Input::Heartbeat(h)) => {
                    if let Some(p) = ProcessId::from_u32(h.header.sender) {
                        dropped.insert(p.name(), h.dropped);
                    }
                    if h.header.sender == ProcessId::Oracle as u32 {
                        oracle_pid = Some(h.pid);
                    }
                }
                _ => {}
            }
        }
    }
    println!("episodes   {}/{} done ({} outcomes)", policy.len(), info.total_episodes, outcomes.len());
    let waiting = asked.difference(&answered).count();
    println!("queries    {} asked, {} answered, {waiting} waiting for an answer", asked.len(), asked.intersection(&answered).count());
    // A person's oracle is not a child of the supervisor: it is attached while the process of
    // the last oracle heartbeat lives.
    let attach = Config::load(&run_dir.join("config.toml")).is_ok_and(|c| c.oracle.mode == OracleMode::Attach);
    if attach {
        match oracle_pid.filter(|&p| alive(p)) {
            Some(pid) => println!("oracle     attached (pid {pid})"),
            None => println!(
                "oracle     none attached{}: queries wait (attach one with `oracle web --run {1}` or `oracle human --run {1}`)",
                if oracle_pid.is_some() { " (the last one left)" } else { "" },
                run_dir.display()
            ),
        }
    }
    println!("journal    {records} records");
    for (name, p) in &info.processes {
        let d = dropped.get(name.as_str()).copied().unwrap_or(0);
        println!("  {name:<11} pid {:<8} {:<6} restarts {}  dropped {d}", p.pid, if alive(p.pid) { "alive" } else { "gone" }, p.restarts);
    }
    Ok(ExitCode::SUCCESS)
}

/// `supervisor stop RUN_DIR`: SIGTERM to the run's supervisor, then wait for it to finish.
pub fn stop(run_dir: &Path) -> Result<ExitCode, Failure> {
    let info = RunInfo::load(run_dir).map_err(usage)?;
    let pid = info.supervisor_pid;
    if !signals::pid_alive(pid) {
        println!("run {} is not running (state {})", info.run_id_hex, info.state);
        return Ok(ExitCode::SUCCESS);
    }
    // SAFETY: plain kill(2).
    unsafe {
        libc::kill(pid as libc::pid_t, libc::SIGTERM);
    }
    let end = Instant::now() + Duration::from_secs(60);
    while signals::pid_alive(pid) && Instant::now() < end {
        std::thread::sleep(Duration::from_millis(50));
    }
    if signals::pid_alive(pid) {
        return Err(failed(anyhow!("supervisor {pid} is still running after 60 s")));
    }
    println!("stopped run {}", info.run_id_hex);
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    #[test]
    fn config_mirror_of_max_outcomes_agrees() {
        assert_eq!(prefhrl_config::protocol_max_outcomes(), prefhrl_protocol::MAX_OUTCOMES as u64);
    }
}
