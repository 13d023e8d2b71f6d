//! The human oracle's state machine: a person compares the two rollouts of each query and
//! answers which is better, or skips. The terminal ([`crate::terminal`]) and the web page
//! ([`crate::web`]) are two faces of the same [`HumanOracle`].
//!
//! [`HumanOracle`] keeps the query bookkeeping and nothing else:
//! * the queries asked (in the order asked, none dropped) and which are answered — by this
//!   session, by an earlier session (its answers are read from the journal and handed to
//!   [`HumanOracle::new`]) or by another oracle (its Preference messages);
//! * what each episode's rollout looked like (from physics' [`GroundTruth`]: the executed ω
//!   and the `view` the simulator reports; the true reward is never shown), to draw them;
//! * the run's progress (episodes done, answers, the latest criterion).
//!
//! An answer names its query ([`HumanOracle::answer`]); a query already answered, or one
//! never asked, is refused with a [`Refusal`] the person is shown, never dropped in silence.
//!
//! Re-attaching resumes: the runtime replays the journal to a (re)started process but skips
//! the process's own messages, so the answers of an earlier oracle session reach this machine
//! through [`HumanOracle::new`]. The machine re-emits them, in their journal order, before it
//! publishes anything new: the runtime suppresses every output whose (topic, sequence) the
//! journal holds, so they are not sent again, and the first new answer gets the next sequence
//! number (published, not mistaken for one already sent).

use std::collections::{BTreeMap, VecDeque};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use prefhrl_config::{Config, QueryPair, Task};
use prefhrl_protocol::*;

/// What a person answered.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Answer {
    /// The first outcome (A) is better.
    First,
    /// The second outcome (B) is better.
    Second,
    /// No preference: the query is answered as skipped and not asked again.
    Skip,
    /// Stop answering (the oracle detaches; unanswered queries stay queued in the run).
    Quit,
}

/// Parses one line of terminal input: `a`/`1` → A, `b`/`2` → B, `s`/`skip` → skip, `q`/`quit` → quit.
pub fn parse_answer(line: &str) -> Option<Answer> {
    match line.trim().to_ascii_lowercase().as_str() {
        "a" | "1" => Some(Answer::First),
        "b" | "2" => Some(Answer::Second),
        "s" | "skip" => Some(Answer::Skip),
        "q" | "quit" => Some(Answer::Quit),
        _ => None,
    }
}

/// Which way an outcome number is better.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Better {
    Lower,
    Higher,
    /// Closer to zero (a signed displacement).
    Smaller,
}

impl Better {
    pub fn phrase(self) -> &'static str {
        match self {
            Better::Lower => "lower is better",
            Better::Higher => "higher is better",
            Better::Smaller => "closer to 0 is better",
        }
    }

    /// Which of two values is the better one: Some(true) = the first, None = equal.
    pub fn first_is_better(self, a: f64, b: f64) -> Option<bool> {
        let (ka, kb) = match self {
            Better::Lower => (a, -b),
            Better::Higher => (-a, b),
            Better::Smaller => (a.abs(), -b.abs()),
        };
        let d = ka + kb;
        if d.abs() < 1e-12 { None } else { Some(d < 0.0) }
    }
}

/// The outcome dimensions o = φ(τ) of a task: name with unit, and which way is better (the
/// task's true reward, docs/TASKS.md: ball R = −Δp − c1 v0² + c2; grasp: held, not turned).
pub fn outcome_dims(task: Task) -> &'static [(&'static str, Better)] {
    match task {
        Task::BallThrow => &[("distance to goal Δp [m]", Better::Lower), ("release speed v0 [m/s]", Better::Lower)],
        Task::Grasp => &[
            ("horizontal displacement Δp_xy [m]", Better::Lower),
            ("vertical displacement Δp_z [m] (lifted: +0.2)", Better::Higher),
            ("orientation change Δq [rad]", Better::Lower),
        ],
    }
}

