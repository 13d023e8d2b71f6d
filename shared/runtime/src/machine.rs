//! `run_machine`: a library state machine wired to iceoryx2, and the shared `main` of the
//! process binaries.

use crate::ipc::*;
use crate::journal::Journal;
use crate::signals;
use anyhow::{Context, bail};
use prefhrl_config::Config;
use prefhrl_protocol::*;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashSet};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// Environment variable through which the supervisor tells a child its pid (the child then sets
/// PR_SET_PDEATHSIG and checks that its parent is still that process).
pub const SUPERVISOR_PID_ENV: &str = "PREFHRL_SUPERVISOR_PID";

/// `run.json`: what the supervisor writes into the run directory.
#[derive(Debug, Clone, Serialize, Deserialize, Default)]
pub struct RunInfo {
    pub run_id: u64,
    pub run_id_hex: String,
    pub seed: u64,
    pub supervisor_pid: u32,
    pub start_time_ns: u64,
    pub total_episodes: u64,
    /// "starting", "running", "completed", "failed", "stopped".
    pub state: String,
    pub processes: BTreeMap<String, ProcessInfo>,
    /// Why a `failed` run failed (the supervisor's last error line says the same).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cause: Option<String>,
    /// How many times `supervisor resume` continued this run.
    #[serde(default)]
    pub resumes: u32,
    /// Messages refused because they claim the oracle as sender but are not signed under the
    /// run's key for it (in attach mode: an oracle that did not present the run's token).
    #[serde(default)]
    pub refused_oracle: u64,
}

#[derive(Debug, Clone, Serialize, Deserialize, Default, PartialEq)]
pub struct ProcessInfo {
    pub pid: u32,
    pub restarts: u32,
}

impl RunInfo {
    pub fn path(run_dir: &Path) -> PathBuf {
        run_dir.join("run.json")
    }

    pub fn load(run_dir: &Path) -> anyhow::Result<RunInfo> {
        let p = Self::path(run_dir);
        let text = std::fs::read_to_string(&p).with_context(|| format!("reading {}", p.display()))?;
        serde_json::from_str(&text).with_context(|| format!("parsing {}", p.display()))
    }

    /// Writes run.json atomically (temporary file + rename). On a full disk, where the
    /// temporary file cannot be written, run.json is rewritten in place (truncating it frees
    /// the space the new text needs): the state a run ends in must reach the file.
    pub fn save(&self, run_dir: &Path) -> anyhow::Result<()> {
        let p = Self::path(run_dir);
        let tmp = run_dir.join(".run.json.tmp");
        let text = serde_json::to_string_pretty(self)?;
        match std::fs::write(&tmp, &text).and_then(|()| std::fs::rename(&tmp, &p)) {
            Ok(()) => Ok(()),
            Err(first) => {
                let _ = std::fs::remove_file(&tmp);
                std::fs::write(&p, &text).with_context(|| format!("writing {} (after the temporary file failed: {first})", p.display()))
            }
        }
    }
}

/// The command line every pipeline process takes.
#[derive(Debug, Clone, clap::Args)]
pub struct RunArgs {
    /// The run directory (holds config.toml, run.json and the journal).
    #[arg(long = "run", value_name = "DIR")]
    pub run_dir: PathBuf,
    /// The run's attach token, printed by `supervisor start` (an oracle a person attaches must
    /// present it; also read from PREFHRL_ORACLE_TOKEN; the run's own processes need none).
    #[arg(long, value_name = "TOKEN")]
    pub token: Option<String>,
}

impl RunArgs {
    /// The token given on the command line, else in [`crate::mac::TOKEN_ENV`].
    pub fn presented_token(&self) -> Option<String> {
        self.token.clone().or_else(|| std::env::var(crate::mac::TOKEN_ENV).ok()).filter(|t| !t.trim().is_empty())
    }
}

