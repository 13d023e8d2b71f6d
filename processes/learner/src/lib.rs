//! The learner process's state machine: the lower-level policies π_l^k(ω|s) = N(ψ(s)ᵀw, Σ_ω),
//! improved by contextual REPS (paper Sec. III-B.2) on the dataset D_k gating sends each episode.
//!
//! On Start it publishes the initial, context-independent policies (TASKS.md). After each
//! episode's [`Dataset`] it publishes the [`PolicySet`] (updated when the dataset says so, i.e.
//! every `learner.update_every` rollouts), which is what lets gating act on the next episode.

pub mod codec;

use prefhrl_ball::BallParams;
use prefhrl_config::{Config, Task};
use prefhrl_protocol::*;
use prefhrl_reps::{ContextFeatures, LinearGaussianPolicy, RepsConfig, Sample};

/// The initial lower-level policies of a run, one per option, and their feature map.
///
/// The M feature centres are spread evenly over the context range (a deterministic stand-in for
/// "M random context samples" that covers the 1-D ball context uniformly), with bandwidth
/// `learner.feature_bandwidth`.
pub fn initial_policies(config: &Config) -> anyhow::Result<Vec<LinearGaussianPolicy>> {
    anyhow::ensure!(config.run.task == Task::BallThrow, "learner: only the ball-throwing task is built");
    let ball = BallParams::default();
    let m = config.learner.features as usize;
    let [lo, hi] = config.ball.context_range;
    let centres: Vec<f64> = (0..m).map(|i| if m == 1 { 0.5 * (lo + hi) } else { lo + (hi - lo) * i as f64 / (m - 1) as f64 }).collect();
    let features = ContextFeatures::new(1, centres, vec![config.learner.feature_bandwidth])?;
    (0..config.ball.options as usize)
        .map(|k| Ok(LinearGaussianPolicy::context_independent(features.clone(), &ball.initial_policy_means[k], &ball.initial_policy_stds[k])?))
        .collect()
}

/// The REPS settings of a run.
pub fn reps_config(config: &Config) -> RepsConfig {
    RepsConfig {
        epsilon: config.learner.epsilon,
        ridge: config.learner.regularization,
        min_variance: vec![config.learner.min_std * config.learner.min_std],
        min_covariance_fraction: (config.learner.min_shrink > 0.0).then_some(config.learner.min_shrink),
        ..RepsConfig::default()
    }
}

pub struct LearnerMachine {
    policies: Vec<LinearGaussianPolicy>,
    reps: RepsConfig,
    window: usize,
    version: u64,
    last_kl: [f64; MAX_OPTIONS],
    started: bool,
    /// Episodes incorporated (the last dataset's episode + 1).
    incorporated: u64,
    total: u64,
}

impl LearnerMachine {
    pub fn new(config: &Config, _run_id: u64) -> anyhow::Result<Self> {
        Ok(LearnerMachine {
            policies: initial_policies(config)?,
            reps: reps_config(config),
            window: config.learner.window as usize,
            version: 0,
            last_kl: [0.0; MAX_OPTIONS],
            started: false,
            incorporated: 0,
            total: config.total_episodes(),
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
                codec::encode(p, slot);
            }
        });
    }

    fn update(&mut self, d: &Dataset) {
        let rows = &d.rows[..d.n as usize];
        let (c, w) = (d.context_len as usize, d.omega_len as usize);
        for (k, policy) in self.policies.iter_mut().enumerate() {
            let mut samples: Vec<Sample> = rows
                .iter()
                .filter(|r| r.option as usize == k)
                .map(|r| Sample { context: r.context[..c].to_vec(), omega: r.omega[..w].to_vec(), reward: r.reward })
                .collect();
            if self.window > 0 && samples.len() > self.window {
                samples.drain(..samples.len() - self.window);
            }
            if samples.len() < 2 {
                continue;
            }
            let _span = tracing::info_span!("reps_update", episode = d.header.episode, option = k, n = samples.len()).entered();
            match prefhrl_reps::reps_update(policy, &samples, &self.reps) {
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
