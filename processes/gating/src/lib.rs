//! The gating process's state machine: the context-parameter reward models
//! p(R | D_k, s, ω) (paper Sec. III-A.1, one GP per option k on x = (s, ω)) and the upper-level
//! policy π_u (Sec. III-B.1): (s*, k*) = argmax_{s,k} E_{ω~π_l^k(·|s)}[CGP-UCB(s, ω)] + γ d_ICP
//! (Eqs. 10–12, 18), then ω ~ π_l^{k*}(·|s*).
//!
//! Per episode e it
//! - acts on e (an [`Action`]) once it holds Candidates(e), has integrated every episode before
//!   e (its Outcome and RewardTable), and holds the PolicySet that incorporates them; with
//!   `run.episodes_in_flight` = F > 1 it acts on e with **exactly** the episodes before
//!   e − F + 1 integrated and their PolicySet (F − 1 episodes ahead of both, never more, never
//!   less: integrating e − F + 1 waits for the action on e), so a run does not depend on the
//!   timing;
//! - integrates e once it holds Outcome(e) and RewardTable(e) (and, with F > 1, has acted on
//!   e + F − 1 or the run has no such episode): the new point (s_e, ω_e) joins
//!   D_k with target R̄(o_e), every stored target is replaced by the re-estimated R̄(o_i), the
//!   GP hyper-parameters are refitted on schedule, and a [`Dataset`] goes to the learner (with
//!   `update = 1` when the policies are due for their REPS update).
//!
//! During the initial rollouts the option is forced (round-robin) and ω comes from the initial
//! policy.
//!
//! Options beyond the paper: `gating.constant_mean` (prior mean = sample mean of the targets),
//! `gating.pessimistic_mean` (prior mean = minimum of the targets, held as an offset: the GP
//! stores targets − min with a zero mean and predictions add it back), `gating.virtual_samples`
//! with `gating.virtual_spread` / `gating.virtual_min_std` (a broader search distribution for
//! them), and `gating.true_reward_targets` (the reference learner given the true reward, read
//! from GroundTruth: [`targets`]), and with `learner.model_iterations` the forward models of the
//! context-free outcome and R̄ as a function of the outcome for the learner
//! ([`prefhrl_policy::surrogate`]).

pub mod grasp;
pub mod reach;
pub mod targets;

use std::collections::BTreeMap;

use prefhrl_ball::BallParams;
use prefhrl_policy::surrogate;
use prefhrl_config::{BetaConfig, Config, ForwardModelKind, GpFit, MeanCount, MeanShrinkage, OptionMean, UcbDraws};
use prefhrl_policy::ballistic::LandscapeSamples;
use prefhrl_gp::{expected_ucb, BetaSchedule, GpConfig, GpRegression, Hyper, HyperFitOptions, MeanFunction, UcbScratch};
use prefhrl_protocol::*;
use prefhrl_reps::LinearGaussianPolicy;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

pub struct GatingMachine {
    n_options: usize,
    context_len: usize,
    omega_len: usize,
    initial_episodes: u64,
    total: u64,
    /// F − 1 (F = `run.episodes_in_flight`): how many episodes the actions run ahead of the
    /// integrated outcomes.
    ahead: u64,
    beta: BetaSchedule,
    ucb_samples: usize,
    gp_hyper_every: u64,
    hyper_restarts: usize,
    /// `gating.gp_fit`: the ML-II options every refit starts from.
    hyper_fit: HyperFitOptions,
    icp_gamma: f64,
    /// `gating.icp_type_margin` (< 0: off; [`grasp::icp_gate`]).
    icp_type_margin: f64,
    update_every: u64,
    virtual_samples: usize,
    /// `gating.virtual_spread` κ and `gating.virtual_min_std` σ_v (per ω dimension; empty: none).
    virtual_spread: f64,
    virtual_min_std: Vec<f64>,
    rng: ChaCha8Rng,
    /// One context-parameter GP per option.
    gps: Vec<GpRegression>,
    /// `gating.pessimistic_mean`: each GP holds its targets minus `offsets[k]` (the minimum of
    /// its targets) with a zero prior mean; predictions add the offset back.
    pessimistic: bool,
    offsets: Vec<f64>,
    /// Episodes of each option's data, in GP order.
    members: Vec<Vec<u64>>,
    /// (option, x = (s, ω)) of every integrated episode.
    points: Vec<(u32, Vec<f64>)>,
    candidates: BTreeMap<u64, Box<Candidates>>,
    outcomes: BTreeMap<u64, Box<Outcome>>,
    tables: BTreeMap<u64, Box<RewardTable>>,
    /// Policies and how many episodes they incorporate.
    policies: Option<(u64, Vec<LinearGaussianPolicy>)>,
    /// Next episode to act on.
    next_action: u64,
    /// Episodes integrated (next to integrate).
    integrated: u64,
    scratch: UcbScratch,
    /// Where the GP targets come from: the outcome model, or (the reference learner) the true
    /// reward from GroundTruth.
    target_source: targets::TargetSource,
    /// `gating.target_noise_from_model`: the factor on R̄'s posterior variance that becomes each
    /// target's extra noise variance (0: none, every target has σ_n²).
    target_noise: f64,
    /// `learner.model_iterations` > 0: every update's Dataset carries the [`Surrogate`] (the
    /// ball task's parameters for the forward model's input, each option's latest throws).
    model_based: Option<BallParams>,
    throw_windows: Vec<surrogate::ThrowWindow>,
    /// `gating.forward_model = "ballistic"`: the observed ground, every option's hit points
    /// (one ground for all); `None`: the quadratic models alone.
    ground: Option<LandscapeSamples>,
    /// `gating.option_mean = "model"`: the upper level's mean term from the surrogate, which
    /// `latest` (its `surrogate` field) holds as of the last integrated episode.
    option_mean_model: bool,
    latest: Box<Dataset>,
    /// R̄ of `latest`, built at the first use after it changed.
    latest_score: Option<Option<surrogate::OutcomeScore>>,
    /// `gating.model_bias_bandwidth` and each option's latest throws (context, measured ω,
    /// outcome) for the model's local bias.
    bias_bandwidth: f64,
    /// `gating.action_spread` κ: the executed ω ~ N(µ(s), κ²Σ) (1: the policy itself).
    action_spread: f64,
    /// `gating.exploit_after` and `gating.exploit_spread` κ_e: from that learning rollout on,
    /// the executed ω ~ N(µ(s), κ_e²Σ) (0: off).
    exploit: (u64, f64),
    /// `gating.model_mean_prior_count` and `model_mean_bandwidth`.
    mean_prior_count: f64,
    mean_bandwidth: f64,
    /// `gating.model_mean_count`: whose throws make n.
    mean_count: MeanCount,
    /// `gating.model_mean_shrinkage`: the pessimistic mean's weight w(n, n₀).
    mean_shrinkage: MeanShrinkage,
    /// `gating.ucb_draws`: the M draws of Eq. 12 from the policy or from what is executed.
    ucb_draws: UcbDraws,
    /// `gating.model_mean_draws`: draws of the model's option mean (0: the M draws of Eq. 12),
    /// from `mean_rng` (the gating seed's second ChaCha stream), `mean_z` their normals.
    model_mean_draws: usize,
    mean_rng: ChaCha8Rng,
    mean_z: Vec<f64>,
    /// `gating.model_mean_reach` (steps T; 0 off), `model_mean_reach_spread` κ_r and
    /// `model_mean_reach_elite` ρ ([`reach`]).
    reach: (usize, f64, f64),
    reach_scratch: reach::ReachScratch,
    recent_throws: Vec<std::collections::VecDeque<(f64, [f64; 6], [f64; 2])>>,
    forward_window: usize,
}

