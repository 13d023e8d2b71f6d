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
//! With `run.episodes_in_flight` = F > 1 the gating acts on e with the tables up to e − F, so
//! up to F outcomes are owed a table at a time; the orm then coalesces: it still adds each
//! outcome and decides its query on its own (step 2), but does the expensive part of step 3
//! (re-estimating every R̄(o_i), and the hyper-parameter fit when one of the batch's episodes
//! is due) once per batch of F, and publishes the batch's tables from that one update. An
//! outcome that overtakes the answer about its predecessor waits for it (with
//! `orm.max_pending_queries` = 0), so every query decision sees the same answers whatever the
//! timing. With F = 1 every batch is one table: Algorithm 1 exactly, as before.
//!
//! An answer counts once: it must name a query the orm asked and that query's pair; a second
//! answer, an answer to a query never asked or about another pair is counted
//! ([`OrmMachine::refused_answers`]), logged at WARN and dropped.
//!
//! Options beyond the paper (all off by default): `orm.bootstrap_queries` asks the first N pairs
//! regardless of λ; `orm.initial_sigma_f` and `orm.initial_lengthscales_from_span` set the prior
//! before the first hyper-parameter fit (σ_f, and ℓ_d = span of the outcomes so far);
//! `orm.hyper_at_preferences` adds fits when the preference count reaches given values;
//! `orm.lengthscale_span_bounds` bounds the fitted ℓ_d by multiples of the outcome span;
//! `orm.pair = "most_informative"` with `orm.information = "predictive"` picks the partner from
//! a pool by the answer's mutual information, and `orm.question_trend_std` widens that
//! information's variance where the fit pruned a slope (docs/ARCHITECTURE.md, "The reward
//! model's trend and its questions").
//! Scale of the criterion: the Laplace expected KL of one probit preference is 0.3 nats only
//! when the prior std of the utility difference is ≳ 2.2 × the preference noise, 0.9 nats only
//! at ≈ 100 × (exactly: ≤ ln 2), so λ ∈ {0.3, 0.5, 0.9} in nats asks few queries once the
//! model is calibrated.
//!
//! In the "no ORM" baseline (`orm.space = "context_parameter"`) the same preference GP is put
//! on the context-parameter space x = (option, s, ω) instead of the outcome space.

use std::collections::{BTreeMap, BTreeSet, VecDeque};

use prefhrl_config::{Config, LinearSlopePrior, PreferenceHyperFit, QueryInformation, QueryPair, QuestionTrend, RewardModelSpace};
use prefhrl_prefgp::{HyperOptions, PreferenceGp, PreferenceHyper};
use prefhrl_protocol::*;

/// Scale of the option coordinate in the no-ORM baseline's input (options are far apart unless
/// the fitted length-scale says otherwise).
const OPTION_COORDINATE_SCALE: f64 = 10.0;

pub struct OrmMachine {
    space: RewardModelSpace,
    lambda: f64,
    pair: QueryPair,
    /// `orm.information`: the expected KL (paper) or its predictive closed form.
    information: QueryInformation,
    /// The hyper-parameter search's options from `orm.hyper_fit`, `orm.min_sigma_ratio`,
    /// `orm.linear_slope_prior`, `orm.linear_slope_floor` and `orm.linear_slope_ceiling` (the length-scale bounds are set
    /// per fit, from the outcomes' spans).
    hyper_options: HyperOptions,
    query_initial: bool,
    bootstrap_queries: usize,
    /// `orm.query_outside_answers` (0: off): an outcome farther outside the box of the asked
    /// outcomes than this fraction of the box's width is asked about whatever λ says.
    query_outside: f64,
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
    /// F = `run.episodes_in_flight`: with F > 1 the reward tables go out in batches of up to F.
    in_flight: u64,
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
    /// Every query asked: id → its pair (first, second). An answer must name a query asked,
    /// once, with that pair.
    asked: BTreeMap<u64, (u64, u64)>,
    /// Answers refused (a second answer, a query never asked, a pair not the query's).
    refused_answers: u64,
    /// Episodes for which a query was asked.
    queried: BTreeSet<u64>,
    n_preferences: u64,
    model_version: u64,
    published: u64,
    /// `orm.pool_recent`, `orm.pool_spread` (pair = "most_informative").
    pool_recent: usize,
    pool_spread: usize,
    /// `orm.question_trend_std`, `orm.question_trend`.
    question_trend_std: f64,
    question_trend: QuestionTrend,
    /// `orm.max_queries` (0: no limit).
    max_queries: usize,
    /// `orm.pace_queries`.
    pace_queries: bool,
    /// `orm.budget_quantile` (0: off) and the best information of the latest outcomes.
    budget_quantile: f64,
    recent_gains: std::collections::VecDeque<f64>,
    /// The option of every added outcome, by episode.
    options: Vec<u32>,
    /// Whether the tables carry R̄'s posterior variance (`gating.target_noise_from_model` > 0).
    publish_variance: bool,
    /// Whether the tables carry R̄ as a function of the outcome (`RewardTable::weights`): only
    /// its users need it (`learner.model_iterations`, `gating.option_mean = "model"`).
    publish_weights: bool,
}

/// The partner pool of outcome e for `pair = "most_informative"`: the latest `recent` outcomes
/// before e, the outcome with the highest R̄ of each option (`means`, `options` indexed by
/// episode), and `spread` outcomes at evenly spaced episodes of the whole history 0..e;
/// ascending, without repeats.
pub fn query_pool(e: u64, options: &[u32], means: &[f64], recent: usize, spread: usize) -> Vec<u64> {
    let mut pool: Vec<u64> = (e.saturating_sub(recent as u64)..e).collect();
    let mut best: BTreeMap<u32, u64> = BTreeMap::new();
    for i in 0..e {
        let (Some(&k), Some(&m)) = (options.get(i as usize), means.get(i as usize)) else { continue };
        let entry = best.entry(k).or_insert(i);
        if m > means[*entry as usize] {
            *entry = i;
        }
    }
    pool.extend(best.values());
    pool.extend((0..spread as u64).map(|j| j * e / spread.max(1) as u64).filter(|&i| i < e));
    pool.sort_unstable();
    pool.dedup();
    pool
}

