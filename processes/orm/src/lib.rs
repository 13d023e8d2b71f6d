//! The orm process's state machine: the outcome reward model p(R_o | D_≻, o) (paper
//! Sec. III-A.2), a GP preference model with a Laplace approximation, and the active-learning
//! criterion that decides whether to query the human.
//!
//! For each outcome o_e it
//! 1. adds o_e to O,
//! 2. compares it with a partner outcome (the previous one by default: "two subsequent
//!    outcomes") and asks a [`Query`] if p(r≻s)·KL⁺ + p(s≻r)·KL⁻ > λ,
//! 3. publishes the [`RewardTable`] R̄(o_i) for every outcome so far, once the unanswered queries
//!    up to this episode number at most `orm.max_pending_queries` (0: Algorithm 1 exactly, the
//!    table waits for this episode's answer).
//!
//! In the "no ORM" baseline (`orm.space = "context_parameter"`) the same preference GP is put
//! on the context-parameter space x = (option, s, ω) instead of the outcome space.

use std::collections::{BTreeMap, BTreeSet, VecDeque};

use prefhrl_config::{Config, QueryPair, RewardModelSpace};
use prefhrl_prefgp::{PreferenceGp, PreferenceHyper};
use prefhrl_protocol::*;

/// Scale of the option coordinate in the no-ORM baseline's input (options are far apart unless
/// the fitted length-scale says otherwise).
const OPTION_COORDINATE_SCALE: f64 = 10.0;

pub struct OrmMachine {
    space: RewardModelSpace,
    lambda: f64,
    pair: QueryPair,
    query_initial: bool,
    hyper_every: u64,
    max_pending: usize,
    initial_episodes: u64,
    total: u64,
    model: PreferenceGp,
    /// Outcomes received but not yet added (they are added strictly in episode order).
    arrived: BTreeMap<u64, Box<Outcome>>,
    /// Outcome vectors o_e as sent in queries, by episode.
    outcomes: Vec<[f64; MAX_OUTCOME_DIM]>,
    outcome_len: usize,
    /// Episodes whose reward table is not yet published, in order.
    owed: VecDeque<u64>,
    /// Unanswered query ids (= episodes).
    unanswered: BTreeSet<u64>,
    /// Answers that arrived before their query was registered (replay order).
    early_answers: BTreeMap<u64, Preference>,
    /// Episodes for which a query was asked.
    queried: BTreeSet<u64>,
    n_preferences: u64,
    model_version: u64,
    published: u64,
}

impl OrmMachine {
    pub fn new(config: &Config, _run_id: u64) -> anyhow::Result<Self> {
        let dims = config.dims();
        let dim = match config.orm.space {
            RewardModelSpace::Outcome => dims.outcome as usize,
            RewardModelSpace::ContextParameter => 1 + (dims.context + dims.omega) as usize,
        };
        let hyper = PreferenceHyper { sigma_f: 1.0, sigma_h: 1.0 / std::f64::consts::SQRT_2, lengthscales: vec![1.0; dim] };
        Ok(OrmMachine {
            space: config.orm.space,
            lambda: config.orm.lambda * config.orm.lambda_unit,
            pair: config.orm.pair,
            query_initial: config.orm.query_initial_rollouts,
            hyper_every: config.orm.hyper_every,
            max_pending: config.orm.max_pending_queries as usize,
            initial_episodes: config.initial_episodes(),
            total: config.total_episodes(),
            model: PreferenceGp::new(dim, hyper)?,
            arrived: BTreeMap::new(),
            outcomes: Vec::new(),
            outcome_len: dims.outcome as usize,
            owed: VecDeque::new(),
            unanswered: BTreeSet::new(),
            early_answers: BTreeMap::new(),
            queried: BTreeSet::new(),
            n_preferences: 0,
            model_version: 0,
            published: 0,
        })
    }

    /// The preference model (for tests and the in-process runner's reports).
    pub fn model(&self) -> &PreferenceGp {
        &self.model
    }

    fn model_input(&self, o: &Outcome) -> Vec<f64> {
        match self.space {
            RewardModelSpace::Outcome => o.outcome[..o.outcome_len as usize].to_vec(),
            RewardModelSpace::ContextParameter => {
                let mut x = vec![o.option as f64 * OPTION_COORDINATE_SCALE];
                x.extend_from_slice(&o.context[..o.context_len as usize]);
                x.extend_from_slice(&o.omega[..o.omega_len as usize]);
                x
            }
        }
    }