impl GatingMachine {
    pub fn new(config: &Config, _run_id: u64) -> anyhow::Result<Self> {
        let dims = config.dims();
        let (c, w) = (dims.context as usize, dims.omega as usize);
        let gp_config = GpConfig {
            mean: if config.gating.constant_mean && !config.gating.pessimistic_mean { MeanFunction::SampleMean } else { MeanFunction::Zero },
            ..GpConfig::default()
        };
        let hyper = Hyper::new(1.0, 0.3, vec![1.0; c + w])?;
        let gps = (0..dims.options).map(|_| GpRegression::with_config(c + w, hyper.clone(), gp_config)).collect::<Result<Vec<_>, _>>()?;
        let beta = match config.gating.beta {
            BetaConfig::Constant { value } => BetaSchedule::Constant(value),
            BetaConfig::Srinivas { delta, domain_size } => BetaSchedule::Srinivas { domain_size, delta, scale: 1.0 },
        };
        Ok(GatingMachine {
            n_options: dims.options as usize,
            context_len: c,
            omega_len: w,
            initial_episodes: config.initial_episodes(),
            total: config.total_episodes(),
            ahead: config.run.episodes_in_flight as u64 - 1,
            beta,
            ucb_samples: config.gating.ucb_samples as usize,
            gp_hyper_every: config.gating.hyper_every,
            hyper_restarts: config.gating.hyper_restarts as usize,
            hyper_fit: match config.gating.gp_fit {
                GpFit::Default => HyperFitOptions::default(),
                GpFit::Legacy => HyperFitOptions::legacy(),
            },
            icp_gamma: config.gating.icp_gamma,
            icp_type_margin: config.gating.icp_type_margin,
            update_every: config.learner.update_every,
            virtual_samples: config.gating.virtual_samples as usize,
            virtual_spread: config.gating.virtual_spread,
            virtual_min_std: match config.gating.virtual_min_std.as_slice() {
                [] => Vec::new(),
                [v] => vec![*v; w],
                v => v.to_vec(),
            },
            rng: ChaCha8Rng::seed_from_u64(stream_seed(config.run.seed, ProcessId::Gating)),
            gps,
            pessimistic: config.gating.pessimistic_mean,
            offsets: vec![0.0; dims.options as usize],
            members: vec![Vec::new(); dims.options as usize],
            points: Vec::new(),
            candidates: BTreeMap::new(),
            outcomes: BTreeMap::new(),
            tables: BTreeMap::new(),
            policies: None,
            next_action: 0,
            integrated: 0,
            scratch: UcbScratch::new(),
            target_source: targets::TargetSource::new(config.gating.true_reward_targets),
            target_noise: config.gating.target_noise_from_model,
            model_based: (config.learner.model_iterations > 0 || config.gating.option_mean == OptionMean::Model).then(|| config.ball_params()),
            option_mean_model: config.gating.option_mean == OptionMean::Model,
            latest: Dataset::boxed_zeroed(),
            latest_score: None,
            bias_bandwidth: config.gating.model_bias_bandwidth,
            action_spread: config.gating.action_spread,
            exploit: (config.gating.exploit_after as u64, config.gating.exploit_spread),
            mean_prior_count: config.gating.model_mean_prior_count,
            mean_bandwidth: config.gating.model_mean_bandwidth,
            mean_count: config.gating.model_mean_count,
            mean_shrinkage: config.gating.model_mean_shrinkage,
            ucb_draws: config.gating.ucb_draws,
            model_mean_draws: config.gating.model_mean_draws as usize,
            mean_rng: {
                let mut rng = ChaCha8Rng::seed_from_u64(stream_seed(config.run.seed, ProcessId::Gating));
                rng.set_stream(1);
                rng
            },
            mean_z: Vec::new(),
            reach: (config.gating.model_mean_reach as usize, config.gating.model_mean_reach_spread, config.gating.model_mean_reach_elite),
            reach_scratch: reach::ReachScratch::default(),
            recent_throws: vec![std::collections::VecDeque::new(); dims.options as usize],
            forward_window: config.gating.forward_model_window as usize,
            throw_windows: vec![surrogate::ThrowWindow::local(config.gating.forward_model_window as usize, config.gating.forward_model_bandwidth); dims.options as usize],
            ground: (config.gating.forward_model == ForwardModelKind::Ballistic).then(LandscapeSamples::new),
        })
    }

    /// The context-parameter reward model of option k.
    pub fn reward_model(&self, k: usize) -> &GpRegression {
        &self.gps[k]
    }

    /// True when episode `e` is due for a policy update after its integration.
    fn update_due(&self, e: u64, every: u64) -> bool {
        let n = e + 1;
        n == self.initial_episodes || (n > self.initial_episodes && (n - self.initial_episodes) % every == 0)
    }

