//! The learner process's state machine: the lower-level policies π_l^k(ω|s) = N(ψ(s)ᵀw, Σ_ω),
//! improved by contextual REPS (paper Sec. III-B.2) on the dataset D_k gating sends each episode.
//!
//! On Start it publishes the initial, context-independent policies (docs/TASKS.md). After each
//! episode's [`Dataset`] it publishes the [`PolicySet`] (updated when the dataset says so, i.e.
//! every `learner.update_every` rollouts), which is what lets gating act on the next episode.

pub mod grasp;
pub mod model;

pub use prefhrl_policy::initial_policies;

use prefhrl_config::{Config, CovarianceCorrectionConfig, ModelContexts, Task};
use prefhrl_protocol::*;
use prefhrl_reps::{CovarianceCorrection, LinearGaussianPolicy, RepsConfig, Sample};

/// The first bracketing step (a factor on η) of a warm-started temperature search
/// (`learner.model_warm_eta`): consecutive model iterations' η differ by tens of percent.
pub const WARM_ETA_FACTOR: f64 = 1.25;

/// The REPS settings of a run.
pub fn reps_config(config: &Config) -> RepsConfig {
    RepsConfig {
        epsilon: config.learner.epsilon,
        ridge: config.learner.regularization,
        min_variance: if config.learner.min_std_per_dim.is_empty() {
            vec![config.learner.min_std * config.learner.min_std]
        } else {
            config.learner.min_std_per_dim.iter().map(|v| v * v).collect()
        },
        max_variance: (!config.learner.max_std_per_dim.is_empty()).then(|| config.learner.max_std_per_dim.iter().map(|v| v * v).collect()),
        min_covariance_fraction: (config.learner.min_shrink > 0.0).then_some(config.learner.min_shrink),
        max_entropy_decrease: config.learner.max_entropy_decrease.is_finite().then_some(config.learner.max_entropy_decrease),
        covariance_correction: match config.learner.covariance_correction {
            CovarianceCorrectionConfig::None => CovarianceCorrection::None,
            CovarianceCorrectionConfig::Weights => CovarianceCorrection::Weights,
            CovarianceCorrectionConfig::Leverage => CovarianceCorrection::Leverage,
        },
        ..RepsConfig::default()
    }
}

/// The contexts the model iterations of option `k` draw from, in dataset order
/// (`learner.model_contexts`): the real rollouts' contexts of option `k` (`own`), of every
/// option (`all`), or of option `k` and every other option's real context within `reach` of one
/// of option `k`'s (`near`, `learner.model_context_reach`): the contexts just past the option's
/// own edge, where the upper level compares it with its neighbour.
pub fn model_contexts(rows: &[DatasetRow], k: usize, mode: ModelContexts, reach: f64) -> Vec<f64> {
    let real = || rows.iter().filter(|r| r.is_real());
    match mode {
        ModelContexts::Own => real().filter(|r| r.option as usize == k).map(|r| r.context[0]).collect(),
        ModelContexts::All => real().map(|r| r.context[0]).collect(),
        ModelContexts::Near => {
            let mut own: Vec<f64> = real().filter(|r| r.option as usize == k).map(|r| r.context[0]).collect();
            own.sort_by(f64::total_cmp);
            let near = |s: f64| {
                let i = own.partition_point(|&x| x < s);
                [i.checked_sub(1), (i < own.len()).then_some(i)].into_iter().flatten().any(|j| (own[j] - s).abs() <= reach)
            };
            real().filter(|r| r.option as usize == k || near(r.context[0])).map(|r| r.context[0]).collect()
        }
    }
}

/// The REPS samples of option `k` in a dataset: its real rollouts (`kind` 0), the latest
/// `sample_window` of them if `sample_window` > 0, followed by all its virtual samples (`kind`
/// 1), which the window does not count.
pub fn option_samples(rows: &[DatasetRow], k: usize, c: usize, w: usize, sample_window: usize) -> Vec<Sample> {
    let to_sample = |r: &DatasetRow| Sample { context: r.context[..c].to_vec(), omega: r.omega[..w].to_vec(), reward: r.reward };
    let real: Vec<&DatasetRow> = rows.iter().filter(|r| r.option as usize == k && r.is_real()).collect();
    let skip = if sample_window > 0 { real.len().saturating_sub(sample_window) } else { 0 };
    let mut samples: Vec<Sample> = real[skip..].iter().map(|r| to_sample(r)).collect();
    samples.extend(rows.iter().filter(|r| r.option as usize == k && r.is_virtual()).map(to_sample));
    samples
}

