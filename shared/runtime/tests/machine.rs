//! run_machine against a small test machine, in one process (two iceoryx2 nodes).

use prefhrl_config::Config;
use prefhrl_protocol::*;
use prefhrl_runtime::ipc::{Event, Flow, Inbox, Ipc, Stamp, validator};
use prefhrl_runtime::{JournalWriter, ProcessContext, RunInfo, run_machine};
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// A test machine in the role of gating: one Action per Candidates, option 0, ω = episode.
struct EchoMachine;

impl StateMachine for EchoMachine {
    fn process(&self) -> ProcessId {
        ProcessId::Gating
    }
    fn subscriptions(&self) -> &'static [Topic] {
        &[Topic::Candidates]
    }
    fn handle<O: Outbox>(&mut self, input: Input<'_>, out: &mut O) {
        if let Input::Candidates(c) = input {
            let e = c.header.episode;
            out.publish::<Action>(e, |a| {
                a.option = 0;
                a.context_len = 1;
                a.omega_len = 6;
                a.omega[0] = e as f64;
            });
        }
    }
}

fn run_dir(name: &str, run_id: u64) -> (PathBuf, Config) {
    let dir = std::env::temp_dir().join(format!("prefhrl-rt-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let mut config = Config::default();
    config.supervisor.heartbeat_interval_ms = 20;
    std::fs::write(dir.join("config.toml"), config.to_toml()).unwrap();
    let info = RunInfo { run_id, supervisor_pid: std::process::id(), ..Default::default() };
    info.save(&dir).unwrap();
    (dir, config)
}

fn candidates(c: &mut Candidates) {
    c.forced_option = u32::MAX;
    c.n = 1;
    c.items[0].option = 0;
    c.items[0].context_len = 1;
    c.items[0].context[0] = 3.0;
}

fn collect_actions(inbox: &mut Inbox, want: usize, timeout: Duration) -> Vec<(u64, u64)> {
    let mut got = Vec::new();
    let end = Instant::now() + timeout;
    inbox
        .serve(Duration::from_millis(10), |ev| {
            if let Event::Input(Input::Action(a)) = ev {
                got.push((a.header.episode, a.header.sequence));
            }
            if got.len() >= want || Instant::now() > end { Flow::Stop } else { Flow::Continue }
        })
        .unwrap();
    got
}

#[test]
fn machine_handles_validates_dedupes_and_replays() {
    let run_id = 0x7e57_0000_0000_0000 | std::process::id() as u64;
    let (dir, config) = run_dir("m", run_id);
    // A journal as if gating had already handled episode 0 and published Action seq 0.
    {
        let mut w = JournalWriter::create(&dir.join("journal.bin"), run_id).unwrap();
        let mut c = Candidates::boxed_zeroed();
        candidates(&mut c);
        c.header = Header { run_id, episode: 0, sequence: 0, send_time_ns: 1, sender: ProcessId::Perception as u32, topic: Topic::Candidates as u32, mac: 0 };
        w.append_message(&*c, 2).unwrap();
        let mut a = Action::boxed_zeroed();
        a.header = Header { run_id, episode: 0, sequence: 0, send_time_ns: 3, sender: ProcessId::Gating as u32, topic: Topic::Action as u32, mac: 0 };
        w.append_message(&*a, 4).unwrap();
    }
    let ipc = Ipc::open(run_id, "test").unwrap();
    let mut inbox = Inbox::new(&ipc, &[Topic::Action, Topic::Heartbeat], validator(&config, run_id)).unwrap();
    let mut cands = ipc.publisher::<Candidates>().unwrap();
    let mut control = ipc.publisher::<RunControl>().unwrap();

    let ctx_dir = dir.clone();
    let worker = std::thread::spawn(move || {
        let ctx = ProcessContext::load(ProcessId::Gating, &prefhrl_runtime::RunArgs { run_dir: ctx_dir, token: None }).unwrap();
        run_machine(EchoMachine, &ctx)
    });
    // Wait for its first heartbeat (it is up: subscribers exist).
    let end = Instant::now() + Duration::from_secs(10);
    let mut up = false;
    inbox
        .serve(Duration::from_millis(10), |ev| {
            if let Event::Input(Input::Heartbeat(h)) = ev
                && h.header.sender == ProcessId::Gating as u32
            {
                up = true;
            }
            if up || Instant::now() > end { Flow::Stop } else { Flow::Continue }
        })
        .unwrap();
    assert!(up, "machine never sent a heartbeat");

    // Live: episode 1 (valid), a re-sent copy of it (same sequence), and an invalid one (NaN).
    let perception = |e, s| Stamp { sender: ProcessId::Perception, episode: e, sequence: s };
    cands.publish(perception(1, 1), candidates).unwrap();
    cands.publish(perception(1, 1), candidates).unwrap();
    cands.publish(perception(2, 2), |c| {
        candidates(c);
        c.items[0].context[0] = f64::NAN;
    })
    .unwrap();
    cands.publish(perception(3, 3), candidates).unwrap();

    let got = collect_actions(&mut inbox, 2, Duration::from_secs(10));
    // Episode 0's Action (seq 0) came from the replay and was suppressed; the duplicate and the
    // NaN message were dropped, so the live outputs are episodes 1 and 3 with sequences 1, 2.
    assert_eq!(got, vec![(1, 1), (3, 2)]);

    // The heartbeat reports the drop.
    let end = Instant::now() + Duration::from_secs(10);
    let mut dropped = 0;
    inbox
        .serve(Duration::from_millis(10), |ev| {
            if let Event::Input(Input::Heartbeat(h)) = ev
                && h.header.sender == ProcessId::Gating as u32
            {
                dropped = h.dropped;
            }
            if dropped > 0 || Instant::now() > end { Flow::Stop } else { Flow::Continue }
        })
        .unwrap();
    assert_eq!(dropped, 1);

    control
        .publish(Stamp { sender: ProcessId::Supervisor, episode: 0, sequence: 0 }, |r: &mut RunControl| {
            r.command = Command::Stop as u32;
        })
        .unwrap();
    worker.join().unwrap().unwrap();
    let _ = std::fs::remove_dir_all(&dir);
}