/// Checks the token an oracle a person attaches to the run in `run_dir` presents: it must be
/// the run's (compared with the one derived from `secret` when this process can read the
/// secret; otherwise the run's processes judge it, refusing every message signed under a wrong
/// one). Returns the key the oracle signs under; Err: the message for the person.
pub fn check_attach_token(run_dir: &Path, presented: Option<&str>, secret: Option<crate::mac::RunSecret>) -> Result<crate::mac::RunSecret, String> {
    let dir = run_dir.display();
    let Some(presented) = presented else {
        return Err(format!(
            "oracle: the run in {dir} is in attach mode: an oracle must present the run's token, printed by `supervisor start` (`oracle human --run {dir} --token TOKEN`, or set {})",
            crate::mac::TOKEN_ENV
        ));
    };
    let key = crate::mac::RunSecret::from_hex(presented, "the token")
        .map_err(|_| format!("oracle: the token given is not a run token (expected the 32 hex digits `supervisor start` printed for the run in {dir})"))?;
    if let Some(s) = secret
        && !crate::mac::token_matches(presented, s.attach_token())
    {
        return Err(format!("oracle: wrong token for the run in {dir}: it is not the token `supervisor start` printed for this run; the run refuses this oracle's answers"));
    }
    Ok(key)
}

/// A refused oracle says so to the run before it exits: one heartbeat signed under the key it
/// was given (`None`: no token), which the run's processes refuse and count (the supervisor
/// logs it and keeps the count in run.json).
pub fn announce_refused_oracle(run_dir: &Path, key: Option<crate::mac::RunSecret>) {
    let Ok(info) = RunInfo::load(run_dir) else { return };
    crate::mac::install(None);
    crate::mac::install_oracle_key(Some(key.unwrap_or(crate::mac::RunSecret([0, 0]))));
    let sent = (|| -> anyhow::Result<()> {
        let ipc = Ipc::open(info.run_id, &format!("oracle-refused-{}", std::process::id()))?;
        let mut p = ipc.publisher::<Heartbeat>()?;
        p.publish(Stamp { sender: ProcessId::Oracle, episode: 0, sequence: 0 }, |h: &mut Heartbeat| h.pid = std::process::id())?;
        // The receivers connect to a new publisher on their next wake-up (≤ 100 ms): the sample
        // stays in its buffer until then only while the publisher lives.
        for _ in 0..10 {
            std::thread::sleep(Duration::from_millis(50));
            p.update_connections();
        }
        Ok(())
    })();
    if let Err(e) = sent {
        tracing::debug!("telling the run about the refused attach: {e:#}");
    }
}

#[derive(Debug, clap::Parser)]
struct ProcessCli {
    #[command(flatten)]
    run: RunArgs,
}

/// Everything a process knows about its run.
#[derive(Debug, Clone)]
pub struct ProcessContext {
    pub process: ProcessId,
    pub run_dir: PathBuf,
    pub config: Config,
    pub run_id: u64,
    pub info: RunInfo,
}

impl ProcessContext {
    pub fn load(process: ProcessId, args: &RunArgs) -> anyhow::Result<ProcessContext> {
        let info = RunInfo::load(&args.run_dir)?;
        let config = Config::load(&args.run_dir.join("config.toml"))?;
        Ok(ProcessContext { process, run_dir: args.run_dir.clone(), config, run_id: info.run_id, info })
    }

    pub fn journal_path(&self) -> PathBuf {
        self.run_dir.join("journal.bin")
    }
}

/// `main` of a process binary: parses `--run DIR`, builds the machine, runs it.
/// Exit codes: 0 after a stop, 2 for usage or configuration errors, 1 for a failure.
pub fn main_for<M, F>(process: ProcessId, ctor: F) -> ExitCode
where
    M: StateMachine,
    F: FnOnce(&Config, u64) -> anyhow::Result<M>,
{
    use clap::Parser;
    let cli = match ProcessCli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            let _ = e.print();
            return if e.use_stderr() { ExitCode::from(2) } else { ExitCode::SUCCESS };
        }
    };
    run_process(process, &cli.run, ctor)
}

