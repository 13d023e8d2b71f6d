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
//! iceoryx2 nodes; a fatal error (a full disk, a spent budget) too, with run.json `failed` and
//! the cause on the last line.
//!
//! `resume` continues a run whose supervisor died or was stopped: the journal (damage named,
//! refused unless `--salvage`) rebuilds the recorder, and every process starts afresh and
//! rebuilds itself from it. `status` names journal damage and says when a run's supervisor
//! died.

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
use prefhrl_runtime::mac::RunSecret;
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
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum RunEnd {
    /// The rollout budget is spent: exit 0.
    Completed,
    /// Ctrl-C / SIGTERM / `supervisor stop` before the end: exit 1.
    Interrupted,
    /// A process exceeded its restart budget or the supervisor hit an error (the cause): exit 1.
    Failed(String),
}

impl RunEnd {
    fn state(&self) -> &'static str {
        match self {
            RunEnd::Completed => "completed",
            RunEnd::Interrupted => "stopped",
            RunEnd::Failed(_) => "failed",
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
    /// Journals a received message, then notes it.
    fn record(&mut self, input: Input<'_>) -> anyhow::Result<()> {
        self.journal.append_input(&input, now_ns())?;
        self.note(input);
        Ok(())
    }

    /// Feeds a message to the recorder and the progress counters (live, or from the journal on
    /// `resume`).
    fn note(&mut self, input: Input<'_>) {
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

/// How the supervision loop begins: a fresh run, or a run continued from its journal.
enum Beginning {
    Fresh(JournalWriter),
    /// `resume`: the journal read (its intact prefix is what the run continues from) and the
    /// writer appending after it.
    Resume(Journal, JournalWriter),
}

/// `supervisor start`.
pub fn start(opts: StartOptions) -> Result<ExitCode, Failure> {
    install_signals();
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
        return Err(usage(anyhow!(
            "{0} already holds a run (journal.bin exists); continue it with `supervisor resume {0}`",
            run_dir.display()
        )));
    }
    std::fs::create_dir_all(run_dir.join("logs")).with_context(|| format!("creating {}", run_dir.display())).map_err(failed)?;
    let run_dir = run_dir.canonicalize().map_err(failed)?;
    init_tracing(&run_dir, opts.verbose);
    record_give_up_in(&run_dir);
    let mut info = RunInfo {
        run_id,
        run_id_hex: format!("{run_id:016x}"),
        seed: config.run.seed,
        supervisor_pid: std::process::id(),
        start_time_ns: now_ns(),
        total_episodes: config.total_episodes(),
        state: "starting".into(),
        processes: BTreeMap::new(),
        cause: None,
        resumes: 0,
        refused_oracle: 0,
    };
    let setup = (|| -> anyhow::Result<JournalWriter> {
        std::fs::write(run_dir.join("config.toml"), config.to_toml()).context("writing config.toml")?;
        info.save(&run_dir)?;
        // The run's secret: every message of the run carries a MAC under it.
        let secret = RunSecret::generate()?;
        secret.save(&run_dir).with_context(|| format!("writing {}", run_dir.join(prefhrl_runtime::mac::SECRET_FILE).display()))?;
        prefhrl_runtime::mac::install(Some(secret));
        install_oracle_key(&config, secret);
        let (removed, failed_cleanups) = remove_stale_resources();
        if removed + failed_cleanups > 0 {
            tracing::info!(removed, failed = failed_cleanups, "removed stale iceoryx2 resources of dead nodes");
        }
        // The journal exists before any child starts (a child replays it when it exists).
        JournalWriter::create(&run_dir.join("journal.bin"), run_id)
    })();
    let result = setup.and_then(|journal| supervise(&config, &run_dir, &mut info, Beginning::Fresh(journal)));
    conclude(&run_dir, &mut info, result)
}

/// SIGINT/SIGTERM handlers from the start of `start` and `resume`. Installing them makes an
/// iceoryx2 node, and iceoryx2 retries forever to open a file its creator died making: such
/// files are removed first (`tests/stale_shm.rs` hung here without), and the node is made
/// under the watchdog (`prefhrl_runtime::deadline`) like every iceoryx2 open and cleanup.
fn install_signals() {
    // Logging is not set up yet: say it on stderr.
    for f in prefhrl_runtime::ipc::remove_half_created_files(prefhrl_runtime::ipc::HALF_CREATED_MIN_AGE) {
        eprintln!("warning: removed a half-created iceoryx2 file {} (0 bytes, no live process holds it open): its creator died while making it", f.display());
    }
    signals::install();
}

/// In attach mode every process signs and checks the oracle's messages under the run's attach
/// token (`prefhrl_runtime::mac`), so an oracle without the token is refused.
fn install_oracle_key(config: &Config, secret: RunSecret) {
    let attach = config.oracle.mode == OracleMode::Attach;
    prefhrl_runtime::mac::install_oracle_key(attach.then(|| secret.attach_token()));
}

/// A guarded iceoryx2 call that outlasts its deadline ends the supervisor (it cannot be
/// interrupted): run.json then says `failed` with the cause, and the last line on stderr says
/// it. The children die with the supervisor (PR_SET_PDEATHSIG).
fn record_give_up_in(run_dir: &Path) {
    let dir = run_dir.to_path_buf();
    prefhrl_runtime::deadline::on_give_up(move |cause| {
        // (Not a run another supervisor is running: a `resume` refused later would give up
        // before it knows.)
        if let Ok(mut info) = RunInfo::load(&dir)
            && (info.supervisor_pid == std::process::id() || !supervisor_alive(&info))
        {
            info.state = "failed".into();
            info.cause = Some(cause.to_string());
            if let Err(e) = info.save(&dir) {
                eprintln!("error: cannot record the run's end in run.json: {e:#}");
            }
        }
        eprintln!("run failed: {cause} (logs: {}/logs)", dir.display());
    });
}

fn init_tracing(run_dir: &Path, verbose: bool) {
    let stderr_log = if verbose { prefhrl_runtime::trace::StderrLog::Verbose } else { prefhrl_runtime::trace::StderrLog::Quiet };
    prefhrl_runtime::trace::init_with("supervisor", Some(run_dir), stderr_log, Some(&run_dir.join("logs").join("supervisor.log")));
}

/// Ends `start` and `resume` alike: run.json gets the final state (and the cause of a
/// failure), stdout the run directory, stderr as its last line how the run ended.
fn conclude(run_dir: &Path, info: &mut RunInfo, result: anyhow::Result<RunEnd>) -> Result<ExitCode, Failure> {
    let end = match result {
        Ok(end) => end,
        Err(e) => {
            tracing::error!("supervisor: {e:#}");
            RunEnd::Failed(format!("{e:#}"))
        }
    };
    info.state = end.state().into();
    info.cause = match &end {
        RunEnd::Failed(cause) => Some(cause.clone()),
        _ => None,
    };
    let saved = info.save(run_dir);
    println!("{}", run_dir.display());
    if let Err(e) = &saved {
        eprintln!("error: cannot record the run's end in run.json: {e:#}");
    }
    match end {
        RunEnd::Completed => Ok(ExitCode::SUCCESS),
        RunEnd::Interrupted => {
            eprintln!("run interrupted before its budget was spent; continue it with `supervisor resume {}`", run_dir.display());
            Ok(ExitCode::from(1))
        }
        RunEnd::Failed(cause) => {
            eprintln!("run failed: {cause} (logs: {}/logs)", run_dir.display());
            Ok(ExitCode::from(1))
        }
    }
}

/// True if `pid` is a live process whose command name is `name` (a pid of a dead process may
/// have been reused by another program).
/// A zombie (exited, not yet reaped by whoever inherited it) counts as dead.
pub fn process_is(pid: u32, name: &str) -> bool {
    if pid == 0 || !signals::pid_alive(pid) {
        return false;
    }
    let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else { return false };
    // "pid (comm) state …": the command name is in parentheses, the state follows.
    let Some((head, rest)) = stat.rsplit_once(')') else { return false };
    let comm = head.split_once('(').map(|(_, c)| c).unwrap_or("");
    let state = rest.trim_start().chars().next().unwrap_or('?');
    state != 'Z' && state != 'X' && (comm == name || (comm.len() >= 15 && name.starts_with(comm)))
}

/// True while the supervisor named in run.json is running.
pub fn supervisor_alive(info: &RunInfo) -> bool {
    process_is(info.supervisor_pid, "supervisor")
}

/// `supervisor resume RUN_DIR`: continues a run whose supervisor died or was stopped.
///
/// The journal is read (a record cut short by the supervisor's death is dropped, naming it;
/// other damage refuses unless `salvage`), the old run's children are ended and its iceoryx2
/// resources removed, the recorder is rebuilt from the journal, and every process is started
/// afresh: each rebuilds its state from the journal (as after a restart) and the run goes on
/// exactly as it would have. Exit codes as `start`.
pub fn resume(run_dir: &Path, salvage: bool, verbose: bool) -> Result<ExitCode, Failure> {
    // Stuck already in the first iceoryx2 call (it cleans up the dead run's nodes): the run is
    // recorded as failed with the cause.
    if RunInfo::load(run_dir).is_ok() {
        record_give_up_in(run_dir);
    }
    install_signals();
    let mut info = RunInfo::load(run_dir).map_err(usage)?;
    let run_dir = run_dir.canonicalize().map_err(usage)?;
    if supervisor_alive(&info) {
        return Err(usage(anyhow!("run {} is still supervised (supervisor pid {})", info.run_id_hex, info.supervisor_pid)));
    }
    if info.state == "completed" {
        return Err(usage(anyhow!("run {} is completed; there is nothing to resume", info.run_id_hex)));
    }
    let config_path = run_dir.join("config.toml");
    let config = Config::load(&config_path).map_err(|e| usage(anyhow!("{e}")))?;
    let jpath = run_dir.join("journal.bin");
    let journal = Journal::open(&jpath).map_err(failed)?;
    if journal.run_id() != info.run_id {
        return Err(failed(anyhow!("{}: journal of run {:016x}, run.json says {}", jpath.display(), journal.run_id(), info.run_id_hex)));
    }
    let secret = RunSecret::load(&run_dir).map_err(failed)?;
    prefhrl_runtime::mac::install(Some(secret));
    install_oracle_key(&config, secret);
    init_tracing(&run_dir, verbose);
    record_give_up_in(&run_dir);
    if let Some(d) = journal.damage() {
        if d.is_torn_tail() {
            eprintln!("warning: {d}: the record being written when the supervisor died; it is dropped (its sender sends it again)");
        } else if salvage {
            eprintln!("warning: {d}: --salvage: continuing from the {} intact records (what was lost is computed again; answers a person gave after the damage are lost)", d.intact_records);
        } else {
            return Err(failed(anyhow!("{d}\nresume refuses a damaged journal; `supervisor resume --salvage {}` continues from its intact prefix", run_dir.display())));
        }
        tracing::warn!(offset = d.offset, lost_bytes = d.lost_bytes, "journal cut to its intact prefix: {d}");
    }
    let result = (|| -> anyhow::Result<RunEnd> {
        end_leftover_children(&info)?;
        let writer = JournalWriter::append_to(&jpath, info.run_id, journal.intact_len())?;
        info.supervisor_pid = std::process::id();
        info.resumes += 1;
        info.state = "starting".into();
        info.cause = None;
        info.save(&run_dir)?;
        tracing::info!(run = info.run_id_hex, records = journal.intact_records(), resumes = info.resumes, "resuming the run from its journal");
        supervise(&config, &run_dir, &mut info, Beginning::Resume(journal, writer))
    })();
    conclude(&run_dir, &mut info, result)
}

/// Makes sure no process of the run's previous supervisor is left (they die with it by
/// PR_SET_PDEATHSIG; a straggler is killed), waits until their iceoryx2 nodes count as dead,
/// and removes those nodes' resources (the run's files in /dev/shm).
fn end_leftover_children(info: &RunInfo) -> anyhow::Result<()> {
    let deadline = Instant::now() + Duration::from_secs(10);
    let mut warned = BTreeSet::new();
    loop {
        let left: Vec<(&String, u32)> = info.processes.iter().filter(|(n, p)| process_is(p.pid, n)).map(|(n, p)| (n, p.pid)).collect();
        if left.is_empty() {
            break;
        }
        if Instant::now() > deadline {
            return Err(anyhow!("processes of the previous supervisor are still running after 10 s: {left:?}"));
        }
        for (name, pid) in &left {
            if warned.insert(*pid) {
                tracing::warn!(process = name.as_str(), pid, "a process of the previous supervisor is still running; killing it");
            }
            children::kill_group(*pid, libc::SIGKILL);
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    // A node turns dead when the kernel releases its owner's lock, which can trail the exit.
    loop {
        let alive: Vec<String> = prefhrl_runtime::ipc::run_nodes(info.run_id).into_iter().filter(|(_, a)| *a).map(|(n, _)| n).collect();
        if alive.is_empty() {
            break;
        }
        if Instant::now() > deadline {
            return Err(anyhow!("iceoryx2 nodes of the run are still alive after 10 s (is another supervisor running it?): {alive:?}"));
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let (removed, failed_cleanups) = remove_stale_resources();
    tracing::info!(removed, failed = failed_cleanups, "removed the iceoryx2 resources of the previous supervisor's nodes");
    Ok(())
}

fn supervise(config: &Config, run_dir: &Path, info: &mut RunInfo, beginning: Beginning) -> anyhow::Result<RunEnd> {
    let total = config.total_episodes();
    let run_id = info.run_id;

    // The recorder's subscriptions exist before any child does.
    let ipc = Ipc::open(run_id, "supervisor")?;
    let mut inbox = Inbox::new(&ipc, &Topic::ALL, validator(config, run_id))?;
    let mut control = Control { publisher: ipc.publisher::<RunControl>()?, sequence: 0 };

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
    let (journal, prior) = match beginning {
        Beginning::Fresh(w) => (w, None),
        Beginning::Resume(j, w) => (w, Some(j)),
    };
    let bin_dir = std::env::current_exe()?.parent().map(Path::to_path_buf).ok_or_else(|| anyhow!("no executable directory"))?;
    let mut kids = Children::new(config, run_dir, &bin_dir, &managed_processes(config))?;
    let new_recording = |journal| -> anyhow::Result<Recording> {
        Ok(Recording {
            journal,
            recorder: prefhrl_record::Recorder::new(run_dir, config)?,
            seen: 0,
            policy_episodes: BTreeSet::new(),
            reward_episodes: BTreeSet::new(),
            total,
            heartbeats: BTreeMap::new(),
            bar,
        })
    };
    let mut started = false;
    let mut rec = match prior.as_ref() {
        None => {
            // The recorder (whose ball ceiling table takes ~0.15 s to compute) is built while
            // the children start up: nothing but heartbeats flows before the Start.
            kids.spawn_all()?;
            new_recording(journal)?
        }
        Some(j) => {
            // Resume: the recorder is rebuilt from the journal *before* the children start (they
            // start working at once, and a subscriber that is not reading yet is not connected:
            // what overflows its buffer would be lost). The run was started if the journal holds
            // the Start; the supervisor's next run control follows its last.
            let mut rec = new_recording(journal)?;
            for r in j.records() {
                let Some(input) = r.input() else { continue };
                if r.topic != Topic::Heartbeat {
                    inbox.seen.insert(prefhrl_runtime::ipc::msg_key(input.header()));
                }
                if let Input::RunControl(rc) = input
                    && rc.header.sender == ProcessId::Supervisor as u32
                {
                    control.sequence = control.sequence.max(rc.header.sequence + 1);
                    started |= rc.command == Command::Start as u32;
                }
                rec.note(input);
            }
            tracing::info!(episodes = rec.policy_episodes.len(), total, started, "recorder rebuilt from the journal");
            kids.spawn_all()?;
            rec
        }
    };

    kids.write_info(info, run_dir);
    tracing::info!(run = info.run_id_hex, dir = %run_dir.display(), total, "run starting");

    let attach = config.oracle.mode == OracleMode::Attach;
    let mut announced = false;
    let mut end: Option<RunEnd> = None;
    let mut error: Option<anyhow::Error> = None;
    let tick = Duration::from_millis(config.supervisor.heartbeat_interval_ms.clamp(10, 100));
    let mut last_info_write = Instant::now();
    // The pid of the attached oracle (a process a person started, not a child): when it is
    // gone, even by kill -9, its iceoryx2 node is cleaned up like a dead child's, or its full
    // subscriber buffers would hold the publishers (RetryUntilDelivered) for ever.
    let mut attached_oracle: Option<u32> = None;
    if attach {
        // Rollouts start at once; queries wait in the outcome model's bounded queue
        // (orm.max_pending_queries) until an oracle attaches, presenting the run's token.
        let token = prefhrl_runtime::mac::secret().map(|s| s.attach_token().to_hex()).unwrap_or_default();
        // One write: unbuffered stderr would write the pieces of a formatted line one by one,
        // and whoever reads the log file meanwhile could see "--token " without the token.
        let lines = format!(
            "no oracle attached yet: queries wait until a person attaches one with the run's token:\n  oracle web --run {dir} --token {token}\n  oracle human --run {dir} --token {token}\n",
            dir = run_dir.display()
        );
        let _ = std::io::Write::write_all(&mut std::io::stderr().lock(), lines.as_bytes());
    }
    let refused = inbox.counters.clone();
    let refused_before = info.refused_oracle;

    let signalled = inbox.serve(tick, |ev| {
        match ev {
            Event::Input(input) => {
                if let Input::Heartbeat(h) = input {
                    let from_child = kids.heartbeat(h);
                    if !from_child && h.header.sender == ProcessId::Oracle as u32 && attached_oracle != Some(h.pid) {
                        attached_oracle = Some(h.pid);
                        tracing::info!(pid = h.pid, "an oracle attached");
                    }
                }
                if let Err(e) = rec.record(input) {
                    error = Some(e);
                    return Flow::Stop;
                }
                if announced && rec.complete() {
                    end = Some(RunEnd::Completed);
                    return Flow::Stop;
                }
            }
            Event::Tick => {
                if let Some(pid) = attached_oracle
                    && !process_is(pid, "oracle")
                {
                    attached_oracle = None;
                    let cleaned = ipc.cleanup_dead_nodes();
                    tracing::info!(pid, cleaned, "the attached oracle left; its iceoryx2 resources are removed");
                }
                match kids.check(&ipc) {
                    Health::Ok => {}
                    Health::Changed => kids.write_info(info, run_dir),
                    Health::OutOfRestarts(cause) => {
                        tracing::error!("{cause}; the run fails");
                        end = Some(RunEnd::Failed(cause));
                        return Flow::Stop;
                    }
                }
                let n = refused_before + refused.refused_oracle.load(std::sync::atomic::Ordering::Relaxed);
                if n > info.refused_oracle {
                    if attach {
                        tracing::warn!(refused = n, "refused {} message(s) from an oracle that did not present the run's token ({n} in all)", n - info.refused_oracle);
                    }
                    info.refused_oracle = n;
                    kids.write_info(info, run_dir);
                }
                if last_info_write.elapsed() > Duration::from_secs(2) {
                    last_info_write = Instant::now();
                    rec.bar.set_message(format!("{} messages", rec.seen));
                }
            }
        }
        // The run starts as soon as every child has sent its first heartbeat: checked after
        // every message, not only on ticks (that cost up to a tick, 100 ms, of every run).
        if !announced && kids.all_up() {
            if !started {
                if let Err(e) = control.send(Command::Start, total, &mut rec) {
                    error = Some(e);
                    return Flow::Stop;
                }
                started = true;
            }
            announced = true;
            info.state = "running".into();
            kids.write_info(info, run_dir);
            tracing::info!(total, resumed = prior.is_some(), "all processes up; run started");
            // A resumed run may have been complete but for the supervisor's last reads.
            if rec.complete() {
                end = Some(RunEnd::Completed);
                return Flow::Stop;
            }
        }
        Flow::Continue
    });
    drop(prior);
    let end = match (signalled, error, end) {
        (Err(e), _, _) => {
            tracing::error!("supervisor loop: {e:#}");
            RunEnd::Failed(format!("supervisor loop: {e:#}"))
        }
        (Ok(_), Some(e), _) => {
            tracing::error!("supervisor: {e:#}");
            RunEnd::Failed(format!("{e:#}"))
        }
        (Ok(true), None, _) => {
            tracing::warn!(signal = signals::last_signal(), "termination requested; stopping the run");
            RunEnd::Interrupted
        }
        (Ok(false), None, Some(end)) => end,
        (Ok(false), None, None) => RunEnd::Failed("the supervisor loop ended without a reason".into()),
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

    let mut end = end;
    if let Err(e) = rec.journal.sync() {
        tracing::warn!("journal sync: {e:#}");
    }
    // The files of the episodes so far (all of them once the run is complete; a resumed run
    // rewrites them).
    if let Err(e) = rec.recorder.finish() {
        tracing::error!("recorder: {e:#}");
        if !matches!(end, RunEnd::Failed(_)) {
            end = RunEnd::Failed(format!("writing the run's results: {e:#}"));
        }
    }
    kids.write_info(info, run_dir);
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

/// `supervisor status RUN_DIR [--salvage]`: exit 0, or 1 when the journal is damaged (unless
/// `salvage`: the counts are then those of its intact prefix) or cannot be read.
pub fn status(run_dir: &Path, salvage: bool) -> Result<ExitCode, Failure> {
    let info = RunInfo::load(run_dir).map_err(usage)?;
    let sup_alive = supervisor_alive(&info);
    println!("run        {} ({})", info.run_id_hex, run_dir.display());
    let state = match (info.state.as_str(), sup_alive) {
        ("starting" | "running", false) => format!("supervisor died — `supervisor resume {}`", run_dir.display()),
        ("stopped", _) => format!("stopped — `supervisor resume {}` continues it", run_dir.display()),
        ("failed", _) => format!(
            "failed: {}{}",
            info.cause.as_deref().unwrap_or("(no cause recorded)"),
            if sup_alive { String::new() } else { format!(" — `supervisor resume {}` retries it", run_dir.display()) }
        ),
        (s, _) => s.to_string(),
    };
    println!("state      {state}");
    println!("supervisor pid {} {}", info.supervisor_pid, if sup_alive { "alive" } else { "gone" });
    if info.resumes > 0 {
        println!("resumed    {} time{}", info.resumes, if info.resumes == 1 { "" } else { "s" });
    }
    let mut policy = BTreeSet::new();
    let mut outcomes = BTreeSet::new();
    let mut asked = BTreeSet::new();
    let mut answered = BTreeSet::new();
    let mut oracle_pid: Option<u32> = None;
    let mut records = 0u64;
    let mut dropped: BTreeMap<&'static str, u64> = BTreeMap::new();
    let jpath = run_dir.join("journal.bin");
    let journal = Journal::open(&jpath).map_err(failed)?;
    let mut damaged = false;
    if let Some(d) = journal.damage() {
        if sup_alive && d.is_torn_tail() {
            // The live supervisor is writing that record.
        } else {
            damaged = true;
            eprintln!("{}: {d}", if salvage { "warning" } else { "error" });
        }
    }
    for r in journal.records() {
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
    println!("episodes   {}/{} done ({} outcomes)", policy.len(), info.total_episodes, outcomes.len());
    let waiting = asked.difference(&answered).count();
    println!("queries    {} asked, {} answered, {waiting} waiting for an answer", asked.len(), asked.intersection(&answered).count());
    // A person's oracle is not a child of the supervisor: it is attached while the process of
    // the last oracle heartbeat lives.
    let attach = Config::load(&run_dir.join("config.toml")).is_ok_and(|c| c.oracle.mode == OracleMode::Attach);
    if attach {
        match oracle_pid.filter(|&p| signals::pid_alive(p)) {
            Some(pid) => println!("oracle     attached (pid {pid})"),
            None => println!(
                "oracle     none attached{}: queries wait (attach one with `oracle web --run {1} --token TOKEN` or `oracle human --run {1} --token TOKEN`; `supervisor start` printed the token)",
                if oracle_pid.is_some() { " (the last one left)" } else { "" },
                run_dir.display()
            ),
        }
        if info.refused_oracle > 0 {
            println!("           {} message(s) refused from an oracle without the run's token", info.refused_oracle);
        }
    }
    println!("journal    {records} records{}", if damaged { " (intact prefix; damaged after it)" } else { "" });
    for (name, p) in &info.processes {
        let d = dropped.get(name.as_str()).copied().unwrap_or(0);
        let state = if sup_alive && process_is(p.pid, name) { "alive" } else { "gone" };
        println!("  {name:<11} pid {:<8} {state:<6} restarts {}  dropped {d}", p.pid, p.restarts);
    }
    if damaged && !salvage {
        eprintln!("the counts above are of the journal's intact prefix; `supervisor status --salvage` accepts that");
        return Ok(ExitCode::from(1));
    }
    Ok(ExitCode::SUCCESS)
}

/// Checks the journal of every run that has one (runs of the in-process runner have none):
/// damage is an error naming the file, the offset and what was lost, unless `salvage` (then a
/// warning on stderr).
pub fn check_journals(runs: &[PathBuf], salvage: bool) -> anyhow::Result<()> {
    for run in runs {
        let path = run.join("journal.bin");
        if !path.exists() {
            continue;
        }
        let journal = Journal::open(&path)?;
        if let Some(d) = journal.damage() {
            if salvage {
                eprintln!("warning: {d}");
            } else {
                return Err(anyhow!("{d}
`--salvage` reports the run anyway (episodes.csv was written from the run itself, not from the journal)"));
            }
        }
    }
    Ok(())
}

/// `supervisor stop RUN_DIR`: SIGTERM to the run's supervisor, then wait for it to finish.
pub fn stop(run_dir: &Path) -> Result<ExitCode, Failure> {
    let info = RunInfo::load(run_dir).map_err(usage)?;
    let pid = info.supervisor_pid;
    if !supervisor_alive(&info) {
        println!("run {} is not running (state {})", info.run_id_hex, info.state);
        return Ok(ExitCode::SUCCESS);
    }
    // SAFETY: plain kill(2).
    unsafe {
        libc::kill(pid as libc::pid_t, libc::SIGTERM);
    }
    let end = Instant::now() + Duration::from_secs(60);
    while process_is(pid, "supervisor") && Instant::now() < end {
        std::thread::sleep(Duration::from_millis(50));
    }
    if process_is(pid, "supervisor") {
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