    fn try_act<O: Outbox>(&mut self, out: &mut O) {
        loop {
            let a = self.next_action;
            if a >= self.total || !self.candidates.contains_key(&a) {
                return;
            }
            let need = a.saturating_sub(self.ahead);
            let policy_ok = matches!(&self.policies, Some((inc, _)) if *inc >= need);
            if self.integrated < need || !policy_ok {
                return;
            }
            let Some(cands) = self.candidates.remove(&a) else { return };
            self.act(&cands, out);
            self.next_action += 1;
        }
    }

    fn act<O: Outbox>(&mut self, cands: &Candidates, out: &mut O) {
        let e = cands.header.episode;
        let _span = tracing::info_span!("select_action", episode = e).entered();
        let Some((_, policies)) = &self.policies else { return };
        let (c, w, m) = (self.context_len, self.omega_len, self.ucb_samples);
        let t = e.saturating_sub(self.initial_episodes) + 1;
        let beta = self.beta.beta(t);
        let mut best: Option<(usize, f64, f64, f64)> = None; // (candidate, score, mean, std)
        let mut omegas = vec![0.0; m * w];
        let mut omega = vec![0.0; w];
        let (mut psi, mut z) = (vec![0.0; MAX_FEATURES], vec![0.0; w]);
        let mut phi = Vec::with_capacity(MAX_FORWARD_FEATURES);
        let gate = grasp::icp_gate(cands, self.n_options, self.icp_gamma, self.icp_type_margin);
        // `gating.model_mean_draws`: one block of standard normals per action, shared by every
        // candidate (common random numbers), from a stream of its own.
        let mean_draws = if self.option_mean_model { self.model_mean_draws } else { 0 };
        self.mean_z.clear();
        for _ in 0..mean_draws * w {
            self.mean_z.push(self.mean_rng.sample(rand_distr::StandardNormal));
        }
        let mean_spread = if self.ucb_draws == UcbDraws::Executed { self.action_spread } else { 1.0 };
        let mut mean_omegas = vec![0.0; mean_draws * w];
        for (i, cand) in cands.items[..cands.n as usize].iter().enumerate() {
            let k = cand.option as usize;
            if k >= self.n_options || cands.forced().is_some_and(|f| cand.option != f) || gate.as_ref().is_some_and(|g| !g[i]) {
                continue;
            }
            let s = &cand.context[..c];
            for j in 0..m {
                let sampled = if self.ucb_draws == UcbDraws::Executed && self.action_spread != 1.0 {
                    broadened_sample(&policies[k], s, self.action_spread, &[], &mut self.rng, &mut psi, &mut z, &mut omega)
                } else {
                    policies[k].sample_into(s, &mut self.rng, &mut psi[..policies[k].n_features()], &mut z, &mut omega)
                };
                if let Err(err) = sampled {
                    tracing::warn!(%err, "policy sample failed");
                }
                omegas[j * w..(j + 1) * w].copy_from_slice(&omega);
            }
            let off = self.offsets[k];
            let model_mean = match (&self.model_based, self.option_mean_model) {
                (Some(params), true) if surrogate::can_score(&self.latest.surrogate, k) => {
                    let score = self.latest_score.get_or_insert_with(|| surrogate::OutcomeScore::of(&self.latest.surrogate));
                    let model = surrogate::model_at(&self.latest.surrogate.forward[k], s[0], params);
                    let draws = if mean_draws > 0 {
                        let made = match (&*score, &model) {
                            (Some(sc), Some(md)) if self.reach.0 > 0 => {
                                let mut m = [0.0; MAX_OMEGA_DIM];
                                reach::reach_draws(&policies[k], s, self.reach, mean_spread, &self.mean_z, &mut psi, &mut m, &mut self.reach_scratch, &mut mean_omegas, |om| {
                                    surrogate::ball_score_with(md, sc, params, k, om, s[0], &mut phi)
                                })
                                .map(|taken| tracing::debug!(option = k, context = s[0], steps = taken, reach_mean = ?&m[..w], "option_reach"))
                            }
                            _ => common_draws(&policies[k], s, mean_spread, &self.mean_z, &mut psi, &mut mean_omegas),
                        };
                        match made {
                            Ok(()) => &mean_omegas[..],
                            Err(err) => {
                                tracing::warn!(%err, "policy mean failed");
                                &[][..]
                            }
                        }
                    } else {
                        &omegas[..]
                    };
                    let scores: Vec<f64> = match (&*score, model) {
                        (Some(score), Some(model)) => draws.chunks(w).filter_map(|om| surrogate::ball_score_with(&model, score, params, k, om, s[0], &mut phi)).collect(),
                        _ => Vec::new(),
                    };
                    let bias = match score {
                        Some(score) if self.bias_bandwidth > 0.0 => {
                            let residuals: Vec<(f64, f64)> = self.recent_throws[k]
                                .iter()
                                .filter_map(|(si, wi, oi)| {
                                    let pred = surrogate::ball_score(&self.latest.surrogate, score, params, k, wi, *si, &mut phi)?;
                                    Some((*si, pred - surrogate::outcome_value(score, params, *oi)))
                                })
                                .collect();
                            surrogate::local_bias(&residuals, s[0], self.bias_bandwidth)
                        }
                        _ => 0.0,
                    };
                    (!scores.is_empty()).then(|| {
                        let mu = scores.iter().sum::<f64>() / scores.len() as f64 - bias;
                        if self.mean_prior_count > 0.0 {
                            // Shrunk towards the option's pessimistic mean where it has not thrown.
                            let n = match self.mean_count {
                                MeanCount::Option => self.throw_windows[k].count_near(s[0], self.mean_bandwidth),
                                MeanCount::All => self.throw_windows.iter().map(|w| w.count_near(s[0], self.mean_bandwidth)).sum(),
                            };
                            tracing::debug!(option = k, context = s[0], raw_mean = mu, near = n, pessimistic = off, "option_model_mean");
                            self.mean_shrinkage.shrink(mu, off, n, self.mean_prior_count)
                        } else {
                            mu
                        }
                    })
                }
                _ => None,
            };
            let (score, mean, std) = match expected_ucb(&self.gps[k], s, &omegas, beta, &mut self.scratch) {
                Ok(u) => match model_mean {
                    // µ from the model, β·σ from the GP: score − mean of the GP is β·E[σ].
                    Some(mu) => (mu + (u.score - u.mean) + self.icp_gamma * cand.d_icp, mu, u.std),
                    None => (u.score + off + self.icp_gamma * cand.d_icp, u.mean + off, u.std),
                },
                Err(err) => {
                    tracing::warn!(%err, option = k, "expected UCB failed; candidate skipped");
                    continue;
                }
            };
            tracing::debug!(episode = e, option = k, context = s[0], mean, std, explore = score - mean, score, "option_score");
            if best.is_none_or(|(_, b, _, _)| score > b) {
                best = Some((i, score, mean, std));
            }
        }
        let Some((i, score, mean, std)) = best else {
            tracing::warn!(episode = e, "no candidate could be scored; episode stalls");
            return;
        };
        let cand = cands.items[i];
        let k = cand.option as usize;
        let s = &cand.context[..c];
        // t is the learning rollout's number (1-based); the final exploitation phase after `exploit.0`.
        let spread = if self.exploit.0 > 0 && e >= self.initial_episodes && t > self.exploit.0 { self.exploit.1 } else { self.action_spread };
        let sampled = if spread == 1.0 {
            policies[k].sample_into(s, &mut self.rng, &mut psi[..policies[k].n_features()], &mut z, &mut omega)
        } else {
            broadened_sample(&policies[k], s, spread, &[], &mut self.rng, &mut psi, &mut z, &mut omega)
        };
        if let Err(err) = sampled {
            tracing::warn!(%err, "policy sample failed");
        }
        out.publish::<Action>(e, |a| {
            a.option = cand.option;
            a.candidate = i as u32;
            a.context_len = c as u32;
            a.context[..c].copy_from_slice(s);
            a.omega_len = w as u32;
            a.omega[..w].copy_from_slice(&omega);
            a.predicted_mean = if mean.is_finite() { mean } else { 0.0 };
            a.predicted_std = if std.is_finite() { std } else { 0.0 };
            a.score = score;
        });
    }