/// The body of [`main_for`], for binaries with their own command line (the oracle).
pub fn run_process<M, F>(process: ProcessId, args: &RunArgs, ctor: F) -> ExitCode
where
    M: StateMachine,
    F: FnOnce(&Config, u64) -> anyhow::Result<M>,
{
    let parent = std::env::var(SUPERVISOR_PID_ENV).ok().and_then(|s| s.parse::<u32>().ok());
    if parent.is_some() {
        signals::die_with_parent(parent);
    }
    let ctx = match ProcessContext::load(process, args) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("{}: {e:#}", process.name());
            return ExitCode::from(2);
        }
    };
    // The run's secret: from the supervisor, or (attach mode only) from the run directory.
    let secret = match crate::mac::RunSecret::from_env() {
        Some(Ok(s)) => Some(s),
        Some(Err(e)) => {
            eprintln!("{}: {e}", process.name());
            return ExitCode::from(2);
        }
        None if ctx.config.oracle.mode == prefhrl_config::OracleMode::Attach => crate::mac::RunSecret::load(&ctx.run_dir).ok(),
        None => None,
    };
    let attach = ctx.config.oracle.mode == prefhrl_config::OracleMode::Attach;
    // In attach mode the oracle's messages are signed under the run's token: the run's
    // processes derive it from the secret, an attached oracle must be given it.
    let oracle_key = if attach && process == ProcessId::Oracle && parent.is_none() {
        let presented = args.presented_token();
        match check_attach_token(&ctx.run_dir, presented.as_deref(), secret) {
            Ok(k) => Some(k),
            Err(m) => {
                eprintln!("{m}");
                announce_refused_oracle(&ctx.run_dir, presented.and_then(|t| crate::mac::RunSecret::from_hex(&t, "").ok()));
                return ExitCode::from(2);
            }
        }
    } else if attach {
        secret.map(|s| s.attach_token())
    } else {
        None
    };
    let strange = secret.is_none() && oracle_key.is_none();
    crate::mac::install(secret);
    crate::mac::install_oracle_key(oracle_key);
    // A child of the supervisor logs INFO into its logs/<process>.log (its stderr); a process a
    // person attached in a terminal stays quiet there.
    let stderr_log = if parent.is_some() { crate::trace::StderrLog::Verbose } else { crate::trace::StderrLog::Quiet };
    crate::trace::init_with(process.name(), Some(&ctx.run_dir), stderr_log, None);
    if strange {
        tracing::warn!("no run secret (not started by the run's supervisor, and the run is not in attach mode): the run's processes will refuse this process's messages");
    }
    let machine = match ctor(&ctx.config, ctx.run_id) {
        Ok(m) => m,
        Err(e) => {
            tracing::error!("{}: cannot build the state machine: {e:#}", process.name());
            return ExitCode::from(1);
        }
    };
    let r = run_machine(machine, &ctx);
    let code = match r {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            tracing::error!("{}: {e:#}", process.name());
            ExitCode::from(1)
        }
    };
    crate::trace::finish();
    code
}

/// The pipeline's [`Outbox`]: loans from the topic's publisher and fills in place; stamps run
/// id, sequence (per topic, from 0, in publish order), sender, topic and send time. Outputs
/// whose (topic, sequence) the journal already holds from this sender are suppressed (a
/// restarted process re-computes them during replay; their receivers already have them).
pub struct PipelineOutbox<'a> {
    ipc: &'a Ipc,
    pubs: Publishers,
    sender: ProcessId,
    sequencer: Sequencer,
    suppressed: HashSet<(u32, u64)>,
    pub published: u64,
    pub suppressed_count: u64,
    error: Option<anyhow::Error>,
}