/// Names and units of the outcome dimensions of a task.
pub fn outcome_names(task: Task) -> Vec<&'static str> {
    outcome_dims(task).iter().map(|d| d.0).collect()
}

/// Why an answer was not recorded.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Refusal {
    #[error("query {query_id} was already answered ({how}); this answer was not recorded")]
    AlreadyAnswered { query_id: u64, how: String },
    #[error("query {query_id} was never asked in this run; this answer was not recorded")]
    NotAsked { query_id: u64 },
    #[error("no query is waiting for an answer")]
    NothingWaiting,
    #[error("quitting is not an answer")]
    Quit,
}

/// An answer as recorded: who won, or skipped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Recorded {
    pub winner: u64,
    pub loser: u64,
    pub skipped: bool,
    /// Answered in this oracle session (false: an earlier session or another oracle).
    pub here: bool,
}

/// What one rollout looked like, from physics' GroundTruth (never its reward).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rollout {
    pub option: u32,
    pub omega_len: u32,
    pub executed_omega: [f64; MAX_OMEGA_DIM],
    pub view: [f64; MAX_VIEW_DIM],
}

/// Why a query was asked, as the person is told.
#[derive(Debug, Clone, PartialEq)]
pub enum Reason {
    /// The criterion exceeded λ.
    Informative { gain: f64, lambda: f64 },
    /// Asked regardless of λ while the model is young (`orm.bootstrap_queries`, or every pair
    /// of the initial rollouts with `orm.query_initial_rollouts`).
    Bootstrap { ordinal: usize, of: Option<usize> },
    /// λ = 0: every pair is asked.
    EveryPair,
    /// The criterion could not rank the pair (the model failed): asked to be safe.
    Unranked,
}

impl Reason {
    pub fn describe(&self) -> String {
        match self {
            Reason::Informative { gain, lambda } => format!("expected information gain {gain:.3} nats (asked above λ = {lambda:.3})"),
            Reason::Bootstrap { ordinal, of: Some(n) } => format!("bootstrap query {ordinal} of {n}: asked before the reward model can rank pairs"),
            Reason::Bootstrap { of: None, .. } => "bootstrap query: every pair of the initial rollouts is compared".into(),
            Reason::EveryPair => "every pair is asked (λ = 0)".into(),
            Reason::Unranked => "asked without a criterion value (the reward model could not rank the pair)".into(),
        }
    }
}

/// The settings of the run the oracle needs to explain itself.
#[derive(Debug, Clone, PartialEq)]
struct QuerySettings {
    lambda: f64,
    informative_pairs: bool,
    bootstrap_queries: usize,
    query_initial: bool,
    initial_episodes: u64,
}

pub struct HumanOracle {
    task: Task,
    settings: QuerySettings,
    total_episodes: u64,
    max_pending: u32,
    /// Unanswered queries, in the order asked.
    queue: VecDeque<Query>,
    /// Every query asked: id → (1-based position in the order asked, the query).
    asked: BTreeMap<u64, (usize, Query)>,
    answered: BTreeMap<u64, Recorded>,
    rollouts: BTreeMap<u64, Rollout>,
    /// Answers of earlier sessions (journal order) still to be re-emitted (see module docs).
    restored: Vec<Preference>,
    answered_here: u64,
    skipped_here: u64,
    episodes_done: u64,
    tally: Arc<SessionTally>,
}

/// This session's answers, readable after the machine has stopped (the binary's final line).
#[derive(Debug, Default)]
pub struct SessionTally {
    pub answered: AtomicU64,
    pub skipped: AtomicU64,
    /// The person quit (rather than the run ending).
    pub quit: AtomicBool,
}

impl HumanOracle {
    pub fn new(config: &Config, _run_id: u64) -> anyhow::Result<Self> {
        Self::resuming(config, Vec::new())
    }