    fn try_integrate<O: Outbox>(&mut self, out: &mut O) {
        loop {
            let e = self.integrated;
            if !(self.outcomes.contains_key(&e) && self.tables.contains_key(&e)) {
                return;
            }
            // With F > 1 the action on e + F − 1 is taken with e not yet integrated (module docs).
            if self.next_action < (e + self.ahead + 1).min(self.total) {
                return;
            }
            if !self.target_source.ready(e) {
                return;
            }
            let (Some(o), Some(table)) = (self.outcomes.remove(&e), self.tables.remove(&e)) else { return };
            self.integrate(&o, &table, out);
            self.integrated += 1;
        }
    }

    /// Integrates episode e with the targets of [`targets::TargetSource`].
    fn integrate<O: Outbox>(&mut self, o: &Outcome, table: &RewardTable, out: &mut O) {
        let e = o.header.episode;
        let table = self.target_source.targets(e, table);
        let table: &RewardTable = &table;
        let _span = tracing::info_span!("reward_models_update", episode = e).entered();
        let (c, w) = (self.context_len, self.omega_len);
        let k = o.option as usize;
        let mut x = o.context[..c].to_vec();
        x.extend_from_slice(&o.omega[..w]);
        let target = table.mean[e as usize];
        let noise = |i: u64| self.target_noise * table.variance[i as usize];
        self.points.push((o.option, x.clone()));
        if let Err(err) = self.gps[k].push_with_noise(&x, target - self.offsets[k], noise(e)) {
            tracing::warn!(%err, option = k, "GP extension failed");
        }
        self.members[k].push(e);
        if let Some(params) = &self.model_based {
            let cf = o.context_free_len as usize;
            match surrogate::ball_model_input(params, o.option, &o.measured_omega[..w]) {
                Some(xm) if cf >= surrogate::BALL_CONTEXT_FREE_LEN => {
                    let c3: [f64; surrogate::BALL_CONTEXT_FREE_LEN] = std::array::from_fn(|j| o.context_free[j]);
                    self.throw_windows[k].push(o.context[0], xm, c3);
                    if let Some(ground) = &mut self.ground {
                        ground.push_landing([c3[0], c3[1]], [xm[0], xm[1]], (params.landscape.x_min, params.landscape.x_max));
                    }
                    if self.bias_bandwidth > 0.0 {
                        let q = &mut self.recent_throws[k];
                        q.push_back((o.context[0], std::array::from_fn(|j| o.measured_omega[j]), [o.outcome[0], o.outcome[1]]));
                        while q.len() > self.forward_window {
                            q.pop_front();
                        }
                    }
                }
                _ => tracing::warn!(episode = e, context_free_len = cf, "outcome without a context-free part; the forward model skips it"),
            }
            if self.option_mean_model {
                surrogate::fill_surrogate(&mut self.latest.surrogate, table, self.target_source.reads_ground_truth(), &self.throw_windows, self.ground.as_ref());
                self.latest_score = None;
            }
        }
        // R̄(o_i) is re-estimated after every model update: replace every target.
        for (kk, gp) in self.gps.iter_mut().enumerate() {
            let mut y: Vec<f64> = self.members[kk].iter().map(|&i| table.mean[i as usize]).collect();
            if self.pessimistic && !y.is_empty() {
                let off = pessimistic_offset(&y);
                y.iter_mut().for_each(|v| *v -= off);
                self.offsets[kk] = off;
            }
            if !y.is_empty() && y.len() == gp.len() {
                let v: Vec<f64> = self.members[kk].iter().map(|&i| noise(i)).collect();
                if let Err(err) = gp.set_targets_and_noise(&y, &v) {
                    tracing::warn!(%err, option = kk, "GP target update failed");
                }
            }
        }
        if self.update_due(e, self.gp_hyper_every) {
            let _span = tracing::info_span!("gp_hyper_fit", episode = e).entered();
            let opts = HyperFitOptions { restarts: self.hyper_restarts.max(1), ..self.hyper_fit.clone() };
            for (kk, gp) in self.gps.iter_mut().enumerate() {
                if gp.len() >= 2 {
                    if let Err(err) = gp.fit_hyperparameters(&opts, &mut self.rng) {
                        tracing::warn!(%err, option = kk, "GP hyper-parameter fit failed; kept the old ones");
                    }
                }
            }
        }
        let update = self.update_due(e, self.update_every);
        let rows = if update { self.dataset_rows(table) } else { Vec::new() };
        let surrogate = update && self.model_based.is_some();
        let true_reward = self.target_source.reads_ground_truth();
        let (windows, ground) = (&self.throw_windows, self.ground.as_ref());
        // With the model's option mean, `latest` already holds this episode's surrogate.
        let latest = self.option_mean_model.then_some(&self.latest.surrogate);
        out.publish::<Dataset>(e, |d| {
            if surrogate {
                match latest {
                    Some(s) => d.surrogate = *s,
                    None => surrogate::fill_surrogate(&mut d.surrogate, table, true_reward, windows, ground),
                }
            }
            d.update = update as u32;
            d.context_len = c as u32;
            d.omega_len = w as u32;
            d.n = rows.len() as u32;
            d.rows[..rows.len()].copy_from_slice(&rows);
        });
    }

