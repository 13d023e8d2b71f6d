//! Ball throwing (paper Sec. IV-A): the physics of one throw per episode.
//!
//! Episodes `0..initial_episodes` are the initial random rollouts of the paper's protocol: their
//! option is forced (round-robin over the options) and their context is drawn from that option's
//! initial range (docs/TASKS.md: left U(2, 6), right U(6, 10); U(2, 10) for the K = 1 baseline).
//!
//! The contexts s̃ ~ µ(s̃) do not depend on learning, so with `run.episodes_in_flight` = F the
//! scenes of the next F episodes are out at any time: Scene(e + F) goes out after the rollout of
//! e (with F = 1: Scene(e + 1), Algorithm 1). Perception and the gating then hold the candidates
//! of an episode before the gating may act on it. The random stream draws the contexts in scene
//! order and the execution noise in action order, so a run is the same whatever the timing.

use std::collections::VecDeque;

use prefhrl_ball::{BallOption, BallParams};
use prefhrl_config::Config;
use prefhrl_protocol::*;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The physics state machine of the ball-throwing task.
pub struct BallPhysics {
    params: BallParams,
    n_options: u32,
    initial_episodes: u64,
    /// Total episodes of the run (from RunControl Start).
    total: u64,
    /// F = `run.episodes_in_flight`: how many scenes are out ahead of the actions.
    in_flight: u64,
    /// The episodes whose scene was published and whose action is awaited, oldest first, with
    /// their context s (at most F).
    pending: VecDeque<(u64, f64)>,
    /// The next episode whose scene is to be published.
    next_scene: u64,
    rng: ChaCha8Rng,
    done: u64,
}

impl BallPhysics {
    pub fn new(config: &Config, _run_id: u64) -> anyhow::Result<Self> {
        let params = config.ball_params();
        params.validate()?;
        Ok(BallPhysics {
            params,
            n_options: config.ball.options,
            initial_episodes: config.initial_episodes(),
            total: 0,
            in_flight: u64::from(config.run.episodes_in_flight.max(1)),
            pending: VecDeque::new(),
            next_scene: 0,
            rng: ChaCha8Rng::seed_from_u64(stream_seed(config.run.seed, ProcessId::Physics)),
            done: 0,
        })
    }

    /// Publishes scenes until F are awaiting their action (or the run's scenes are all out).
    fn publish_scenes<O: Outbox>(&mut self, out: &mut O) {
        while self.next_scene < self.total && (self.pending.len() as u64) < self.in_flight {
            let e = self.next_scene;
            self.publish_scene(e, out);
            self.next_scene += 1;
        }
    }

    fn publish_scene<O: Outbox>(&mut self, e: u64, out: &mut O) {
        let (forced, range) = if e < self.initial_episodes {
            let k = (e % self.n_options as u64) as u32;
            (Some(k), self.params.initial_context_ranges[k as usize])
        } else {
            (None, self.params.context_range)
        };
        let s = self.rng.random_range(range[0]..range[1]);
        self.pending.push_back((e, s));
        out.publish::<Scene>(e, |m| {
            m.task = TaskKind::BallThrow as u32;
            m.set_forced(forced);
            m.global_context_len = 1;
            m.global_context[0] = s;
            m.n_points = 0;
        });
    }

