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
//! Options beyond the paper (all off by default): `orm.bootstrap_queries` asks the first N pairs
//! regardless of λ; `orm.initial_sigma_f` and `orm.initial_lengthscales_from_span` set the prior
//! before the first hyper-parameter fit (σ_f, and ℓ_d = span of the outcomes so far);
//! `orm.hyper_at_preferences` adds fits when the preference count reaches given values;
//! `orm.lengthscale_span_bounds` bounds the fitted ℓ_d by multiples of the outcome span.
//! Scale of the criterion: the Laplace expected KL of one probit preference is 0.3 nats only
//! when the prior std of the utility difference is ≳ 2.2 × the preference noise, 0.9 nats only
//! at ≈ 100 × (exactly: ≤ ln 2), so λ ∈ {0.3, 0.5, 0.9} in nats asks few queries once the
//! model is calibrated.
//!
//! In the "no ORM" baseline (`orm.space = "context_parameter"`) the same preference GP is put
//! on the context-parameter space x = (option, s, ω) instead of the outcome space.

use std::collections::{BTreeMap, BTreeSet, VecDeque};

use prefhrl_config::{Config, QueryPair, RewardModelSpace};
use prefhrl_prefgp::{HyperOptions, PreferenceGp, PreferenceHyper};
use prefhrl_protocol::*;

/// Scale of the option coordinate in the no-ORM baseline's input (options are far apart unless
/// the fitted length-scale says otherwise).
const OPTION_COORDINATE_SCALE: f64 = 10.0;

