//! Tracing: log events to stderr, one JSON-lines log file per process in the run directory
//! (`trace/<process>.jsonl`), and one Chrome trace per process (`trace/<process>.json`, the
//! "Trace Event Format" that Perfetto and chrome://tracing open).
//!
//! What goes to stderr: `RUST_LOG` (an EnvFilter) when it is set; otherwise [`StderrLog`]
//! decides: a command a person runs in a terminal (`supervisor`, an attached `oracle`) is quiet,
//! WARN and above (`supervisor -v`: INFO); a child of the supervisor, whose stderr is its
//! `logs/<process>.log`, writes INFO and above there. ANSI colours only when stderr is a
//! terminal and `NO_COLOR` is not set, so log files and captured output are plain text. The
//! supervisor also writes its own INFO log to `logs/supervisor.log` ([`init_with`]'s
//! `plain_log`).
//!
//! The Chrome trace holds
//! * a complete event (`"ph":"X"`) for every closed span (the machines' stages such as
//!   `rollout`, `select_action`, …, and the runtime's `handle` span, named `handle <Topic>`),
//!   with the span's fields (episode, topic, …) as arguments; spans opened while a restarted
//!   process replays its journal get the category `replay` instead of `span`;
//! * for every message sent (heartbeats excepted) an instant event `send <Topic>` and a flow
//!   start, for every message received an instant event `recv <Topic>` (with
//!   `hop_ns` = receive − send) and the flow's end, so Perfetto draws an arrow from the sending
//!   slice to the handling one.
//!
//! Timestamps are CLOCK_REALTIME (the clock of `Header::send_time_ns`), in µs with ns
//! decimals, so the files of all processes line up when merged ([`merge`]). One event per line;
//! the file is `[` + events separated by `,\n` + `]`, written through a buffer that is flushed
//! at least once a second and at [`finish`] (a file cut short by a kill still opens: the
//! closing bracket is optional in this format).
//!
//! The Chrome trace is written for every span and message whatever `RUST_LOG` says (the
//! filter governs the stderr and JSON-lines logs only, and they log events, not spans).
//! `PREFHRL_NO_CHROME_TRACE=1` in the environment turns the Chrome traces off (to measure what
//! tracing costs; `supervisor inspect` then has nothing to read).
//!
//! Cost: a process handles most messages right after waking from a wait, with cold caches, and
//! then tracing costs several times what it costs in a hot loop (`examples/span_cost`: a
//! receive event and a `handle` span 1.5 µs hot, 27 µs after 5 ms asleep; 9 µs and 44 µs when
//! the log layers formatted every span and message events were formatted on the spot). So the
//! log layers see events only, and message events are queued (a copy of the header, the time
//! taken on send or receipt) and formatted by [`write_pending`], which `Inbox::serve` calls
//! just before it waits again: after the handling has sent what it had to send.

use anyhow::Context as _;
use std::fmt::Write as _;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Mutex, OnceLock};
use std::time::{Duration, Instant};
use tracing::field::{Field, Visit};
use tracing::span::{Attributes, Id, Record};
use tracing_subscriber::EnvFilter;
use tracing_subscriber::filter::{FilterExt, filter_fn};
use tracing_subscriber::layer::{Context, SubscriberExt};
use tracing_subscriber::registry::LookupSpan;
use tracing_subscriber::util::SubscriberInitExt;

/// How much a process logs to stderr when `RUST_LOG` is not set.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StderrLog {
    /// WARN and above: a command in a person's terminal.
    Quiet,
    /// INFO and above: a supervisor's child (stderr is its log file), or `-v`.
    Verbose,
}

impl StderrLog {
    fn default_directive(self) -> &'static str {
        match self {
            StderrLog::Quiet => "warn",
            StderrLog::Verbose => "info",
        }
    }
}

/// Whether stderr gets ANSI colours: a terminal, and `NO_COLOR` unset (no-color.org).
pub fn stderr_colours() -> bool {
    use std::io::IsTerminal as _;
    std::io::stderr().is_terminal() && std::env::var_os("NO_COLOR").is_none_or(|v| v.is_empty())
}

