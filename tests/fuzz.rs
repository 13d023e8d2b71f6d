//! Fuzzing a live run: more than 100 000 bad messages of every type are sent into a running ball run
//! from a process that is not one of the run's (it has the journal to copy from, not the run's
//! secret): random bytes, real messages with one bit flipped, cut short (their tail zeroed),
//! with a huge length field, with a future sequence number, forged RunControl Stops and
//! Heartbeats, plus exact replays of real messages. Checked: the run completes with exactly the
//! episodes of an undisturbed run of the same seed, no process restarted, every bad message
//! counted as dropped by every process that subscribes to its topic (the heartbeats' `dropped`)
//! and by the supervisor (its final count), and the replays changed nothing (de-duplicated).
//! The flood falls into a pause of the learner (`PREFHRL_TEST_FREEZE`, thawed by the test once
//! the other processes have counted everything), so the run stands still until then, on any
//! machine.

use prefhrl_protocol::*;
use prefhrl_runtime::Journal;
use prefhrl_runtime::ipc::Ipc;
use prefhrl_tests::*;
use std::collections::BTreeMap;
use std::path::Path;

/// Who subscribes to what in a ball run (the machines' `subscriptions()`, plus RunControl, which
/// the runtime adds for every process); the supervisor subscribes to every topic.
const SUBSCRIBERS: &[(&str, &[Topic])] = &[
    ("physics", &[Topic::RunControl, Topic::Action]),
    ("perception", &[Topic::RunControl, Topic::Scene]),
    ("gating", &[Topic::RunControl, Topic::Candidates, Topic::Outcome, Topic::RewardTable, Topic::PolicySet]),
    ("orm", &[Topic::RunControl, Topic::Outcome, Topic::Preference]),
    ("learner", &[Topic::RunControl, Topic::Dataset]),
    ("oracle", &[Topic::RunControl, Topic::GroundTruth, Topic::Query]),
];

type Rng = XorShift64;

/// How many bad messages of each topic the flood sends (the big types fewer). The paused
/// learner's topics (RunControl, Dataset) get no more than its buffers hold (2 048 and 8, with
/// their replays), so no sender waits on it while it sleeps.
fn count_of(topic: Topic) -> usize {
    match topic {
        Topic::Dataset => 6,
        Topic::RunControl => 1_600,
        Topic::Scene | Topic::PolicySet | Topic::RewardTable => 1_000,
        _ => 14_000,
    }
}

/// Exact replays of real messages sent after the bad ones of a topic.
fn replays_of(topic: Topic) -> usize {
    match topic {
        Topic::Heartbeat => 0,
        Topic::Dataset => 1,
        t => count_of(t) / 10,
    }
}

/// One bad message's bytes: a mutation of a real one (`real`, from the journal), or random.
fn bad_message(rng: &mut Rng, topic: Topic, run_id: u64, real: &[Vec<u8>], kind: usize) -> Option<Vec<u8>> {
    let size = topic.payload_size();
    let pick = |rng: &mut Rng| real.get(rng.below(real.len().max(1))).cloned();
    let mut b = match kind {
        // Random bytes, header and all.
        0 => (0..size).map(|_| rng.next() as u8).collect(),
        // A plausible header (this run, this topic, a real sender) and a random body.
        1 => {
            let mut b: Vec<u8> = (0..size).map(|_| rng.next() as u8).collect();
            let h = Header { run_id, episode: rng.below(50) as u64, sequence: rng.below(50) as u64, send_time_ns: 1, sender: rng.below(7) as u32, topic: topic as u32, mac: rng.next() };
            b[..size_of::<Header>()].copy_from_slice(header_bytes(&h));
            b
        }
        // A real message with one bit flipped anywhere in its used part (header included).
        2 => {
            let mut b = pick(rng)?;
            let used = b.iter().rposition(|&x| x != 0).map_or(size_of::<Header>(), |i| i + 1);
            let at = rng.below(used);
            b[at] ^= 1 << rng.below(8);
            b
        }
        // Cut short: a real message's tail zeroed from a random point inside its used part.
        3 => {
            let mut b = pick(rng)?;
            let used = b.iter().rposition(|&x| x != 0)? + 1;
            if used <= size_of::<Header>() + 1 {
                return None;
            }
            let from = size_of::<Header>() + rng.below(used - size_of::<Header>() - 1);
            b[from..].fill(0);
            b
        }
        // A huge length field: some u32 after the header set to 0xffff_ffff.
        4 => {
            let mut b = pick(rng)?;
            if b.len() < size_of::<Header>() + 8 {
                return None;
            }
            let words = (b.len() - size_of::<Header>()) / 4;
            let at = size_of::<Header>() + 4 * rng.below(words.min(8));
            b[at..at + 4].copy_from_slice(&u32::MAX.to_le_bytes());
            b
        }
        // A future sequence number.
        _ => {
            let mut b = pick(rng)?;
            let off = std::mem::offset_of!(Header, sequence);
            let seq = u64::from_le_bytes(b[off..off + 8].try_into().unwrap()) + 1_000_000 + rng.below(1000) as u64;
            b[off..off + 8].copy_from_slice(&seq.to_le_bytes());
            b
        }
    };
    if topic == Topic::RunControl && kind == 1 {
        // A forged Stop from "the supervisor".
        let rc = RunControl::boxed_zeroed();
        let mut f = as_bytes(&*rc).to_vec();
        let h = Header { run_id, episode: 0, sequence: 99, send_time_ns: 1, sender: ProcessId::Supervisor as u32, topic: topic as u32, mac: rng.next() };
        f[..size_of::<Header>()].copy_from_slice(header_bytes(&h));
        let cmd = std::mem::offset_of!(RunControl, command);
        f[cmd..cmd + 4].copy_from_slice(&(Command::Stop as u32).to_le_bytes());
        b = f;
    }
    if real.contains(&b) {
        return None; // a mutation that changed nothing
    }
    Some(b)
}

