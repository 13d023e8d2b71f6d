//! One message hop between two processes through the runtime, against a raw iceoryx2
//! ping-pong of the same payload with the same waiting mode (event notification + WaitSet, no
//! spinning), for three of the pipeline's messages: Action (gating → physics), RewardTable
//! (orm → gating) and Dataset (gating → learner).
//!
//! `cargo run --release -p prefhrl-runtime --example hop_latency [-- ROUND_TRIPS [action|reward_table|dataset]…]`
//!
//! `HOP_ROUNDS=R` (default 4): runtime and raw are measured in R alternating blocks and pooled.
//! `HOP_PIN=same` pins both processes to CPU 0, `HOP_PIN=split` the parent to CPU 0 and the echo
//! to CPU 1 (default: the scheduler places them). On a VM the two placements differ by an order
//! of magnitude (a wake-up on the other vCPU goes through the hypervisor), whichever path sends.
//! `HOP_GAP_US=G` leaves both sides idle for G µs before each ping, as the pipeline's processes
//! are between the messages of an episode.
//! Set `HOP_TRACE_DIR=DIR` to have the runtime side write its Chrome trace (as a pipeline
//! process does) into `DIR/trace/`: the ratio then includes the cost of tracing every message.
//!
//! The parent sends a ping, the child (this binary, re-executed) answers with a pong; one hop is
//! half a round trip. The runtime path is what every pipeline process does per message: loan
//! in place + zero + header stamp + send + notify, WaitSet wake-up, drain, validate, de-duplicate.

use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use prefhrl_config::Config;
use prefhrl_protocol::{Action, Dataset, Message, ProcessId, RewardTable};
use prefhrl_runtime::ipc::{Event, Flow, Inbox, Ipc, Stamp, validator};
use std::time::{Duration, Instant};

const WARMUP: usize = 1000;
/// The episode of the message that tells an echo to stop.
const STOP_EPISODE: u64 = 999;

/// A payload of the benchmark: a valid message whose body carries a counter.
trait Payload: Message {
    fn fill(&mut self, i: u64);
    fn mark(&self) -> u64;
}

impl Payload for Action {
    fn fill(&mut self, i: u64) {
        self.option = 0;
        self.context_len = 1;
        self.omega_len = 6;
        self.context[0] = 3.0;
        self.omega[0] = i as f64;
    }
    fn mark(&self) -> u64 {
        self.omega[0] as u64
    }
}

impl Payload for RewardTable {
    fn fill(&mut self, i: u64) {
        // A full table touches every entry, as the orm's does late in a run.
        self.n = 2000;
        for (k, m) in self.mean[..2000].iter_mut().enumerate() {
            *m = k as f64 * 1e-3;
        }
        self.mean[0] = i as f64;
    }
    fn mark(&self) -> u64 {
        self.mean[0] as u64
    }
}

impl Payload for Dataset {
    fn fill(&mut self, i: u64) {
        // Sent zeroed and filled in place: only the rows in use are written (here 100).
        self.context_len = 1;
        self.omega_len = 6;
        self.n = 100;
        for (k, r) in self.rows[..100].iter_mut().enumerate() {
            r.context[0] = k as f64;
            r.reward = 0.5;
        }
        self.rows[0].reward = i as f64;
    }
    fn mark(&self) -> u64 {
        self.rows[0].reward as u64
    }
}

