//! `supervisor inspect RUN_DIR`: performance of a run from its Chrome traces
//! (`trace/<process>.json`, see `prefhrl_runtime::trace`) and its journal.
//!
//! * **stages**: per process and span name (`rollout`, `select_action`, `handle <topic>`, …):
//!   count, p50, p95, max in ms. Spans of a replay (a restarted process rebuilding its state)
//!   are left out.
//! * **per-scene matching**: the perception's `candidates` span (one Scene's matching) per
//!   block of 50 episodes (1–50, 51–100, …): count and p50 in ms, and the p50 of each block
//!   over that of episodes 1–50 (does the cost grow with the contact-part database?).
//! * **hops**: send → receive per message type and (sender → receiver), in µs: from the
//!   processes' `recv` events (`hop_ns`), and, for the recorder (the supervisor), from the
//!   journal's receive times against the headers' send times.
//! * **critical path** of the median episode: Scene → Candidates → Action → Outcome →
//!   (Query → Preference) → RewardTable → Dataset → PolicySet, the time in each process (from
//!   receiving one message to sending the next) and on each hop. The gating acts on e once it
//!   has Candidates(e) and the PolicySet of e − F (F = `run.episodes_in_flight`, from the run's
//!   config.toml); when that PolicySet came last, the path starts at its receipt instead of at
//!   the Scene (scenes go out ahead of time and wait: that wait is not on the path).
//! * **physics idle**: for every Action(e) physics receives, the time since physics was ready
//!   for it (the latest of its Outcome(e−1) and Scene(e) sends and the end of its handling of
//!   Action(e−1)), summed over the active wall time
//!   of the run (first Scene sent → last PolicySet sent), and over the robot's own span (first
//!   Scene → last Outcome sent: the wait for the last models after the last rollout is not the
//!   robot waiting), with the idle time per action and the rollouts per second of that span;
//!   and what the robot waited for: each action's idle interval [ready, Action(e) received]
//!   split at Candidates(e) sent (before it: the perception; with episodes in flight the
//!   candidates are often out before the robot is ready, and this part is 0) and at Action(e)
//!   sent (between: the gating, waiting for the models' RewardTable and PolicySet and
//!   selecting; after: the Action's hop); of the gating's part, the time until the answer
//!   that released the models (the orm sent the RewardTable of e − F while handling a
//!   Preference) reached the orm is the oracle's: a person thinking, in attach mode.

use prefhrl_protocol::{ProcessId, Topic};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

/// A closed span.
#[derive(Debug, Clone, PartialEq)]
pub struct Span {
    pub process: String,
    pub name: String,
    pub episode: Option<u64>,
    pub start_ns: u64,
    pub dur_ns: u64,
}

/// A message sent (`recv_ns` None) or received, as a process recorded it.
#[derive(Debug, Clone, PartialEq)]
pub struct Msg {
    /// The process that recorded the event (the sender for a send, the receiver for a receive).
    pub process: String,
    pub topic: String,
    pub sender: String,
    pub episode: u64,
    pub sequence: u64,
    pub send_ns: u64,
    pub recv_ns: Option<u64>,
}

/// Everything inspect reads from a run.
#[derive(Debug, Clone, Default)]
pub struct RunTrace {
    pub spans: Vec<Span>,
    pub msgs: Vec<Msg>,
    /// (topic, sender, hop ns) of every journal record (the recorder's hops).
    pub journal_hops: Vec<(String, String, i64)>,
    /// The run's `run.episodes_in_flight` F (1 when unknown): the gating acts on e once it has
    /// the PolicySet of e − F.
    pub episodes_in_flight: u64,
    /// The journal's damage, when `--salvage` let inspect use its intact prefix.
    pub journal_damage: Option<String>,
}

/// Episodes per block of [`RunTrace::scene_matching_blocks`].
pub const MATCHING_BLOCK: u64 = 50;

/// count, p50, p95, max of a sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stats {
    pub count: usize,
    pub p50: f64,
    pub p95: f64,
    pub max: f64,
}