    /// A session that resumes after the answers `earlier` (the Preference messages this
    /// process id sent before, in journal order).
    pub fn resuming(config: &Config, earlier: Vec<Preference>) -> anyhow::Result<Self> {
        let o = &config.orm;
        let mut h = HumanOracle {
            task: config.run.task,
            settings: QuerySettings {
                lambda: o.lambda * o.lambda_unit,
                informative_pairs: o.pair == QueryPair::MostInformative,
                bootstrap_queries: o.bootstrap_queries as usize,
                query_initial: o.query_initial_rollouts,
                initial_episodes: config.initial_episodes(),
            },
            total_episodes: config.total_episodes(),
            max_pending: o.max_pending_queries,
            queue: VecDeque::new(),
            asked: BTreeMap::new(),
            answered: BTreeMap::new(),
            rollouts: BTreeMap::new(),
            restored: Vec::new(),
            answered_here: 0,
            skipped_here: 0,
            episodes_done: 0,
            tally: Arc::new(SessionTally::default()),
        };
        for p in &earlier {
            h.note_answer(p, false);
        }
        h.restored = earlier;
        Ok(h)
    }

    pub fn task(&self) -> Task {
        self.task
    }

    /// The session's tally (shared: it outlives the machine).
    pub fn tally(&self) -> Arc<SessionTally> {
        self.tally.clone()
    }

    /// The query the person is being asked (the oldest unanswered), if any.
    pub fn current(&self) -> Option<&Query> {
        self.queue.front()
    }

    /// Unanswered queries, the current one included.
    pub fn unanswered(&self) -> usize {
        self.queue.len()
    }

    /// Queries waiting behind the current one.
    pub fn waiting(&self) -> usize {
        self.queue.len().saturating_sub(1)
    }

    /// The 1-based position of a query in the order the run asked them.
    pub fn ordinal(&self, query_id: u64) -> Option<usize> {
        self.asked.get(&query_id).map(|a| a.0)
    }

    pub fn asked_count(&self) -> usize {
        self.asked.len()
    }

    pub fn answered_count(&self) -> usize {
        self.answered.len()
    }

    /// Answers given in this session (skips included), and skips among them.
    pub fn session_counts(&self) -> (u64, u64) {
        (self.answered_here, self.skipped_here)
    }

    /// Answered, not skipped: what the reward model learns from.
    pub fn preferences(&self) -> usize {
        self.answered.values().filter(|r| !r.skipped).count()
    }

    /// Episodes whose rollout is done, and the run's total.
    pub fn progress(&self) -> (u64, u64) {
        (self.episodes_done, self.total_episodes)
    }

    /// `orm.max_pending_queries`: the robot waits while more are unanswered.
    pub fn max_pending(&self) -> u32 {
        self.max_pending
    }

    /// Whether the robot is held up by the unanswered queries (more than
    /// `orm.max_pending_queries` of them).
    pub fn robot_waiting(&self) -> bool {
        self.queue.len() > self.max_pending as usize
    }

    pub fn rollout(&self, episode: u64) -> Option<&Rollout> {
        self.rollouts.get(&episode)
    }

    pub fn recorded(&self, query_id: u64) -> Option<&Recorded> {
        self.answered.get(&query_id)
    }

    /// The latest criterion value among the queries asked (a falling value: the model is
    /// learning), with its query id.
    pub fn latest_gain(&self) -> Option<(u64, f64)> {
        self.asked.values().filter(|(_, q)| q.expected_information_gain > 0.0).max_by_key(|(n, _)| *n).map(|(_, q)| (q.query_id, q.expected_information_gain))
    }

    /// Why the run asked query `q`.
    pub fn reason(&self, q: &Query) -> Reason {
        let s = &self.settings;
        let ordinal = self.ordinal(q.query_id).unwrap_or(0);
        if q.expected_information_gain > 0.0 {
            return Reason::Informative { gain: q.expected_information_gain, lambda: s.lambda };
        }
        if s.query_initial && q.header.episode < s.initial_episodes {
            return Reason::Bootstrap { ordinal, of: None };
        }
        if ordinal <= s.bootstrap_queries {
            return Reason::Bootstrap { ordinal, of: Some(s.bootstrap_queries) };
        }
        if s.lambda <= 0.0 && !s.informative_pairs {
            return Reason::EveryPair;
        }
        Reason::Unranked
    }