    fn partner(&self, e: u64) -> Option<u64> {
        if e == 0 {
            return None;
        }
        match self.pair {
            QueryPair::Previous => Some(e - 1),
            QueryPair::Best => {
                let means = self.model.mean_at_outcomes();
                (0..e).max_by(|&a, &b| means[a as usize].total_cmp(&means[b as usize]))
            }
        }
    }

    fn add_outcome<O: Outbox>(&mut self, o: &Outcome, out: &mut O) {
        let e = o.header.episode;
        let _span = tracing::info_span!("orm_outcome", episode = e).entered();
        let x = self.model_input(o);
        if let Err(err) = self.model.add_outcome(&x) {
            tracing::warn!(%err, episode = e, "outcome rejected by the preference model");
        }
        let mut v = [0.0; MAX_OUTCOME_DIM];
        v[..self.outcome_len].copy_from_slice(&o.outcome[..self.outcome_len]);
        self.outcomes.push(v);
        if let Some(p) = self.partner(e) {
            let bootstrap = self.query_initial && e < self.initial_episodes;
            let (ask, gain) = if self.lambda <= 0.0 || bootstrap {
                // λ = 0 asks about every pair; the criterion is not computed (it is ≥ 0). So do
                // the initial rollouts with `orm.query_initial_rollouts`.
                (true, 0.0)
            } else {
                if let Err(err) = self.model.fit() {
                    tracing::warn!(%err, "preference model fit failed before the query decision");
                }
                match self.model.expected_information_gain(e as usize, p as usize) {
                    Ok(g) => (g > self.lambda, g),
                    Err(err) => {
                        tracing::warn!(%err, "information gain failed; asking");
                        (true, 0.0)
                    }
                }
            };
            if ask {
                let (first, second) = (self.outcomes[e as usize], self.outcomes[p as usize]);
                let n = self.outcome_len as u32;
                out.publish::<Query>(e, |q| {
                    q.query_id = e;
                    q.first = e;
                    q.second = p;
                    q.outcome_len = n;
                    q.first_outcome = first;
                    q.second_outcome = second;
                    q.expected_information_gain = gain;
                });
                self.queried.insert(e);
                self.unanswered.insert(e);
                if let Some(answer) = self.early_answers.remove(&e) {
                    self.apply_answer(&answer);
                }
            }
        }
        self.owed.push_back(e);
    }

    fn apply_answer(&mut self, p: &Preference) {
        if !self.unanswered.remove(&p.query_id) {
            return;
        }
        if p.skipped == 0 {
            let n = self.outcomes.len() as u64;
            if p.winner < n && p.loser < n {
                match self.model.add_preference(p.winner as usize, p.loser as usize) {
                    Ok(()) => self.n_preferences += 1,
                    Err(err) => tracing::warn!(%err, "preference rejected by the model"),
                }
            }
        }
    }

    /// Publishes every owed table whose queries are answered enough.
    fn publish_ready<O: Outbox>(&mut self, out: &mut O) {
        while let Some(&e) = self.owed.front() {
            let pending = self.unanswered.range(..=e).count();
            if pending > self.max_pending {
                break;
            }
            self.owed.pop_front();
            let _span = tracing::info_span!("orm_update", episode = e).entered();
            let learning = e + 1 >= self.initial_episodes;
            let hyper_due = e + 1 == self.initial_episodes
                || (learning && e + 1 > self.initial_episodes && (e + 1 - self.initial_episodes) % self.hyper_every == 0);
            if hyper_due && self.n_preferences > 0 {
                match self.model.fit_hyperparameters(&Default::default()) {
                    Ok(_) => {}
                    Err(err) => tracing::warn!(%err, "preference hyper-parameter fit failed; kept the old ones"),
                }
            }
            if let Err(err) = self.model.fit() {
                tracing::warn!(%err, "preference model fit failed; publishing the previous estimate");
            }
            self.model_version += 1;
            let means = self.model.mean_at_outcomes();
            let n = (e + 1) as usize;
            let (version, n_prefs, queried) = (self.model_version, self.n_preferences, self.queried.contains(&e));
            out.publish::<RewardTable>(e, |t| {
                t.model_version = version;
                t.n_preferences = n_prefs;
                t.n = n as u32;
                t.queried = queried as u32;
                for (slot, &m) in t.mean[..n].iter_mut().zip(means) {
                    *slot = if m.is_finite() { m } else { 0.0 };
                }
            });
            self.published = e + 1;
        }
    }
}