pub struct LearnerMachine {
    policies: Vec<LinearGaussianPolicy>,
    reps: RepsConfig,
    /// `learner.sample_window` (0: every real sample).
    sample_window: usize,
    virtual_in_covariance: bool,
    version: u64,
    last_kl: [f64; MAX_OPTIONS],
    started: bool,
    /// Episodes incorporated (the last dataset's episode + 1).
    incorporated: u64,
    total: u64,
    /// Grasping: features are re-centred on the first update's contexts ([`grasp`]).
    refeature: bool,
    features: grasp::Features,
    rng: rand_chacha::ChaCha8Rng,
    /// `learner.model_iterations` > 0: the model iterations ([`model`]).
    model: Option<model::ModelSearch>,
    /// `learner.model_contexts` and `learner.model_context_reach` ([`model_contexts`]).
    model_contexts: (ModelContexts, f64),
}

impl LearnerMachine {
    pub fn new(config: &Config, _run_id: u64) -> anyhow::Result<Self> {
        Ok(LearnerMachine {
            policies: initial_policies(config)?,
            reps: reps_config(config),
            sample_window: config.learner.sample_window as usize,
            virtual_in_covariance: config.learner.virtual_in_covariance,
            version: 0,
            last_kl: [0.0; MAX_OPTIONS],
            started: false,
            incorporated: 0,
            total: config.total_episodes(),
            refeature: config.run.task == Task::Grasp,
            features: grasp::Features::from_config(config),
            rng: rand::SeedableRng::seed_from_u64(stream_seed(config.run.seed, ProcessId::Learner)),
            model: (config.learner.model_iterations > 0).then(|| model::ModelSearch {
                iterations: config.learner.model_iterations as usize,
                samples: config.learner.model_samples as usize,
                reps: RepsConfig {
                    epsilon: config.learner.model_epsilon,
                    max_entropy_decrease: config.learner.model_max_entropy_decrease.is_finite().then_some(config.learner.model_max_entropy_decrease),
                    entropy_bound_shape: match config.learner.model_entropy_bound {
                        prefhrl_config::EntropyBound::Uniform => prefhrl_reps::EntropyBoundShape::Uniform,
                        prefhrl_config::EntropyBound::TowardsPrevious => prefhrl_reps::EntropyBoundShape::TowardsPrevious,
                    },
                    kl_tolerance: config.learner.model_kl_tolerance,
                    inner_tolerance: config.learner.model_inner_tolerance,
                    ..reps_config(config)
                },
                params: config.ball_params(),
                warm_eta_factor: config.learner.model_warm_eta.then_some(WARM_ETA_FACTOR),
                outcome_box: config.learner.model_outcomes,
                outcome_margin: config.learner.model_outcome_margin,
                trend_penalty: config.learner.model_trend_penalty,
                newton_dual: config.learner.model_dual != prefhrl_config::ModelDual::Bracket,
                grouped_dual: config.learner.model_dual == prefhrl_config::ModelDual::NewtonByContext,
                reward_table: config.learner.model_reward == prefhrl_config::ModelReward::Table,
            }),
            model_contexts: (config.learner.model_contexts, config.learner.model_context_reach),
        })
    }

    /// The current policies.
    pub fn policies(&self) -> &[LinearGaussianPolicy] {
        &self.policies
    }

    fn publish<O: Outbox>(&self, episode: u64, out: &mut O) {
        let policies = &self.policies;
        let (version, incorporated, last_kl) = (self.version, self.incorporated, self.last_kl);
        out.publish::<PolicySet>(episode, |m| {
            m.version = version;
            m.episodes_incorporated = incorporated;
            m.n_options = policies.len() as u32;
            m.last_kl = last_kl;
            for (slot, p) in m.options.iter_mut().zip(policies) {
                prefhrl_policy::wire::encode(p, slot);
            }
        });
    }