/// Installs the global subscriber with INFO on stderr (see [`init_with`]).
pub fn init(process: &str, run_dir: Option<&Path>) {
    init_with(process, run_dir, StderrLog::Verbose, None);
}

/// Installs the global subscriber. `run_dir` None: stderr only. `plain_log`: a plain-text INFO
/// log file besides (the supervisor's `logs/supervisor.log`). Safe to call twice (the second
/// call is a no-op).
pub fn init_with(process: &str, run_dir: Option<&Path>, stderr_log: StderrLog, plain_log: Option<&Path>) {
    // The log layers see events only: the spans (stages, `handle`) go to the Chrome trace
    // alone. A span that every layer formats costs ~30 µs when the process has just woken up
    // from a wait (cold caches; `examples/span_cost` with SPAN_GAP_US=5000), and every
    // message on an episode's chain is handled right after such a wake-up.
    let stderr = tracing_subscriber::fmt::layer()
        .with_writer(std::io::stderr)
        .with_target(false)
        .with_ansi(stderr_colours())
        .with_filter_boxed(log_filter(stderr_log.default_directive()));
    let plain = plain_log.and_then(|p| {
        let f = std::fs::OpenOptions::new().create(true).append(true).open(p).ok()?;
        Some(
            tracing_subscriber::fmt::layer()
                .with_writer(Mutex::new(f))
                .with_target(false)
                .with_ansi(false)
                .with_filter_boxed(log_filter("info")),
        )
    });
    let file = run_dir.and_then(|d| {
        let dir = d.join("trace");
        std::fs::create_dir_all(&dir).ok()?;
        let f = std::fs::OpenOptions::new().create(true).append(true).open(dir.join(format!("{process}.jsonl"))).ok()?;
        Some(
            tracing_subscriber::fmt::layer()
                .json()
                .with_current_span(true)
                .with_writer(Mutex::new(f))
                .with_filter_boxed(log_filter("info")),
        )
    });
    let chrome_off = std::env::var_os("PREFHRL_NO_CHROME_TRACE").is_some();
    let chrome = run_dir.filter(|_| !chrome_off).and_then(|d| match ChromeWriter::create(&d.join("trace"), process) {
        Ok(w) => {
            let _ = CHROME.set(w);
            Some(ChromeLayer)
        }
        Err(e) => {
            eprintln!("{process}: cannot create the Chrome trace: {e:#}");
            None
        }
    });
    let _ = tracing_subscriber::registry().with(stderr).with(plain).with(file).with(chrome).try_init();
    // iceoryx2's own logger: warnings and errors only unless IOX2_LOG_LEVEL says otherwise.
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Warn);
}

/// `RUST_LOG` (else `default`), events only.
fn log_filter<S>(default: &str) -> impl tracing_subscriber::layer::Filter<S> + Send + Sync + 'static
where
    S: tracing::Subscriber + for<'a> LookupSpan<'a>,
{
    EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new(default)).and(filter_fn(|m| m.is_event()))
}

trait BoxedFilter<S> {
    fn with_filter_boxed<F>(self, f: F) -> Box<dyn tracing_subscriber::Layer<S> + Send + Sync>
    where
        F: tracing_subscriber::layer::Filter<S> + Send + Sync + 'static;
}

impl<S, L> BoxedFilter<S> for L
where
    S: tracing::Subscriber + for<'a> tracing_subscriber::registry::LookupSpan<'a>,
    L: tracing_subscriber::Layer<S> + Send + Sync + 'static,
{
    fn with_filter_boxed<F>(self, f: F) -> Box<dyn tracing_subscriber::Layer<S> + Send + Sync>
    where
        F: tracing_subscriber::layer::Filter<S> + Send + Sync + 'static,
    {
        Box::new(self.with_filter(f))
    }
}