    fn note_answer(&mut self, p: &Preference, here: bool) -> bool {
        if self.answered.contains_key(&p.query_id) {
            return false;
        }
        self.answered.insert(p.query_id, Recorded { winner: p.winner, loser: p.loser, skipped: p.skipped != 0, here });
        self.queue.retain(|q| q.query_id != p.query_id);
        true
    }

    /// Re-emits the earlier sessions' answers (suppressed by the runtime: see module docs), in
    /// sequence order. A sequence number the journal lacks (a record lost in a crash) is filled
    /// with a copy of the answer before it (or after it, at the start), so that the new answers still number after every
    /// journaled one: that copy does go out, and the orm refuses it as a second answer.
    fn reemit<O: Outbox>(&mut self, out: &mut O) {
        let restored = std::mem::take(&mut self.restored);
        let mut filled = Vec::with_capacity(restored.len());
        for p in restored {
            while (filled.len() as u64) < p.header.sequence {
                filled.push(filled.last().copied().unwrap_or(p));
            }
            filled.push(p);
        }
        for p in filled {
            out.publish::<Preference>(p.header.episode, |m| {
                m.query_id = p.query_id;
                m.winner = p.winner;
                m.loser = p.loser;
                m.skipped = p.skipped;
            });
        }
    }

    /// Publishes the person's answer to query `query_id`. Returns the recorded answer, or why
    /// it was refused (the person must be told).
    pub fn answer<O: Outbox>(&mut self, query_id: u64, answer: Answer, out: &mut O) -> Result<Recorded, Refusal> {
        self.reemit(out);
        if answer == Answer::Quit {
            return Err(Refusal::Quit);
        }
        if let Some(r) = self.answered.get(&query_id) {
            let how = if r.skipped {
                "skipped".to_string()
            } else {
                format!("episode {} better than episode {}", r.winner, r.loser)
            };
            let how = if r.here { how } else { format!("{how}, in an earlier session or by another oracle") };
            return Err(Refusal::AlreadyAnswered { query_id, how });
        }
        let Some(&(_, q)) = self.asked.get(&query_id) else {
            return Err(Refusal::NotAsked { query_id });
        };
        let (winner, loser, skipped) = match answer {
            Answer::First => (q.first, q.second, 0),
            Answer::Second => (q.second, q.first, 0),
            _ => (q.first, q.second, 1),
        };
        let mut p = *Preference::boxed_zeroed();
        (p.query_id, p.winner, p.loser, p.skipped) = (query_id, winner, loser, skipped);
        self.note_answer(&p, true);
        self.answered_here += 1;
        self.skipped_here += u64::from(skipped);
        self.tally.answered.store(self.answered_here, Ordering::Relaxed);
        self.tally.skipped.store(self.skipped_here, Ordering::Relaxed);
        out.publish::<Preference>(q.header.episode, |m| {
            m.query_id = query_id;
            m.winner = winner;
            m.loser = loser;
            m.skipped = skipped;
        });
        Ok(self.answered[&query_id])
    }

    /// Answers the current (oldest unanswered) query.
    pub fn answer_current<O: Outbox>(&mut self, answer: Answer, out: &mut O) -> Result<Recorded, Refusal> {
        let Some(id) = self.current().map(|q| q.query_id) else {
            self.reemit(out);
            return Err(Refusal::NothingWaiting);
        };
        self.answer(id, answer, out)
    }
}

impl StateMachine for HumanOracle {
    fn process(&self) -> ProcessId {
        ProcessId::Oracle
    }