    /// The rows of D_k for every option: the real rollouts with targets R̄(o_i), then (if
    /// configured) virtual samples ω ~ π_l^k(·|s_i) at real contexts, scored by µ_R(s_i, ω).
    fn dataset_rows(&mut self, table: &RewardTable) -> Vec<DatasetRow> {
        let (c, w) = (self.context_len, self.omega_len);
        let mut rows = Vec::new();
        for (i, (k, x)) in self.points.iter().enumerate() {
            let mut r = DatasetRow { option: *k, kind: RowKind::Real as u32, context: [0.0; MAX_CONTEXT_DIM], omega: [0.0; MAX_OMEGA_DIM], reward: table.mean[i] };
            r.context[..c].copy_from_slice(&x[..c]);
            r.omega[..w].copy_from_slice(&x[c..]);
            rows.push(r);
        }
        if let (Some((_, policies)), true) = (&self.policies, self.virtual_samples > 0) {
            let mut omega = vec![0.0; w];
            let (mut psi, mut z) = (vec![0.0; MAX_FEATURES], vec![0.0; w]);
            for k in 0..self.n_options {
                let contexts: Vec<&Vec<f64>> = self.points.iter().filter(|(kk, _)| *kk as usize == k).map(|(_, x)| x).collect();
                if contexts.is_empty() {
                    continue;
                }
                for _ in 0..self.virtual_samples {
                    if rows.len() >= MAX_DATASET_ROWS {
                        break;
                    }
                    let x = contexts[self.rng.random_range(0..contexts.len())];
                    let s = &x[..c];
                    let sampled = if self.virtual_spread == 1.0 && self.virtual_min_std.is_empty() {
                        policies[k].sample_into(s, &mut self.rng, &mut psi[..policies[k].n_features()], &mut z, &mut omega)
                    } else {
                        broadened_sample(&policies[k], s, self.virtual_spread, &self.virtual_min_std, &mut self.rng, &mut psi, &mut z, &mut omega)
                    };
                    if sampled.is_err() {
                        continue;
                    }
                    let mut input = s.to_vec();
                    input.extend_from_slice(&omega);
                    let mean = self.gps[k].predict(&input).mean + self.offsets[k];
                    if !mean.is_finite() {
                        continue;
                    }
                    let mut r = DatasetRow { option: k as u32, kind: RowKind::Virtual as u32, context: [0.0; MAX_CONTEXT_DIM], omega: [0.0; MAX_OMEGA_DIM], reward: mean };
                    r.context[..c].copy_from_slice(s);
                    r.omega[..w].copy_from_slice(&omega);
                    rows.push(r);
                }
            }
        }
        rows.truncate(MAX_DATASET_ROWS);
        rows
    }
}

/// ω ~ N(μ(s), κ² Σ + diag(σ_v²)) for the policy's mean μ and covariance Σ = L Lᵀ:
/// ω = μ(s) + κ L z₁ + σ_v ⊙ z₂ (`gating.virtual_spread`, `gating.virtual_min_std`; an empty σ_v
/// adds nothing). `psi` holds at least F entries, `z` D_ω.
#[allow(clippy::too_many_arguments)]
pub fn broadened_sample(
    policy: &LinearGaussianPolicy,
    s: &[f64],
    spread: f64,
    min_std: &[f64],
    rng: &mut ChaCha8Rng,
    psi: &mut [f64],
    z: &mut [f64],
    omega: &mut [f64],
) -> Result<(), prefhrl_reps::RepsError> {
    let d = policy.omega_dim();
    policy.mean_into(s, &mut psi[..policy.n_features()], omega)?;
    for zi in z.iter_mut() {
        *zi = rng.sample(rand_distr::StandardNormal);
    }
    let l = policy.cholesky();
    for i in 0..d {
        omega[i] += spread * l[i * d..i * d + i + 1].iter().zip(&z[..=i]).map(|(a, b)| a * b).sum::<f64>();
    }
    for (o, &m) in omega.iter_mut().zip(min_std) {
        let zi: f64 = rng.sample(rand_distr::StandardNormal);
        *o += m * zi;
    }
    Ok(())
}

/// The draws ω_j = µ(s) + κ L z_j (L the policy's Cholesky factor Σ = L Lᵀ, κ = `spread`) for
/// the standard-normal blocks z_j of `z` (each `omega_dim` long), written to `out`: the
/// common-random-number draws of `gating.model_mean_draws`, the same z_j for every option.
pub fn common_draws(policy: &LinearGaussianPolicy, s: &[f64], spread: f64, z: &[f64], psi: &mut [f64], out: &mut [f64]) -> Result<(), prefhrl_reps::RepsError> {
    let d = policy.omega_dim();
    let mut mu = [0.0; MAX_OMEGA_DIM];
    policy.mean_into(s, &mut psi[..policy.n_features()], &mut mu[..d])?;
    reach::draws_around(&mu[..d], policy.cholesky(), spread, z, out);
    Ok(())
}

/// The constant prior mean of `gating.pessimistic_mean`: the minimum of the targets (0 if none).
pub fn pessimistic_offset(y: &[f64]) -> f64 {
    let m = y.iter().copied().filter(|v| v.is_finite()).fold(f64::INFINITY, f64::min);
    if m.is_finite() { m } else { 0.0 }
}

impl StateMachine for GatingMachine {
    fn process(&self) -> ProcessId {
        ProcessId::Gating
    }