// ---------------------------------------------------------------------------------------------
// The Chrome trace writer.

static CHROME: OnceLock<ChromeWriter> = OnceLock::new();

/// How often the buffer is flushed at the latest (checked when an event is written).
const FLUSH_EVERY: Duration = Duration::from_secs(1);

struct ChromeState {
    out: std::io::BufWriter<std::fs::File>,
    /// Scratch line, reused.
    line: String,
    first: bool,
    last_flush: Instant,
    finished: bool,
}

/// One process's Chrome trace file.
pub struct ChromeWriter {
    state: Mutex<ChromeState>,
    path: PathBuf,
    pid: u32,
    enabled: AtomicBool,
}

impl ChromeWriter {
    /// Creates `dir/<process>.json` (or `dir/<process>-<pid>.json` when a previous instance of
    /// the process, restarted since, wrote the first) and writes the metadata events.
    fn create(dir: &Path, process: &str) -> anyhow::Result<ChromeWriter> {
        std::fs::create_dir_all(dir)?;
        let pid = std::process::id();
        let mut path = dir.join(format!("{process}.json"));
        let file = match std::fs::OpenOptions::new().write(true).create_new(true).open(&path) {
            Ok(f) => f,
            Err(_) => {
                path = dir.join(format!("{process}-{pid}.json"));
                std::fs::OpenOptions::new().write(true).create(true).truncate(true).open(&path)?
            }
        };
        let w = ChromeWriter {
            state: Mutex::new(ChromeState {
                out: std::io::BufWriter::with_capacity(256 * 1024, file),
                line: String::with_capacity(512),
                first: true,
                last_flush: Instant::now(),
                finished: false,
            }),
            path,
            pid,
            enabled: AtomicBool::new(true),
        };
        w.event(|l, pid| {
            let _ = write!(l, r#"{{"ph":"M","name":"process_name","pid":{pid},"tid":0,"args":{{"name":"{}"}}}}"#, esc(process));
        });
        Ok(w)
    }

    /// Writes one event; `f` appends the event's JSON object to the line.
    fn event(&self, f: impl FnOnce(&mut String, u32)) {
        if !self.enabled.load(Ordering::Relaxed) {
            return;
        }
        let Ok(mut st) = self.state.lock() else { return };
        if st.finished {
            return;
        }
        let ChromeState { out, line, first, last_flush, .. } = &mut *st;
        line.clear();
        line.push_str(if *first { "[\n" } else { ",\n" });
        *first = false;
        f(line, self.pid);
        if out.write_all(line.as_bytes()).is_err() {
            self.enabled.store(false, Ordering::Relaxed);
            return;
        }
        if last_flush.elapsed() >= FLUSH_EVERY {
            *last_flush = Instant::now();
            let _ = out.flush();
        }
    }

    fn finish(&self) {
        if let Ok(mut st) = self.state.lock() {
            if !st.finished {
                st.finished = true;
                let close: &[u8] = if st.first { b"[]\n" } else { b"\n]\n" };
                let _ = st.out.write_all(close);
                let _ = st.out.flush();
            }
        }
    }
}

/// The path of this process's Chrome trace, if one is being written.
pub fn chrome_path() -> Option<&'static Path> {
    CHROME.get().map(|w| w.path.as_path())
}

/// Closes this process's Chrome trace (writes the closing bracket, flushes). Later events are
/// dropped. Call at exit.
pub fn finish() {
    write_pending();
    if let Some(w) = CHROME.get() {
        w.finish();
    }
}

/// Flushes this process's Chrome trace buffer.
pub fn flush() {
    write_pending();
    if let Some(w) = CHROME.get()
        && let Ok(mut st) = w.state.lock()
    {
        let _ = st.out.flush();
    }
}

fn tid() -> u64 {
    thread_local! { static TID: u64 = unsafe { libc::gettid() } as u64; }
    TID.with(|t| *t)
}