    fn update(&mut self, d: &Dataset) {
        let rows = &d.rows[..d.n as usize];
        let (c, w) = (d.context_len as usize, d.omega_len as usize);
        if self.refeature {
            self.refeature = false;
            for (k, policy) in self.policies.iter_mut().enumerate() {
                match grasp::refeature(policy, rows, k, &self.features, &mut self.rng) {
                    Some(Ok(p)) => *policy = p,
                    Some(Err(err)) => tracing::warn!(option = k, %err, "features not re-centred"),
                    None => {}
                }
            }
        }
        let mut model_results = self.model_iterations(d, rows, c, w);
        for (k, policy) in self.policies.iter_mut().enumerate() {
            let samples = option_samples(rows, k, c, w, self.sample_window);
            if samples.len() < 2 {
                continue;
            }
            let _span = tracing::info_span!("reps_update", episode = d.header.episode, option = k, n = samples.len()).entered();
            let reps = if self.virtual_in_covariance {
                std::borrow::Cow::Borrowed(&self.reps)
            } else {
                // option_samples puts the real rollouts first.
                let n_real = rows.iter().filter(|r| r.option as usize == k && r.is_real()).count();
                let n_real = if self.sample_window > 0 { n_real.min(self.sample_window) } else { n_real };
                std::borrow::Cow::Owned(RepsConfig { covariance_samples: Some(n_real), ..self.reps.clone() })
            };
            if let Some(result) = model_results.get_mut(k).and_then(Option::take) {
                match result {
                    Ok((p, kl)) => {
                        self.last_kl[k] = kl;
                        *policy = p;
                        continue;
                    }
                    Err(err @ (model::ModelError::NoSurrogate | model::ModelError::NoForwardModel(_) | model::ModelError::NoContexts(_))) => {
                        tracing::debug!(option = k, %err, "model iterations not possible yet; the paper's single step");
                    }
                    Err(err) => tracing::warn!(option = k, %err, "model iterations failed; the paper's single step"),
                }
            }
            match prefhrl_reps::reps_update(policy, &samples, &reps) {
                Ok(report) => {
                    tracing::debug!(option = k, kl = report.kl, eta = report.eta, "policy updated");
                    self.last_kl[k] = report.kl;
                    *policy = report.policy;
                }
                Err(err) => tracing::warn!(option = k, %err, "REPS update failed; policy kept"),
            }
        }
        self.version += 1;
    }

    /// The model iterations of every option ([`model`]), one thread per option (they are
    /// independent; each has its own random stream, seeded from the learner's in option order,
    /// so the result does not depend on the threads' timing). `None` for an option with fewer
    /// than two samples or without model iterations.
    fn model_iterations(&mut self, d: &Dataset, rows: &[DatasetRow], c: usize, w: usize) -> Vec<Option<Result<(LinearGaussianPolicy, f64), model::ModelError>>> {
        let n = self.policies.len();
        let Some(search) = &self.model else { return (0..n).map(|_| None).collect() };
        let seeds: Vec<u64> = (0..n).map(|_| rand::RngExt::random(&mut self.rng)).collect();
        let window = self.sample_window;
        let (context_mode, reach) = self.model_contexts;
        let episode = d.header.episode;
        std::thread::scope(|scope| {
            let handles: Vec<_> = self
                .policies
                .iter()
                .enumerate()
                .map(|(k, policy)| {
                    let seed = seeds[k];
                    scope.spawn(move || {
                        let samples = option_samples(rows, k, c, w, window);
                        if samples.len() < 2 {
                            return None;
                        }
                        let _span = tracing::info_span!("model_iterations", episode, option = k).entered();
                        let contexts = model_contexts(rows, k, context_mode, reach);
                        let mut rng: rand_chacha::ChaCha8Rng = rand::SeedableRng::seed_from_u64(seed);
                        let mut ws = prefhrl_reps::RepsWorkspace::new();
                        Some(search.improve(policy, k, &samples, &contexts, &d.surrogate, &mut rng, &mut ws))
                    })
                })
                .collect();
            handles
                .into_iter()
                .enumerate()
                .map(|(k, h)| {
                    h.join().unwrap_or_else(|_| {
                        tracing::warn!(option = k, "model iterations panicked; the paper's single step");
                        None
                    })
                })
                .collect()
        })
    }
}

impl StateMachine for LearnerMachine {
    fn process(&self) -> ProcessId {
        ProcessId::Learner
    }

