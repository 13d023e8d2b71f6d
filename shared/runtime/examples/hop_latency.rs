//! One message hop between two processes through the runtime, against a raw iceoryx2
//! ping-pong of the same payload (Action, the message gating sends physics) with the same
//! waiting mode (event notification + WaitSet, no spinning).
//!
//! `cargo run --release -p prefhrl-runtime --example hop_latency [-- ROUND_TRIPS]`
//!
//! The parent sends a ping, the child (this binary, re-executed) answers with a pong; one hop is
//! half a round trip. The runtime path is what every pipeline process does per message: loan
//! in place + zero + header stamp + send + notify, WaitSet wake-up, drain, validate, de-duplicate.

use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use prefhrl_config::Config;
use prefhrl_protocol::{Action, Input, Message, ProcessId, Topic};
use prefhrl_runtime::ipc::{Event, Flow, Inbox, Ipc, Stamp, validator};
use std::time::{Duration, Instant};

const WARMUP: usize = 1000;
/// `Action::score` of the message that tells the runtime echo to stop.
const STOP_MARK: f64 = -12345.0;

fn fill(a: &mut Action, i: u64) {
    a.option = 0;
    a.context_len = 1;
    a.omega_len = 6;
    a.context[0] = 3.0;
    a.omega[0] = i as f64;
}