fn header_bytes(h: &Header) -> &[u8] {
    // SAFETY: Header is repr(C) plain data.
    unsafe { std::slice::from_raw_parts(h as *const Header as *const u8, size_of::<Header>()) }
}

/// The fuzzer's publisher of every topic.
struct Publishers(Vec<Box<dyn prefhrl_runtime::ipc::AnyPub>>);

impl Publishers {
    fn new(ipc: &Ipc) -> Publishers {
        Publishers(Topic::ALL.iter().map(|&t| ipc.publisher_dyn(t).expect("publisher")).collect())
    }

    fn update_connections(&self) {
        for p in &self.0 {
            p.update_connections();
        }
    }

    /// Publishes `msgs` (whole message bytes) on `topic`'s service.
    fn send(&mut self, topic: Topic, msgs: &[Vec<u8>]) {
        let p = self.0.iter_mut().find(|p| p.topic() == topic).expect("publisher");
        macro_rules! dispatch {
            ($($t:ident),*) => { match topic { $(Topic::$t => send_all::<$t>(p.as_any().downcast_mut().expect("type"), msgs),)* } };
        }
        prefhrl_protocol::for_each_topic!(dispatch)
    }
}

fn send_all<T: Message>(p: &mut prefhrl_runtime::ipc::Pub<T>, msgs: &[Vec<u8>]) {
    for m in msgs {
        p.publish_raw(|t: &mut T| {
            // SAFETY: every message type is repr(C) plain data of exactly this size.
            unsafe { std::ptr::copy_nonoverlapping(m.as_ptr(), t as *mut T as *mut u8, size_of::<T>()) }
        })
        .expect("publish");
    }
}

/// The real messages of each topic journaled so far (whole message bytes).
fn real_messages(run: &Path) -> BTreeMap<Topic, Vec<Vec<u8>>> {
    let mut m: BTreeMap<Topic, Vec<Vec<u8>>> = BTreeMap::new();
    for r in Journal::open(&run.join("journal.bin")).unwrap().records() {
        m.entry(r.topic).or_default().push(r.payload().to_vec());
    }
    m
}

fn dropped_so_far(run: &Path) -> BTreeMap<&'static str, u64> {
    read_journal(run).dropped
}