impl StateMachine for OrmMachine {
    fn process(&self) -> ProcessId {
        ProcessId::Orm
    }

    fn subscriptions(&self) -> &'static [Topic] {
        &[Topic::Outcome, Topic::Preference]
    }

    fn handle<O: Outbox>(&mut self, input: Input<'_>, out: &mut O) {
        match input {
            Input::Outcome(o) => {
                self.arrived.insert(o.header.episode, Box::new(*o));
                while let Some(next) = self.arrived.remove(&(self.outcomes.len() as u64)) {
                    self.add_outcome(&next, out);
                }
            }
            Input::Preference(p) => {
                if self.unanswered.contains(&p.query_id) {
                    self.apply_answer(p);
                } else if p.query_id >= self.outcomes.len() as u64 {
                    self.early_answers.insert(p.query_id, *p);
                }
            }
            _ => return,
        }
        self.publish_ready(out);
    }

    fn last_episode(&self) -> u64 {
        self.published
    }

    fn finished(&self) -> bool {
        self.published >= self.total
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::any::Any;

    #[derive(Default)]
    struct Recorder(Vec<(Topic, u64, Box<dyn Any>)>);

    impl Outbox for Recorder {
        fn publish<T: Message>(&mut self, episode: u64, fill: impl FnOnce(&mut T)) {
            let mut m = T::boxed_zeroed();
            fill(&mut m);
            self.0.push((T::TOPIC, episode, m as Box<dyn Any>));
        }
    }

    /// Runs `episodes` outcomes through the machine, answering every query at once (the better
    /// outcome is the one with the smaller Δp); returns the episodes that were queried.
    fn queried_episodes(config: &Config, episodes: u64) -> Vec<u64> {
        let mut m = OrmMachine::new(config, 1).unwrap();
        let mut out = Recorder::default();
        let mut asked = Vec::new();
        for e in 0..episodes {
            let mut o = Outcome::boxed_zeroed();
            o.header.episode = e;
            o.option = (e % 2) as u32;
            o.context_len = 1;
            o.omega_len = 6;
            o.outcome_len = 2;
            o.context[0] = 2.0 + (e % 8) as f64;
            o.outcome[0] = ((e as f64) * 0.77).sin().abs() * 3.0;
            o.outcome[1] = 6.0 + ((e as f64) * 0.31).cos() * 2.0;
            m.handle(Input::Outcome(&o), &mut out);
            let queries: Vec<Query> = out.0.iter().filter_map(|(t, _, b)| (*t == Topic::Query).then(|| *b.downcast_ref::<Query>().unwrap())).collect();
            for q in queries {
                asked.push(q.query_id);
                let mut p = Preference::boxed_zeroed();
                p.query_id = q.query_id;
                let first_better = q.first_outcome[0] < q.second_outcome[0];
                (p.winner, p.loser) = if first_better { (q.first, q.second) } else { (q.second, q.first) };
                out.0.clear();
                m.handle(Input::Preference(&p), &mut out);
            }
            let tables = out.0.iter().filter(|(t, ep, _)| *t == Topic::RewardTable && *ep == e).count();
            assert_eq!(tables, 1, "episode {e}: its reward table once its query is answered");
            out.0.clear();
        }
        asked
    }

    fn small_config(lambda: f64, bootstrap: bool) -> Config {
        let mut c = Config::default();
        c.ball.initial_rollouts_per_option = 4;
        c.run.rollouts = 6;
        c.orm.lambda = lambda;
        c.orm.query_initial_rollouts = bootstrap;
        c
    }

    #[test]
    fn lambda_zero_asks_every_pair() {
        assert_eq!(queried_episodes(&small_config(0.0, false), 14), (1..14).collect::<Vec<_>>());
    }

    #[test]
    fn bootstrap_asks_the_initial_pairs_only_when_lambda_is_out_of_reach() {
        // A threshold no expected KL reaches: only the initial rollouts (episodes 1..8) are asked.
        assert_eq!(queried_episodes(&small_config(1e6, true), 14), (1..8).collect::<Vec<_>>());
        assert!(queried_episodes(&small_config(1e6, false), 14).is_empty());
    }

    #[test]
    fn lambda_unit_scales_the_threshold() {
        let mut c = small_config(1e6, true);
        c.orm.lambda_unit = 1e-12;
        // λ · unit = 1e-6 nats: (almost) every learning-phase pair is informative enough.
        let asked = queried_episodes(&c, 14);
        assert!(asked.iter().filter(|&&e| e >= 8).count() >= 4, "{asked:?}");
    }
}