/// ns since the epoch as a Chrome timestamp (µs, ns decimals).
fn push_ts(l: &mut String, ns: u64) {
    let _ = write!(l, "{}.{:03}", ns / 1000, ns % 1000);
}

fn esc(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    esc_into(&mut o, s);
    o
}

fn esc_into(o: &mut String, s: &str) {
    for c in s.chars() {
        match c {
            '"' => o.push_str("\\\""),
            '\\' => o.push_str("\\\\"),
            '\n' => o.push_str("\\n"),
            c if (c as u32) < 0x20 => {
                let _ = write!(o, "\\u{:04x}", c as u32);
            }
            c => o.push(c),
        }
    }
}

/// The flow id of a message: the same on the send and the receive side.
pub fn flow_id(sender: u32, topic: u32, sequence: u64) -> u64 {
    ((sender as u64) << 56) ^ ((topic as u64) << 48) ^ sequence
}

/// A message event not yet formatted: [`message_sent`] and [`message_received_at`] only queue
/// it (a copy of the header), [`write_pending`] formats the queue. The pipeline's processes
/// handle most messages right after waking up, when formatting is several times dearer than in a
/// hot loop; `Inbox::serve` writes the queue just before it waits again, after the handling has
/// sent what it had to send.
#[derive(Clone, Copy)]
struct PendingMsg {
    topic: prefhrl_protocol::Topic,
    header: prefhrl_protocol::Header,
    /// None for a send.
    received_ns: Option<u64>,
    tid: u64,
}

/// Queued events beyond this are written at once (a thread that publishes outside `serve`).
const MAX_PENDING: usize = 1024;

static PENDING: Mutex<Vec<PendingMsg>> = Mutex::new(Vec::new());

fn queue(m: PendingMsg) {
    let full = match PENDING.lock() {
        Ok(mut q) => {
            q.push(m);
            q.len() >= MAX_PENDING
        }
        Err(_) => return,
    };
    if full {
        write_pending();
    }
}

/// Formats and writes the queued message events (see [`PendingMsg`]).
pub fn write_pending() {
    let Some(w) = CHROME.get() else { return };
    let batch = match PENDING.lock() {
        Ok(mut q) if !q.is_empty() => std::mem::take(&mut *q),
        _ => return,
    };
    for m in &batch {
        match m.received_ns {
            None => w.event(|l, pid| format_sent(l, pid, m)),
            Some(now) => w.event(|l, pid| format_received(l, pid, m, now)),
        }
    }
    // Give the allocation back for the next batch.
    if let Ok(mut q) = PENDING.lock()
        && q.is_empty()
    {
        let mut batch = batch;
        batch.clear();
        *q = batch;
    }
}

/// Records a message sent (called by [`crate::ipc::Pub::publish`]).
#[inline]
pub fn message_sent(topic: prefhrl_protocol::Topic, h: &prefhrl_protocol::Header) {
    if topic == prefhrl_protocol::Topic::Heartbeat || CHROME.get().is_none() {
        return;
    }
    queue(PendingMsg { topic, header: *h, received_ns: None, tid: tid() });
}