fn runtime_ping(n: usize, run_ping: u64, run_pong: u64, child: &mut std::process::Child) -> Vec<f64> {
    let config = Config::default();
    let ipc_ping = Ipc::open(run_ping, "bench-ping").unwrap();
    let ipc_pong = Ipc::open(run_pong, "bench-ping-rx").unwrap();
    let mut ping = ipc_ping.publisher::<Action>().unwrap();
    let mut inbox = Inbox::new(&ipc_pong, &[Topic::Action], validator(&config, run_pong)).unwrap();
    let mut seq = 0u64;
    let mut t0 = Instant::now();
    let mut samples = Vec::with_capacity(n);
    let mut got_first = false;
    let send = |ping: &mut prefhrl_runtime::Pub<Action>, seq: &mut u64, t0: &mut Instant| {
        *t0 = Instant::now();
        ping.publish(Stamp { sender: ProcessId::Gating, episode: 0, sequence: *seq }, |a| fill(a, *seq)).unwrap();
        *seq += 1;
    };
    send(&mut ping, &mut seq, &mut t0);
    inbox
        .serve(Duration::from_millis(20), |ev| match ev {
            Event::Input(Input::Action(a)) => {
                // Only the answer to the ping in flight counts (warm-up re-sends may answer late).
                if a.header.sequence + 1 != seq {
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
    ping.publish(Stamp { sender: ProcessId::Gating, episode: 0, sequence: seq }, |a| {
        fill(a, 0);
        a.score = STOP_MARK;
    })
    .unwrap();
    // Keep the ports until the echo has read the stop message and exited.
    child.wait().unwrap();
    samples.split_off(WARMUP)
}

fn runtime_echo(run_ping: u64, run_pong: u64) {
    let config = Config::default();
    let ipc_ping = Ipc::open(run_ping, "bench-echo-rx").unwrap();
    let ipc_pong = Ipc::open(run_pong, "bench-echo").unwrap();
    let mut inbox = Inbox::new(&ipc_ping, &[Topic::Action], validator(&config, run_ping)).unwrap();
    let mut pong = ipc_pong.publisher::<Action>().unwrap();
    let parent = std::os::unix::process::parent_id();
    inbox
        .serve(Duration::from_millis(100), |ev| match ev {
            Event::Input(Input::Action(a)) => {
                if a.score == STOP_MARK {
                    return Flow::Stop;
                }
                let s = a.header.sequence;
                pong.publish(Stamp { sender: ProcessId::Physics, episode: 0, sequence: s }, |b| fill(b, s)).unwrap();
                Flow::Continue
            }
            Event::Tick if !prefhrl_runtime::signals::pid_alive(parent) => Flow::Stop,
            _ => Flow::Continue,
        })
        .unwrap();
}

type Svc = ipc::Service;

struct Raw {
    _node: Node<Svc>,
    publisher: iceoryx2::port::publisher::Publisher<Svc, Action, ()>,
    notifier: iceoryx2::port::notifier::Notifier<Svc>,
    subscriber: iceoryx2::port::subscriber::Subscriber<Svc, Action, ()>,
    listener: iceoryx2::port::listener::Listener<Svc>,
}

fn raw_ports(tx: &str, rx: &str) -> Raw {
    let node = NodeBuilder::new().config(&prefhrl_runtime::ipc::iox_config()).signal_handling_mode(SignalHandlingMode::Disabled).create::<Svc>().unwrap();
    let open = |name: &str| {
        node.service_builder(&ServiceName::new(name).unwrap())
            .publish_subscribe::<Action>()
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

fn raw_send(r: &Raw, i: u64) {
    let mut s = r.publisher.loan_uninit().unwrap();
    fill(Action::zero_in_place(s.payload_mut()), i);
    unsafe { s.assume_init() }.send().unwrap();
    r.notifier.notify().unwrap();
}

/// Waits (WaitSet, no spinning) until one sample arrives; returns its omega[0].
fn raw_recv(r: &Raw, ws: &WaitSet<Svc>, timeout: Duration) -> Option<f64> {
    loop {
        if let Some(s) = r.subscriber.receive().unwrap() {
            return Some(s.payload().omega[0]);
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
                return Some(s.payload().omega[0]);
            }
            return None;
        }
    }
}

fn raw_ping(n: usize, tag: &str, child: &mut std::process::Child) -> Vec<f64> {
    let r = raw_ports(&format!("{tag}/ping"), &format!("{tag}/pong"));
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
    for i in 0..(n + WARMUP) {
        let t0 = Instant::now();
        raw_send(&r, i as u64 + 1);
        raw_recv(&r, &ws, Duration::from_secs(5)).expect("pong");
        if i >= WARMUP {
            samples.push(t0.elapsed().as_secs_f64() * 1e6);
        }
    }
    raw_send(&r, u64::MAX);
    let _ = r.publisher.update_connections();
    child.wait().unwrap();
    samples
}

fn raw_echo(tag: &str) {
    let r = raw_ports(&format!("{tag}/pong"), &format!("{tag}/ping"));
    let ws = WaitSetBuilder::new().signal_handling_mode(SignalHandlingMode::Disabled).create::<Svc>().unwrap();
    let _g = ws.attach_notification(&r.listener).unwrap();
    let parent = std::os::unix::process::parent_id();
    loop {
        match raw_recv(&r, &ws, Duration::from_millis(100)) {
            Some(x) if x == u64::MAX as f64 => return,
            Some(x) => raw_send(&r, x as u64),
            None if !prefhrl_runtime::signals::pid_alive(parent) => return,
            None => {}
        }
    }
}

fn stats(mut v: Vec<f64>) -> (f64, f64) {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    let q = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
    (q(0.5), q(0.99))
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if args.len() >= 3 && args[1] == "--echo-runtime" {
        let a: u64 = args[2].parse().unwrap();
        runtime_echo(a, a + 1);
        return;
    }
    if args.len() >= 3 && args[1] == "--echo-raw" {
        raw_echo(&args[2]);
        return;
    }
    let n: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(20_000);
    let me = std::env::current_exe().unwrap();
    let base = 0xbe4c_0000_0000_0000u64 | ((std::process::id() as u64) << 8);

    let mut child = std::process::Command::new(&me).arg("--echo-runtime").arg(base.to_string()).spawn().unwrap();
    let rt = runtime_ping(n, base, base + 1, &mut child);

    let tag = format!("prefhrl-bench-raw-{}", std::process::id());
    let mut child = std::process::Command::new(&me).arg("--echo-raw").arg(&tag).spawn().unwrap();
    let raw = raw_ping(n, &tag, &mut child);

    let (rt50, rt99) = stats(rt.iter().map(|x| x / 2.0).collect());
    let (raw50, raw99) = stats(raw.iter().map(|x| x / 2.0).collect());
    println!("payload: Action, {} bytes; {n} round trips each, one hop = half a round trip; WaitSet wake-ups (no spinning)", size_of::<Action>());
    println!("runtime  one hop: median {rt50:6.2} µs   p99 {rt99:6.2} µs");
    println!("raw iox2 one hop: median {raw50:6.2} µs   p99 {raw99:6.2} µs");
    println!("ratio runtime/raw: median {:.2}×   p99 {:.2}×", rt50 / raw50, rt99 / raw99);
}