    fn subscriptions(&self) -> &'static [Topic] {
        if self.target_source.reads_ground_truth() {
            // The reference learner given the true reward (`gating.true_reward_targets`).
            &[Topic::Candidates, Topic::Outcome, Topic::RewardTable, Topic::PolicySet, Topic::GroundTruth]
        } else {
            &[Topic::Candidates, Topic::Outcome, Topic::RewardTable, Topic::PolicySet]
        }
    }

    fn handle<O: Outbox>(&mut self, input: Input<'_>, out: &mut O) {
        match input {
            Input::Candidates(c) => {
                if c.header.episode >= self.next_action {
                    self.candidates.insert(c.header.episode, Box::new(*c));
                }
            }
            Input::Outcome(o) => {
                if o.header.episode >= self.integrated {
                    self.outcomes.insert(o.header.episode, Box::new(*o));
                }
            }
            Input::RewardTable(t) => {
                if t.header.episode >= self.integrated {
                    self.tables.insert(t.header.episode, Box::new(*t));
                }
            }
            Input::GroundTruth(g) => {
                self.target_source.on_ground_truth(g.header.episode, g.true_reward, self.integrated);
            }
            Input::PolicySet(p) => {
                let newer = self.policies.as_ref().is_none_or(|(inc, _)| p.episodes_incorporated > *inc);
                if newer {
                    let decoded: Result<Vec<_>, _> = p.options[..p.n_options as usize].iter().map(prefhrl_policy::wire::decode).collect();
                    match decoded {
                        Ok(ps) if ps.len() == self.n_options => self.policies = Some((p.episodes_incorporated, ps)),
                        Ok(_) => tracing::warn!("policy set with the wrong number of options; ignored"),
                        Err(err) => tracing::warn!(%err, "policy set could not be decoded; ignored"),
                    }
                }
            }
            _ => return,
        }
        // With F > 1 an action can free an integration and an integration an action.
        loop {
            let before = (self.integrated, self.next_action);
            self.try_integrate(out);
            self.try_act(out);
            if (self.integrated, self.next_action) == before {
                break;
            }
        }
    }

    fn last_episode(&self) -> u64 {
        self.integrated
    }

    fn finished(&self) -> bool {
        self.integrated >= self.total
    }
}

#[cfg(test)]
mod tests {
    /// The config crate's mirror of the local forward model's capacity is the protocol's.
    #[test]
    fn the_forward_throw_capacity_mirror_agrees() {
        assert_eq!(prefhrl_config::PROTOCOL_MAX_FORWARD_THROWS, prefhrl_protocol::MAX_FORWARD_THROWS);
    }

    use super::*;
    use std::any::Any;

    fn policy_set(config: &Config, incorporated: u64) -> Box<PolicySet> {
        let ps = prefhrl_policy::initial_policies(config).unwrap();
        let mut m = PolicySet::boxed_zeroed();
        m.episodes_incorporated = incorporated;
        m.n_options = ps.len() as u32;
        for (slot, p) in m.options.iter_mut().zip(&ps) {
            prefhrl_policy::wire::encode(p, slot);
        }
        m
    }

    fn candidates(e: u64, initial: u64) -> Box<Candidates> {
        let mut c = Candidates::boxed_zeroed();
        c.header.episode = e;
        c.set_forced((e < initial).then_some((e % 2) as u32));
        c.n = 2;
        for k in 0..2 {
            c.items[k].option = k as u32;
            c.items[k].context_len = 1;
            c.items[k].context[0] = 2.0 + (e % 8) as f64;
        }
        c
    }

    fn outcome(a: &Action, e: u64) -> Box<Outcome> {
        let mut o = Outcome::boxed_zeroed();
        o.header.episode = e;
        o.option = a.option;
        o.context_len = 1;
        o.omega_len = 6;
        o.outcome_len = 2;
        o.context[0] = a.context[0];
        o.omega[..6].copy_from_slice(&a.omega[..6]);
        o.outcome[0] = 1.0 + 0.01 * e as f64;
        o.outcome[1] = 8.0;
        o
    }

    fn table(e: u64) -> Box<RewardTable> {
        let mut t = RewardTable::boxed_zeroed();
        t.header.episode = e;
        t.n = e as u32 + 1;
        for i in 0..=e as usize {
            t.mean[i] = (i as f64 * 0.37).sin();
        }
        t
    }

    fn small_config() -> Config {
        let mut c = Config::default();
        c.ball.initial_rollouts_per_option = 3;
        c.run.rollouts = 12;
        c.gating.ucb_samples = 4;
        c.gating.hyper_every = 5;
        c
    }

    /// Gating acts on e + 1 only after the PolicySet incorporating e, and the dataset's update
    /// flag follows `learner.update_every` after the initial episodes.
    #[test]
    fn waits_for_the_policy_and_flags_updates_on_schedule() {
        let config = small_config();
        let initial = config.initial_episodes();
        let mut g = GatingMachine::new(&config, 1).unwrap();
        let mut out = SentLog::default();
        g.handle(Input::Candidates(&candidates(0, initial)), &mut out);
        assert!(out.take().is_empty(), "acted before any policy arrived");
        g.handle(Input::PolicySet(&policy_set(&config, 0)), &mut out);
        let mut updates = Vec::new();
        for e in 0..config.total_episodes() {
            let sent = out.take();
            assert_eq!(sent.len(), 1, "episode {e}: exactly one action expected");
            let (topic, ep, msg) = &sent[0];
            assert_eq!((*topic, *ep), (Topic::Action, e));
            let a = msg.downcast_ref::<Action>().unwrap();
            if e < initial {
                assert_eq!(a.option, (e % 2) as u32, "initial episodes are forced round-robin");
            }
            // The next candidates alone, or with the outcome and table, do not trigger an action.
            g.handle(Input::Candidates(&candidates(e + 1, initial)), &mut out);
            g.handle(Input::Outcome(&outcome(a, e)), &mut out);
            assert!(out.take().is_empty());
            g.handle(Input::RewardTable(&table(e)), &mut out);
            let sent = out.take();
            assert_eq!(sent.len(), 1, "episode {e}: one dataset, no action before the policy");
            assert_eq!(sent[0].0, Topic::Dataset);
            let d = sent[0].2.downcast_ref::<Dataset>().unwrap();
            if d.update == 1 {
                updates.push(e + 1);
                assert_eq!(d.n as u64, e + 1, "an update dataset holds every real rollout");
            } else {
                assert_eq!(d.n, 0);
            }
            // A stale policy set changes nothing.
            g.handle(Input::PolicySet(&policy_set(&config, e)), &mut out);
            if e > 0 {
                assert!(out.take().is_empty(), "acted on a stale policy set");
            }
            g.handle(Input::PolicySet(&policy_set(&config, e + 1)), &mut out);
        }
        assert!(out.take().is_empty(), "acted past the last episode");
        let every = config.learner.update_every;
        let expected: Vec<u64> = (initial..=config.total_episodes()).filter(|n| (n - initial) % every == 0).collect();
        assert_eq!(updates, expected);
    }