fn runtime_ping<T: Payload>(n: usize, run_ping: u64, run_pong: u64, child: &mut std::process::Child) -> Vec<f64> {
    let config = Config::default();
    let ipc_ping = Ipc::open(run_ping, "bench-ping").unwrap();
    let ipc_pong = Ipc::open(run_pong, "bench-ping-rx").unwrap();
    let mut ping = ipc_ping.publisher::<T>().unwrap();
    let mut inbox = Inbox::new(&ipc_pong, &[T::TOPIC], validator(&config, run_pong)).unwrap();
    let mut seq = 0u64;
    let mut t0 = Instant::now();
    let mut samples = Vec::with_capacity(n);
    let mut got_first = false;
    let gap = idle_gap();
    let send = |ping: &mut prefhrl_runtime::Pub<T>, seq: &mut u64, t0: &mut Instant| {
        if !gap.is_zero() {
            std::thread::sleep(gap);
        }
        *t0 = Instant::now();
        let i = *seq;
        ping.publish(Stamp { sender: ProcessId::Gating, episode: 0, sequence: i }, |a: &mut T| a.fill(i)).unwrap();
        *seq += 1;
    };
    send(&mut ping, &mut seq, &mut t0);
    inbox
        .serve(Duration::from_millis(20), |ev| match ev {
            Event::Input(input) if input.topic() == T::TOPIC => {
                // Only the answer to the ping in flight counts (warm-up re-sends may answer late).
                if input.header().sequence + 1 != seq {
                    return Flow::Continue;
                }
                let dt = t0.elapsed().as_secs_f64() * 1e6;
                if got_first {
                    samples.push(dt);
                }
                got_first = true;
                if samples.len() >= n + WARMUP {
                    return Flow::Stop;
                }
                send(&mut ping, &mut seq, &mut t0);
                Flow::Continue
            }
            Event::Tick if !got_first => {
                // The echo may not have been subscribed yet: ping again.
                send(&mut ping, &mut seq, &mut t0);
                Flow::Continue
            }
            _ => Flow::Continue,
        })
        .unwrap();
    // Tell the echo to stop.
    ping.publish(Stamp { sender: ProcessId::Gating, episode: STOP_EPISODE, sequence: seq }, |a: &mut T| a.fill(0)).unwrap();
    // Keep the ports until the echo has read the stop message and exited.
    child.wait().unwrap();
    samples.split_off(WARMUP)
}

fn runtime_echo<T: Payload>(run_ping: u64, run_pong: u64) {
    let config = Config::default();
    let ipc_ping = Ipc::open(run_ping, "bench-echo-rx").unwrap();
    let ipc_pong = Ipc::open(run_pong, "bench-echo").unwrap();
    let mut inbox = Inbox::new(&ipc_ping, &[T::TOPIC], validator(&config, run_ping)).unwrap();
    let mut pong = ipc_pong.publisher::<T>().unwrap();
    let parent = std::os::unix::process::parent_id();
    inbox
        .serve(Duration::from_millis(100), |ev| match ev {
            Event::Input(input) if input.topic() == T::TOPIC => {
                if input.header().episode == STOP_EPISODE {
                    return Flow::Stop;
                }
                let s = input.header().sequence;
                pong.publish(Stamp { sender: ProcessId::Physics, episode: 0, sequence: s }, |b: &mut T| b.fill(s)).unwrap();
                Flow::Continue
            }
            Event::Tick if !prefhrl_runtime::signals::pid_alive(parent) => Flow::Stop,
            _ => Flow::Continue,
        })
        .unwrap();
}

type Svc = ipc::Service;

struct Raw<T: Payload> {
    _node: Node<Svc>,
    publisher: iceoryx2::port::publisher::Publisher<Svc, T, ()>,
    notifier: iceoryx2::port::notifier::Notifier<Svc>,
    subscriber: iceoryx2::port::subscriber::Subscriber<Svc, T, ()>,
    listener: iceoryx2::port::listener::Listener<Svc>,
}

fn raw_ports<T: Payload>(tx: &str, rx: &str) -> Raw<T> {
    let node = NodeBuilder::new().config(&prefhrl_runtime::ipc::iox_config()).signal_handling_mode(SignalHandlingMode::Disabled).create::<Svc>().unwrap();
    let open = |name: &str| {
        node.service_builder(&ServiceName::new(name).unwrap())
            .publish_subscribe::<T>()
            .enable_safe_overflow(false)
            .subscriber_max_buffer_size(8)
            .open_or_create()
            .unwrap()
    };
    let ev = |name: &str| node.service_builder(&ServiceName::new(&format!("{name}/ev")).unwrap()).event().open_or_create().unwrap();
    let publisher = open(tx).publisher_builder().backpressure_strategy(BackpressureStrategy::RetryUntilDelivered).create().unwrap();
    let notifier = ev(tx).notifier_builder().create().unwrap();
    let subscriber = open(rx).subscriber_builder().create().unwrap();
    let listener = ev(rx).listener_builder().create().unwrap();
    Raw { _node: node, publisher, notifier, subscriber, listener }
}

fn raw_send<T: Payload>(r: &Raw<T>, i: u64) {
    let mut s = r.publisher.loan_uninit().unwrap();
    T::zero_in_place(s.payload_mut()).fill(i);
    unsafe { s.assume_init() }.send().unwrap();
    r.notifier.notify().unwrap();
}