fn format_sent(l: &mut String, pid: u32, m: &PendingMsg) {
    let (h, tid, name) = (&m.header, m.tid, m.topic.name());
    let id = flow_id(h.sender, h.topic, h.sequence);
    l.push_str(r#"{"ph":"i","s":"t","cat":"msg","name":"send "#);
    l.push_str(name);
    let _ = write!(l, r#"","pid":{pid},"tid":{tid},"ts":"#);
    push_ts(l, h.send_time_ns);
    let _ = write!(
        l,
        r#","args":{{"topic":"{name}","episode":{},"sequence":{},"sender":{},"send_time_ns":{}}}}}"#,
        h.episode, h.sequence, h.sender, h.send_time_ns
    );
    let _ = write!(l, ",\n{{\"ph\":\"s\",\"cat\":\"msg\",\"name\":\"{name}\",\"id\":\"0x{id:x}\",\"pid\":{pid},\"tid\":{tid},\"ts\":");
    push_ts(l, h.send_time_ns);
    l.push('}');
}

/// Records a message received and admitted now.
#[inline]
pub fn message_received(topic: prefhrl_protocol::Topic, h: &prefhrl_protocol::Header) {
    message_received_at(topic, h, crate::ipc::now_ns());
}

/// Records a message received and admitted at `now` (ns since the epoch; `Inbox::serve` takes
/// it on receipt and records the message after handling it).
pub fn message_received_at(topic: prefhrl_protocol::Topic, h: &prefhrl_protocol::Header, now: u64) {
    if topic == prefhrl_protocol::Topic::Heartbeat || CHROME.get().is_none() {
        return;
    }
    queue(PendingMsg { topic, header: *h, received_ns: Some(now), tid: tid() });
}

fn format_received(l: &mut String, pid: u32, m: &PendingMsg, now: u64) {
    let (h, tid, name) = (&m.header, m.tid, m.topic.name());
    let id = flow_id(h.sender, h.topic, h.sequence);
    let hop = now as i64 - h.send_time_ns as i64;
    l.push_str(r#"{"ph":"i","s":"t","cat":"msg","name":"recv "#);
    l.push_str(name);
    let _ = write!(l, r#"","pid":{pid},"tid":{tid},"ts":"#);
    push_ts(l, now);
    let _ = write!(
        l,
        r#","args":{{"topic":"{name}","episode":{},"sequence":{},"sender":{},"send_time_ns":{},"recv_time_ns":{now},"hop_ns":{hop}}}}}"#,
        h.episode, h.sequence, h.sender, h.send_time_ns
    );
    // The flow ends at the next slice that begins (the `handle` span).
    let _ = write!(l, ",\n{{\"ph\":\"f\",\"cat\":\"msg\",\"name\":\"{name}\",\"id\":\"0x{id:x}\",\"pid\":{pid},\"tid\":{tid},\"ts\":");
    push_ts(l, now);
    l.push('}');
}

/// The fields of a span, as a JSON object body, and its start time.
struct SpanData {
    args: String,
    topic: Option<String>,
    start_ns: u64,
    entered: bool,
}

struct ArgVisitor<'a> {
    args: &'a mut String,
    topic: &'a mut Option<String>,
}

impl ArgVisitor<'_> {
    fn key(&mut self, f: &Field) {
        if !self.args.is_empty() {
            self.args.push(',');
        }
        self.args.push('"');
        esc_into(self.args, f.name());
        self.args.push_str("\":");
    }
}

impl Visit for ArgVisitor<'_> {
    fn record_u64(&mut self, f: &Field, v: u64) {
        self.key(f);
        let _ = write!(self.args, "{v}");
    }
    fn record_i64(&mut self, f: &Field, v: i64) {
        self.key(f);
        let _ = write!(self.args, "{v}");
    }
    fn record_bool(&mut self, f: &Field, v: bool) {
        self.key(f);
        let _ = write!(self.args, "{v}");
    }
    fn record_f64(&mut self, f: &Field, v: f64) {
        self.key(f);
        if v.is_finite() {
            let _ = write!(self.args, "{v}");
        } else {
            self.args.push_str("null");
        }
    }
    fn record_str(&mut self, f: &Field, v: &str) {
        if f.name() == "topic" {
            *self.topic = Some(v.to_string());
        }
        self.key(f);
        self.args.push('"');
        esc_into(self.args, v);
        self.args.push('"');
    }
    fn record_debug(&mut self, f: &Field, v: &dyn std::fmt::Debug) {
        let s = format!("{v:?}");
        self.record_str(f, &s);
    }
}

/// The tracing layer that writes spans into the Chrome trace.
pub struct ChromeLayer;

impl<S> tracing_subscriber::Layer<S> for ChromeLayer
where
    S: tracing::Subscriber + for<'a> LookupSpan<'a>,
{
    fn on_new_span(&self, attrs: &Attributes<'_>, id: &Id, ctx: Context<'_, S>) {
        let Some(span) = ctx.span(id) else { return };
        let mut data = SpanData { args: String::new(), topic: None, start_ns: crate::ipc::now_ns(), entered: false };
        attrs.record(&mut ArgVisitor { args: &mut data.args, topic: &mut data.topic });
        span.extensions_mut().insert(data);
    }

    fn on_record(&self, id: &Id, values: &Record<'_>, ctx: Context<'_, S>) {
        let Some(span) = ctx.span(id) else { return };
        let mut ext = span.extensions_mut();
        if let Some(d) = ext.get_mut::<SpanData>() {
            let SpanData { args, topic, .. } = d;
            values.record(&mut ArgVisitor { args, topic });
        }
    }

    fn on_enter(&self, id: &Id, ctx: Context<'_, S>) {
        let Some(span) = ctx.span(id) else { return };
        let mut ext = span.extensions_mut();
        if let Some(d) = ext.get_mut::<SpanData>()
            && !d.entered
        {
            d.entered = true;
            d.start_ns = crate::ipc::now_ns();
        }
    }

    fn on_close(&self, id: Id, ctx: Context<'_, S>) {
        let Some(w) = CHROME.get() else { return };
        let Some(span) = ctx.span(&id) else { return };
        let end = crate::ipc::now_ns();
        let replay = span.scope().skip(1).any(|s| s.name() == "replay");
        let ext = span.extensions();
        let Some(d) = ext.get::<SpanData>() else { return };
        let tid = tid();
        let name = span.name();
        w.event(|l, pid| {
            l.push_str(r#"{"ph":"X","cat":""#);
            l.push_str(if replay { "replay" } else { "span" });
            l.push_str(r#"","name":""#);
            esc_into(l, name);
            if name == "handle"
                && let Some(t) = &d.topic
            {
                l.push(' ');
                esc_into(l, t);
            }
            let _ = write!(l, r#"","pid":{pid},"tid":{tid},"ts":"#);
            push_ts(l, d.start_ns);
            l.push_str(",\"dur\":");
            push_ts(l, end.saturating_sub(d.start_ns));
            l.push_str(",\"args\":{");
            l.push_str(&d.args);
            l.push_str("}}");
        });
    }
}

// ---------------------------------------------------------------------------------------------
// Reading and merging.

/// Parses a Chrome trace written by this module (one event per line; a torn last line and a
/// missing closing bracket are tolerated) or any JSON array / `{"traceEvents": […]}` file.
/// Anything else — bytes that are not UTF-8, a line before the last that is not an event — is
/// an error naming the file and where.
pub fn read_events(path: &Path) -> anyhow::Result<Vec<serde_json::Value>> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read the trace file {}", path.display()))?;
    let text = std::str::from_utf8(&bytes).map_err(|e| {
        anyhow::anyhow!("trace file {} is damaged: not UTF-8 at byte {} (of {})", path.display(), e.valid_up_to(), bytes.len())
    })?;
    parse_events(text).with_context(|| format!("trace file {} is damaged", path.display()))
}

pub fn parse_events(text: &str) -> anyhow::Result<Vec<serde_json::Value>> {
    if let Ok(v) = serde_json::from_str::<serde_json::Value>(text) {
        match v {
            serde_json::Value::Array(a) => return Ok(a),
            serde_json::Value::Object(mut o) => {
                if let Some(serde_json::Value::Array(a)) = o.remove("traceEvents") {
                    return Ok(a);
                }
            }
            _ => {}
        }
    }
    let mut out = Vec::new();
    let lines: Vec<&str> = text.lines().collect();
    let last = lines.iter().rposition(|l| !l.trim().is_empty());
    for (i, line) in lines.iter().enumerate() {
        let l = line.trim().trim_start_matches('[').trim_end_matches(']').trim().trim_end_matches(',').trim();
        if l.is_empty() || l.starts_with("{\"traceEvents\"") {
            continue;
        }
        match serde_json::from_str::<serde_json::Value>(l) {
            Ok(v) => out.push(v),
            // The last line of a file whose writer was killed mid-flush.
            Err(_) if Some(i) == last => {}
            Err(e) => anyhow::bail!("line {}: not a trace event ({e}): {:?}", i + 1, l.chars().take(60).collect::<String>()),
        }
    }
    Ok(out)
}

/// The per-process Chrome traces of a run directory (`trace/*.json`, `merged.json` excepted).
pub fn trace_files(run_dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(run_dir.join("trace"))
        .map(|rd| {
            rd.flatten()
                .map(|e| e.path())
                .filter(|p| p.extension().is_some_and(|x| x == "json") && p.file_name().is_some_and(|n| n != "merged.json"))
                .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

/// Writes `trace/merged.json`: every process's events in one `{"traceEvents": […]}` file
/// (pids are the processes' pids, named by their `process_name` metadata). Returns its path
/// and the number of events.
pub fn merge(run_dir: &Path) -> anyhow::Result<(PathBuf, usize)> {
    let out_path = run_dir.join("trace").join("merged.json");
    let tmp = run_dir.join("trace").join(".merged.json.tmp");
    let mut out = std::io::BufWriter::new(std::fs::File::create(&tmp)?);
    out.write_all(b"{\"displayTimeUnit\":\"ns\",\"traceEvents\":[\n")?;
    let mut n = 0usize;
    for f in trace_files(run_dir) {
        let text = std::fs::read_to_string(&f)?;
        for line in text.lines() {
            let l = line.trim().trim_start_matches('[').trim_end_matches(']').trim().trim_end_matches(',').trim();
            if l.is_empty() || serde_json::from_str::<serde::de::IgnoredAny>(l).is_err() {
                continue;
            }
            if n > 0 {
                out.write_all(b",\n")?;
            }
            out.write_all(l.as_bytes())?;
            n += 1;
        }
    }
    out.write_all(b"\n]}\n")?;
    out.flush()?;
    drop(out);
    std::fs::rename(&tmp, &out_path)?;
    Ok((out_path, n))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parse_tolerates_torn_files() {
        let text = "[\n{\"ph\":\"X\",\"name\":\"a\",\"ts\":1.5,\"dur\":2.000}\n,\n{\"ph\":\"i\",\"name\":\"b\",\"ts\":3}\n,\n{\"ph\":\"X\",\"na";
        let ev = parse_events(text).unwrap();
        assert_eq!(ev.len(), 2);
        let full = "[\n{\"ph\":\"X\",\"name\":\"a\",\"ts\":1.5,\"dur\":2.000}\n]\n";
        assert_eq!(parse_events(full).unwrap().len(), 1);
    }

    /// Injected: garbage in the middle of a trace, random non-UTF-8 bytes. Checked: errors that
    /// name the line, and the file and byte.
    #[test]
    fn damaged_trace_files_are_named() {
        let text = "[\n{\"ph\":\"X\",\"name\":\"a\",\"ts\":1.5,\"dur\":2.000}\n,\nGARBAGE\n,\n{\"ph\":\"i\",\"name\":\"b\",\"ts\":3}\n]";
        let e = parse_events(text).unwrap_err().to_string();
        assert!(e.contains("line 4") && e.contains("GARBAGE"), "{e}");
        let path = std::env::temp_dir().join(format!("prefhrl-trace-bad-{}.json", std::process::id()));
        std::fs::write(&path, [b'[', b'\n', 0xff, 0xfe, 0x00, 0x80]).unwrap();
        let e = format!("{:#}", read_events(&path).unwrap_err());
        assert!(e.contains(&path.display().to_string()) && e.contains("not UTF-8 at byte 2"), "{e}");
        let _ = std::fs::remove_file(&path);
    }

    #[test]
    fn timestamps_keep_ns() {
        let mut s = String::new();
        push_ts(&mut s, 1_712_345_678_901_234_567);
        assert_eq!(s, "1712345678901234.567");
    }
}