    /// The broadened virtual-sample distribution has mean μ(s) and covariance κ² Σ + diag(σ_v²).
    #[test]
    fn broadened_sample_has_the_stated_moments() {
        let config = small_config();
        let p = &prefhrl_policy::initial_policies(&config).unwrap()[0];
        let (kappa, sv) = (2.0, [0.1, 0.0, 0.3, 0.5, 0.0, 1.0]);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let (mut psi, mut z, mut w) = (vec![0.0; MAX_FEATURES], vec![0.0; 6], vec![0.0; 6]);
        let n = 200_000;
        let (mut m1, mut m2) = ([0.0; 6], [0.0; 6]);
        for _ in 0..n {
            broadened_sample(p, &[4.0], kappa, &sv, &mut rng, &mut psi, &mut z, &mut w).unwrap();
            for j in 0..6 {
                m1[j] += w[j] / n as f64;
                m2[j] += w[j] * w[j] / n as f64;
            }
        }
        let mu = p.mean(&[4.0]).unwrap();
        let sd = p.std_devs();
        for j in 0..6 {
            let var = kappa * kappa * sd[j] * sd[j] + sv[j] * sv[j];
            assert!((m1[j] - mu[j]).abs() < 5.0 * (var / n as f64).sqrt(), "mean {j}: {} vs {}", m1[j], mu[j]);
            let v = m2[j] - m1[j] * m1[j];
            assert!((v - var).abs() < 0.02 * var, "variance {j}: {v} vs {var}");
        }
    }

    /// `common_draws` are N(µ(s), κ²Σ) draws (moments), and the same normals give every option
    /// its draws: the draws of two options differ by µ_a − µ_b + κ (L_a − L_b) z only.
    #[test]
    fn common_draws_have_the_stated_moments_and_share_their_normals() {
        let config = small_config();
        let ps = prefhrl_policy::initial_policies(&config).unwrap();
        let (p, q) = (&ps[0], &ps[1]);
        let kappa = 0.5;
        let n = 100_000;
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let z: Vec<f64> = (0..n * 6).map(|_| rng.sample(rand_distr::StandardNormal)).collect();
        let mut psi = vec![0.0; MAX_FEATURES];
        let (mut a, mut b) = (vec![0.0; n * 6], vec![0.0; n * 6]);
        common_draws(p, &[4.0], kappa, &z, &mut psi, &mut a).unwrap();
        common_draws(q, &[4.0], kappa, &z, &mut psi, &mut b).unwrap();
        let (mu, sd) = (p.mean(&[4.0]).unwrap(), p.std_devs());
        for j in 0..6 {
            let m1 = a.chunks(6).map(|w| w[j]).sum::<f64>() / n as f64;
            let v = a.chunks(6).map(|w| (w[j] - m1).powi(2)).sum::<f64>() / n as f64;
            let var = kappa * kappa * sd[j] * sd[j];
            assert!((m1 - mu[j]).abs() < 5.0 * (var / n as f64).sqrt(), "mean {j}: {m1} vs {}", mu[j]);
            assert!((v - var).abs() < 0.02 * var, "variance {j}: {v} vs {var}");
        }
        // The initial policies are diagonal: draw j of option b is µ_b + (σ_b/σ_a)(ω_a − µ_a).
        let (mu_b, sd_b) = (q.mean(&[4.0]).unwrap(), q.std_devs());
        for (wa, wb) in a.chunks(6).zip(b.chunks(6)).take(100) {
            for j in 0..6 {
                let expect = mu_b[j] + sd_b[j] / sd[j] * (wa[j] - mu[j]);
                assert!((wb[j] - expect).abs() < 1e-12, "{} vs {expect}", wb[j]);
            }
        }
    }

    /// `gating.exploit_after` = n with `exploit_spread` = 0: every learning rollout after the
    /// n-th executes the policy's mean ω = µ_k(s) exactly, and the actions before it are the
    /// run's without the phase (same option and ω, bit for bit: the phase changes nothing before it).
    #[test]
    fn the_exploitation_phase_executes_the_policy_mean_after_its_rollout() {
        let base = small_config();
        let initial = base.initial_episodes();
        let run = |config: &Config| {
            let mut g = GatingMachine::new(config, 1).unwrap();
            let mut out = SentLog::default();
            g.handle(Input::PolicySet(&policy_set(config, 0)), &mut out);
            g.handle(Input::Candidates(&candidates(0, initial)), &mut out);
            let mut actions = Vec::new();
            for e in 0..config.total_episodes() {
                let sent = out.take();
                let a = *sent.iter().find(|m| m.0 == Topic::Action).unwrap().2.downcast_ref::<Action>().unwrap();
                actions.push(a);
                g.handle(Input::Candidates(&candidates(e + 1, initial)), &mut out);
                g.handle(Input::Outcome(&outcome(&a, e)), &mut out);
                g.handle(Input::RewardTable(&table(e)), &mut out);
                g.handle(Input::PolicySet(&policy_set(config, e + 1)), &mut out);
            }
            actions
        };
        let mut config = base.clone();
        let after: u64 = 5;
        (config.gating.exploit_after, config.gating.exploit_spread) = (after as u32, 0.0);
        let (plain, exploit) = (run(&base), run(&config));
        let policies = prefhrl_policy::initial_policies(&config).unwrap();
        for (e, (a, b)) in plain.iter().zip(&exploit).enumerate() {
            let t = (e as u64 + 1).saturating_sub(initial);
            let mu = policies[b.option as usize].mean(&b.context[..1]).unwrap();
            if t <= after {
                assert_eq!((a.option, a.omega, a.candidate), (b.option, b.omega, b.candidate), "episode {e}: before the phase");
                assert_ne!(&b.omega[..6], &mu[..], "episode {e}: before the phase the policy is sampled");
            } else {
                assert_eq!(&b.omega[..6], &mu[..], "episode {e}: the phase executes µ_k(s)");
            }
        }
        assert!(config.total_episodes() > initial + after, "the run reaches the phase");
    }