/// Waits (WaitSet, no spinning) until one sample arrives; returns its mark.
fn raw_recv<T: Payload>(r: &Raw<T>, ws: &WaitSet<Svc>, timeout: Duration) -> Option<u64> {
    loop {
        if let Some(s) = r.subscriber.receive().unwrap() {
            return Some(s.payload().mark());
        }
        let mut fired = false;
        ws.wait_and_process_once_with_timeout(
            |_| {
                fired = true;
                CallbackProgression::Continue
            },
            timeout,
        )
        .unwrap();
        let _ = r.listener.try_wait(|_| {});
        if !fired {
            if let Some(s) = r.subscriber.receive().unwrap() {
                return Some(s.payload().mark());
            }
            return None;
        }
    }
}

fn raw_ping<T: Payload>(n: usize, tag: &str, child: &mut std::process::Child) -> Vec<f64> {
    let r = raw_ports::<T>(&format!("{tag}/ping"), &format!("{tag}/pong"));
    let ws = WaitSetBuilder::new().signal_handling_mode(SignalHandlingMode::Disabled).create::<Svc>().unwrap();
    let _g = ws.attach_notification(&r.listener).unwrap();
    // Handshake: ping until the first pong.
    loop {
        raw_send(&r, 0);
        if raw_recv(&r, &ws, Duration::from_millis(20)).is_some() {
            break;
        }
    }
    while raw_recv(&r, &ws, Duration::from_millis(50)).is_some() {}
    let mut samples = Vec::with_capacity(n);
    let gap = idle_gap();
    for i in 0..(n + WARMUP) {
        if !gap.is_zero() {
            std::thread::sleep(gap);
        }
        let t0 = Instant::now();
        raw_send(&r, i as u64 + 1);
        raw_recv(&r, &ws, Duration::from_secs(5)).expect("pong");
        if i >= WARMUP {
            samples.push(t0.elapsed().as_secs_f64() * 1e6);
        }
    }
    raw_send(&r, STOP_MARK_RAW);
    let _ = r.publisher.update_connections();
    child.wait().unwrap();
    samples
}

fn raw_echo<T: Payload>(tag: &str) {
    let r = raw_ports::<T>(&format!("{tag}/pong"), &format!("{tag}/ping"));
    let ws = WaitSetBuilder::new().signal_handling_mode(SignalHandlingMode::Disabled).create::<Svc>().unwrap();
    let _g = ws.attach_notification(&r.listener).unwrap();
    let parent = std::os::unix::process::parent_id();
    loop {
        match raw_recv(&r, &ws, Duration::from_millis(100)) {
            Some(x) if x == STOP_MARK_RAW => return,
            Some(x) => raw_send(&r, x),
            None if !prefhrl_runtime::signals::pid_alive(parent) => return,
            None => {}
        }
    }
}

/// The mark (a counter stored as f64) that stops the raw echo.
const STOP_MARK_RAW: u64 = 1 << 40;

fn stats(mut v: Vec<f64>) -> (f64, f64) {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    let q = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
    (q(0.5), q(0.99))
}

fn echo_main<T: Payload>(mode: &str, arg: &str) {
    if mode == "--echo-runtime" {
        let a: u64 = arg.parse().unwrap();
        runtime_echo::<T>(a, a + 1);
    } else {
        raw_echo::<T>(arg);
    }
}

/// Runtime and raw ping-pong of `T`; prints one line and returns (median ratio, p99 ratio).
///
/// The two are measured in `rounds` alternating blocks of `n / rounds` round trips each
/// (runtime first in even rounds, raw first in odd ones) and pooled, so a change of the
/// machine's load during the benchmark hits both alike (on the shared 2-core machine one block
/// each gave p99 ratios from 1.1× to 11× for the same code).
fn measure<T: Payload>(n: usize, k: u64, rounds: usize) -> (f64, f64) {
    let me = std::env::current_exe().unwrap();
    let name = T::TOPIC.name();
    let per = n.div_ceil(rounds.max(1));
    let (mut rt, mut raw) = (Vec::with_capacity(n), Vec::with_capacity(n));
    for round in 0..rounds.max(1) as u64 {
        let run_runtime = |rt: &mut Vec<f64>| {
            let base = 0xbe4c_0000_0000_0000u64 | ((std::process::id() as u64) << 16) | (k << 12) | (round << 4);
            let mut child = std::process::Command::new(&me).arg("--echo-runtime").arg(base.to_string()).arg(name).spawn().unwrap();
            rt.extend(runtime_ping::<T>(per, base, base + 1, &mut child));
        };
        let run_raw = |raw: &mut Vec<f64>| {
            let tag = format!("prefhrl-bench-raw-{}-{name}-{round}", std::process::id());
            let mut child = std::process::Command::new(&me).arg("--echo-raw").arg(&tag).arg(name).spawn().unwrap();
            raw.extend(raw_ping::<T>(per, &tag, &mut child));
        };
        if round % 2 == 0 {
            run_runtime(&mut rt);
            run_raw(&mut raw);
        } else {
            run_raw(&mut raw);
            run_runtime(&mut rt);
        }
    }

    let (rt50, rt99) = stats(rt.iter().map(|x| x / 2.0).collect());
    let (raw50, raw99) = stats(raw.iter().map(|x| x / 2.0).collect());
    println!(
        "{name:<13} {:>7} B  runtime median {rt50:6.2} µs p99 {rt99:6.2} µs | raw iox2 median {raw50:6.2} µs p99 {raw99:6.2} µs | ratio median {:.2}×  p99 {:.2}×",
        size_of::<T>(),
        rt50 / raw50,
        rt99 / raw99
    );
    (rt50 / raw50, rt99 / raw99)
}