    fn subscriptions(&self) -> &'static [Topic] {
        &[Topic::Query, Topic::Preference, Topic::GroundTruth]
    }

    fn handle<O: Outbox>(&mut self, input: Input<'_>, out: &mut O) {
        self.reemit(out);
        match input {
            Input::Query(q) => {
                if !self.asked.contains_key(&q.query_id) {
                    let n = self.asked.len() + 1;
                    self.asked.insert(q.query_id, (n, *q));
                    // A query answered before (an earlier session, another oracle) is not asked again.
                    if !self.answered.contains_key(&q.query_id) {
                        self.queue.push_back(*q);
                    }
                }
            }
            Input::Preference(p) => {
                self.note_answer(p, false);
            }
            Input::GroundTruth(g) => {
                let e = g.header.episode;
                self.rollouts.insert(e, Rollout { option: g.option, omega_len: g.omega_len, executed_omega: g.executed_omega, view: g.view });
                self.episodes_done = self.episodes_done.max(e + 1);
            }
            _ => {}
        }
    }

    fn on_tick<O: Outbox>(&mut self, out: &mut O) {
        self.reemit(out);
    }

    fn last_episode(&self) -> u64 {
        self.answered.len() as u64
    }
}

#[cfg(test)]
pub(crate) mod tests_support {
    use prefhrl_protocol::*;

    pub(crate) fn query(id: u64, first: u64, second: u64) -> Query {
        let mut q = *Query::boxed_zeroed();
        q.header.episode = id;
        q.query_id = id;
        q.first = first;
        q.second = second;
        q.outcome_len = 2;
        q.first_outcome = [1.25, 7.5, 0.0];
        q.second_outcome = [4.0, 9.0, 0.0];
        q
    }
}

#[cfg(test)]
mod tests {
    use super::tests_support::query;
    use super::*;

    fn preference(id: u64, winner: u64, loser: u64, seq: u64) -> Preference {
        let mut p = *Preference::boxed_zeroed();
        p.header.episode = id;
        p.header.sequence = seq;
        (p.query_id, p.winner, p.loser) = (id, winner, loser);
        p
    }

    #[test]
    fn answers_map_to_winner_and_loser_and_a_second_answer_is_refused() {
        let mut h = HumanOracle::new(&Config::default(), 0).unwrap();
        let mut out = SentLog::default();
        h.handle(Input::Query(&query(3, 3, 2)), &mut out);
        h.handle(Input::Query(&query(4, 4, 3)), &mut out);
        h.handle(Input::Query(&query(3, 3, 2)), &mut out); // duplicate delivery: asked once
        assert_eq!((h.unanswered(), h.waiting()), (2, 1));
        assert!(h.answer(3, Answer::Second, &mut out).is_ok());
        let again = h.answer(3, Answer::First, &mut out).unwrap_err();
        assert!(matches!(again, Refusal::AlreadyAnswered { query_id: 3, .. }), "{again}");
        assert!(again.to_string().contains("episode 2 better than episode 3"), "{again}");
        assert_eq!(h.answer(9, Answer::First, &mut out).unwrap_err(), Refusal::NotAsked { query_id: 9 });
        assert!(h.answer_current(Answer::Skip, &mut out).is_ok());
        assert_eq!(h.answer_current(Answer::First, &mut out).unwrap_err(), Refusal::NothingWaiting);
        let answers: Vec<&Preference> = out.of::<Preference>().collect();
        assert_eq!(answers.len(), 2, "refused answers publish nothing");
        assert_eq!((answers[0].query_id, answers[0].winner, answers[0].loser, answers[0].skipped), (3, 2, 3, 0));
        assert_eq!((answers[1].query_id, answers[1].skipped), (4, 1));
        assert_eq!(h.session_counts(), (2, 1));
    }