    #[test]
    fn pessimistic_offset_is_the_minimum_target() {
        assert_eq!(pessimistic_offset(&[3.0, -1.5, 2.0]), -1.5);
        assert_eq!(pessimistic_offset(&[]), 0.0);
        assert_eq!(pessimistic_offset(&[f64::NAN, 4.0]), 4.0);
    }

    /// With `gating.pessimistic_mean` the choices do not depend on the (arbitrary) offset of the
    /// preference model's reward estimates: shifting every R̄ by a constant changes no action.
    #[test]
    fn pessimistic_mean_is_invariant_to_a_reward_offset() {
        let mut config = small_config();
        config.gating.pessimistic_mean = true;
        let initial = config.initial_episodes();
        let run = |shift: f64| {
            let mut g = GatingMachine::new(&config, 1).unwrap();
            let mut out = SentLog::default();
            g.handle(Input::PolicySet(&policy_set(&config, 0)), &mut out);
            g.handle(Input::Candidates(&candidates(0, initial)), &mut out);
            let mut actions = Vec::new();
            for e in 0..config.total_episodes() {
                let sent = out.take();
                let a = *sent.iter().find(|m| m.0 == Topic::Action).unwrap().2.downcast_ref::<Action>().unwrap();
                actions.push((a.option, a.omega.map(|w| (w * 1e6).round())));
                let mut t = table(e);
                t.mean[..=e as usize].iter_mut().for_each(|m| *m += shift);
                g.handle(Input::Outcome(&outcome(&a, e)), &mut out);
                g.handle(Input::RewardTable(&t), &mut out);
                g.handle(Input::PolicySet(&policy_set(&config, e + 1)), &mut out);
                g.handle(Input::Candidates(&candidates(e + 1, initial)), &mut out);
            }
            actions
        };
        assert_eq!(run(0.0), run(5.0));
    }

    /// The order in which Outcome and RewardTable arrive does not change what gating sends.
    #[test]
    fn arrival_order_does_not_matter() {
        let config = small_config();
        let initial = config.initial_episodes();
        let run = |table_first: bool| {
            let mut g = GatingMachine::new(&config, 1).unwrap();
            let mut out = SentLog::default();
            g.handle(Input::PolicySet(&policy_set(&config, 0)), &mut out);
            g.handle(Input::Candidates(&candidates(0, initial)), &mut out);
            let mut actions = Vec::new();
            for e in 0..config.total_episodes() {
                let sent = out.take();
                let a = *sent.iter().find(|m| m.0 == Topic::Action).unwrap().2.downcast_ref::<Action>().unwrap();
                actions.push((a.option, a.omega));
                if table_first {
                    g.handle(Input::RewardTable(&table(e)), &mut out);
                    g.handle(Input::PolicySet(&policy_set(&config, e + 1)), &mut out);
                    g.handle(Input::Outcome(&outcome(&a, e)), &mut out);
                } else {
                    g.handle(Input::Outcome(&outcome(&a, e)), &mut out);
                    g.handle(Input::RewardTable(&table(e)), &mut out);
                    g.handle(Input::PolicySet(&policy_set(&config, e + 1)), &mut out);
                }
                g.handle(Input::Candidates(&candidates(e + 1, initial)), &mut out);
            }
            actions
        };
        assert_eq!(run(false), run(true));
    }

    /// F = 3: whatever order the inputs arrive in (Candidates of every episode out early, the
    /// Outcomes, RewardTables and PolicySets delivered in a random order once they exist), the
    /// gating sends the same actions, and it acts on a with exactly the episodes before a − 2
    /// integrated (Action(a) follows Dataset(a − 3) and precedes Dataset(a − 2)).
    #[test]
    fn with_episodes_in_flight_the_actions_do_not_depend_on_arrival_order() {
        let mut config = small_config();
        config.run.episodes_in_flight = 3;
        let (initial, total) = (config.initial_episodes(), config.total_episodes());
        let run = |seed: u64| {
            let mut order = ChaCha8Rng::seed_from_u64(seed);
            let mut g = GatingMachine::new(&config, 1).unwrap();
            let mut out = SentLog::default();
            let mut pending: Vec<Box<dyn Any>> = vec![policy_set(&config, 0)];
            pending.extend((0..total).map(|e| candidates(e, initial) as Box<dyn Any>));
            let (mut actions, mut sent_order) = (Vec::new(), Vec::new());
            while !pending.is_empty() {
                let m = pending.swap_remove(order.random_range(0..pending.len()));
                if let Some(c) = m.downcast_ref::<Candidates>() {
                    g.handle(Input::Candidates(c), &mut out);
                } else if let Some(o) = m.downcast_ref::<Outcome>() {
                    g.handle(Input::Outcome(o), &mut out);
                } else if let Some(t) = m.downcast_ref::<RewardTable>() {
                    g.handle(Input::RewardTable(t), &mut out);
                } else if let Some(p) = m.downcast_ref::<PolicySet>() {
                    g.handle(Input::PolicySet(p), &mut out);
                }
                for (topic, e, msg) in out.take() {
                    sent_order.push((topic, e));
                    if let Some(a) = msg.downcast_ref::<Action>() {
                        actions.push((e, a.option, a.omega));
                        pending.push(outcome(a, e));
                        pending.push(table(e));
                    } else if topic == Topic::Dataset {
                        pending.push(policy_set(&config, e + 1));
                    }
                }
            }
            (actions, sent_order)
        };
        let (actions, sent) = run(1);
        assert_eq!(actions.len() as u64, total);
        let pos = |t: Topic, e: u64| sent.iter().position(|&m| m == (t, e));
        for a in 0..total {
            let at = pos(Topic::Action, a).unwrap();
            if a >= 3 {
                assert!(pos(Topic::Dataset, a - 3).unwrap() < at, "Action({a}) before Dataset({})", a - 3);
            }
            if a >= 2 {
                assert!(at < pos(Topic::Dataset, a - 2).unwrap(), "Action({a}) after Dataset({})", a - 2);
            }
        }
        for seed in 2..6 {
            assert_eq!(run(seed).0, actions, "arrival order {seed}");
        }
    }
}