/// `HOP_GAP_US`: how long both sides sit idle before each ping (not timed). The pipeline's
/// processes wait milliseconds between messages, not microseconds as in a back-to-back
/// ping-pong; a wake-up after a long sleep costs more on a VM (the idle vCPU is descheduled).
fn idle_gap() -> Duration {
    Duration::from_micros(std::env::var("HOP_GAP_US").ok().and_then(|s| s.parse().ok()).unwrap_or(0))
}

/// Pins the calling process to `cpu` (all its threads created afterwards inherit it).
fn pin_to(cpu: usize) {
    // SAFETY: a zeroed cpu_set_t is a valid empty set; CPU_SET writes inside it.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(cpu, &mut set);
        if libc::sched_setaffinity(0, size_of::<libc::cpu_set_t>(), &set) != 0 {
            eprintln!("HOP_PIN: cannot pin to CPU {cpu}: {}", std::io::Error::last_os_error());
            std::process::exit(2);
        }
    }
}

/// Applies `HOP_PIN` to this process (`echo`: the re-executed child).
fn apply_pinning(echo: bool) -> &'static str {
    match std::env::var("HOP_PIN").as_deref() {
        Ok("same") => {
            pin_to(0);
            "both processes on CPU 0"
        }
        Ok("split") => {
            pin_to(if echo { 1 } else { 0 });
            "ping on CPU 0, echo on CPU 1"
        }
        Ok("") | Err(_) => "placed by the scheduler",
        Ok(other) => {
            eprintln!("HOP_PIN={other}: expected `same` or `split`");
            std::process::exit(2);
        }
    }
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if args.len() >= 3 && (args[1] == "--echo-runtime" || args[1] == "--echo-raw") {
        apply_pinning(true);
        match args.get(3).map(String::as_str).unwrap_or("action") {
            "reward_table" => echo_main::<RewardTable>(&args[1], &args[2]),
            "dataset" => echo_main::<Dataset>(&args[1], &args[2]),
            _ => echo_main::<Action>(&args[1], &args[2]),
        }
        return;
    }
    let n: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(20_000);
    let mut which: Vec<&str> = args.iter().skip(2).map(String::as_str).collect();
    if which.is_empty() {
        which = vec!["action", "reward_table", "dataset"];
    }
    if let Ok(dir) = std::env::var("HOP_TRACE_DIR") {
        prefhrl_runtime::trace::init("hop_latency", Some(std::path::Path::new(&dir)));
    }
    let rounds: usize = std::env::var("HOP_ROUNDS").ok().and_then(|s| s.parse().ok()).filter(|&r| r >= 1).unwrap_or(4);
    let placement = apply_pinning(false);
    let gap = match idle_gap().as_micros() {
        0 => String::new(),
        us => format!(", {us} µs idle before each ping"),
    };
    println!("one hop = half a round trip between two processes ({placement}{gap}); {n} round trips each, in {rounds} alternating blocks; WaitSet wake-ups (no spinning)");
    for (k, w) in which.iter().enumerate() {
        let _ = match *w {
            "action" => measure::<Action>(n, k as u64, rounds),
            "reward_table" => measure::<RewardTable>(n, k as u64, rounds),
            "dataset" => measure::<Dataset>(n, k as u64, rounds),
            other => {
                eprintln!("unknown payload {other} (action, reward_table, dataset)");
                std::process::exit(2);
            }
        };
    }
    prefhrl_runtime::trace::finish();
}