    fn subscriptions(&self) -> &'static [Topic] {
        &[Topic::RunControl, Topic::Dataset]
    }

    fn handle<O: Outbox>(&mut self, input: Input<'_>, out: &mut O) {
        match input {
            Input::RunControl(c) if c.command == Command::Start as u32 => {
                if !self.started {
                    self.started = true;
                    self.publish(0, out);
                }
            }
            Input::Dataset(d) => {
                let e = d.header.episode;
                if e != self.incorporated {
                    tracing::warn!(episode = e, expected = self.incorporated, "dataset out of order; ignored");
                    return;
                }
                if d.update == 1 {
                    self.update(d);
                }
                self.incorporated = e + 1;
                self.publish(e, out);
            }
            _ => {}
        }
    }

    fn last_episode(&self) -> u64 {
        self.incorporated
    }

    fn finished(&self) -> bool {
        self.incorporated >= self.total
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(option: u32, kind: u32, reward: f64) -> DatasetRow {
        DatasetRow { option, kind, context: [0.0; MAX_CONTEXT_DIM], omega: [0.0; MAX_OMEGA_DIM], reward }
    }

    #[test]
    fn window_counts_real_rollouts_only() {
        // Option 0: real rewards 0..6, option 1: real 100, 101; then virtual rows of both.
        let mut rows: Vec<DatasetRow> = (0..6).map(|i| row(0, 0, i as f64)).collect();
        rows.push(row(1, 0, 100.0));
        rows.push(row(1, 0, 101.0));
        rows.extend((0..3).map(|i| row(0, 1, 50.0 + i as f64)));
        rows.push(row(1, 1, 200.0));
        let r = |s: Vec<Sample>| s.iter().map(|x| x.reward).collect::<Vec<_>>();
        assert_eq!(r(option_samples(&rows, 0, 1, 6, 2)), vec![4.0, 5.0, 50.0, 51.0, 52.0]);
        assert_eq!(r(option_samples(&rows, 0, 1, 6, 0)), vec![0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 50.0, 51.0, 52.0]);
        assert_eq!(r(option_samples(&rows, 1, 1, 6, 5)), vec![100.0, 101.0, 200.0]);
    }

    #[test]
    fn model_contexts_are_the_option_s_real_contexts_or_every_option_s() {
        let mut rows = Vec::new();
        for (option, kind, s) in [(0, 0, 2.5), (1, 0, 8.0), (0, 1, 3.0), (1, 0, 9.0), (0, 0, 4.5), (1, 1, 7.0)] {
            let mut r = row(option, kind, 0.0);
            r.context[0] = s;
            rows.push(r);
        }
        use ModelContexts::{All, Near, Own};
        assert_eq!(model_contexts(&rows, 0, Own, 0.0), vec![2.5, 4.5]);
        assert_eq!(model_contexts(&rows, 1, Own, 0.0), vec![8.0, 9.0]);
        assert_eq!(model_contexts(&rows, 0, All, 0.0), vec![2.5, 8.0, 9.0, 4.5]);
        assert_eq!(model_contexts(&rows, 1, All, 0.0), model_contexts(&rows, 0, All, 0.0));
        // Near: the other option's real contexts within the reach of one of the option's own
        // (virtual rows never count); the reach is inclusive.
        assert_eq!(model_contexts(&rows, 0, Near, 3.5), vec![2.5, 8.0, 4.5]);
        assert_eq!(model_contexts(&rows, 1, Near, 3.5), vec![8.0, 9.0, 4.5]);
        assert_eq!(model_contexts(&rows, 0, Near, 0.1), model_contexts(&rows, 0, Own, 0.0));
        assert_eq!(model_contexts(&rows, 0, Near, 100.0), model_contexts(&rows, 0, All, 0.0));
    }

    #[test]
    fn reps_config_follows_the_learner_config() {
        let mut c = Config::default();
        c.learner.regularization = 0.02;
        c.learner.min_shrink = 0.5;
        c.learner.covariance_correction = CovarianceCorrectionConfig::None;
        let r = reps_config(&c);
        assert_eq!(r.ridge, 0.02);
        assert_eq!(r.min_covariance_fraction, Some(0.5));
        assert_eq!(r.covariance_correction, CovarianceCorrection::None);
        c.learner.min_shrink = 0.0;
        assert_eq!(reps_config(&c).min_covariance_fraction, None);
        assert_eq!(reps_config(&c).max_entropy_decrease, None, "default: no entropy bound");
        c.learner.max_entropy_decrease = 0.1;
        assert_eq!(reps_config(&c).max_entropy_decrease, Some(0.1));
    }

    /// With `learner.virtual_in_covariance = false` the update is REPS with the covariance from
    /// the option's real rollouts in the window only (they come first in `option_samples`).
    #[test]
    fn virtual_samples_can_be_kept_out_of_the_covariance() {
        let mut c = Config::default();
        c.learner.sample_window = 6;
        c.learner.virtual_in_covariance = false;
        let mut d = Dataset::boxed_zeroed();
        d.context_len = 1;
        d.omega_len = 6;
        let mut n = 0;
        for i in 0..30 {
            // 10 real rows of option 0, then 20 wide virtual rows of option 0.
            let r = &mut d.rows[n];
            r.option = 0;
            r.kind = u32::from(i >= 10);
            r.context[0] = 2.0 + 0.13 * i as f64;
            let spread = if i >= 10 { 1.0 } else { 0.05 };
            for j in 0..6 {
                r.omega[j] = [2.36, 0.0, 0.0, -2.0, -1.0, -0.5][j] + spread * ((i * 7 + j * 3) % 11) as f64 / 11.0;
            }
            r.reward = -((i as f64) * 0.37).sin();
            n += 1;
        }
        d.n = n as u32;
        d.update = 1;
        let mut l = LearnerMachine::new(&c, 1).unwrap();
        let before = l.policies()[0].clone();
        l.update(&d);
        let samples = option_samples(&d.rows[..n], 0, 1, 6, 6);
        assert_eq!(samples.len(), 26);
        let cfg = RepsConfig { covariance_samples: Some(6), ..reps_config(&c) };
        let expected = prefhrl_reps::reps_update(&before, &samples, &cfg).unwrap().policy;
        assert_eq!(l.policies()[0], expected);
        let all = prefhrl_reps::reps_update(&before, &samples, &reps_config(&c)).unwrap().policy;
        assert_eq!(all.weights(), expected.weights(), "the mean uses every sample");
        assert!(all.covariance()[0] > 10.0 * expected.covariance()[0], "the wide virtual rows widen Σ only when included");
    }

    #[test]
    fn policies_change_only_on_update_datasets() {
        let c = Config::default();
        let mut l = LearnerMachine::new(&c, 1).unwrap();
        let mut out = SentLog::default();
        let sets = |out: &SentLog| out.of::<PolicySet>().copied().collect::<Vec<PolicySet>>();
        let mut start = RunControl::boxed_zeroed();
        start.command = Command::Start as u32;
        l.handle(Input::RunControl(&start), &mut out);
        l.handle(Input::RunControl(&start), &mut out);
        assert_eq!(sets(&out).len(), 1, "one initial policy set, however many starts");
        assert_eq!(sets(&out)[0].episodes_incorporated, 0);
        let mut d = Dataset::boxed_zeroed();
        d.context_len = 1;
        d.omega_len = 6;
        for (i, r) in d.rows.iter_mut().take(20).enumerate() {
            r.option = (i % 2) as u32;
            r.context[0] = 2.0 + 0.4 * i as f64;
            r.omega[..6].copy_from_slice(&[2.0 + 0.01 * i as f64, 0.0, 0.0, -2.0, -1.0, -0.5]);
            r.reward = -((i as f64) - 10.0).powi(2);
        }
        d.n = 20;
        d.header.episode = 0;
        d.update = 0;
        l.handle(Input::Dataset(&d), &mut out);
        assert_eq!(sets(&out)[1].episodes_incorporated, 1);
        assert_eq!(sets(&out)[1].version, 0);
        assert_eq!(sets(&out)[1].options, sets(&out)[0].options, "no update flag, no change");
        // Out of order: ignored.
        d.header.episode = 5;
        l.handle(Input::Dataset(&d), &mut out);
        assert_eq!(sets(&out).len(), 2);
        d.header.episode = 1;
        d.update = 1;
        l.handle(Input::Dataset(&d), &mut out);
        assert_eq!(sets(&out)[2].episodes_incorporated, 2);
        assert_eq!(sets(&out)[2].version, 1);
        assert_ne!(sets(&out)[2].options, sets(&out)[0].options);
    }
}