    #[test]
    fn a_query_answered_elsewhere_leaves_the_queue_and_is_not_asked() {
        let mut h = HumanOracle::new(&Config::default(), 0).unwrap();
        let mut out = SentLog::default();
        h.handle(Input::Preference(&preference(5, 5, 4, 0)), &mut out);
        h.handle(Input::Query(&query(5, 5, 4)), &mut out);
        h.handle(Input::Query(&query(6, 6, 5)), &mut out);
        assert_eq!(h.current().map(|q| q.query_id), Some(6));
        h.handle(Input::Preference(&preference(6, 5, 6, 1)), &mut out);
        assert!(h.current().is_none());
        assert!(matches!(h.answer(6, Answer::First, &mut out), Err(Refusal::AlreadyAnswered { .. })));
    }

    #[test]
    fn a_resumed_session_asks_only_what_is_unanswered_and_re_emits_the_earlier_answers_first() {
        let earlier = vec![preference(1, 0, 1, 0), preference(2, 2, 1, 1)];
        let mut h = HumanOracle::resuming(&Config::default(), earlier).unwrap();
        let mut out = SentLog::default();
        for (id, a, b) in [(1, 1, 0), (2, 2, 1), (3, 3, 2)] {
            h.handle(Input::Query(&query(id, a, b)), &mut out);
        }
        assert_eq!(h.current().map(|q| q.query_id), Some(3), "queries 1 and 2 were answered before");
        assert_eq!(h.unanswered(), 1);
        assert!(h.answer(3, Answer::First, &mut out).is_ok());
        // The earlier answers first (sequence 0 and 1, suppressed by the runtime as journaled),
        // then the new one (sequence 2).
        let ids: Vec<u64> = out.of::<Preference>().map(|p| p.query_id).collect();
        assert_eq!(ids, vec![1, 2, 3]);
        let refused = h.answer(1, Answer::Second, &mut out).unwrap_err();
        assert!(refused.to_string().contains("earlier session"), "{refused}");
    }

    #[test]
    fn reasons_label_bootstrap_queries() {
        let mut c = Config::default();
        c.orm.lambda = 0.1;
        c.orm.lambda_unit = 1.0;
        c.orm.bootstrap_queries = 2;
        c.orm.query_initial_rollouts = false;
        let mut h = HumanOracle::new(&c, 0).unwrap();
        let mut out = SentLog::default();
        for id in [10, 11, 12] {
            let mut q = query(id, id, id - 1);
            if id == 12 {
                q.expected_information_gain = 0.25;
            }
            h.handle(Input::Query(&q), &mut out);
        }
        let r = |id| h.reason(&h.asked[&id].1);
        assert_eq!(r(10), Reason::Bootstrap { ordinal: 1, of: Some(2) });
        assert_eq!(r(11), Reason::Bootstrap { ordinal: 2, of: Some(2) });
        assert_eq!(r(12), Reason::Informative { gain: 0.25, lambda: 0.1 });
        assert!(r(10).describe().starts_with("bootstrap query 1 of 2"));
        assert_eq!(h.latest_gain(), Some((12, 0.25)));
        let mut every = Config::default();
        every.orm.lambda = 0.0;
        every.orm.pair = QueryPair::Previous;
        every.orm.query_initial_rollouts = false;
        every.orm.bootstrap_queries = 0;
        let mut h = HumanOracle::new(&every, 0).unwrap();
        h.handle(Input::Query(&query(10, 10, 9)), &mut out);
        assert_eq!(h.reason(&h.asked[&10].1), Reason::EveryPair);
    }

    #[test]
    fn better_directions() {
        assert_eq!(Better::Lower.first_is_better(1.0, 2.0), Some(true));
        assert_eq!(Better::Higher.first_is_better(1.0, 2.0), Some(false));
        assert_eq!(Better::Smaller.first_is_better(-0.5, 0.2), Some(false));
        assert_eq!(Better::Lower.first_is_better(1.0, 1.0), None);
        assert_eq!(parse_answer(" A\n"), Some(Answer::First));
        assert_eq!(parse_answer("2"), Some(Answer::Second));
        assert_eq!(parse_answer("skip"), Some(Answer::Skip));
        assert_eq!(parse_answer("maybe"), None);
    }
}
