//! The oracle process's state machines: where preferences come from.
//!
//! [`OracleMachine`] is the synthetic oracle of the paper's experiments (Sec. IV and docs/TASKS.md):
//! for a query (u, v) with true rewards R(u), R(v) it answers u ≻ v if R(u) + ε_u > R(v) + ε_v,
//! ε ~ N(0, σ²) drawn fresh per query from its own seeded RNG (σ = `oracle.noise_std`, 1 by
//! default). It is the only learning-side process that reads [`GroundTruth`].
//!
//! Queries are answered strictly in the order they were asked, each once both true rewards are
//! known, so the answers are a function of the seed alone.
//!
//! A person answers through [`human::HumanOracle`] (the query bookkeeping), shown in a terminal
//! ([`terminal`]) or a local web page ([`web`]); [`present`] builds what both show and [`draw`]
//! draws the rollouts. [`attach`] reads what an attaching oracle needs from the run's journal.

pub mod attach;
pub mod draw;
pub mod human;
pub mod present;
pub mod terminal;
pub mod web;

use std::collections::{BTreeMap, VecDeque};

use prefhrl_config::Config;
use prefhrl_protocol::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

pub struct OracleMachine {
    noise_std: f64,
    rng: ChaCha8Rng,
    true_reward: BTreeMap<u64, f64>,
    waiting: VecDeque<Query>,
    answered: u64,
}

impl OracleMachine {
    pub fn new(config: &Config, _run_id: u64) -> anyhow::Result<Self> {
        Ok(OracleMachine {
            noise_std: config.oracle.noise_std,
            rng: ChaCha8Rng::seed_from_u64(stream_seed(config.run.seed, ProcessId::Oracle)),
            true_reward: BTreeMap::new(),
            waiting: VecDeque::new(),
            answered: 0,
        })
    }

    /// Number of queries answered so far.
    pub fn answered(&self) -> u64 {
        self.answered
    }

    fn answer_ready<O: Outbox>(&mut self, out: &mut O) {
        while let Some(q) = self.waiting.front() {
            let (Some(&ra), Some(&rb)) = (self.true_reward.get(&q.first), self.true_reward.get(&q.second)) else {
                break;
            };
            let q = *q;
            self.waiting.pop_front();
            let ea: f64 = StandardNormal.sample(&mut self.rng);
            let eb: f64 = StandardNormal.sample(&mut self.rng);
            let first_wins = ra + self.noise_std * ea > rb + self.noise_std * eb;
            let (winner, loser) = if first_wins { (q.first, q.second) } else { (q.second, q.first) };
            out.publish::<Preference>(q.header.episode, |p| {
                p.query_id = q.query_id;
                p.winner = winner;
                p.loser = loser;
                p.skipped = 0;
            });
            self.answered += 1;
        }
    }
}

impl StateMachine for OracleMachine {
    fn process(&self) -> ProcessId {
        ProcessId::Oracle
    }

    fn subscriptions(&self) -> &'static [Topic] {
        &[Topic::GroundTruth, Topic::Query]
    }

    fn handle<O: Outbox>(&mut self, input: Input<'_>, out: &mut O) {
        match input {
            Input::GroundTruth(g) => {
                self.true_reward.insert(g.header.episode, g.true_reward);
            }
            Input::Query(q) => self.waiting.push_back(*q),
            _ => return,
        }
        self.answer_ready(out);
    }

    fn last_episode(&self) -> u64 {
        self.answered
    }
}
