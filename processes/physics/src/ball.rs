//! Ball throwing (paper Sec. IV-A): the physics of one throw per episode.
//!
//! Episodes `0..initial_episodes` are the initial random rollouts of the paper's protocol: their
//! option is forced (round-robin over the options) and their context is drawn from that option's
//! initial range (TASKS.md: left U(2, 6), right U(6, 10); U(2, 10) for the K = 1 baseline).

use prefhrl_ball::{BallOption, BallParams};
use prefhrl_config::Config;
use prefhrl_protocol::*;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Maps the run configuration onto the ball task's constants.
pub fn ball_params(config: &Config) -> BallParams {
    let mut p = BallParams { qdot_noise_std: config.ball.joint_velocity_noise_std, context_range: config.ball.context_range, ..BallParams::default() };
    if config.ball.options == 1 {
        // K = 1 baseline: the left base only, initial contexts from the whole range.
        p.initial_context_ranges[0] = config.ball.context_range;
    }
    p
}

/// The physics state machine of the ball-throwing task.
pub struct BallPhysics {
    params: BallParams,
    n_options: u32,
    initial_episodes: u64,
    /// Total episodes of the run (from RunControl Start).
    total: u64,
    /// The episode whose scene was published and whose action is awaited.
    current: Option<u64>,
    /// Context s of the current episode.
    context: f64,
    forced: u32,
    rng: ChaCha8Rng,
    done: u64,
}

impl BallPhysics {
    pub fn new(config: &Config, _run_id: u64) -> anyhow::Result<Self> {
        let params = ball_params(config);
        params.validate()?;
        Ok(BallPhysics {
            params,
            n_options: config.ball.options,
            initial_episodes: config.initial_episodes(),
            total: 0,
            current: None,
            context: 0.0,
            forced: u32::MAX,
            rng: ChaCha8Rng::seed_from_u64(stream_seed(config.run.seed, ProcessId::Physics)),
            done: 0,
        })
    }

    fn publish_scene<O: Outbox>(&mut self, e: u64, out: &mut O) {
        let (forced, range) = if e < self.initial_episodes {
            let k = (e % self.n_options as u64) as u32;
            (k, self.params.initial_context_ranges[k as usize])
        } else {
            (u32::MAX, self.params.context_range)
        };
        let s = self.rng.random_range(range[0]..range[1]);
        self.context = s;
        self.forced = forced;
        self.current = Some(e);
        out.publish::<Scene>(e, |m| {
            m.task = TaskKind::BallThrow as u32;
            m.forced_option = forced;
            m.global_context_len = 1;
            m.global_context[0] = s;
            m.n_points = 0;
        });
    }

    fn execute<O: Outbox>(&mut self, a: &Action, out: &mut O) {
        let e = a.header.episode;
        if self.current != Some(e) {
            tracing::warn!(episode = e, current = ?self.current, "action for an episode not in flight; ignored");
            return;
        }
        let _span = tracing::info_span!("rollout", episode = e).entered();
        let option = match BallOption::from_index(a.option as usize) {
            Ok(o) => o,
            Err(err) => {
                tracing::warn!(episode = e, %err, "action names an unknown option; ignored");
                return;
            }
        };
        let mut omega = [0.0; 6];
        omega.copy_from_slice(&a.omega[..6]);
        let thrown = match prefhrl_ball::throw_noisy(&self.params, option, &omega, self.context, &mut self.rng) {
            Ok(t) => t,
            Err(err) => {
                tracing::warn!(episode = e, %err, "throw rejected; ignored");
                return;
            }
        };
        let t = thrown.throw;
        let s = self.context;
        out.publish::<Outcome>(e, |m| {
            m.option = a.option;
            m.context_len = 1;
            m.context[0] = s;
            m.omega_len = 6;
            m.omega[..6].copy_from_slice(&omega);
            m.outcome_len = 2;
            m.outcome[..2].copy_from_slice(&t.outcome);
        });
        out.publish::<GroundTruth>(e, |m| {
            m.option = a.option;
            m.omega_len = 6;
            m.true_reward = t.true_reward;
            m.executed_omega[..6].copy_from_slice(&thrown.executed_omega);
            m.detail = [t.hit[0], t.hit[1], t.release[0], t.release[1]];
        });
        self.done = e + 1;
        self.current = None;
        if e + 1 < self.total {
            self.publish_scene(e + 1, out);
        }
    }
}

impl StateMachine for BallPhysics {
    fn process(&self) -> ProcessId {
        ProcessId::Physics
    }

    fn subscriptions(&self) -> &'static [Topic] {
        &[Topic::RunControl, Topic::Action]
    }

    fn handle<O: Outbox>(&mut self, input: Input<'_>, out: &mut O) {
        match input {
            Input::RunControl(c) if c.command == Command::Start as u32 => {
                if self.total == 0 && c.value > 0 {
                    self.total = c.value;
                    self.publish_scene(0, out);
                }
            }
            Input::Action(a) => self.execute(a, out),
            _ => {}
        }
    }

    fn last_episode(&self) -> u64 {
        self.done
    }

    fn finished(&self) -> bool {
        self.total > 0 && self.done >= self.total
    }
}
