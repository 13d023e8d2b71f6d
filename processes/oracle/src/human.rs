//! The human oracle: a person in a terminal compares the two outcomes of each query side by
//! side and answers which is better, or skips.
//!
//! [`HumanOracle`] is the state machine: it queues the queries it receives (in the order asked,
//! none dropped) and publishes the person's answer for the query at the head of the queue when
//! [`HumanOracle::answer`] is called. The terminal side is [`render_query`] and [`parse_answer`];
//! the `oracle human` binary reads lines from the terminal on its own thread and feeds them in.

use std::collections::{BTreeSet, VecDeque};

use prefhrl_config::{Config, Task};
use prefhrl_protocol::*;

/// What a person typed.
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

/// Names and units of the outcome dimensions o = φ(τ) of a task.
pub fn outcome_names(task: Task) -> &'static [&'static str] {
    match task {
        Task::BallThrow => &["distance to goal Δp [m]", "release speed v0 [m/s]"],
        Task::Grasp => &["horizontal displacement Δp_xy [m]", "vertical displacement Δp_z [m]", "orientation change Δq [rad]"],
    }
}

/// The two outcomes of a query side by side, and the prompt.
pub fn render_query(task: Task, q: &Query, waiting: usize) -> String {
    let names = outcome_names(task);
    let width = names.iter().map(|n| n.chars().count()).max().unwrap_or(0);
    // The outcome model leaves the criterion at 0 when λ = 0 (every pair is asked, nothing computed).
    let gain = if q.expected_information_gain > 0.0 {
        format!("expected information gain {:.3} nats", q.expected_information_gain)
    } else {
        "every pair is asked (λ = 0)".to_string()
    };
    let mut s = format!(
        "\nQuery {} ({} more waiting) — {}\n{:width$}   {:>14}   {:>14}\n",
        q.query_id,
        waiting,
        gain,
        "",
        format!("A: episode {}", q.first),
        format!("B: episode {}", q.second),
    );
    for (i, name) in names.iter().enumerate().take(q.outcome_len as usize) {
        let pad = width - name.chars().count();
        s.push_str(&format!("{name}{:pad$}   {:>14.3}   {:>14.3}\n", "", q.first_outcome[i], q.second_outcome[i]));
    }
    s.push_str("Which outcome is better? [a/b, s = skip, q = quit]: ");
    s
}

pub struct HumanOracle {
    task: Task,
    queue: VecDeque<Query>,
    seen: BTreeSet<u64>,
    answered: BTreeSet<u64>,
}

impl HumanOracle {
    pub fn new(config: &Config, _run_id: u64) -> anyhow::Result<Self> {
        Ok(HumanOracle { task: config.run.task, queue: VecDeque::new(), seen: BTreeSet::new(), answered: BTreeSet::new() })
    }

    /// The query the person is being asked, if any.
    pub fn current(&self) -> Option<&Query> {
        self.queue.front()
    }

    /// Queries waiting behind the current one.
    pub fn waiting(&self) -> usize {
        self.queue.len().saturating_sub(1)
    }

    pub fn task(&self) -> Task {
        self.task
    }

    /// Publishes the person's answer to the current query. Returns false if none is pending.
    pub fn answer<O: Outbox>(&mut self, answer: Answer, out: &mut O) -> bool {
        let Some(q) = self.queue.front().copied() else { return false };
        let (winner, loser, skipped) = match answer {
            Answer::First => (q.first, q.second, 0),
            Answer::Second => (q.second, q.first, 0),
            Answer::Skip => (q.first, q.second, 1),
            Answer::Quit => return false,
        };
        self.queue.pop_front();
        self.answered.insert(q.query_id);
        out.publish::<Preference>(q.header.episode, |p| {
            p.query_id = q.query_id;
            p.winner = winner;
            p.loser = loser;
            p.skipped = skipped;
        });
        true
    }
}

impl StateMachine for HumanOracle {
    fn process(&self) -> ProcessId {
        ProcessId::Oracle
    }

    fn subscriptions(&self) -> &'static [Topic] {
        &[Topic::Query, Topic::Preference]
    }

    fn handle<O: Outbox>(&mut self, input: Input<'_>, _out: &mut O) {
        match input {
            // A query is asked once; one answered before (e.g. by an earlier oracle session,
            // seen in the journal) is not asked again.
            Input::Query(q) if self.seen.insert(q.query_id) && !self.answered.contains(&q.query_id) => self.queue.push_back(*q),
            Input::Preference(p) => {
                self.answered.insert(p.query_id);
                self.queue.retain(|q| q.query_id != p.query_id);
            }
            _ => {}
        }
    }

    fn last_episode(&self) -> u64 {
        self.answered.len() as u64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn query(id: u64, first: u64, second: u64) -> Query {
        let mut q = *Query::boxed_zeroed();
        q.query_id = id;
        q.first = first;
        q.second = second;
        q.outcome_len = 2;
        q.first_outcome = [1.25, 7.5, 0.0];
        q.second_outcome = [4.0, 9.0, 0.0];
        q
    }

    #[test]
    fn answers_map_to_winner_and_loser_in_query_order() {
        let mut h = HumanOracle::new(&Config::default(), 0).unwrap();
        let mut out = SentLog::default();
        h.handle(Input::Query(&query(3, 3, 2)), &mut out);
        h.handle(Input::Query(&query(4, 4, 3)), &mut out);
        h.handle(Input::Query(&query(3, 3, 2)), &mut out); // duplicate: asked once
        assert_eq!(h.waiting(), 1);
        assert!(h.answer(Answer::Second, &mut out));
        assert!(h.answer(Answer::Skip, &mut out));
        assert!(!h.answer(Answer::First, &mut out), "nothing left to answer");
        let answers: Vec<&Preference> = out.of::<Preference>().collect();
        assert_eq!((answers[0].query_id, answers[0].winner, answers[0].loser, answers[0].skipped), (3, 2, 3, 0));
        assert_eq!((answers[1].query_id, answers[1].skipped), (4, 1));
    }

    #[test]
    fn a_query_answered_elsewhere_is_not_asked() {
        let mut h = HumanOracle::new(&Config::default(), 0).unwrap();
        let mut out = SentLog::default();
        let mut p = *Preference::boxed_zeroed();
        p.query_id = 5;
        h.handle(Input::Preference(&p), &mut out);
        h.handle(Input::Query(&query(5, 5, 4)), &mut out);
        assert!(h.current().is_none());
    }

    #[test]
    fn parses_and_renders() {
        assert_eq!(parse_answer(" A\n"), Some(Answer::First));
        assert_eq!(parse_answer("2"), Some(Answer::Second));
        assert_eq!(parse_answer("skip"), Some(Answer::Skip));
        assert_eq!(parse_answer("maybe"), None);
        let text = render_query(Task::BallThrow, &query(3, 3, 2), 0);
        assert!(text.contains("distance to goal") && text.contains("1.250") && text.contains("9.000"), "{text}");
    }
}