impl<'a> PipelineOutbox<'a> {
    pub fn new(ipc: &'a Ipc, sender: ProcessId) -> anyhow::Result<PipelineOutbox<'a>> {
        Ok(PipelineOutbox {
            ipc,
            pubs: Publishers::new(ipc, publishes(sender))?,
            sender,
            sequencer: Sequencer::default(),
            suppressed: HashSet::new(),
            published: 0,
            suppressed_count: 0,
            error: None,
        })
    }

    /// Marks (topic, sequence) as already delivered.
    pub fn suppress(&mut self, topic: Topic, sequence: u64) {
        self.suppressed.insert((topic as u32, sequence));
    }

    pub fn take_error(&mut self) -> Option<anyhow::Error> {
        self.error.take()
    }

    pub fn update_connections(&self) {
        self.pubs.update_connections();
    }
}

impl Outbox for PipelineOutbox<'_> {
    fn publish<T: Message>(&mut self, episode: u64, fill: impl FnOnce(&mut T)) {
        let sequence = self.sequencer.next(T::TOPIC);
        if self.suppressed.contains(&(T::TOPIC as u32, sequence)) {
            // Run the fill on a scratch value, as live, but send nothing.
            let mut scratch = T::boxed_zeroed();
            fill(&mut scratch);
            self.suppressed_count += 1;
            tracing::debug!(topic = T::TOPIC.name(), sequence, episode, "output already journaled; suppressed");
            return;
        }
        let stamp = Stamp { sender: self.sender, episode, sequence };
        let r = self.pubs.get::<T>(self.ipc).and_then(|p| p.publish(stamp, fill));
        match r {
            Ok(_) => self.published += 1,
            Err(e) => {
                tracing::error!(topic = T::TOPIC.name(), "publish failed: {e:#}");
                if self.error.is_none() {
                    self.error = Some(e);
                }
            }
        }
    }
}

/// Sends heartbeats from its own thread (and its own iceoryx2 node), so a long computation in
/// the state machine does not starve them.
pub struct HeartbeatThread {
    stop: Arc<AtomicBool>,
    handle: Option<std::thread::JoinHandle<()>>,
}

impl HeartbeatThread {
    pub fn start(
        run_id: u64,
        process: ProcessId,
        interval: Duration,
        counters: Arc<Counters>,
    ) -> anyhow::Result<HeartbeatThread> {
        let stop = Arc::new(AtomicBool::new(false));
        let stop2 = stop.clone();
        let (ready_tx, ready_rx) = std::sync::mpsc::channel::<anyhow::Result<()>>();
        let handle = std::thread::Builder::new().name("heartbeat".into()).spawn(move || {
            let setup = (|| -> anyhow::Result<(Ipc, Pub<Heartbeat>)> {
                let ipc = Ipc::open(run_id, &format!("{}-hb", process.name()))?;
                let p = ipc.publisher::<Heartbeat>()?;
                Ok((ipc, p))
            })();
            let (_ipc, mut publisher) = match setup {
                Ok(x) => {
                    let _ = ready_tx.send(Ok(()));
                    x
                }
                Err(e) => {
                    let _ = ready_tx.send(Err(e));
                    return;
                }
            };
            let pid = std::process::id();
            let mut seq = 0u64;
            let mut last_round = false;
            loop {
                if stop2.load(Ordering::Relaxed) {
                    // One final heartbeat with the final counters.
                    last_round = true;
                }
                let last = counters.last_episode.load(Ordering::Relaxed);
                let r = publisher.publish(Stamp { sender: process, episode: last, sequence: seq }, |h: &mut Heartbeat| {
                    h.pid = pid;
                    h.busy_ms = counters.busy_ms();
                    h.handled = counters.handled();
                    h.dropped = counters.dropped();
                    h.last_episode = last;
                });
                if let Err(e) = r {
                    tracing::warn!("heartbeat: {e:#}");
                }
                seq += 1;
                if last_round {
                    break;
                }
                let mut slept = Duration::ZERO;
                while slept < interval && !stop2.load(Ordering::Relaxed) {
                    let step = (interval - slept).min(Duration::from_millis(20));
                    std::thread::sleep(step);
                    slept += step;
                }
            }
        })?;
        ready_rx.recv().context("heartbeat thread died")??;
        Ok(HeartbeatThread { stop, handle: Some(handle) })
    }