impl OrmMachine {
    pub fn new(config: &Config, _run_id: u64) -> anyhow::Result<Self> {
        let dims = config.dims();
        let dim = match config.orm.space {
            RewardModelSpace::Outcome => dims.outcome as usize,
            RewardModelSpace::ContextParameter => 1 + (dims.context + dims.omega) as usize,
        };
        let hyper = PreferenceHyper {
            sigma_f: config.orm.initial_sigma_f,
            sigma_h: 1.0 / std::f64::consts::SQRT_2,
            lengthscales: vec![1.0; dim],
            // `orm.linear_kernel`: slopes' prior std 1 until the first fit starts them at σ_h/span.
            linear: if config.orm.linear_kernel { vec![1.0; dim] } else { Vec::new() },
        };
        Ok(OrmMachine {
            space: config.orm.space,
            lambda: config.orm.lambda * config.orm.lambda_unit,
            pair: config.orm.pair,
            information: config.orm.information,
            hyper_options: {
                let base = match config.orm.hyper_fit {
                    PreferenceHyperFit::Default => HyperOptions::default(),
                    PreferenceHyperFit::Fast => HyperOptions::fast(),
                };
                HyperOptions {
                    ratio_bounds: (config.orm.min_sigma_ratio, base.ratio_bounds.1),
                    tie_linear: config.orm.linear_slope_prior == LinearSlopePrior::Shared,
                    linear_floor: config.orm.linear_slope_floor,
                    linear_ceiling: config.orm.linear_slope_ceiling,
                    ..base
                }
            },
            query_initial: config.orm.query_initial_rollouts,
            bootstrap_queries: config.orm.bootstrap_queries as usize,
            query_outside: config.orm.query_outside_answers,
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
            in_flight: u64::from(config.run.episodes_in_flight.max(1)),
            initial_episodes: config.initial_episodes(),
            total: config.total_episodes(),
            model: PreferenceGp::new(dim, hyper)?,
            arrived: BTreeMap::new(),
            outcomes: Vec::new(),
            outcome_len: dims.outcome as usize,
            owed: VecDeque::new(),
            unanswered: BTreeSet::new(),
            early_answers: BTreeMap::new(),
            asked: BTreeMap::new(),
            refused_answers: 0,
            queried: BTreeSet::new(),
            n_preferences: 0,
            model_version: 0,
            published: 0,
            pool_recent: config.orm.pool_recent as usize,
            pool_spread: config.orm.pool_spread as usize,
            question_trend_std: config.orm.question_trend_std,
            question_trend: config.orm.question_trend,
            max_queries: config.orm.max_queries as usize,
            pace_queries: config.orm.pace_queries,
            budget_quantile: config.orm.budget_quantile,
            recent_gains: std::collections::VecDeque::new(),
            options: Vec::new(),
            publish_variance: config.gating.target_noise_from_model > 0.0,
            publish_weights: config.learner.model_iterations > 0 || config.gating.option_mean == prefhrl_config::OptionMean::Model,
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

    /// `orm.question_trend_std` = a as the pair difference's extra variance per outcome unit²
    /// in each model input dimension d: with `question_trend = "floor"` what the trend's prior
    /// variance lacks of (a σ_h / span_d)², max(0, (a σ_h / span_d)² − w_d²) with w_d the
    /// fitted slope std of the linear term (0 without one): a dimension whose slope the fit
    /// kept is left as the posterior has it, a pruned one is as uncertain as the floor says;
    /// with `"added"` (a σ_h / span_d)² in every dimension. Empty when a = 0.
    fn question_trend_variance(&self) -> Vec<f64> {
        if self.question_trend_std <= 0.0 {
            return Vec::new();
        }
        let hyper = self.model.hyper();
        let scale = self.question_trend_std * hyper.sigma_h;
        self.input_spans()
            .iter()
            .enumerate()
            .map(|(d, span)| {
                let floor = (scale / span).powi(2);
                match self.question_trend {
                    QuestionTrend::Added => floor,
                    QuestionTrend::Floor => {
                        let w = hyper.linear.get(d).copied().unwrap_or(0.0);
                        (floor - w * w).max(0.0)
                    }
                }
            })
            .collect()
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

    /// The partner of outcome e for `pair` = previous / best; for most_informative the
    /// previous outcome (the pool is searched in `add_outcome`).
    fn partner(&self, e: u64) -> Option<u64> {
        if e == 0 {
            return None;
        }
        match self.pair {
            QueryPair::Previous | QueryPair::MostInformative => Some(e - 1),
            QueryPair::Best => {
                let means = self.model.mean_at_outcomes();
                (0..e).max_by(|&a, &b| means[a as usize].total_cmp(&means[b as usize]))
            }
        }
    }

    /// Adds the arrived outcomes in episode order, o_e once at most `orm.max_pending_queries`
    /// of the queries before e are unanswered: the query decision for o_e (and the model it
    /// uses) then sees the same answers whatever the timing. With F = 1 this always holds when
    /// o_e arrives (the gating acted on e with the table of e − 1, which waited for them);
    /// with F > 1 o_e can overtake the answer about o_{e−1}, and waits for it here.
    fn add_arrived_outcomes<O: Outbox>(&mut self, out: &mut O) {
        loop {
            let next = self.outcomes.len() as u64;
            if !self.arrived.contains_key(&next) || self.unanswered.range(..next).count() > self.max_pending {
                return;
            }
            let Some(o) = self.arrived.remove(&next) else { return };
            self.add_outcome(&o, out);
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
        self.options.push(o.option);
        let budget_left = self.max_queries == 0 || (self.queried.len() < self.max_queries && self.queried.len() < self.paced_budget(e));
        let selective = self.budget_quantile > 0.0 && self.max_queries > 0 && self.pace_queries && self.pair == QueryPair::MostInformative;
        if let Some(previous) = self.partner(e) {
            let bootstrap = (self.query_initial && e < self.initial_episodes) || self.queried.len() < self.bootstrap_queries;
            if selective && !bootstrap {
                if self.queried.len() < self.max_queries {
                    self.ask_selectively(e, previous, out);
                }
            } else if budget_left {
                let informative = self.pair == QueryPair::MostInformative && !bootstrap;
                let (ask, p, gain) = if (self.lambda <= 0.0 && !informative) || bootstrap {
                    // λ = 0 asks about every pair; the criterion is not computed (it is ≥ 0). So do
                    // the initial rollouts with `orm.query_initial_rollouts`, and the first
                    // `orm.bootstrap_queries` pairs (against the previous outcome: the model is
                    // too young to rank partners).
                    (true, previous, 0.0)
                } else {
                    match self.best_partner(e, previous, informative) {
                        Some((q, g)) => (g > self.lambda, q, g),
                        // No partner could be scored: asked, as with λ = 0.
                        None => (true, previous, 0.0),
                    }
                };
                let outside = !ask && self.query_outside > 0.0 && self.outside_asked_box(&v);
                if outside {
                    tracing::debug!(episode = e, gain, "outcome outside the asked outcomes' box: asked whatever λ");
                }
                if ask || outside {
                    self.ask(e, p, gain, out);
                }
            }
        }
        self.owed.push_back(e);
    }

    /// The partner of outcome e whose answer carries the most information, and that
    /// information (the pool of `orm.pair = "most_informative"`, or the previous outcome);
    /// `None` if no partner could be scored.
    fn best_partner(&mut self, e: u64, previous: u64, informative: bool) -> Option<(u64, f64)> {
        self.apply_span_lengthscales();
        // The predictive criterion reads the last fit; it needs a refit only if answers
        // arrived since.
        let needs_fit = self.information == QueryInformation::ExpectedKl || self.model.pending_preferences() > 0;
        if needs_fit && let Err(err) = self.model.fit() {
            tracing::warn!(%err, "preference model fit failed before the query decision");
        }
        let pool = if informative {
            query_pool(e, &self.options, self.model.mean_at_outcomes(), self.pool_recent, self.pool_spread)
        } else {
            vec![previous]
        };
        let gains: Vec<_> = match self.information {
            QueryInformation::ExpectedKl => pool.iter().map(|&q| self.model.expected_information_gain(e as usize, q as usize)).collect(),
            QueryInformation::Predictive => {
                let partners: Vec<usize> = pool.iter().map(|&q| q as usize).collect();
                self.model.answer_information_with_trend(e as usize, &partners, &self.question_trend_variance())
            }
        };
        let mut best: Option<(u64, f64)> = None;
        for (&q, gain) in pool.iter().zip(gains) {
            match gain {
                Ok(g) if best.is_none_or(|(_, b)| g > b) => best = Some((q, g)),
                Ok(_) => {}
                Err(err) => tracing::warn!(%err, partner = q, "information gain failed"),
            }
        }
        best
    }

    /// `orm.budget_quantile` = q: outcome e's best partner is asked about if a paced query is
    /// due (allowance a = min(B, ⌈B·(e + 1)/E⌉) − asked ≥ 1) and its information is at least the
    /// q-quantile of the best information of the latest ⌈2E/B⌉ outcomes, or if two are due
    /// (the budget is not left unspent: a query waits at most about one pacing interval for a
    /// better outcome). λ still applies (information > λ). An outcome no partner of which
    /// could be scored is asked about (against the previous outcome) whenever a query is due.
    fn ask_selectively<O: Outbox>(&mut self, e: u64, previous: u64, out: &mut O) {
        let allowance = self.paced_budget(e).min(self.max_queries).saturating_sub(self.queried.len());
        let Some((p, gain)) = self.best_partner(e, previous, true) else {
            if allowance >= 1 {
                self.ask(e, previous, 0.0, out);
            }
            return;
        };
        let threshold = quantile(self.recent_gains.make_contiguous(), self.budget_quantile);
        let window = (2 * self.total).div_ceil(self.max_queries.max(1) as u64).max(1) as usize;
        self.recent_gains.push_back(gain);
        while self.recent_gains.len() > window {
            self.recent_gains.pop_front();
        }
        let informative_enough = threshold.is_none_or(|t| gain >= t);
        if gain > self.lambda && (allowance >= 2 || (allowance >= 1 && informative_enough)) {
            self.ask(e, p, gain, out);
        }
    }

    /// Publishes the query (e, p) and records it as asked.
    fn ask<O: Outbox>(&mut self, e: u64, p: u64, gain: f64, out: &mut O) {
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
        self.asked.insert(e, (e, p));
        if let Some(answer) = self.early_answers.remove(&e) {
            self.take_answer(&answer);
        }
    }

    /// Whether outcome `o` lies outside the box of the outcomes named by the queries asked so
    /// far (per dimension their min and max), widened on each side by `orm.query_outside_answers`
    /// times its width: there R̄ rests on the kernel's extrapolation alone (the linear trend of
    /// a few answers), which the Laplace posterior can be confident about and wrong. No query
    /// asked yet: false.
    fn outside_asked_box(&self, o: &[f64; MAX_OUTCOME_DIM]) -> bool {
        let d = self.outcome_len;
        let mut lo = [f64::INFINITY; MAX_OUTCOME_DIM];
        let mut hi = [f64::NEG_INFINITY; MAX_OUTCOME_DIM];
        for &(a, b) in self.asked.values() {
            for x in [a, b] {
                let Some(v) = self.outcomes.get(x as usize) else { continue };
                for j in 0..d {
                    lo[j] = lo[j].min(v[j]);
                    hi[j] = hi[j].max(v[j]);
                }
            }
        }
        (0..d).any(|j| {
            let w = self.query_outside * (hi[j] - lo[j]);
            lo[j] <= hi[j] && (o[j] < lo[j] - w || o[j] > hi[j] + w)
        })
    }

    /// The queries allowed up to and including episode e: the whole budget, or with
    /// `orm.pace_queries` max(bootstrap, ⌈B·(e + 1)/E⌉).
    fn paced_budget(&self, e: u64) -> usize {
        if !self.pace_queries || self.max_queries == 0 {
            return usize::MAX;
        }
        let share = (self.max_queries as u64 * (e + 1)).div_ceil(self.total.max(1)) as usize;
        share.max(self.bootstrap_queries)
    }

    /// Answers refused so far (each logged at WARN): a second answer to a query, an answer to
    /// a query never asked, or one whose pair is not the query's.
    pub fn refused_answers(&self) -> u64 {
        self.refused_answers
    }

    /// Applies an answer to an asked query if it is the first and names the query's pair;
    /// otherwise counts it, logs a WARN and drops it.
    fn take_answer(&mut self, p: &Preference) {
        let Some(&(first, second)) = self.asked.get(&p.query_id) else {
            return self.refuse(p, "answers a query that was never asked");
        };
        if !self.unanswered.contains(&p.query_id) {
            return self.refuse(p, "is a second answer to the query (the first one stands)");
        }
        let pair_ok = p.skipped != 0 || (p.winner == first && p.loser == second) || (p.winner == second && p.loser == first);
        if !pair_ok {
            return self.refuse(p, "names outcomes other than the query's pair");
        }
        self.apply_answer(p);
    }

    fn refuse(&mut self, p: &Preference, why: &str) {
        self.refused_answers += 1;
        tracing::warn!(
            query = p.query_id,
            winner = p.winner,
            loser = p.loser,
            skipped = p.skipped,
            sender = p.header.sender,
            sequence = p.header.sequence,
            refused = self.refused_answers,
            "answer refused: it {why}; dropped"
        );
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

    /// True when the reward table of episode `e` may go out: at most `orm.max_pending_queries`
    /// of the queries up to e are unanswered.
    fn table_ready(&self, e: u64) -> bool {
        self.unanswered.range(..=e).count() <= self.max_pending
    }

    /// Publishes the owed tables that are ready.
    ///
    /// With F = 1 (Algorithm 1) each table as soon as its queries are answered enough, after its
    /// own model update. With F > 1 the owed tables go out together, after one model update
    /// (the re-estimate of every R̄(o_i), and the hyper-parameter fit if one of them is due),
    /// once the batch is complete: F tables are owed (the gating acts on e only with the
    /// tables up to e − F, so no further outcome can arrive before one is published) or the
    /// run's last outcome is in, and the last owed table is ready. The batches are therefore the
    /// same whatever the arrival order, and a table is never more than F − 1 outcomes behind
    /// the outcomes the physics produced.
    fn publish_ready<O: Outbox>(&mut self, out: &mut O) {
        if self.in_flight <= 1 {
            while let Some(&e) = self.owed.front() {
                if !self.table_ready(e) {
                    break;
                }
                self.owed.pop_front();
                self.publish_batch(&[e], out);
            }
            return;
        }
        let Some(&last) = self.owed.back() else { return };
        let complete = self.owed.len() as u64 >= self.in_flight || last + 1 >= self.total;
        if complete && self.table_ready(last) {
            let batch: Vec<u64> = self.owed.drain(..).collect();
            self.publish_batch(&batch, out);
        }
    }

    /// The reward tables of the `batch` of owed episodes (ascending), all from one model update.
    ///
    /// With F = 1 the hyper-parameters are fitted first when due (Algorithm 1: the table of a
    /// due episode uses the new ones). With F > 1 the tables go out first and the due fit comes
    /// after them, for the next batch: its hyper-parameters are at most one batch (F episodes)
    /// stale, and the fit runs while the gating integrates the tables (and fits its own) on
    /// the other core instead of before it. A batch that ends the run skips the fit (no table
    /// would use it).
    fn publish_batch<O: Outbox>(&mut self, batch: &[u64], out: &mut O) {
        let (Some(&first), Some(&last)) = (batch.first(), batch.last()) else { return };
        let hyper_due = batch.iter().any(|&e| self.hyper_due(e));
        let count_due = self.preference_count_due();
        let due = (hyper_due || count_due) && self.n_preferences > 0;
        let deferred = self.in_flight > 1;
        {
            let _span = tracing::info_span!("orm_update", episode = last, first, tables = batch.len()).entered();
            if due && !deferred {
                self.fit_hyperparameters(last);
            }
            self.apply_span_lengthscales();
            if let Err(err) = self.model.fit() {
                tracing::warn!(%err, "preference model fit failed; publishing the previous estimate");
            }
            self.model_version += 1;
        }
        let means = self.model.mean_at_outcomes();
        let variances = if self.publish_variance { self.model.variance_at_outcomes() } else { Vec::new() };
        // R̄ as a function of the outcome (`RewardTable::weights`), for whoever scores outcomes
        // that were never observed; only a model on the outcome space has one.
        let weights = if self.publish_weights && self.space == RewardModelSpace::Outcome { self.model.outcome_weights() } else { Vec::new() };
        let slopes = if weights.is_empty() { Vec::new() } else { self.model.linear_coefficients() };
        let slope_cov = if slopes.is_empty() { Vec::new() } else { self.model.linear_slope_covariance() };
        let hyper = self.model.hyper().clone();
        let support: Vec<&[f64]> = (0..weights.len()).filter_map(|i| self.model.outcome(i)).collect();
        let (version, n_prefs) = (self.model_version, self.n_preferences);
        for &e in batch {
            let n = (e + 1) as usize;
            let queried = self.queried.contains(&e);
            out.publish::<RewardTable>(e, |t| {
                t.model_version = version;
                t.n_preferences = n_prefs;
                t.n = n as u32;
                t.queried = queried as u32;
                for (slot, &m) in t.mean[..n].iter_mut().zip(means) {
                    *slot = if m.is_finite() { m } else { 0.0 };
                }
                for (slot, &v) in t.variance[..n].iter_mut().zip(&variances) {
                    *slot = if v.is_finite() && v >= 0.0 { v } else { 0.0 };
                }
                let d = hyper.lengthscales.len().min(MAX_OUTCOME_DIM);
                let usable = !weights.is_empty()
                    && weights.len() == support.len()
                    && weights.len() <= MAX_OUTCOMES
                    && weights.iter().all(|b| b.is_finite())
                    && hyper.sigma_f > 0.0
                    && hyper.lengthscales.iter().all(|l| *l > 0.0 && l.is_finite())
                    && slopes.iter().all(|c| c.is_finite());
                if usable {
                    t.outcome_len = d as u32;
                    t.n_support = weights.len() as u32;
                    t.weights[..weights.len()].copy_from_slice(&weights);
                    for (slot, x) in t.support.iter_mut().zip(&support) {
                        slot[..d].copy_from_slice(&x[..d]);
                    }
                    t.kernel_sigma_f = hyper.sigma_f;
                    t.kernel_lengthscales[..d].copy_from_slice(&hyper.lengthscales[..d]);
                    for (slot, c) in t.linear_slopes[..d].iter_mut().zip(&slopes) {
                        *slot = *c;
                    }
                    if slope_cov.len() == d * d && slope_cov.iter().all(|c| c.is_finite()) {
                        for i in 0..d {
                            t.linear_slope_cov[i * MAX_OUTCOME_DIM..i * MAX_OUTCOME_DIM + d].copy_from_slice(&slope_cov[i * d..(i + 1) * d]);
                        }
                    }
                }
            });
        }
        debug_assert!(first <= last, "a batch is ascending");
        self.published = last + 1;
        if due && deferred && self.published < self.total {
            let _span = tracing::info_span!("orm_hyper_fit", episode = last).entered();
            self.fit_hyperparameters(last);
        }
    }

    /// True when the schedule fits the hyper-parameters with the table of episode `e`: at the
    /// last initial rollout, then every `orm.hyper_every` learning rollouts.
    fn hyper_due(&self, e: u64) -> bool {
        let learning = e + 1 >= self.initial_episodes;
        e + 1 == self.initial_episodes || (learning && e + 1 > self.initial_episodes && (e + 1 - self.initial_episodes) % self.hyper_every == 0)
    }

    /// Fits the preference GP's hyper-parameters (θ = σ_f, ℓ_d) by maximising the Laplace
    /// evidence; on failure the old ones are kept.
    fn fit_hyperparameters(&mut self, episode: u64) {
        self.apply_span_lengthscales();
        if !self.hyper_fitted && !self.model.hyper().linear.is_empty() {
            // The first fit starts the linear term's slopes at σ_h per outcome span: a change
            // across the span moves the utility by one noise unit.
            let mut hyper = self.model.hyper().clone();
            hyper.linear = self.input_spans().iter().map(|s| hyper.sigma_h / s).collect();
            if let Err(err) = self.model.set_hyper(hyper) {
                tracing::warn!(%err, "initial linear slopes rejected; kept the old ones");
            }
        }
        let [blo, bhi] = self.lengthscale_span_bounds;
        let opts = HyperOptions {
            // The default bounds are the preference GP's own (spans of the compared outcomes).
            lengthscale_bounds: ([blo, bhi] != [0.01, 100.0]).then(|| self.input_spans().iter().map(|&sp| (blo * sp, bhi * sp)).collect()),
            ..self.hyper_options.clone()
        };
        match self.model.fit_hyperparameters(&opts) {
            Ok(r) => tracing::debug!(episode, sigma_f = r.hyper.sigma_f, lengthscales = ?r.hyper.lengthscales, "preference hyper-parameters fitted"),
            Err(err) => tracing::warn!(%err, "preference hyper-parameter fit failed; kept the old ones"),
        }
        self.hyper_fitted = true;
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
            }
            Input::Preference(p) => {
                if self.asked.contains_key(&p.query_id) {
                    self.take_answer(p);
                } else if p.query_id >= self.outcomes.len() as u64 && (p.query_id as usize) < MAX_OUTCOMES {
                    // Its query is not asked yet (a replay delivers topics in journal order).
                    if self.early_answers.contains_key(&p.query_id) {
                        self.refuse(p, "is a second answer to a query not asked yet");
                    } else {
                        self.early_answers.insert(p.query_id, *p);
                    }
                } else {
                    self.refuse(p, "answers a query that was never asked");
                }
            }
            _ => return,
        }
        self.add_arrived_outcomes(out);
        self.publish_ready(out);
    }

    fn last_episode(&self) -> u64 {
        self.published
    }

    fn finished(&self) -> bool {
        self.published >= self.total
    }
}

/// The q-quantile (0 < q ≤ 1) of `values` by the nearest rank (the ⌈q·n⌉-th smallest); `None`
/// if there are none.
pub fn quantile(values: &[f64], q: f64) -> Option<f64> {
    if values.is_empty() {
        return None;
    }
    let mut v: Vec<f64> = values.to_vec();
    v.sort_by(f64::total_cmp);
    let rank = ((q * v.len() as f64).ceil() as usize).clamp(1, v.len());
    Some(v[rank - 1])
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Runs `episodes` outcomes through the machine, answering every query at once (the better
    /// outcome is the one with the smaller Δp); returns the episodes that were queried.
    fn queried_episodes(config: &Config, episodes: u64) -> Vec<u64> {
        queried_episodes_of(config, episodes, &test_outcome)
    }

    /// [`queried_episodes`] with the outcome of each episode from `outcome`.
    fn queried_episodes_of(config: &Config, episodes: u64, outcome: &dyn Fn(u64) -> Box<Outcome>) -> Vec<u64> {
        let mut m = OrmMachine::new(config, 1).unwrap();
        let mut out = SentLog::default();
        let mut asked = Vec::new();
        for e in 0..episodes {
            let o = outcome(e);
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

    /// `orm.query_outside_answers`: with a threshold no pair reaches, after the bootstrap
    /// queries only an outcome beyond the asked outcomes' box (widened by the fraction of its
    /// width) is asked about: one between earlier outcomes is not, nor one just beyond a box
    /// that an earlier far outcome has widened.
    #[test]
    fn an_outcome_outside_the_asked_box_is_asked_whatever_lambda() {
        let outcome = |e: u64| -> Box<Outcome> {
            let mut o = test_outcome(e);
            match e {
                // Between two of the bootstrap's outcomes: inside their box.
                5..10 => {
                    let (a, b) = (test_outcome(e - 5), test_outcome(e - 4));
                    for j in 0..2 {
                        o.outcome[j] = 0.5 * (a.outcome[j] + b.outcome[j]);
                    }
                }
                10 => o.outcome[1] = 20.0,
                11 => o.outcome[1] = 7.0,
                12 => o.outcome[1] = 21.0,
                _ => {}
            }
            o
        };
        let mut c = small_config(1e6, false);
        c.orm.bootstrap_queries = 4;
        assert_eq!(queried_episodes_of(&c, 13, &outcome), vec![1, 2, 3, 4]);
        c.orm.query_outside_answers = 0.25;
        assert_eq!(queried_episodes_of(&c, 13, &outcome), vec![1, 2, 3, 4, 10]);
    }

    #[test]
    fn bootstrap_queries_asks_the_first_pairs_only() {
        let mut c = small_config(1e6, false);
        c.orm.bootstrap_queries = 3;
        assert_eq!(queried_episodes(&c, 14), vec![1, 2, 3]);
    }

    /// Feeds `n` outcomes (Δp = e, v0 = 2e) and answers every query (smaller Δp wins).
    fn feed(m: &mut OrmMachine, n: u64) {
        let mut out = SentLog::default();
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

    /// Every table carries R̄ as a function of the outcome (weights on its outcomes and the
    /// kernel): evaluated at the table's own outcomes through `Surrogate::preference_mean` (what
    /// gating and the learner use) it gives the table's means, and at a new outcome the
    /// preference model's predictive mean.
    #[test]
    fn the_table_weights_reproduce_the_posterior_mean() {
        for linear in [false, true] {
            table_weights_reproduce_the_posterior_mean(linear);
        }
    }

    /// The same with and without the kernel's linear term (`orm.linear_kernel`: its slopes
    /// travel in `RewardTable::linear_slopes`).
    fn table_weights_reproduce_the_posterior_mean(linear: bool) {
        let mut c = small_config(0.0, false);
        c.learner.model_iterations = 1;
        c.orm.linear_kernel = linear;
        let mut m = OrmMachine::new(&c, 1).unwrap();
        let mut out = SentLog::default();
        let mut last: Option<RewardTable> = None;
        for e in 0..14u64 {
            let mut o = test_outcome(e);
            o.header.episode = e;
            m.handle(Input::Outcome(&o), &mut out);
            loop {
                let sent = std::mem::take(&mut out.0);
                if sent.is_empty() {
                    break;
                }
                for (t, _, b) in sent {
                    match t {
                        Topic::Query => m.handle(Input::Preference(&answer(b.downcast_ref::<Query>().unwrap())), &mut out),
                        Topic::RewardTable => last = Some(*b.downcast_ref::<RewardTable>().unwrap()),
                        _ => {}
                    }
                }
            }
        }
        let t = last.expect("tables were published");
        assert_eq!((t.outcome_len, t.n_support), (2, t.n));
        let mut d = Dataset::boxed_zeroed();
        let g = &mut d.surrogate;
        g.kind = SurrogateKind::PreferenceMean as u32;
        (g.outcome_len, g.n_support, g.sigma_f) = (t.outcome_len, t.n_support, t.kernel_sigma_f);
        g.lengthscales = t.kernel_lengthscales;
        g.linear_slopes = t.linear_slopes;
        assert_eq!(t.linear_slopes[..2].iter().any(|c| *c != 0.0), linear, "{:?}", t.linear_slopes);
        g.support = t.support;
        g.weights = t.weights;
        for i in 0..t.n as usize {
            let r = g.preference_mean(&t.support[i][..2]);
            assert!((r - t.mean[i]).abs() < 1e-6 * (1.0 + t.mean[i].abs()), "outcome {i}: {r} vs {}", t.mean[i]);
        }
        let o = [1.3, 4.2];
        let (mu, _) = m.model().predict(&o).unwrap();
        assert!((g.preference_mean(&o) - mu).abs() < 1e-9 * (1.0 + mu.abs()));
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

    #[test]
    fn the_pool_holds_the_latest_each_options_best_and_a_spread() {
        let options = [0, 1, 0, 1, 0, 1, 0, 1, 0, 1];
        let means = [0.0, 5.0, 9.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        assert_eq!(query_pool(10, &options, &means, 2, 2), vec![0, 1, 2, 5, 8, 9]);
        assert_eq!(query_pool(1, &options, &means, 4, 4), vec![0]);
        assert!(query_pool(0, &options, &means, 4, 4).is_empty());
    }

    /// With `pair = "most_informative"` every query compares the new outcome with the pool
    /// member of the largest expected information gain: checked against the gain of every
    /// earlier outcome computed one by one on the same fitted model (the pool holds them all).
    /// The same with `orm.information = "predictive"` (the answer's mutual information from the
    /// pair's predictive distribution).
    #[test]
    fn the_most_informative_partner_is_the_brute_force_argmax() {
        most_informative_partner_is_the_brute_force_argmax(QueryInformation::ExpectedKl, None);
        most_informative_partner_is_the_brute_force_argmax(QueryInformation::Predictive, None);
    }

    /// The same with `orm.question_trend_std` (a linear kernel; both ways of widening): the
    /// brute force widens each pair's predictive variance by Σ_d v_d Δo_d², v_d = (a σ_h /
    /// span_d)² (`added`) or max(0, (a σ_h / span_d)² − w_d²) (`floor`), from the stored
    /// outcomes' spans and the fitted slope stds.
    #[test]
    fn the_question_trend_pick_is_the_brute_force_argmax() {
        for trend in [QuestionTrend::Added, QuestionTrend::Floor] {
            most_informative_partner_is_the_brute_force_argmax(QueryInformation::Predictive, Some((1.5, trend)));
        }
    }

    fn most_informative_partner_is_the_brute_force_argmax(information: QueryInformation, trend: Option<(f64, QuestionTrend)>) {
        let mut c = small_config(1e-6, false);
        c.orm.pair = QueryPair::MostInformative;
        c.orm.information = information;
        if let Some((a, mode)) = trend {
            c.orm.linear_kernel = true;
            c.orm.question_trend_std = a;
            c.orm.question_trend = mode;
        }
        c.orm.pool_recent = 1000;
        c.orm.bootstrap_queries = 4;
        let mut m = OrmMachine::new(&c, 1).unwrap();
        let mut out = SentLog::default();
        let mut checked = 0;
        for e in 0..24 {
            m.handle(Input::Outcome(&test_outcome(e)), &mut out);
            for (_, _, b) in out.take() {
                let Some(q) = b.downcast_ref::<Query>() else { continue };
                if m.queried.len() > c.orm.bootstrap_queries as usize {
                    let gain = |p: u64| match information {
                        QueryInformation::ExpectedKl => m.model().expected_information_gain(e as usize, p as usize).unwrap(),
                        QueryInformation::Predictive => match trend {
                            None => m.model().answer_information(e as usize, p as usize).unwrap(),
                            Some((a, mode)) => {
                                let gp = m.model();
                                let (r, s) = (gp.outcome(e as usize).unwrap(), gp.outcome(p as usize).unwrap());
                                let dim = r.len();
                                let (mu, cov) = gp.predict_pair(r, s).unwrap();
                                let mut var = cov[0][0] + cov[1][1] - 2.0 * cov[0][1];
                                for d in 0..dim {
                                    let xs: Vec<f64> = (0..gp.num_outcomes()).map(|i| gp.outcome(i).unwrap()[d]).collect();
                                    let span = (xs.iter().cloned().fold(f64::NEG_INFINITY, f64::max) - xs.iter().cloned().fold(f64::INFINITY, f64::min)).max(1e-3);
                                    let floor = (a * gp.hyper().sigma_h / span).powi(2);
                                    let w = gp.hyper().linear[d];
                                    let v = if mode == QuestionTrend::Added { floor } else { (floor - w * w).max(0.0) };
                                    var += v * (r[d] - s[d]).powi(2);
                                }
                                prefhrl_prefgp::answer_information_of(mu[0] - mu[1], var, 2f64.sqrt() * gp.hyper().sigma_h)
                            }
                        },
                    };
                    let gains: Vec<f64> = (0..e).map(gain).collect();
                    let (argmax, max) = gains.iter().enumerate().fold((0, f64::NEG_INFINITY), |a, (i, &g)| if g > a.1 { (i, g) } else { a });
                    assert_eq!(q.second, argmax as u64, "episode {e}: gains {gains:?}");
                    // Exact for the model's own calls; the widened sum is summed in another order.
                    assert!((q.expected_information_gain - max).abs() <= 1e-12 * max.abs().max(1e-300), "{} vs {max}", q.expected_information_gain);
                    checked += 1;
                }
                m.handle(Input::Preference(&answer(q)), &mut out);
                out.take();
            }
        }
        assert!(checked > 10, "only {checked} queries checked");
    }

    #[test]
    fn an_answer_counts_once_for_a_query_asked_and_its_pair() {
        let c = small_config(0.0, false);
        let mut m = OrmMachine::new(&c, 0).unwrap();
        let mut out = SentLog::default();
        m.handle(Input::Outcome(&test_outcome(0)), &mut out);
        m.handle(Input::Outcome(&test_outcome(1)), &mut out);
        let q = *out.of::<Query>().next().expect("λ = 0 asks about the pair (1, 0)");
        assert_eq!(m.refused_answers(), 0);
        // A pair that is not the query's: refused, the query stays open.
        let mut wrong = answer(&q);
        wrong.loser = 5;
        m.handle(Input::Preference(&wrong), &mut out);
        assert_eq!((m.refused_answers(), m.n_preferences), (1, 0));
        // The answer, then the same answer again (a second oracle session): once.
        m.handle(Input::Preference(&answer(&q)), &mut out);
        m.handle(Input::Preference(&answer(&q)), &mut out);
        assert_eq!((m.refused_answers(), m.n_preferences), (2, 1));
        // A query never asked (episode 0 has no query).
        let mut never = answer(&q);
        never.query_id = 0;
        m.handle(Input::Preference(&never), &mut out);
        assert_eq!((m.refused_answers(), m.n_preferences), (3, 1));
    }

    #[test]
    fn max_queries_is_a_budget_for_the_whole_run() {
        let mut c = small_config(0.0, false);
        c.orm.max_queries = 7;
        assert_eq!(queried_episodes(&c, 30).len(), 7);
    }

    /// A paced budget of B queries over E episodes asks by episode e at most
    /// max(bootstrap, ⌈B(e + 1)/E⌉): with λ = 0 (every pair wanted) the queries are spread
    /// evenly, and the whole budget is still asked by the end.
    #[test]
    fn a_paced_budget_is_spread_over_the_run() {
        let mut c = small_config(0.0, false);
        c.run.rollouts = 22; // E = 8 initial + 22 = 30 episodes
        c.orm.max_queries = 6;
        c.orm.pace_queries = true;
        c.orm.bootstrap_queries = 2;
        let asked = queried_episodes(&c, 30);
        assert_eq!(asked.len(), 6, "{asked:?}");
        for (i, &e) in asked.iter().enumerate() {
            let allowed = ((6 * (e + 1)).div_ceil(30) as usize).max(2);
            assert!(i < allowed, "query {i} at episode {e}: only {allowed} allowed by then ({asked:?})");
        }
        assert!(asked[5] >= 24, "the last query waits for its share: {asked:?}");
    }

    /// The nearest-rank quantile: the ⌈q·n⌉-th smallest value.
    #[test]
    fn quantile_is_the_nearest_rank() {
        let v = [5.0, 1.0, 4.0, 2.0, 3.0];
        assert_eq!(quantile(&v, 0.2), Some(1.0));
        assert_eq!(quantile(&v, 0.5), Some(3.0));
        assert_eq!(quantile(&v, 0.61), Some(4.0));
        assert_eq!(quantile(&v, 1.0), Some(5.0));
        assert_eq!(quantile(&[], 0.5), None);
    }

    /// `orm.budget_quantile`: the paced budget's invariant holds (by episode e at most
    /// ⌈B(e + 1)/E⌉ asked) and the whole budget is spent; every query asked while only one was
    /// due has at least the q-quantile of the latest outcomes' best information (read from the
    /// machine's window before the outcome), and no outcome goes unasked while two are due.
    #[test]
    fn a_selective_budget_asks_the_more_informative_outcomes_within_the_pace() {
        let mut c = small_config(0.0, false);
        c.run.rollouts = 52; // E = 8 initial + 52 = 60 episodes
        (c.orm.max_queries, c.orm.pace_queries, c.orm.bootstrap_queries) = (10, true, 2);
        (c.orm.pair, c.orm.information, c.orm.budget_quantile) = (QueryPair::MostInformative, QueryInformation::Predictive, 0.75);
        let (total, budget) = (60u64, 10usize);
        let mut m = OrmMachine::new(&c, 1).unwrap();
        let mut out = SentLog::default();
        let mut asked = Vec::new();
        let mut selective_asks = 0;
        for e in 0..total {
            let window: Vec<f64> = m.recent_gains.iter().copied().collect();
            let due = ((budget as u64 * (e + 1)).div_ceil(total) as usize).max(2).min(budget).saturating_sub(asked.len());
            m.handle(Input::Outcome(&test_outcome(e)), &mut out);
            let queries: Vec<Query> = out.0.iter().filter_map(|(t, _, b)| (*t == Topic::Query).then(|| *b.downcast_ref::<Query>().unwrap())).collect();
            out.0.clear();
            // After the bootstrap queries and until the budget is spent, every outcome with a
            // partner goes through the selective rule (and adds its information to the window).
            if asked.len() >= 2 && asked.len() < budget && e > 0 {
                let gain = *m.recent_gains.back().unwrap();
                match (queries.len(), due) {
                    (1, 1) => {
                        let t = quantile(&window, 0.75);
                        assert!(t.is_none_or(|t| gain >= t), "episode {e}: asked with information {gain} below the window's quantile {t:?}");
                        selective_asks += 1;
                    }
                    (0, d) => assert!(d < 2, "episode {e}: {d} queries due and none asked"),
                    _ => {}
                }
            }
            for q in queries {
                asked.push(q.query_id);
                out.0.clear();
                m.handle(Input::Preference(&answer(&q)), &mut out);
            }
            out.0.clear();
        }
        assert_eq!(asked.len(), budget, "{asked:?}");
        for (i, &e) in asked.iter().enumerate() {
            let allowed = ((budget as u64 * (e + 1)).div_ceil(total) as usize).max(2);
            assert!(i < allowed, "query {i} at episode {e}: only {allowed} allowed by then ({asked:?})");
        }
        assert!(selective_asks > 0, "no query was decided by the quantile: {asked:?}");
    }

    fn test_outcome(e: u64) -> Box<Outcome> {
        let mut o = Outcome::boxed_zeroed();
        o.header.episode = e;
        o.option = (e % 2) as u32;
        o.context_len = 1;
        o.omega_len = 6;
        o.outcome_len = 2;
        o.context[0] = 2.0 + (e % 8) as f64;
        o.outcome[0] = ((e as f64) * 0.77).sin().abs() * 3.0;
        o.outcome[1] = 6.0 + ((e as f64) * 0.31).cos() * 2.0;
        o
    }

    fn answer(q: &Query) -> Box<Preference> {
        let mut p = Preference::boxed_zeroed();
        p.query_id = q.query_id;
        (p.winner, p.loser) = if q.first_outcome[0] < q.second_outcome[0] { (q.first, q.second) } else { (q.second, q.first) };
        p
    }

    /// Drives the machine as the pipeline does with F episodes in flight: outcome e arrives only
    /// once the table of e − F is out. `answers_last` delivers a window's answers only after
    /// all its outcomes, in reverse order (another arrival order). Returns the tables in publish
    /// order (episode, n, model version, means).
    fn run_window(config: &Config, episodes: u64, answers_last: bool) -> Vec<(u64, u32, u64, Vec<f64>)> {
        run_window_machine(config, episodes, answers_last).0
    }

    type Tables = Vec<(u64, u32, u64, Vec<f64>)>;

    /// [`run_window`], also returning the machine and its hyper-parameters after each table.
    fn run_window_machine(config: &Config, episodes: u64, answers_last: bool) -> (Tables, OrmMachine, Vec<PreferenceHyper>) {
        let f = config.run.episodes_in_flight as u64;
        let mut hypers = Vec::new();
        let mut m = OrmMachine::new(config, 1).unwrap();
        let mut out = SentLog::default();
        let (mut tables, mut next, mut held) = (Vec::new(), 0u64, Vec::new());
        while tables.len() < episodes as usize {
            let published = tables.len() as u64;
            let mut progressed = false;
            // Queries sent become held answers, tables are collected.
            let collect = |out: &mut SentLog, held: &mut Vec<Box<Preference>>, tables: &mut Tables| {
                for (t, e, b) in std::mem::take(&mut out.0) {
                    match t {
                        Topic::Query => held.push(answer(b.downcast_ref::<Query>().unwrap())),
                        Topic::RewardTable => {
                            let r = b.downcast_ref::<RewardTable>().unwrap();
                            assert_eq!(r.header.episode, e, "the outbox stamps the episode it was given");
                            tables.push((e, r.n, r.model_version, r.mean[..r.n as usize].to_vec()));
                        }
                        _ => {}
                    }
                }
            };
            while next < episodes && next < published + f {
                m.handle(Input::Outcome(&test_outcome(next)), &mut out);
                next += 1;
                progressed = true;
                collect(&mut out, &mut held, &mut tables);
                if !answers_last {
                    while let Some(p) = held.pop() {
                        m.handle(Input::Preference(&p), &mut out);
                        collect(&mut out, &mut held, &mut tables);
                    }
                }
            }
            if answers_last {
                // Answers after the window's outcomes, newest first; the orm takes up an outcome
                // that waited for an answer, which may ask the next query.
                while let Some(p) = held.pop() {
                    m.handle(Input::Preference(&p), &mut out);
                    collect(&mut out, &mut held, &mut tables);
                    progressed = true;
                }
            }
            collect(&mut out, &mut held, &mut tables);
            assert!(progressed || tables.len() as u64 > published, "stalled at {published} tables");
            hypers.resize(tables.len(), m.model().hyper().clone());
        }
        (tables, m, hypers)
    }

    #[test]
    fn several_in_flight_fit_the_hyper_parameters_after_the_due_batch_and_not_at_the_end() {
        let mut c = small_config(0.0, false);
        c.run.episodes_in_flight = 2;
        c.orm.hyper_every = 6; // due at episodes 7 (last initial rollout) and 13 (the last)
        let total = c.total_episodes();
        assert_eq!(total, 14);
        let initial = OrmMachine::new(&c, 1).unwrap().model().hyper().clone();
        let (tables, m, hypers) = run_window_machine(&c, total, false);
        // The batch 6..=7 holds the due episode 7: its tables come from the old θ, the fit
        // follows them (hypers[i] is θ once table i is out, measured per batch).
        assert_eq!(hypers[5], initial);
        assert_ne!(hypers[7], initial, "fitted after the batch 6..=7");
        let fitted = hypers[7].clone();
        let mut fresh = PreferenceGp::new(2, initial.clone()).unwrap();
        for i in 0..8 {
            fresh.add_outcome(m.model().outcome(i).unwrap()).unwrap();
        }
        for &(w, l) in m.model().preferences().iter().filter(|(w, l)| *w < 8 && *l < 8) {
            fresh.add_preference(w, l).unwrap();
        }
        fresh.fit().unwrap();
        for (a, b) in tables[7].3.iter().zip(fresh.mean_at_outcomes()) {
            assert!((a - b).abs() < 1e-8, "table 7 from the pre-fit θ: {a} vs {b}");
        }
        // The batch 12..=13 ends the run: no fit after it.
        assert_eq!(*m.model().hyper(), fitted);
        // With F = 1 the due fits come first, also at the end.
        c.run.episodes_in_flight = 1;
        let (_, m1, hypers1) = run_window_machine(&c, total, false);
        assert_ne!(hypers1[7], initial);
        assert_ne!(*m1.model().hyper(), hypers1[12], "F = 1 fits at episode 13");
    }

    #[test]
    fn several_in_flight_coalesce_one_update_per_window_with_per_outcome_queries() {
        let mut c = small_config(0.0, false);
        c.run.episodes_in_flight = 3;
        let total = c.total_episodes();
        let tables = run_window(&c, total, false);
        // Every episode gets its table, in order, with R̄ of the outcomes up to it.
        assert_eq!(tables.iter().map(|t| t.0).collect::<Vec<_>>(), (0..total).collect::<Vec<_>>());
        for (e, n, _, means) in &tables {
            assert_eq!(*n as u64, e + 1);
            assert!(means.iter().all(|m| m.is_finite()));
        }
        // One model update per window of F = 3 (the last window is the rest of the run).
        let versions: Vec<u64> = tables.iter().map(|t| t.2).collect();
        let expected: Vec<u64> = (0..total).map(|e| e / 3 + 1).collect();
        assert_eq!(versions, expected);
        // Tables of one batch come from the same estimate.
        for w in tables.chunks(3) {
            let last = &w[w.len() - 1].3;
            for t in w {
                assert_eq!(t.3[..], last[..t.3.len()]);
            }
        }
        // The query decisions are still per outcome: λ = 0 asks about every pair.
        let mut c1 = small_config(0.0, false);
        c1.run.episodes_in_flight = 1;
        let single = run_window(&c1, total, false);
        assert_eq!(single.iter().map(|t| t.2).collect::<Vec<_>>(), (1..=total).collect::<Vec<_>>(), "F = 1: one update per table");
        // Before the first hyper-parameter fit (due at the last initial episode, 7, which F = 3
        // does in the batch 6..=8 with one more outcome), the last table of every batch sees the
        // same outcomes and preferences as with F = 1, so the same MAP estimate.
        for w in tables.chunks(3).take_while(|w| w[w.len() - 1].0 < 7) {
            let (e, _, _, means) = &w[w.len() - 1];
            let (_, _, _, m1) = &single[*e as usize];
            for (a, b) in means.iter().zip(m1) {
                assert!((a - b).abs() < 1e-6, "episode {e}: {a} vs {b}");
            }
        }
    }

    #[test]
    fn batches_do_not_depend_on_the_arrival_order() {
        // λ = 0 asks every pair; λ = 0.2 with the first 4 pairs bootstrapped makes the later
        // query decisions depend on the answers so far (an outcome waits for them).
        for (lambda, bootstrap) in [(0.0, 0), (0.2, 4)] {
        let mut c = small_config(lambda, false);
        c.orm.bootstrap_queries = bootstrap;
        c.run.episodes_in_flight = 4;
        let total = c.total_episodes();
        let (a, ma, _) = run_window_machine(&c, total, false);
        let (b, mb, _) = run_window_machine(&c, total, true);
        if lambda > 0.0 {
            let asked = ma.queried.len() as u64;
            assert!(asked > bootstrap as u64 && asked < total - 1, "λ = {lambda}: {asked} of {} pairs asked", total - 1);
        }
        assert_eq!(ma.queried, mb.queried, "λ = {lambda}: the same queries");
        assert_eq!(a.len() as u64, total);
        // The same batches (episodes, sizes, model versions) ...
        let shape = |t: &[(u64, u32, u64, Vec<f64>)]| t.iter().map(|(e, n, v, _)| (*e, *n, *v)).collect::<Vec<_>>();
        assert_eq!(shape(&a), shape(&b));
        // ... and the same estimates up to the order in which the preferences entered the model.
        for (x, y) in a.iter().zip(&b) {
            for (p, q) in x.3.iter().zip(&y.3) {
                assert!((p - q).abs() < 1e-9, "episode {}: {p} vs {q}", x.0);
            }
        }
        }
    }
}