    fn execute<O: Outbox>(&mut self, a: &Action, out: &mut O) {
        let e = a.header.episode;
        let Some(&(current, s)) = self.pending.front() else {
            tracing::warn!(episode = e, "action while no scene is out; ignored");
            return;
        };
        if current != e {
            tracing::warn!(episode = e, current, "action for an episode other than the oldest in flight; ignored");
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
        let thrown = match prefhrl_ball::throw_noisy(&self.params, option, &omega, s, &mut self.rng) {
            Ok(t) => t,
            Err(err) => {
                tracing::warn!(episode = e, %err, "throw rejected; ignored");
                return;
            }
        };
        let t = thrown.throw;
        out.publish::<Outcome>(e, |m| {
            m.option = a.option;
            m.context_len = 1;
            m.context[0] = s;
            m.omega_len = 6;
            m.omega[..6].copy_from_slice(&omega);
            m.outcome_len = 2;
            m.outcome[..2].copy_from_slice(&t.outcome);
            m.measured_omega[..6].copy_from_slice(&thrown.executed_omega);
            let free = prefhrl_ball::ContextFreeOutcome::of_throw(&t);
            m.context_free_len = 3;
            m.context_free[..3].copy_from_slice(&[free.p_hit[0], free.p_hit[1], free.v0]);
        });
        out.publish::<GroundTruth>(e, |m| {
            m.option = a.option;
            m.omega_len = 6;
            m.true_reward = t.true_reward;
            m.executed_omega[..6].copy_from_slice(&thrown.executed_omega);
            m.detail = [t.hit[0], t.hit[1], t.release[0], t.release[1]];
            m.view[0] = s;
        });
        self.done = e + 1;
        self.pending.pop_front();
        self.publish_scenes(out);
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
                    self.publish_scenes(out);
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

#[cfg(test)]
mod tests {
    use super::*;

    /// The episodes of the messages of `topic` sent so far; forgets every message sent.
    fn drain_episodes(out: &mut SentLog, topic: Topic) -> Vec<u64> {
        let v = out.episodes(topic);
        out.0.clear();
        v
    }

    fn start(total: u64) -> Box<RunControl> {
        let mut c = RunControl::boxed_zeroed();
        c.command = Command::Start as u32;
        c.value = total;
        c
    }

    fn action(e: u64) -> Box<Action> {
        let mut a = Action::boxed_zeroed();
        a.header.episode = e;
        a.option = (e % 2) as u32;
        a.omega_len = 6;
        a.omega[..6].copy_from_slice(&[0.0, 0.5, 0.5, 0.0, 4.0, 4.0]);
        a
    }

    #[test]
    fn scenes_of_the_next_f_episodes_are_out_ahead_of_the_actions() {
        let mut c = Config::default();
        c.run.episodes_in_flight = 3;
        let mut m = BallPhysics::new(&c, 1).unwrap();
        let mut out = SentLog::default();
        m.handle(Input::RunControl(&start(5)), &mut out);
        assert_eq!(drain_episodes(&mut out, Topic::Scene), vec![0, 1, 2]);
        // Only the oldest episode in flight is executed.
        m.handle(Input::Action(&action(1)), &mut out);
        assert!(out.0.is_empty());
        m.handle(Input::Action(&action(0)), &mut out);
        assert_eq!(out.0.iter().map(|(t, e, _)| (*t, *e)).collect::<Vec<_>>(), vec![(Topic::Outcome, 0), (Topic::GroundTruth, 0), (Topic::Scene, 3)]);
        out.0.clear();
        for e in 1..5 {
            m.handle(Input::Action(&action(e)), &mut out);
            let scenes: Vec<u64> = out.0.iter().filter(|(t, _, _)| *t == Topic::Scene).map(|(_, e, _)| *e).collect();
            assert_eq!(drain_episodes(&mut out, Topic::Outcome), vec![e]);
            assert_eq!(scenes, if e + 3 < 5 { vec![e + 3] } else { vec![] }, "episode {e}");
        }
        assert!(m.finished());
    }

    #[test]
    fn one_in_flight_publishes_the_next_scene_after_the_rollout() {
        let mut m = BallPhysics::new(&Config::default(), 1).unwrap();
        let mut out = SentLog::default();
        m.handle(Input::RunControl(&start(3)), &mut out);
        assert_eq!(drain_episodes(&mut out, Topic::Scene), vec![0]);
        for e in 0..3 {
            m.handle(Input::Action(&action(e)), &mut out);
            let sent: Vec<(Topic, u64)> = out.0.iter().map(|(t, e, _)| (*t, *e)).collect();
            out.0.clear();
            let mut expected = vec![(Topic::Outcome, e), (Topic::GroundTruth, e)];
            if e + 1 < 3 {
                expected.push((Topic::Scene, e + 1));
            }
            assert_eq!(sent, expected);
        }
        assert!(m.finished());
    }

    /// The Outcome's measured ω is the executed ω of GroundTruth, and its context-free part is
    /// the hit point and release speed of that executed throw: the outcome at the episode's own
    /// context follows from it exactly, and so does the outcome at any other context.
    #[test]
    fn the_outcome_carries_the_measured_omega_and_its_context_free_part() {
        let c = Config::default();
        let p = c.ball_params();
        let mut m = BallPhysics::new(&c, 1).unwrap();
        let mut out = SentLog::default();
        m.handle(Input::RunControl(&start(4)), &mut out);
        for e in 0..4 {
            m.handle(Input::Action(&action(e)), &mut out);
        }
        let outcomes: Vec<Outcome> = out.0.iter().filter_map(|(t, _, b)| (*t == Topic::Outcome).then(|| *b.downcast_ref::<Outcome>().unwrap())).collect();
        let truths: Vec<GroundTruth> = out.0.iter().filter_map(|(t, _, b)| (*t == Topic::GroundTruth).then(|| *b.downcast_ref::<GroundTruth>().unwrap())).collect();
        assert_eq!((outcomes.len(), truths.len()), (4, 4));
        for (o, g) in outcomes.iter().zip(&truths) {
            assert_eq!(o.measured_omega[..6], g.executed_omega[..6]);
            assert_ne!(o.measured_omega[3..6], o.omega[3..6], "the execution noise is in the measurement");
            assert_eq!(o.context_free_len, 3);
            assert_eq!(o.context_free[..2], g.detail[..2], "p_hit");
            let w: [f64; 6] = std::array::from_fn(|j| o.measured_omega[j]);
            let option = prefhrl_ball::BallOption::from_index(o.option as usize).unwrap();
            for s in [o.context[0], 2.0, 7.5] {
                let exact = prefhrl_ball::throw(&p, option, &w, s).unwrap();
                let free = prefhrl_ball::ContextFreeOutcome::new([o.context_free[0], o.context_free[1]], o.context_free[2]).unwrap();
                let at = free.outcome_at(&p, s).unwrap();
                assert!((at[0] - exact.outcome[0]).abs() < 1e-9 && (at[1] - exact.outcome[1]).abs() < 1e-9, "s = {s}: {at:?} vs {:?}", exact.outcome);
            }
            assert!((o.outcome[0] - free_at(o, &p)).abs() < 1e-9);
        }
    }

    fn free_at(o: &Outcome, p: &prefhrl_ball::BallParams) -> f64 {
        let free = prefhrl_ball::ContextFreeOutcome::new([o.context_free[0], o.context_free[1]], o.context_free[2]).unwrap();
        free.outcome_at(p, o.context[0]).unwrap()[0]
    }
}