    pub fn stop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

impl Drop for HeartbeatThread {
    fn drop(&mut self) {
        self.stop();
    }
}

/// Environment variable (a test hook): `PROCESS:EPISODE:MS` makes PROCESS's main thread sleep
/// MS milliseconds once, before it handles the first live input of episode EPISODE or later —
/// a main thread stuck while its heartbeat thread beats on — or until the file
/// `RUN_DIR/.thaw-PROCESS` appears. "Once" is per run: a marker file
/// `RUN_DIR/.froze-PROCESS` keeps the restarted process from freezing again.
pub const FREEZE_ENV: &str = "PREFHRL_TEST_FREEZE";

struct FreezeHook {
    episode: u64,
    duration: Duration,
    marker: PathBuf,
    thaw: PathBuf,
}

impl FreezeHook {
    fn from_env(process: ProcessId, run_dir: &Path) -> Option<FreezeHook> {
        let v = std::env::var(FREEZE_ENV).ok()?;
        let mut parts = v.split(':');
        let (name, episode, ms) = (parts.next()?, parts.next()?.parse().ok()?, parts.next()?.parse().ok()?);
        (name == process.name()).then(|| FreezeHook {
            episode,
            duration: Duration::from_millis(ms),
            marker: run_dir.join(format!(".froze-{name}")),
            thaw: run_dir.join(format!(".thaw-{name}")),
        })
    }