pub struct OrmMachine {
    space: RewardModelSpace,
    lambda: f64,
    pair: QueryPair,
    query_initial: bool,
    bootstrap_queries: usize,
    hyper_every: u64,
    /// Preference counts at which the hyper-parameters are also fitted (ascending).
    hyper_at: Vec<u64>,
    /// Entries of `hyper_at` already used.
    hyper_at_done: usize,
    /// Span-based length-scales until the first hyper-parameter fit.
    span_lengthscales: bool,
    /// Whether the hyper-parameters have been fitted at least once.
    hyper_fitted: bool,
    /// Length-scale bounds as multiples of the span of the model inputs.
    lengthscale_span_bounds: [f64; 2],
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
        let hyper = PreferenceHyper { sigma_f: config.orm.initial_sigma_f, sigma_h: 1.0 / std::f64::consts::SQRT_2, lengthscales: vec![1.0; dim] };
        Ok(OrmMachine {
            space: config.orm.space,
            lambda: config.orm.lambda * config.orm.lambda_unit,
            pair: config.orm.pair,
            query_initial: config.orm.query_initial_rollouts,
            bootstrap_queries: config.orm.bootstrap_queries as usize,
            hyper_every: config.orm.hyper_every,
            hyper_at: {
                let mut v = config.orm.hyper_at_preferences.clone();
                v.sort_unstable();
                v.dedup();
                v
            },
            hyper_at_done: 0,
            span_lengthscales: config.orm.initial_lengthscales_from_span,
            hyper_fitted: false,
            lengthscale_span_bounds: config.orm.lengthscale_span_bounds,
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

    /// With `orm.initial_lengthscales_from_span`, before the first hyper-parameter fit: every
    /// length-scale is the span of the stored model inputs in its dimension (at least 1e-3), so
    /// the prior is on the scale of the data before any fit has seen it.
    fn apply_span_lengthscales(&mut self) {
        if !self.span_lengthscales || self.hyper_fitted || self.model.num_outcomes() < 2 {
            return;
        }
        let mut hyper = self.model.hyper().clone();
        hyper.lengthscales = self.input_spans();
        if hyper != *self.model.hyper() {
            if let Err(err) = self.model.set_hyper(hyper) {
                tracing::warn!(%err, "span length-scales rejected; kept the old ones");
            }
        }
    }

    /// The span (max − min, at least 1e-3; 1.0 without data) of the stored model inputs in
    /// each dimension.
    fn input_spans(&self) -> Vec<f64> {
        let dim = self.model.dim();
        let (mut lo, mut hi) = (vec![f64::INFINITY; dim], vec![f64::NEG_INFINITY; dim]);
        for i in 0..self.model.num_outcomes() {
            if let Some(x) = self.model.outcome(i) {
                for d in 0..dim {
                    lo[d] = lo[d].min(x[d]);
                    hi[d] = hi[d].max(x[d]);
                }
            }
        }
        (0..dim).map(|d| { let span = hi[d] - lo[d]; if span.is_finite() { span.max(1e-3) } else { 1.0 } }).collect()
    }

    /// True when the hyper-parameters are due because the preference count reached the next
    /// entry of `orm.hyper_at_preferences` (consumes every entry reached).
    fn preference_count_due(&mut self) -> bool {
        let mut due = false;
        while self.hyper_at_done < self.hyper_at.len() && self.n_preferences >= self.hyper_at[self.hyper_at_done] {
            self.hyper_at_done += 1;
            due = true;
        }
        due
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
            let bootstrap = (self.query_initial && e < self.initial_episodes) || self.queried.len() < self.bootstrap_queries;
            let (ask, gain) = if self.lambda <= 0.0 || bootstrap {
                // λ = 0 asks about every pair; the criterion is not computed (it is ≥ 0). So do
                // the initial rollouts with `orm.query_initial_rollouts`, and the first
                // `orm.bootstrap_queries` pairs.
                (true, 0.0)
            } else {
                self.apply_span_lengthscales();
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
            let count_due = self.preference_count_due();
            if (hyper_due || count_due) && self.n_preferences > 0 {
                self.apply_span_lengthscales();
                let [blo, bhi] = self.lengthscale_span_bounds;
                let opts = HyperOptions {
                    // The default bounds are the preference GP's own (spans of the compared outcomes).
                    lengthscale_bounds: ([blo, bhi] != [0.01, 100.0]).then(|| self.input_spans().iter().map(|&sp| (blo * sp, bhi * sp)).collect()),
                    ..HyperOptions::default()
                };
                match self.model.fit_hyperparameters(&opts) {
                    Ok(r) => tracing::debug!(episode = e, sigma_f = r.hyper.sigma_f, lengthscales = ?r.hyper.lengthscales, "preference hyper-parameters fitted"),
                    Err(err) => tracing::warn!(%err, "preference hyper-parameter fit failed; kept the old ones"),
                }
                self.hyper_fitted = true;
            }
            self.apply_span_lengthscales();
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
    fn bootstrap_queries_asks_the_first_pairs_only() {
        let mut c = small_config(1e6, false);
        c.orm.bootstrap_queries = 3;
        assert_eq!(queried_episodes(&c, 14), vec![1, 2, 3]);
    }

    /// Feeds `n` outcomes (Δp = e, v0 = 2e) and answers every query (smaller Δp wins).
    fn feed(m: &mut OrmMachine, n: u64) {
        let mut out = Recorder::default();
        for e in 0..n {
            let mut o = Outcome::boxed_zeroed();
            o.header.episode = e;
            o.context_len = 1;
            o.omega_len = 6;
            o.outcome_len = 2;
            o.outcome[0] = e as f64 * 0.5;
            o.outcome[1] = 2.0 * e as f64;
            m.handle(Input::Outcome(&o), &mut out);
            let qs: Vec<Query> = out.0.iter().filter_map(|(t, _, b)| (*t == Topic::Query).then(|| *b.downcast_ref::<Query>().unwrap())).collect();
            out.0.clear();
            for q in qs {
                let mut p = Preference::boxed_zeroed();
                p.query_id = q.query_id;
                (p.winner, p.loser) = if q.first_outcome[0] < q.second_outcome[0] { (q.first, q.second) } else { (q.second, q.first) };
                m.handle(Input::Preference(&p), &mut out);
            }
            out.0.clear();
        }
    }

    #[test]
    fn span_lengthscales_until_the_first_fit_then_fitted_at_the_preference_count() {
        let mut c = small_config(0.0, false);
        c.ball.initial_rollouts_per_option = 20; // the hyper_every schedule does not fire
        c.orm.initial_sigma_f = 7.0;
        c.orm.initial_lengthscales_from_span = true;
        c.orm.hyper_at_preferences = vec![6];
        c.orm.lengthscale_span_bounds = [0.05, 1.0];
        let mut m = OrmMachine::new(&c, 1).unwrap();
        feed(&mut m, 5); // 4 preferences: not yet fitted
        let h = m.model().hyper().clone();
        assert_eq!(h.sigma_f, 7.0);
        assert!((h.lengthscales[0] - 2.0).abs() < 1e-12 && (h.lengthscales[1] - 8.0).abs() < 1e-12, "{h:?}");
        let mut m = OrmMachine::new(&c, 1).unwrap();
        feed(&mut m, 8); // 7 preferences: fitted once at 6, within the span bounds
        let h = m.model().hyper().clone();
        assert_ne!(h.sigma_f, 7.0, "{h:?}");
        for (l, span) in h.lengthscales.iter().zip([3.5, 14.0]) {
            assert!(*l <= span * (1.0 + 1e-9) && *l >= 0.05 * span * (1.0 - 1e-9), "{h:?}");
        }
        // Without the options the prior stays at σ_f = 1, ℓ = 1 until the scheduled fit.
        let mut m = OrmMachine::new(&small_config(0.0, false), 1).unwrap();
        feed(&mut m, 3);
        assert_eq!(m.model().hyper().lengthscales, vec![1.0, 1.0]);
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