impl Stats {
    pub fn of(mut v: Vec<f64>) -> Stats {
        if v.is_empty() {
            return Stats { count: 0, p50: f64::NAN, p95: f64::NAN, max: f64::NAN };
        }
        v.sort_by(|a, b| a.total_cmp(b));
        let q = |p: f64| v[((p * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1];
        Stats { count: v.len(), p50: q(0.5), p95: q(0.95), max: v[v.len() - 1] }
    }
}

fn pname(sender: u64) -> String {
    ProcessId::from_u32(sender as u32).map(|p| p.name().to_string()).unwrap_or_else(|| format!("#{sender}"))
}

fn ts_ns(v: &serde_json::Value) -> u64 {
    // ts/dur are µs with ns decimals; as f64 they keep ~0.25 µs at today's epoch, enough for
    // spans (messages carry exact ns in their arguments).
    v.as_f64().map(|x| (x * 1000.0).round().max(0.0) as u64).unwrap_or(0)
}

impl RunTrace {
    /// Adds the events of one process's Chrome trace.
    pub fn add_chrome_events(&mut self, fallback_process: &str, events: &[serde_json::Value]) {
        let mut process = fallback_process.to_string();
        for e in events {
            if e["ph"] == "M" && e["name"] == "process_name" {
                if let Some(n) = e["args"]["name"].as_str() {
                    process = n.to_string();
                }
            }
        }
        for e in events {
            let ph = e["ph"].as_str().unwrap_or("");
            let name = e["name"].as_str().unwrap_or("");
            let a = &e["args"];
            match ph {
                "X" if e["cat"] == "span" => self.spans.push(Span {
                    process: process.clone(),
                    name: name.to_string(),
                    episode: a["episode"].as_u64(),
                    start_ns: ts_ns(&e["ts"]),
                    dur_ns: ts_ns(&e["dur"]),
                }),
                "i" if e["cat"] == "msg" => {
                    let (Some(topic), Some(send)) = (a["topic"].as_str(), a["send_time_ns"].as_u64()) else { continue };
                    self.msgs.push(Msg {
                        process: process.clone(),
                        topic: topic.to_string(),
                        sender: pname(a["sender"].as_u64().unwrap_or(u64::MAX)),
                        episode: a["episode"].as_u64().unwrap_or(0),
                        sequence: a["sequence"].as_u64().unwrap_or(0),
                        send_ns: send,
                        recv_ns: if name.starts_with("recv ") { a["recv_time_ns"].as_u64() } else { None },
                    });
                }
                _ => {}
            }
        }
    }

    /// Reads a run directory: `trace/*.json` and `journal.bin`.
    pub fn load(run_dir: &Path, salvage: bool) -> anyhow::Result<RunTrace> {
        let mut t = RunTrace { episodes_in_flight: 1, ..RunTrace::default() };
        let config = run_dir.join("config.toml");
        if config.exists() {
            let c = prefhrl_config::Config::load(&config).map_err(|e| anyhow::anyhow!("{e}"))?;
            t.episodes_in_flight = u64::from(c.run.episodes_in_flight.max(1));
        }
        let files = prefhrl_runtime::trace::trace_files(run_dir);
        if files.is_empty() {
            anyhow::bail!("{} holds no Chrome traces (trace/*.json)", run_dir.display());
        }
        for f in files {
            let stem = f.file_stem().map(|s| s.to_string_lossy().to_string()).unwrap_or_default();
            let events = prefhrl_runtime::trace::read_events(&f)?;
            t.add_chrome_events(stem.split('-').next().unwrap_or(&stem), &events);
        }
        let jpath = run_dir.join("journal.bin");
        if jpath.exists() {
            let j = prefhrl_runtime::Journal::open(&jpath)?;
            if let Some(d) = j.damage() {
                if !salvage {
                    anyhow::bail!("{d}
`supervisor inspect --salvage` uses the intact prefix");
                }
                t.journal_damage = Some(d.to_string());
            }
            for r in j.records() {
                if r.topic == Topic::Heartbeat || r.sender == ProcessId::Supervisor as u32 {
                    continue;
                }
                if let Some(input) = r.input() {
                    let send = input.header().send_time_ns;
                    if send > 0 {
                        t.journal_hops.push((r.topic.name().to_string(), pname(r.sender as u64), r.receive_time_ns as i64 - send as i64));
                    }
                }
            }
        }
        Ok(t)
    }

    /// Per (process, span name): durations in ms.
    pub fn stage_stats(&self) -> BTreeMap<(String, String), Stats> {
        let mut m: BTreeMap<(String, String), Vec<f64>> = BTreeMap::new();
        for s in &self.spans {
            m.entry((s.process.clone(), s.name.clone())).or_default().push(s.dur_ns as f64 / 1e6);
        }
        m.into_iter().map(|(k, v)| (k, Stats::of(v))).collect()
    }

    /// The perception's `candidates` spans (ms) per block of [`MATCHING_BLOCK`] episodes
    /// b·50 + 1 … (b + 1)·50 (episode 0 is in no block): (first episode, last episode, stats),
    /// blocks without a span left out.
    pub fn scene_matching_blocks(&self) -> Vec<(u64, u64, Stats)> {
        let mut m: BTreeMap<u64, Vec<f64>> = BTreeMap::new();
        for s in self.spans.iter().filter(|s| s.process == "perception" && s.name == "candidates") {
            if let Some(e) = s.episode.filter(|&e| e >= 1) {
                m.entry((e - 1) / MATCHING_BLOCK).or_default().push(s.dur_ns as f64 / 1e6);
            }
        }
        m.into_iter().map(|(b, v)| (b * MATCHING_BLOCK + 1, (b + 1) * MATCHING_BLOCK, Stats::of(v))).collect()
    }

    /// Per process: its `handle <topic>` spans as sorted, disjoint [start, end) intervals (a
    /// process handles one message at a time; all its work is inside them).
    pub fn busy_intervals(&self) -> BTreeMap<String, Vec<(u64, u64)>> {
        let mut m: BTreeMap<String, Vec<(u64, u64)>> = BTreeMap::new();
        for s in self.spans.iter().filter(|s| s.name.starts_with("handle ")) {
            m.entry(s.process.clone()).or_default().push((s.start_ns, s.start_ns + s.dur_ns));
        }
        for v in m.values_mut() {
            v.sort_unstable();
        }
        m
    }

    /// How much of [send, recv] the receiver spent handling other messages (from its
    /// [`busy_intervals`](Self::busy_intervals)): the part of a hop that is queueing behind
    /// the receiver's work, not transport.
    pub fn receiver_busy_ns(busy: &[(u64, u64)], send: u64, recv: u64) -> u64 {
        // The first interval that may overlap: the last one starting at or before `send`.
        let first = busy.partition_point(|&(start, _)| start <= send).saturating_sub(1);
        busy[first..]
            .iter()
            .take_while(|&&(start, _)| start < recv)
            .map(|&(start, end)| end.min(recv).saturating_sub(start.max(send)))
            .sum()
    }

    /// Per (topic, "sender → receiver"): the transport part of each hop in µs, i.e. send →
    /// receive minus the time the receiver was busy handling other messages in between (the
    /// processes' receives only; the recorder has no spans).
    pub fn transport_stats(&self) -> BTreeMap<(String, String), Stats> {
        let busy = self.busy_intervals();
        let mut m: BTreeMap<(String, String), Vec<f64>> = BTreeMap::new();
        for x in &self.msgs {
            if let Some(r) = x.recv_ns
                && x.process != "supervisor"
            {
                let queued = busy.get(&x.process).map_or(0, |b| Self::receiver_busy_ns(b, x.send_ns, r));
                let hop = (r as i64 - x.send_ns as i64 - queued as i64) as f64 / 1e3;
                m.entry((x.topic.clone(), format!("{} → {}", x.sender, x.process))).or_default().push(hop);
            }
        }
        m.into_iter().map(|(k, v)| (k, Stats::of(v))).collect()
    }

    /// Per (topic, "sender → receiver"): hop latencies in µs. The recorder's hops come from the
    /// journal (receiver "recorder"), the others from the processes' receive events.
    pub fn hop_stats(&self) -> BTreeMap<(String, String), Stats> {
        let mut m: BTreeMap<(String, String), Vec<f64>> = BTreeMap::new();
        for x in &self.msgs {
            if let Some(r) = x.recv_ns
                && x.process != "supervisor"
            {
                m.entry((x.topic.clone(), format!("{} → {}", x.sender, x.process))).or_default().push((r as i64 - x.send_ns as i64) as f64 / 1e3);
            }
        }
        for (topic, sender, hop) in &self.journal_hops {
            m.entry((topic.clone(), format!("{sender} → recorder"))).or_default().push(*hop as f64 / 1e3);
        }
        m.into_iter().map(|(k, v)| (k, Stats::of(v))).collect()
    }

    fn first_recv(&self, topic: &str, episode: u64, at: &str) -> Option<(u64, u64)> {
        self.msgs
            .iter()
            .filter(|m| m.topic == topic && m.episode == episode && m.process == at)
            .filter_map(|m| m.recv_ns.map(|r| (m.send_ns, r)))
            .min_by_key(|&(_, r)| r)
    }

    /// The critical path of every episode that has the whole chain.
    pub fn critical_paths(&self) -> Vec<CriticalPath> {
        let mut episodes: Vec<u64> = self.msgs.iter().filter(|m| m.topic == "scene" && m.recv_ns.is_none()).map(|m| m.episode).collect();
        episodes.sort_unstable();
        episodes.dedup();
        let busy = self.busy_intervals();
        episodes.into_iter().filter_map(|e| self.critical_path_with(e, &busy)).collect()
    }

    /// The chain of episode `e` (None if a mandatory link is missing). The optional links
    /// (Query → Preference) are on the path only if both are there and the Preference arrived
    /// before the next message (the RewardTable) was sent.
    pub fn critical_path(&self, e: u64) -> Option<CriticalPath> {
        self.critical_path_with(e, &self.busy_intervals())
    }

    /// [`critical_path`](Self::critical_path) with the processes' busy intervals computed once
    /// by the caller.
    fn critical_path_with(&self, e: u64, busy: &BTreeMap<String, Vec<(u64, u64)>>) -> Option<CriticalPath> {
        // (topic, receiver, send, receive)
        let mut links: Vec<(&str, &str, u64, u64)> = Vec::new();
        let mut group: Vec<(&str, &str, u64, u64)> = Vec::new();
        let mut group_complete = true;
        for &(topic, receiver, optional) in CHAIN {
            let got = self.first_recv(topic, e, receiver).map(|(s, r)| (topic, receiver, s, r));
            if optional {
                match got {
                    Some(l) => group.push(l),
                    None => group_complete = false,
                }
                continue;
            }
            let l = got?;
            if !group.is_empty() || !group_complete {
                let on_path = group_complete && group.last().is_some_and(|g| g.3 <= l.2) && group.first().is_some_and(|g| links.last().is_none_or(|p| g.2 >= p.3));
                if on_path {
                    links.append(&mut group);
                }
                group.clear();
                group_complete = true;
            }
            links.push(l);
        }
        // The gating acts on e once it has Candidates(e) and the PolicySet of e − F (at F = 1,
        // Algorithm 1: the previous episode's policy update). When that PolicySet came later
        // than the Candidates (the physics sends its Scenes ahead, so this is the rule once the
        // run is going), the episode's path starts there, at the end of episode e − F's path:
        // the Scene and the Candidates were out early and waited, they are not on the path.
        let mut start_link = None;
        if let Some(k) = e.checked_sub(self.episodes_in_flight.max(1))
            && let Some((_, policy_recv)) = self.first_recv("policy_set", k, "gating")
            && let [_, candidates, action, ..] = links.as_slice()
            && candidates.3 < policy_recv
            && policy_recv <= action.2
        {
            links.drain(..2);
            start_link = Some((k, policy_recv));
        }
        let mut steps = Vec::new();
        let mut prev: Option<(u64, &str)> = start_link.map(|(_, r)| (r, "gating"));
        for &(topic, receiver, send, recv) in &links {
            if let Some((prev_recv, prev_proc)) = prev {
                let busy_ns = busy.get(prev_proc).map_or(0, |b| Self::receiver_busy_ns(b, prev_recv, send));
                steps.push(PathStep::Process { process: prev_proc.to_string(), ns: send.saturating_sub(prev_recv), busy_ns });
            }
            let queued_ns = busy.get(receiver).map_or(0, |b| Self::receiver_busy_ns(b, send, recv));
            steps.push(PathStep::Hop { topic: topic.to_string(), ns: recv.saturating_sub(send), queued_ns });
            prev = Some((recv, receiver));
        }
        let (start, starts_at) = match start_link {
            Some((k, r)) => (r, PathStart::PolicySet { episode: k }),
            None => (links.first()?.2, PathStart::Scene),
        };
        let end = prev?.0;
        Some(CriticalPath { episode: e, total_ns: end.saturating_sub(start), starts_at, steps })
    }

    /// The median episode's path (by total).
    pub fn median_path(&self) -> Option<CriticalPath> {
        median_of(self.critical_paths())
    }

    /// Physics idle time waiting for an Action: (idle ns, active wall ns, Actions counted).
    pub fn physics_idle(&self) -> Option<(u64, u64, usize)> {
        self.physics_time().map(|t| (t.idle_ns, t.wall_ns, t.actions))
    }

    /// The physics' time: idle waiting for Actions, the run's wall, and the robot's own span.
    pub fn physics_time(&self) -> Option<PhysicsTime> {
        // The first send time per episode of `topic` by `process`.
        let first_send = |process: &str, topic: &str| -> BTreeMap<u64, u64> {
            let mut m = BTreeMap::new();
            for x in self.msgs.iter().filter(|x| x.recv_ns.is_none() && x.process == process && x.topic == topic) {
                let t = m.entry(x.episode).or_insert(x.send_ns);
                *t = (*t).min(x.send_ns);
            }
            m
        };
        let scenes = first_send("physics", "scene");
        let outcomes = first_send("physics", "outcome");
        let candidates_sent = first_send("perception", "candidates");
        let actions_sent = first_send("gating", "action");
        let (mut waiting_perception, mut waiting_gating, mut waiting_oracle) = (0u64, 0u64, 0u64);
        // The gating acts on e with the models of e − F; the RewardTable of e − F waited for the
        // oracle when the orm sent it while handling a Preference (the answer released it).
        let tables = first_send("orm", "reward_table");
        let answer_spans: Vec<(u64, u64)> =
            self.spans.iter().filter(|s| s.process == "orm" && s.name == "handle preference").map(|s| (s.start_ns, s.start_ns + s.dur_ns)).collect();
        let in_flight = self.episodes_in_flight.max(1);
        // The end of handling Action(e): after the Outcome the physics still publishes the
        // GroundTruth and the next Scene (with F > 1 the Scene of e + F).
        let handled: BTreeMap<u64, u64> = self
            .spans
            .iter()
            .filter(|s| s.process == "physics" && s.name == "handle action")
            .filter_map(|s| Some((s.episode?, s.start_ns + s.dur_ns)))
            .collect();
        let mut idle = 0u64;
        let mut n = 0;
        for x in self.msgs.iter().filter(|x| x.process == "physics" && x.topic == "action") {
            let Some(r) = x.recv_ns else { continue };
            let e = x.episode;
            let prev = e.checked_sub(1);
            let ready = match (scenes.get(&e), prev.and_then(|p| outcomes.get(&p))) {
                (Some(&s), Some(&o)) => s.max(o),
                (Some(&s), None) => s,
                (None, Some(&o)) => o,
                (None, None) => continue,
            };
            let ready = ready.max(prev.and_then(|p| handled.get(&p)).copied().unwrap_or(0));
            idle += r.saturating_sub(ready);
            n += 1;
            // [ready, r] split at Candidates(e) sent and Action(e) sent (both clamped into it).
            let clamp = |t: u64| t.clamp(ready, r.max(ready));
            let c = candidates_sent.get(&e).map_or(ready, |&t| clamp(t));
            let a = actions_sent.get(&e).map_or(c, |&t| clamp(t)).max(c);
            // Until the answer that released the models reached the orm: the oracle's time.
            let answered = e
                .checked_sub(in_flight)
                .and_then(|k| tables.get(&k))
                .and_then(|&t| answer_spans.iter().find(|(s, end)| *s <= t && t <= *end))
                .map_or(c, |&(s, _)| clamp(s).clamp(c, a));
            waiting_perception += c - ready;
            waiting_oracle += answered - c;
            waiting_gating += a - answered;
        }
        let start = *scenes.values().min()?;
        let last_outcome = outcomes.values().max().copied().unwrap_or(start);
        let end = self
            .msgs
            .iter()
            .filter(|x| x.recv_ns.is_none() && x.topic == "policy_set")
            .map(|x| x.send_ns)
            .max()
            .unwrap_or_else(|| self.msgs.iter().map(|x| x.send_ns).max().unwrap_or(start));
        Some(PhysicsTime {
            idle_ns: idle,
            wall_ns: end.saturating_sub(start),
            active_ns: last_outcome.saturating_sub(start),
            actions: n,
            waiting_for_perception_ns: waiting_perception,
            waiting_for_gating_ns: waiting_gating,
            waiting_for_oracle_ns: waiting_oracle,
        })
    }

    /// The whole report.
    pub fn render(&self) -> String {
        let mut o = String::new();
        let _ = writeln!(o, "stages (span durations, ms)");
        let _ = writeln!(o, "  {:<11} {:<24} {:>7} {:>10} {:>10} {:>10}", "process", "stage", "count", "p50", "p95", "max");
        for ((p, n), s) in self.stage_stats() {
            let _ = writeln!(o, "  {p:<11} {n:<24} {:>7} {:>10.3} {:>10.3} {:>10.3}", s.count, s.p50, s.p95, s.max);
        }
        let blocks = self.scene_matching_blocks();
        if let Some(first) = blocks.first().filter(|b| b.0 == 1).map(|b| b.2.p50) {
            let _ = writeln!(o, "\nper-scene matching (perception candidates, ms) per block of episodes");
            let _ = writeln!(o, "  {:<10} {:>7} {:>10} {:>10}", "episodes", "count", "p50", "÷ 1–50");
            for (lo, hi, s) in &blocks {
                let _ = writeln!(o, "  {:<10} {:>7} {:>10.3} {:>10.2}", format!("{lo}–{hi}"), s.count, s.p50, s.p50 / first);
            }
        }
        let _ = writeln!(o, "\nIPC hops (send → receive, µs; transport = less the time the receiver was busy handling other messages)");
        let _ = writeln!(
            o,
            "  {:<13} {:<26} {:>7} {:>10} {:>10} {:>10} {:>15} {:>15}",
            "message", "sender → receiver", "count", "p50", "p95", "max", "transport p50", "transport p95"
        );
        let transport = self.transport_stats();
        for ((t, route), s) in self.hop_stats() {
            let _ = write!(o, "  {t:<13} {route:<26} {:>7} {:>10.1} {:>10.1} {:>10.1}", s.count, s.p50, s.p95, s.max);
            match transport.get(&(t, route)) {
                Some(x) => writeln!(o, " {:>15.1} {:>15.1}", x.p50, x.p95),
                None => writeln!(o, " {:>15} {:>15}", "-", "-"),
            }
            .ok();
        }
        let paths = self.critical_paths();
        let n = paths.len();
        let via_policy = paths.iter().filter(|p| p.starts_at != PathStart::Scene).count();
        match median_of(paths) {
            Some(p) => {
                let _ = writeln!(
                    o,
                    "\ncritical path of the median episode (episode {}; median of the {n} with the whole chain): {:.3} ms, {} → PolicySet received",
                    p.episode,
                    p.total_ns as f64 / 1e6,
                    p.starts_at.describe()
                );
                let _ = writeln!(
                    o,
                    "  (a path starts at the later of the gating's inputs for Action(e): Candidates(e), or the PolicySet of e − {}; the PolicySet in {via_policy} of the {n} episodes)",
                    self.episodes_in_flight.max(1)
                );
                for s in &p.steps {
                    match s {
                        PathStep::Hop { topic, ns, queued_ns: 0 } => {
                            let _ = writeln!(o, "  {:<30} {:>10.1} µs  (hop)", format!("  → {topic}"), *ns as f64 / 1e3);
                        }
                        PathStep::Hop { topic, ns, queued_ns } => {
                            let _ = writeln!(
                                o,
                                "  {:<30} {:>10.1} µs  (hop: {:.1} µs transport, {:.1} µs queued while the receiver handled other messages)",
                                format!("  → {topic}"),
                                *ns as f64 / 1e3,
                                ns.saturating_sub(*queued_ns) as f64 / 1e3,
                                *queued_ns as f64 / 1e3
                            );
                        }
                        // Split only when the wait is more than the gaps between a receive
                        // and its handling (10 µs, or 5 % of the step).
                        PathStep::Process { process, ns, busy_ns } if ns.saturating_sub(*busy_ns) < (ns / 20).max(10_000) => {
                            let _ = writeln!(o, "  {process:<30} {:>10.3} ms", *ns as f64 / 1e6);
                        }
                        PathStep::Process { process, ns, busy_ns } => {
                            let _ = writeln!(
                                o,
                                "  {process:<30} {:>10.3} ms  ({:.3} ms handling messages, {:.3} ms waiting for another input)",
                                *ns as f64 / 1e6,
                                *busy_ns as f64 / 1e6,
                                ns.saturating_sub(*busy_ns) as f64 / 1e6
                            );
                        }
                    }
                }
                let hops: u64 = p.steps.iter().map(|s| if let PathStep::Hop { ns, .. } = s { *ns } else { 0 }).sum();
                let queued: u64 = p.steps.iter().map(|s| if let PathStep::Hop { queued_ns, .. } = s { *queued_ns } else { 0 }).sum();
                let total = p.total_ns.max(1) as f64;
                let _ = writeln!(
                    o,
                    "  in processes {:.3} ms, on hops {:.3} ms ({:.2} %): transport {:.3} ms ({:.2} %), queued behind other messages {:.3} ms ({:.2} %)",
                    (p.total_ns - hops) as f64 / 1e6,
                    hops as f64 / 1e6,
                    100.0 * hops as f64 / total,
                    (hops - queued) as f64 / 1e6,
                    100.0 * (hops - queued) as f64 / total,
                    queued as f64 / 1e6,
                    100.0 * queued as f64 / total
                );
            }
            None => {
                let _ = writeln!(o, "\ncritical path: no episode has the whole chain in the traces");
            }
        }
        match self.physics_time() {
            Some(PhysicsTime {
                idle_ns: idle,
                wall_ns: wall,
                active_ns: active,
                actions: n,
                waiting_for_perception_ns: wp,
                waiting_for_gating_ns: wg,
                waiting_for_oracle_ns: wo,
            }) => {
                let _ = writeln!(
                    o,
                    "\nphysics idle waiting for an Action: {:.3} s of {:.3} s wall (first Scene → last PolicySet) = {:.1} % ({n} actions)",
                    idle as f64 / 1e9,
                    wall as f64 / 1e9,
                    100.0 * idle as f64 / wall.max(1) as f64
                );
                let _ = writeln!(
                    o,
                    "  of the robot's span (first Scene → last Outcome, {:.3} s): {:.1} % idle; {:.3} ms idle per action; {:.1} rollouts/s",
                    active as f64 / 1e9,
                    100.0 * idle as f64 / active.max(1) as f64,
                    idle as f64 / 1e6 / n.max(1) as f64,
                    n as f64 / (active.max(1) as f64 / 1e9)
                );
                let share = |x: u64| 100.0 * x as f64 / idle.max(1) as f64;
                let hop = idle.saturating_sub(wp + wg + wo);
                let _ = writeln!(
                    o,
                    "  waiting for: perception (until Candidates sent) {:.3} s ({:.1} %), the oracle (answers the models waited for) {:.3} s ({:.1} %), gating (models and selection, until Action sent) {:.3} s ({:.1} %), the Action's hop {:.3} s ({:.1} %)",
                    wp as f64 / 1e9,
                    share(wp),
                    wo as f64 / 1e9,
                    share(wo),
                    wg as f64 / 1e9,
                    share(wg),
                    hop as f64 / 1e9,
                    share(hop)
                );
            }
            None => {
                let _ = writeln!(o, "\nphysics idle: no physics events in the traces");
            }
        }
        o
    }
}

/// What the physics did with its time ([`RunTrace::physics_time`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PhysicsTime {
    /// Σ over Actions(e) of receipt − ready (the latest of Outcome(e−1) sent, Scene(e) sent and
    /// the end of handling Action(e−1)).
    pub idle_ns: u64,
    /// First Scene sent → last PolicySet sent (the run's active wall time).
    pub wall_ns: u64,
    /// First Scene sent → last Outcome sent (the robot's span: after it the robot has nothing
    /// left to do, so the share of it spent waiting is the robot's idle share proper).
    pub active_ns: u64,
    /// Actions counted.
    pub actions: usize,
    /// The part of `idle_ns` before Candidates(e) was sent: waiting for the perception.
    pub waiting_for_perception_ns: u64,
    /// The part of `idle_ns` from Candidates(e) sent to Action(e) sent: waiting for the gating
    /// (its models' RewardTable and PolicySet, and the selection itself), less
    /// `waiting_for_oracle_ns`.
    pub waiting_for_gating_ns: u64,
    /// The part of that interval before the answer that released the models arrived: when the
    /// orm sent the RewardTable of e − F while handling a Preference, the time until that
    /// Preference reached it (a person thinking, in attach mode).
    pub waiting_for_oracle_ns: u64,
}

/// The chain of one episode: (topic, the process that receives it on the path, optional).
pub const CHAIN: &[(&str, &str, bool)] = &[
    ("scene", "perception", false),
    ("candidates", "gating", false),
    ("action", "physics", false),
    ("outcome", "orm", false),
    ("query", "oracle", true),
    ("preference", "orm", true),
    ("reward_table", "gating", false),
    ("dataset", "learner", false),
    ("policy_set", "gating", false),
];

#[derive(Debug, Clone, PartialEq)]
pub enum PathStep {
    /// Time in `process` from receiving the previous message to sending the next; `busy_ns` of
    /// it inside its `handle` spans (this message's and others'), the rest idle, waiting for
    /// another input (with F > 1 mostly by design: the orm's window, the gating's lag).
    Process { process: String, ns: u64, busy_ns: u64 },
    /// One message's hop, send → receive; `queued_ns` of it the receiver was busy handling
    /// other messages (with episodes in flight, often the previous episode's), the rest is
    /// transport.
    Hop { topic: String, ns: u64, queued_ns: u64 },
}

#[derive(Debug, Clone, PartialEq)]
pub struct CriticalPath {
    pub episode: u64,
    /// The path's start → PolicySet(e) received by the gating.
    pub total_ns: u64,
    pub starts_at: PathStart,
    pub steps: Vec<PathStep>,
}

/// Where an episode's critical path starts: at the later of the gating's two inputs for
/// Action(e).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PathStart {
    /// Scene(e) sent (the Candidates came last).
    Scene,
    /// PolicySet(`episode` = e − F) received by the gating (it came after the Candidates).
    PolicySet { episode: u64 },
}

impl PathStart {
    fn describe(self) -> String {
        match self {
            PathStart::Scene => "Scene sent".to_string(),
            PathStart::PolicySet { episode } => format!("PolicySet of episode {episode} received by the gating"),
        }
    }
}

/// The path with the median total.
fn median_of(mut paths: Vec<CriticalPath>) -> Option<CriticalPath> {
    if paths.is_empty() {
        return None;
    }
    paths.sort_by_key(|p| p.total_ns);
    Some(paths.swap_remove((paths.len() - 1) / 2))
}

/// `supervisor inspect RUN_DIR`: the report as text.
pub fn inspect(run_dir: &Path, salvage: bool) -> anyhow::Result<String> {
    let t = RunTrace::load(run_dir, salvage)?;
    let mut o = format!("run {}\n\n", run_dir.display());
    if let Some(d) = &t.journal_damage {
        o.push_str(&format!("journal damaged (--salvage: the recorder's hops use its intact prefix): {d}\n\n"));
    }
    o.push_str(&t.render());
    Ok(o)
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    const T0: u64 = 1_700_000_000_000_000_000;

    /// A synthetic two-episode run: each process's events as its Chrome trace would hold them.
    fn synthetic() -> RunTrace {
        let mut by_proc: BTreeMap<&'static str, Vec<serde_json::Value>> = BTreeMap::new();
        let mut send = |p: &'static str, topic: &str, sender: u32, e: u64, t: u64| {
            by_proc.entry(p).or_default().push(json!({"ph":"i","cat":"msg","name":format!("send {topic}"),"ts":0.0,
                "args":{"topic":topic,"episode":e,"sequence":e,"sender":sender,"send_time_ns":t}}));
        };
        let mut recvs: Vec<(&'static str, &'static str, u32, u64, u64, u64)> = Vec::new();
        // Episode e starts at T0 + e·100 ms; every hop takes 10 µs; times in µs after start.
        let chain: &[(&'static str, &'static str, u32, &'static str, u64)] = &[
            ("physics", "scene", 1, "perception", 0),
            ("perception", "candidates", 2, "gating", 1_000),
            ("gating", "action", 3, "physics", 3_000),
            ("physics", "outcome", 1, "orm", 8_000),
            ("orm", "query", 4, "oracle", 8_100),
            ("oracle", "preference", 6, "orm", 8_200),
            ("orm", "reward_table", 4, "gating", 9_000),
            ("gating", "dataset", 3, "learner", 12_000),
            ("learner", "policy_set", 5, "gating", 20_000),
        ];
        for e in 0..3u64 {
            let base = T0 + e * 100_000_000;
            // Episode 2 is slower in the learner (so episode 1 is the median).
            for &(p, topic, sender, to, at) in chain {
                let at = if e == 2 && topic == "policy_set" { at + 50_000 } else if e == 0 && topic == "policy_set" { at - 5_000 } else { at };
                let t = base + at * 1000;
                send(p, topic, sender, e, t);
                recvs.push((to, topic, sender, e, t, t + 10_000));
            }
        }
        for (to, topic, sender, e, t, r) in recvs {
            by_proc.entry(to).or_default().push(json!({"ph":"i","cat":"msg","name":format!("recv {topic}"),"ts":0.0,
                "args":{"topic":topic,"episode":e,"sequence":e,"sender":sender,"send_time_ns":t,"recv_time_ns":r,"hop_ns":r - t}}));
        }
        for e in 0..3u64 {
            let base = T0 + e * 100_000_000;
            by_proc.entry("physics").or_default().push(json!({"ph":"X","cat":"span","name":"rollout","ts":(base + 3_010_000) as f64 / 1e3,"dur":4000.0 + e as f64 * 1000.0,"args":{"episode":e}}));
            by_proc.entry("physics").or_default().push(json!({"ph":"X","cat":"replay","name":"rollout","ts":0.0,"dur":1.0,"args":{"episode":e}}));
        }
        let mut t = RunTrace::default();
        for (p, mut ev) in by_proc {
            ev.insert(0, json!({"ph":"M","name":"process_name","args":{"name":p}}));
            t.add_chrome_events("unknown", &ev);
        }
        t.journal_hops.push(("action".into(), "gating".into(), 20_000));
        t
    }

    #[test]
    fn stats_are_nearest_rank() {
        let s = Stats::of((1..=100).map(|x| x as f64).collect());
        assert_eq!((s.count, s.p50, s.p95, s.max), (100, 50.0, 95.0, 100.0));
        assert_eq!(Stats::of(vec![]).count, 0);
    }

    #[test]
    fn stages_count_spans_per_process_without_replays() {
        let t = synthetic();
        let st = t.stage_stats();
        let r = st[&("physics".to_string(), "rollout".to_string())];
        assert_eq!(r.count, 3);
        assert!((r.p50 - 5.0).abs() < 1e-6 && (r.max - 6.0).abs() < 1e-6, "{r:?}");
        assert_eq!(st.len(), 1);
    }

    #[test]
    fn scene_matching_is_split_into_blocks_of_50_episodes() {
        let mut t = RunTrace::default();
        // Episode e's matching takes e ms; episode 0 and other spans are in no block.
        for e in 0..=120u64 {
            t.spans.push(Span { process: "perception".into(), name: "candidates".into(), episode: Some(e), start_ns: e * 1_000_000_000, dur_ns: e * 1_000_000 });
        }
        t.spans.push(Span { process: "gating".into(), name: "candidates".into(), episode: Some(5), start_ns: 0, dur_ns: 9_000_000_000 });
        t.spans.push(Span { process: "perception".into(), name: "handle scene".into(), episode: Some(5), start_ns: 0, dur_ns: 9_000_000_000 });
        let b = t.scene_matching_blocks();
        assert_eq!(b.iter().map(|x| (x.0, x.1, x.2.count)).collect::<Vec<_>>(), vec![(1, 50, 50), (51, 100, 50), (101, 150, 20)]);
        assert!((b[0].2.p50 - 25.0).abs() < 1e-9 && (b[1].2.p50 - 75.0).abs() < 1e-9, "{b:?}");
        assert!((b[2].2.max - 120.0).abs() < 1e-9);
        let text = t.render();
        assert!(text.contains("per-scene matching"), "{text}");
        assert!(text.contains("51–100") && text.contains("3.00"), "{text}");
    }

    #[test]
    fn hops_per_message_and_route() {
        let t = synthetic();
        let h = t.hop_stats();
        let a = h[&("action".to_string(), "gating → physics".to_string())];
        assert_eq!(a.count, 3);
        assert!((a.p50 - 10.0).abs() < 1e-9 && (a.max - 10.0).abs() < 1e-9);
        let rec = h[&("action".to_string(), "gating → recorder".to_string())];
        assert_eq!(rec.count, 1);
        assert!((rec.p50 - 20.0).abs() < 1e-9);
        assert_eq!(h.len(), 10);
    }

    #[test]
    fn critical_path_of_the_median_episode() {
        let t = synthetic();
        assert_eq!(t.critical_paths().len(), 3);
        let p = t.median_path().unwrap();
        assert_eq!(p.episode, 1);
        assert_eq!(p.total_ns, 20_010_000);
        let hops: Vec<_> = p.steps.iter().filter_map(|s| if let PathStep::Hop { topic, ns, .. } = s { Some((topic.as_str(), *ns)) } else { None }).collect();
        assert_eq!(hops.len(), 9);
        assert!(hops.iter().all(|&(_, ns)| ns == 10_000));
        let procs: Vec<_> = p.steps.iter().filter_map(|s| if let PathStep::Process { process, ns, .. } = s { Some((process.as_str(), *ns)) } else { None }).collect();
        assert_eq!(procs[0], ("perception", 990_000));
        assert_eq!(procs[2], ("physics", 4_990_000));
        assert_eq!(procs.last().unwrap(), &("learner", 7_990_000));
        let sum: u64 = p.steps.iter().map(|s| match s { PathStep::Hop { ns, .. } | PathStep::Process { ns, .. } => *ns }).sum();
        assert_eq!(sum, p.total_ns);
    }

    #[test]
    fn path_starts_at_the_policy_set_that_came_after_the_candidates() {
        let mut t = synthetic();
        assert_eq!(t.critical_path(1).unwrap().starts_at, PathStart::Scene);
        // Scene(1) and Candidates(1) go out 95 ms early (at 5 ms and 6 ms), before the gating
        // has PolicySet(0) (received at 15.01 ms): the gating waits for the PolicySet.
        for m in t.msgs.iter_mut().filter(|m| (m.topic == "scene" || m.topic == "candidates") && m.episode == 1) {
            m.send_ns -= 95_000_000;
            if let Some(r) = m.recv_ns.as_mut() {
                *r -= 95_000_000;
            }
        }
        let p = t.critical_path(1).unwrap();
        assert_eq!(p.starts_at, PathStart::PolicySet { episode: 0 });
        // PolicySet(0) received at 15.01 ms → PolicySet(1) received at 120.01 ms.
        assert_eq!(p.total_ns, 105_000_000);
        assert_eq!(p.steps[0], PathStep::Process { process: "gating".into(), ns: 103_000_000 - 15_010_000, busy_ns: 0 });
        assert!(!p.steps.iter().any(|s| matches!(s, PathStep::Hop { topic, .. } if topic == "scene" || topic == "candidates")));
        let sum: u64 = p.steps.iter().map(|s| match s { PathStep::Hop { ns, .. } | PathStep::Process { ns, .. } => *ns }).sum();
        assert_eq!(sum, p.total_ns);
        // With F = 2 the gating needs PolicySet(e − 2): episode 1 has none, so it starts at its Scene.
        t.episodes_in_flight = 2;
        assert_eq!(t.critical_path(1).unwrap().starts_at, PathStart::Scene);
        t.episodes_in_flight = 1;
        assert!(t.render().contains("the PolicySet in 1 of the 3 episodes"), "{}", t.render());
    }

    #[test]
    fn receiver_busy_time_is_the_overlap_with_its_handle_spans() {
        let busy = [(10, 20), (25, 30), (40, 50)];
        assert_eq!(RunTrace::receiver_busy_ns(&busy, 15, 42), 5 + 5 + 2);
        assert_eq!(RunTrace::receiver_busy_ns(&busy, 0, 5), 0);
        assert_eq!(RunTrace::receiver_busy_ns(&busy, 21, 24), 0);
        assert_eq!(RunTrace::receiver_busy_ns(&busy, 0, 100), 25);
        assert_eq!(RunTrace::receiver_busy_ns(&[], 0, 100), 0);
    }

    #[test]
    fn a_hop_to_a_busy_receiver_is_split_into_queueing_and_transport() {
        let mut t = synthetic();
        // The perception is still handling something when Scene(1) is sent, until 6 µs after.
        let scene1 = t.msgs.iter().find(|m| m.recv_ns.is_none() && m.topic == "scene" && m.episode == 1).unwrap().send_ns;
        t.spans.push(Span { process: "perception".into(), name: "handle candidates".into(), episode: Some(0), start_ns: scene1 - 1_000_000, dur_ns: 1_006_000 });
        let p = t.critical_path(1).unwrap();
        assert_eq!(p.steps[0], PathStep::Hop { topic: "scene".into(), ns: 10_000, queued_ns: 6_000 });
        assert!(p.steps[1..].iter().all(|s| !matches!(s, PathStep::Hop { queued_ns, .. } if *queued_ns > 0)));
        let tr = t.transport_stats();
        let scene = tr[&("scene".to_string(), "physics → perception".to_string())];
        // Three scene hops of 10 µs, one of them 6 µs queued: transport 10, 4, 10 µs.
        assert_eq!(scene.count, 3);
        assert!((scene.p50 - 10.0).abs() < 1e-9, "{scene:?}");
        let hops = t.hop_stats();
        assert_eq!(tr.len(), 9, "every route but the recorder's");
        assert!(tr.iter().all(|(k, x)| x.p50 <= hops[k].p50 && x.p50 > 0.0));
        // The gating handles the Candidates(1) for 0.5 ms of its 1.99 ms before Action(1).
        let cand1 = t.msgs.iter().find(|m| m.process == "gating" && m.topic == "candidates" && m.episode == 1).unwrap().recv_ns.unwrap();
        t.spans.push(Span { process: "gating".into(), name: "handle candidates".into(), episode: Some(1), start_ns: cand1, dur_ns: 500_000 });
        let p = t.critical_path(1).unwrap();
        assert_eq!(p.steps[3], PathStep::Process { process: "gating".into(), ns: 1_990_000, busy_ns: 500_000 });
        let text = t.render();
        assert!(text.contains("(hop: 4.0 µs transport, 6.0 µs queued while the receiver handled other messages)"), "{text}");
        assert!(text.contains("1.990 ms  (0.500 ms handling messages, 1.490 ms waiting for another input)"), "{text}");
    }

    #[test]
    fn optional_links_off_the_path_are_dropped() {
        let mut t = synthetic();
        // The preference of episode 1 arrives after the reward table was sent: off the path.
        for m in t.msgs.iter_mut().filter(|m| m.topic == "preference" && m.episode == 1) {
            m.send_ns += 5_000_000;
            if let Some(r) = m.recv_ns.as_mut() {
                *r += 5_000_000;
            }
        }
        let p = t.critical_path(1).unwrap();
        assert!(!p.steps.iter().any(|s| matches!(s, PathStep::Hop { topic, .. } if topic == "preference")));
        assert_eq!(p.total_ns, 20_010_000);
    }

    #[test]
    fn time_waiting_for_the_oracle_is_its_own() {
        // Episode 1's Action waits for the models of episode 0, whose RewardTable the orm sent
        // only when the answer arrived, 2 ms into episode 1 (1 ms after Candidates(1)).
        let mut t = synthetic();
        let base1 = T0 + 100_000_000;
        let answer_at = base1 + 2_000_000;
        for m in t.msgs.iter_mut().filter(|m| m.topic == "reward_table" && m.episode == 0) {
            m.send_ns = answer_at + 100_000;
            if let Some(r) = m.recv_ns.as_mut() {
                *r = answer_at + 110_000;
            }
        }
        t.spans.push(Span { process: "orm".into(), name: "handle preference".into(), episode: Some(0), start_ns: answer_at, dur_ns: 200_000 });
        let pt = t.physics_time().unwrap();
        assert_eq!(pt.waiting_for_oracle_ns, 1_000_000);
        assert_eq!(pt.waiting_for_gating_ns, 3 * 2_000_000 - 1_000_000);
        assert_eq!(pt.waiting_for_perception_ns, 3 * 1_000_000);
        assert!(t.render().contains("the oracle (answers the models waited for) 0.001 s"), "{}", t.render());
    }

    #[test]
    fn physics_idle_share() {
        let t = synthetic();
        let (idle, wall, n) = t.physics_idle().unwrap();
        assert_eq!(n, 3);
        // Episode 0: Scene at 0, Action received at 3.01 ms. Episodes 1 and 2: ready at their
        // Scene (sent after the previous Outcome), Action at +3.01 ms.
        assert_eq!(idle, 3 * 3_010_000);
        // First Scene → the last PolicySet sent (episode 2, at 200 ms + 70 ms).
        assert_eq!(wall, 270_000_000);
        let pt = t.physics_time().unwrap();
        assert_eq!((pt.idle_ns, pt.wall_ns, pt.actions), (idle, wall, n));
        // Per episode: Scene at 0, Candidates sent at 1 ms, Action sent at 3 ms, received 10 µs
        // later: 1 ms waiting for the perception, 2 ms for the gating, 10 µs on the hop.
        assert_eq!(pt.waiting_for_perception_ns, 3 * 1_000_000);
        assert_eq!(pt.waiting_for_gating_ns, 3 * 2_000_000);
        assert_eq!(pt.waiting_for_oracle_ns, 0, "every answer came before the gating waited");
        // First Scene → the last Outcome sent (episode 2).
        let last_outcome = t.msgs.iter().filter(|m| m.recv_ns.is_none() && m.process == "physics" && m.topic == "outcome").map(|m| m.send_ns).max().unwrap();
        assert_eq!(pt.active_ns, last_outcome - T0);
        assert_eq!(pt.active_ns, 208_000_000, "episode 2: 200 ms + 8 ms");
        assert!(pt.active_ns > idle && pt.active_ns < wall);
        // A physics still busy with Action(0) 1 ms after its Scene(1) went out is ready for
        // Action(1) only then.
        let mut busy = synthetic();
        let scene1 = busy.msgs.iter().find(|m| m.recv_ns.is_none() && m.process == "physics" && m.topic == "scene" && m.episode == 1).unwrap().send_ns;
        busy.spans.push(Span { process: "physics".into(), name: "handle action".into(), episode: Some(0), start_ns: scene1 - 5_000_000, dur_ns: 6_000_000 });
        assert_eq!(busy.physics_time().unwrap().idle_ns, idle - 1_000_000);
        let text = t.render();
        assert!(text.contains("physics idle"), "{text}");
        assert!(text.contains("perception (until Candidates sent) 0.003 s (33.2 %)"), "{text}");
        assert!(text.contains("of the robot's span (first Scene → last Outcome, 0.208 s)"), "{text}");
        assert!(text.contains("critical path of the median episode (episode 1; median of the 3 with the whole chain)"), "{text}");
    }
}