#[test]
fn a_flood_of_bad_messages_of_every_type_changes_nothing_and_is_counted() {
    let dir = temp_dir("fuzz");
    let cfg = small_config(&dir, 300, "");
    let calm = calm_episodes(&cfg, 4, &dir.join("calm"));
    let run = dir.join("run");
    // The learner's main thread pauses at episode 150 (the test hook) until the test thaws it,
    // once every other process has counted the whole flood: the run cannot end in between,
    // whatever the machine's speed. (The hang timeout, 20 s, bounds the pause.)
    let mut sup = spawn_supervisor(
        &["start", cfg.to_str().unwrap(), "--run-dir", run.to_str().unwrap(), "--seed", "4"],
        &[(prefhrl_runtime::machine::FREEZE_ENV, "learner:150:15000")],
        &dir,
        "run",
    );
    // The fuzzer's publishers exist before the run gets going (run.json names the run before
    // anything is spawned): a receiver connects to a new publisher on its next receive, and only
    // a connected receiver makes a sender wait when its buffer is full — one not yet connected
    // loses what is sent (a paused process never connects). The learner receives ~150 Datasets
    // before its pause: connected by then, like everyone. From then on nothing is lost.
    let mut info = None;
    wait_until("run.json", || {
        info = run_info(&run);
        info.is_some()
    });
    let info = info.unwrap();
    let mut rng = XorShift64(0x5eed_f022);
    let ipc = Ipc::open(info.run_id, "fuzzer").expect("node");
    let mut pubs = Publishers::new(&ipc);
    wait_until("the learner's pause", || {
        pubs.update_connections();
        run.join(".froze-learner").exists() || sup.try_wait().unwrap().is_some()
    });
    assert!(sup.try_wait().unwrap().is_none(), "the run ended before the learner paused");
    let mut bad: BTreeMap<Topic, usize> = BTreeMap::new();
    let expect = |bad: &BTreeMap<Topic, usize>, topics: &[Topic]| topics.iter().map(|t| bad.get(t).copied().unwrap_or(0) as u64).sum::<u64>();
    let real = real_messages(&run);

    let mut replays = 0usize;
    for &t in Topic::ALL.iter() {
        let empty = Vec::new();
        let originals = real.get(&t).unwrap_or(&empty);
        let mut batch = Vec::new();
        while batch.len() < count_of(t) {
            let kind = rng.below(6);
            if let Some(m) = bad_message(&mut rng, t, info.run_id, originals, kind) {
                batch.push(m);
            }
        }
        *bad.entry(t).or_default() += batch.len();
        // Exact replays of real messages (valid MACs): de-duplicated, not dropped.
        let mut replay = Vec::new();
        if !originals.is_empty() {
            for _ in 0..replays_of(t) {
                replay.push(originals[rng.below(originals.len())].clone());
            }
        }
        replays += replay.len();
        pubs.send(t, &batch);
        pubs.send(t, &replay);
    }
    let total: usize = bad.values().sum();
    assert!(total >= 100_000, "{total} bad messages");
    assert!(sup.try_wait().unwrap().is_none(), "the run ended before the flood did");
    let expect = |topics: &[Topic]| expect(&bad, topics);
    // Every process but the paused learner counts the flood while the run stands still; then
    // the learner is thawed and works through what waits in its buffers. Polled slowly: reading
    // the whole journal is not free.
    let end = std::time::Instant::now() + LIVENESS;
    loop {
        let d = dropped_so_far(&run);
        let others = SUBSCRIBERS.iter().filter(|(p, _)| *p != "learner").all(|(p, topics)| d.get(p).copied().unwrap_or(0) >= expect(topics));
        if others || sup.try_wait().unwrap().is_some() {
            break;
        }
        assert!(std::time::Instant::now() < end, "timed out waiting for the receivers to count the bad messages: {d:?}");
        std::thread::sleep(std::time::Duration::from_millis(250));
    }
    assert!(sup.try_wait().unwrap().is_none(), "the run ended during the learner's pause");
    std::fs::write(run.join(".thaw-learner"), b"").unwrap();
    drop(pubs);
    drop(ipc);
    let status = wait_exit(&mut sup, "supervisor");
    assert!(status.success(), "{}", logged_stderr(&dir, "run"));

    let after = run_info(&run).unwrap();
    assert!(after.processes.values().all(|p| p.restarts == 0), "a process restarted: {:?}", after.processes);
    let s = assert_complete_journal(&run, after.total_episodes);
    for (p, topics) in SUBSCRIBERS {
        assert_eq!(s.dropped.get(p).copied().unwrap_or(0), expect(topics), "{p}: dropped count (topics {topics:?})");
    }
    let log = std::fs::read_to_string(run.join("logs/supervisor.log")).unwrap();
    let line = log.lines().find(|l| l.contains("run ended")).expect("the supervisor's last line");
    assert!(line.contains(&format!("dropped={total}")), "the supervisor counts all {total} bad messages: {line}");
    let got = std::fs::read_to_string(run.join("episodes.csv")).unwrap();
    assert_same_episodes(&got, &calm, &format!("{total} bad messages and {replays} replays"));
    eprintln!("fuzz: {total} bad messages ({bad:?}), {replays} replays");
}