    fn maybe_freeze(&self, episode: u64) {
        if episode >= self.episode && !self.marker.exists() && std::fs::write(&self.marker, b"").is_ok() {
            tracing::warn!(episode, ms = self.duration.as_millis() as u64, "test hook {FREEZE_ENV}: main thread frozen");
            let end = std::time::Instant::now() + self.duration;
            while std::time::Instant::now() < end && !self.thaw.exists() {
                std::thread::sleep(Duration::from_millis(10));
            }
        }
    }
}

/// What a replay did.
#[derive(Debug, Default, Clone, Copy)]
pub struct ReplayStats {
    pub inputs: u64,
    pub suppressible: u64,
}

/// Feeds every journaled input of `machine`'s subscribed topics to it (RunControl Stop
/// excluded), suppressing outputs that the journal already holds from this sender.
pub fn replay<M: StateMachine>(
    journal: &Journal,
    machine: &mut M,
    inbox: &mut Inbox,
    outbox: &mut PipelineOutbox<'_>,
) -> anyhow::Result<ReplayStats> {
    let me = machine.process() as u32;
    let subs = machine.subscriptions();
    let mut stats = ReplayStats::default();
    for r in journal.records() {
        if r.sender == me && r.topic != Topic::Heartbeat {
            outbox.suppress(r.topic, r.sequence);
            stats.suppressible += 1;
        }
    }
    for r in journal.records() {
        if r.sender == me || !subs.contains(&r.topic) {
            continue;
        }
        let Some(input) = r.input() else {
            tracing::warn!(topic = r.topic.name(), offset = r.offset, "journal record cannot be decoded; skipped");
            continue;
        };
        if let Input::RunControl(rc) = input
            && rc.command == Command::Stop as u32
        {
            continue;
        }
        if !inbox.admit(&input) {
            continue;
        }
        let _span = tracing::info_span!("replay", topic = r.topic.name(), episode = r.episode).entered();
        inbox.counters.set_busy(true);
        machine.handle(input, outbox);
        inbox.counters.set_busy(false);
        stats.inputs += 1;
        if stats.inputs % 32 == 0 {
            // Live messages wait in the subscribers' buffers meanwhile; connected, their
            // senders wait for room instead of overflowing them.
            inbox.update_connections();
        }
        if let Some(e) = outbox.take_error() {
            return Err(e.context("publishing during replay"));
        }
    }
    Ok(stats)
}

/// Runs a state machine as a pipeline process until RunControl Stop, SIGINT/SIGTERM, or the
/// supervisor's death.
///
/// Order: subscribers first (so nothing published from now on is missed), then publishers,
/// the journal read (what was journaled before this process announced itself), heartbeats,
/// then the replay of what was read (a restarted process rebuilds its state; on a first start
/// the journal holds nothing for it), then live samples, de-duplicated against what was
/// replayed.
pub fn run_machine<M: StateMachine>(mut machine: M, ctx: &ProcessContext) -> anyhow::Result<()> {
    let process = machine.process();
    let name = process.name();
    let ipc = Ipc::open(ctx.run_id, name)?;
    let mut topics = machine.subscriptions().to_vec();
    if !topics.contains(&Topic::RunControl) {
        topics.push(Topic::RunControl);
    }
    let machine_reads_control = machine.subscriptions().contains(&Topic::RunControl);
    let mut inbox = Inbox::new(&ipc, &topics, validator(&ctx.config, ctx.run_id))?;
    let mut outbox = PipelineOutbox::new(&ipc, process)?;
    signals::install();
    let counters = inbox.counters.clone();
    let interval = Duration::from_millis(ctx.config.supervisor.heartbeat_interval_ms);
    // The journal is read before the first heartbeat: the supervisor starts the run (and the
    // physics its first Scene) once every process has beaten, and what is journaled from then
    // on reaches this process live, through the subscribers made above. Read after it, a
    // loaded machine let a fresh perception find Scene 0 in the journal and handle it as a
    // replay (seen once in tests/grasp.rs: 11 `handle scene` spans of 12).
    let jpath = ctx.journal_path();
    let journal = if jpath.exists() { Some(Journal::open(&jpath)?) } else { None };
    let mut heartbeat = HeartbeatThread::start(ctx.run_id, process, interval, counters.clone())?;

    if let Some(journal) = journal {
        // A growing journal may end in the record being written; any other damage means the
        // journal cannot be trusted to rebuild this process: refuse, naming it.
        if let Some(d) = journal.damage() {
            if !d.is_torn_tail() {
                bail!("cannot rebuild from the journal: {d}");
            }
            tracing::debug!(offset = d.offset, "journal ends in a record being written; replaying the intact records");
        }
        if journal.run_id() != ctx.run_id {
            bail!("journal {} belongs to run {:#x}, not {:#x}", jpath.display(), journal.run_id(), ctx.run_id);
        }
        let t0 = std::time::Instant::now();
        let stats = replay(&journal, &mut machine, &mut inbox, &mut outbox)?;
        if stats.inputs > 0 {
            tracing::info!(
                inputs = stats.inputs,
                suppressed = outbox.suppressed_count,
                republished = outbox.published,
                ms = t0.elapsed().as_millis() as u64,
                "rebuilt from the journal"
            );
        }
        counters.last_episode.store(machine.last_episode(), Ordering::Relaxed);
    }
    tracing::info!(process = name, pid = std::process::id(), run = format!("{:016x}", ctx.run_id), "up");

    let supervisor_pid = ctx.info.supervisor_pid;
    let freeze = FreezeHook::from_env(process, &ctx.run_dir);
    let tick = interval.min(Duration::from_millis(100));
    let mut failure: Option<anyhow::Error> = None;
    let mut stopped_by = "stop message";
    let signalled = inbox.serve(tick, |ev| match ev {
        Event::Input(input) => {
            if let Input::RunControl(rc) = input {
                if rc.command == Command::Stop as u32 {
                    return Flow::Stop;
                }
                if !machine_reads_control {
                    return Flow::Continue;
                }
            }
            {
                let h = input.header();
                if let Some(f) = &freeze {
                    f.maybe_freeze(h.episode);
                }
                let _span = tracing::info_span!("handle", topic = input.topic().name(), episode = h.episode).entered();
                machine.handle(input, &mut outbox);
            }
            counters.handled.fetch_add(1, Ordering::Relaxed);
            counters.last_episode.store(machine.last_episode(), Ordering::Relaxed);
            if let Some(e) = outbox.take_error() {
                failure = Some(e);
                return Flow::Stop;
            }
            if machine.wants_to_stop() {
                stopped_by = "machine asked to stop";
                return Flow::Stop;
            }
            Flow::Continue
        }
        Event::Tick => {
            machine.on_tick(&mut outbox);
            if let Some(e) = outbox.take_error() {
                failure = Some(e);
                return Flow::Stop;
            }
            if machine.wants_to_stop() {
                stopped_by = "machine asked to stop";
                return Flow::Stop;
            }
            outbox.update_connections();
            if supervisor_pid != 0 && !signals::pid_alive(supervisor_pid) {
                stopped_by = "supervisor gone";
                return Flow::Stop;
            }
            Flow::Continue
        }
    })?;
    heartbeat.stop();
    if let Some(e) = failure {
        return Err(e);
    }
    let why = if signalled { "signal" } else { stopped_by };
    tracing::info!(
        process = name,
        handled = counters.handled(),
        dropped = counters.dropped(),
        published = outbox.published,
        why,
        "stopped"
    );
    Ok(())
}
