//! Grasping (paper Sec. IV-B): the rapier3d world of [`prefhrl_grasp`] behind the pipeline's
//! messages.
//!
//! Per episode e the machine
//! - publishes `Scene(e)`: the global context s̃ = (object id, x, y, yaw) and the depth camera's
//!   partial point cloud of the object (world frame, ≤ [`MAX_CLOUD_POINTS`] points);
//! - executes `Action(e)`: ω (object frame, [`prefhrl_grasp`]'s layout) with the grasp type of
//!   the action's option, one [`prefhrl_grasp::rollout`]; the physics alone decides success;
//! - publishes `Outcome(e)`: o = (Δp_xy, Δp_z, Δq) (or with `grasp.outcome = "hand"` the
//!   object's (slip, tilt) in the hand and Δq: [`prefhrl_grasp::rollout`]), `lifted` = δ_lift, and the hand–object
//!   contact points (object frame) of a successful grasp; no reward;
//! - publishes `GroundTruth(e)`: the true reward (Eq. 19), `detail` = (γ_grasp, γ_lift,
//!   success, the object's grasp type index) and `view` (s̃, the object's pose before the grasp
//!   and after the hold, the closed finger angles: what the human oracle draws), for the
//!   oracle and the recorder only.
//!
//! # Demonstrations
//! Episodes `0..3·n` (n = `grasp.demonstrations_per_type`, 12 by default: 36 demonstrations)
//! are the demonstrations of the paper's protocol, **round-robin** over the grasp types: episode
//! e demonstrates type e mod 3 with that type's demonstration ⌊e/3⌋ of
//! [`prefhrl_grasp::demonstrations`] (six variants on each of the type's first two objects, at
//! fixed poses), each in the canonical form of [`prefhrl_grasp::demonstrations_of`] (the equivalent grasp,
//! under the object's symmetry about z, closest to the type's first demonstration). The scene shows the demonstration's object at its pose, with the type as the
//! forced option. The physics plays the scripted planner: it executes the demonstration's ω
//! whatever the action says, and reports that ω as the commanded ω of the Outcome, with the
//! demonstration's own grasp location as the context: s = [`prefhrl_grasp::demonstration_location`] of the
//! contacts the demonstration made (thumb and index centres with the object's outward surface
//! normals there, object frame, the layout of [`prefhrl_icp::location_vector`]). So D_k, the
//! GP reward models and REPS see (s_demo, ω_demo). If a demonstration fails to lift, the
//! action's context is kept.
//!
//! # Learning rollouts
//! s̃ is drawn at random: an object uniformly from `grasp.objects` (all nine, three per grasp
//! type, by default), x and y uniformly from `grasp.position_range`, yaw from `grasp.yaw_range`.
//! The Outcome's context is the action's s*, its ω the commanded ω. A rollout the simulator
//! rejects (a degenerate quaternion ‖q‖ < 1e-9) counts as a grasp that never touched the
//! object: o = 0, γ = 0, not lifted, reward 0 (Eq. 19 with Δq = 0 and log 0 := 0).
//!
//! # Episodes in flight
//! The scenes do not depend on learning, so with `run.episodes_in_flight` = F the scenes of the
//! next F episodes are out at any time, and during a rollout one more: Scene(e + F) goes out
//! when Action(e) arrives, before its rollout (F = 1: Scene(e + 1) while e executes), and the
//! perception matches it against the database it has while the robot works, finishing the
//! match once the outcomes it waits for are in (Algorithm 1's order is kept: the candidates of
//! e + 1 still see the outcome of e; processes/perception's "Matching ahead").
//! `PREFHRL_GRASP_NO_SCENE_AHEAD=1` in the environment sends it after the rollout instead (the
//! timing before matching ahead, for comparisons; the episodes are the same). The random stream draws every scene (object, pose, camera noise) in episode order and
//! the rollouts draw nothing, so the scenes are the same whatever F and the timing.


// NaN-rejecting `!(x > 0)` checks are intended.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use std::collections::VecDeque;

use prefhrl_config::Config;
use prefhrl_grasp::{Demonstration, GraspParams, GraspType, ObjectPose, demonstration_location, demonstration_schedule_with};
use prefhrl_protocol::*;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The grasp-task settings physics uses (the `[grasp]` section of the run configuration).
#[derive(Debug, Clone, PartialEq)]
pub struct GraspSettings {
    /// Object ids drawn for learning rollouts.
    pub objects: Vec<u32>,
    /// x and y of the object's centre ~ U(lo, hi), m.
    pub position_range: [f64; 2],
    /// Yaw ~ U(lo, hi), rad.
    pub yaw_range: [f64; 2],
    /// Range noise σ of the depth camera, m.
    pub camera_noise_std: f64,
    /// Rays per image side of the depth camera (resolution² ≤ 4096).
    pub camera_resolution: usize,
    /// Demonstrations per grasp type (1..=12).
    pub demonstrations_per_type: usize,
    /// The outcome o a rollout reports (`grasp.outcome`).
    pub outcome: prefhrl_grasp::OutcomeKind,
    /// How the demonstrations differ from the planner's own (`grasp.pinch_demo_depth`,
    /// `grasp.pinch_demo_objects`; [`prefhrl_grasp::DemoPlan`]).
    pub demo_plan: prefhrl_grasp::DemoPlan,
}

impl Default for GraspSettings {
    /// The `[grasp]` defaults of the run configuration (one source of truth for them).
    fn default() -> Self {
        GraspSettings::from_config(&Config::default())
    }
}

impl GraspSettings {
    /// The settings of a run configuration.
    pub fn from_config(config: &Config) -> Self {
        let g = &config.grasp;
        GraspSettings {
            objects: g.objects.clone(),
            position_range: g.position_range,
            yaw_range: g.yaw_range,
            camera_noise_std: g.camera_noise_std,
            camera_resolution: g.camera_resolution as usize,
            demonstrations_per_type: g.demonstrations_per_type as usize,
            outcome: match g.outcome {
                prefhrl_config::GraspOutcome::Tasks => prefhrl_grasp::OutcomeKind::Tasks,
                prefhrl_config::GraspOutcome::Hand => prefhrl_grasp::OutcomeKind::Hand,
            },
            demo_plan: prefhrl_grasp::DemoPlan {
                pinch_depth: g.pinch_demo_depth,
                pinch_objects: g.pinch_demo_objects.clone(),
                parts_at_plan: g.pinch_demo_parts_at_plan,
            },
        }
    }

    /// The object and pose of a learning rollout's scene, drawn from `rng` in the order physics
    /// draws them (object id from `objects`, x and y from `position_range`, yaw from
    /// `yaw_range`); the examples that replay a run's scenes call the same draw.
    pub fn draw_learning_scene(&self, rng: &mut impl RngExt) -> (u32, ObjectPose) {
        let id = self.objects[rng.random_range(0..self.objects.len())];
        let [xl, xh] = self.position_range;
        let [yl, yh] = self.yaw_range;
        let x = if xh > xl { rng.random_range(xl..xh) } else { xl };
        let y = if xh > xl { rng.random_range(xl..xh) } else { xl };
        let yaw = if yh > yl { rng.random_range(yl..yh) } else { yl };
        (id, ObjectPose::new(x, y, yaw))
    }

    /// The run's demonstrations in episode order ([`prefhrl_grasp::demonstration_schedule_with`]).
    pub fn demonstrations(&self) -> Vec<Demonstration> {
        demonstration_schedule_with(self.demonstrations_per_type, &self.demo_plan)
    }

    /// The simulator's parameters for these settings.
    pub fn grasp_params(&self) -> GraspParams {
        let mut p = GraspParams::default();
        p.camera.noise_std = self.camera_noise_std;
        p.camera.resolution = self.camera_resolution;
        p.outcome = self.outcome;
        p
    }
}

/// An episode in flight (its scene is out).
#[derive(Debug, Clone, Copy)]
struct Current {
    episode: u64,
    object_id: u32,
    pose: ObjectPose,
    demo: Option<Demonstration>,
}

/// The physics state machine of the grasping task.
pub struct GraspPhysics {
    params: GraspParams,
    settings: GraspSettings,
    demos: Vec<Demonstration>,
    total: u64,
    /// F = `run.episodes_in_flight`: how many scenes are out ahead of the actions.
    in_flight: u64,
    /// The episodes whose scene is out and whose action is awaited, oldest first (at most F).
    pending: VecDeque<Current>,
    /// The next episode whose scene is to be published.
    next_scene: u64,
    rng: ChaCha8Rng,
    done: u64,
    /// Send the next scene before a rollout (false with `PREFHRL_GRASP_NO_SCENE_AHEAD=1` in the
    /// environment: after it, as before; the episodes are the same, only the timing changes).
    scenes_ahead: bool,
}

impl GraspPhysics {
    pub fn new(config: &Config, _run_id: u64) -> anyhow::Result<Self> {
        Self::with_settings(config, GraspSettings::from_config(config))
    }

    pub fn with_settings(config: &Config, settings: GraspSettings) -> anyhow::Result<Self> {
        let params = settings.grasp_params();
        params.validate()?;
        anyhow::ensure!(!settings.objects.is_empty(), "grasp.objects is empty");
        for &id in &settings.objects {
            prefhrl_grasp::object(id)?;
        }
        for &id in &settings.demo_plan.pinch_objects {
            anyhow::ensure!(prefhrl_grasp::object(id)?.grasp_type == GraspType::Pinch, "grasp.pinch_demo_objects: object {id} is not a pinch object");
        }
        let demos = settings.demonstrations();
        anyhow::ensure!(
            demos.len() as u64 == config.initial_episodes(),
            "physics: {} demonstrations available, the configuration expects {}",
            demos.len(),
            config.initial_episodes()
        );
        Ok(GraspPhysics {
            params,
            settings,
            demos,
            total: 0,
            in_flight: u64::from(config.run.episodes_in_flight.max(1)),
            pending: VecDeque::new(),
            next_scene: 0,
            rng: ChaCha8Rng::seed_from_u64(stream_seed(config.run.seed, ProcessId::Physics)),
            done: 0,
            scenes_ahead: std::env::var_os("PREFHRL_GRASP_NO_SCENE_AHEAD").is_none_or(|v| v != "1"),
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

    /// Publishes scenes until F + 1 are out, the one being executed included: called when an
    /// Action arrives, before its rollout.
    fn publish_scenes_ahead<O: Outbox>(&mut self, out: &mut O) {
        while self.next_scene < self.total && (self.pending.len() as u64) < self.in_flight + 1 {
            let e = self.next_scene;
            self.publish_scene(e, out);
            self.next_scene += 1;
        }
    }

    fn publish_scene<O: Outbox>(&mut self, e: u64, out: &mut O) {
        let demo = self.demos.get(e as usize).copied();
        let (object_id, pose, forced) = match demo {
            Some(d) => (d.object_id, d.pose, Some(d.grasp_type.index() as u32)),
            None => {
                let (id, pose) = self.settings.draw_learning_scene(&mut self.rng);
                (id, pose, None)
            }
        };
        let cloud = match prefhrl_grasp::depth_cloud(&self.params, object_id, &pose, &mut self.rng) {
            Ok(c) => c,
            Err(err) => {
                tracing::warn!(episode = e, %err, "depth camera failed; empty cloud");
                Vec::new()
            }
        };
        self.pending.push_back(Current { episode: e, object_id, pose, demo });
        let n = cloud.len().min(MAX_CLOUD_POINTS);
        out.publish::<Scene>(e, |m| {
            m.task = TaskKind::Grasp as u32;
            m.set_forced(forced);
            m.global_context_len = 4;
            m.global_context[..4].copy_from_slice(&[object_id as f64, pose.x, pose.y, pose.yaw]);
            m.n_points = n as u32;
            m.cloud[..n].copy_from_slice(&cloud[..n]);
        });
    }

    fn execute<O: Outbox>(&mut self, a: &Action, out: &mut O) {
        let e = a.header.episode;
        let Some(cur) = self.pending.front().copied().filter(|c| c.episode == e) else {
            tracing::warn!(episode = e, "action for an episode other than the oldest in flight; ignored");
            return;
        };
        // The next scene goes out before the rollout, so the perception can match it while
        // the robot works (module docs, "Episodes in flight").
        if self.scenes_ahead {
            self.publish_scenes_ahead(out);
        }
        let _span = tracing::info_span!("rollout", episode = e).entered();
        let (grasp_type, omega) = match cur.demo {
            Some(d) => (d.grasp_type, d.omega),
            None => {
                let Some(t) = GraspType::from_index(a.option as usize) else {
                    tracing::warn!(episode = e, option = a.option, "action names an unknown grasp type; ignored");
                    return;
                };
                if a.omega_len < 10 {
                    tracing::warn!(episode = e, len = a.omega_len, "action ω is not 10-dimensional; ignored");
                    return;
                }
                let mut w = [0.0; 10];
                w.copy_from_slice(&a.omega[..10]);
                (t, w)
            }
        };
        // What a person watching would see (GroundTruth::view): s̃, the object before and after,
        // the closed fingers. A rejected rollout leaves the poses zero (the object lay untouched).
        let mut view = [0.0; MAX_VIEW_DIM];
        let v = GroundTruth::GRASP_VIEW;
        view[v.scene..v.scene + 4].copy_from_slice(&[cur.object_id as f64, cur.pose.x, cur.pose.y, cur.pose.yaw]);
        let (outcome, lifted, gamma, reward, executed, contacts) =
            match prefhrl_grasp::rollout(&self.params, cur.object_id, &cur.pose, grasp_type, &omega) {
                Ok(r) => {
                    for (at, (p, q)) in [(v.before, r.object_before), (v.after, r.object_after)] {
                        view[at..at + 3].copy_from_slice(&p);
                        view[at + 3..at + 7].copy_from_slice(&q);
                    }
                    for (f, angles) in r.closed_angles.iter().enumerate() {
                        view[v.fingers + 2 * f..v.fingers + 2 * f + 2].copy_from_slice(angles);
                    }
                    (r.outcome, r.lifted, (r.gamma_grasp, r.gamma_lift), r.true_reward, r.executed_omega, r.contacts_object_frame)
                }
                Err(err) => {
                    tracing::warn!(episode = e, %err, "rollout rejected; counted as a grasp that never touched the object");
                    ([0.0; 3], false, (0, 0), 0.0, omega, Vec::new())
                }
            };
        let mut contacts = contacts;
        if cur.demo.is_some() {
            // grasp.pinch_demo_parts_at_plan: the planner's pinch contacts, d above the executed ones.
            self.settings.demo_plan.report_contacts(grasp_type, &mut contacts);
        }
        let mut context = [0.0; MAX_CONTEXT_DIM];
        let c = (a.context_len as usize).min(MAX_CONTEXT_DIM);
        context[..c].copy_from_slice(&a.context[..c]);
        if cur.demo.is_some() {
            match demonstration_location(cur.object_id, &contacts, &omega) {
                Some(s) => context[..12].copy_from_slice(&s),
                None => tracing::warn!(episode = e, lifted, "demonstration without a grasp location; the action's context is kept"),
            }
        }
        let n = contacts.len().min(MAX_CONTACTS);
        let object_type = prefhrl_grasp::object(cur.object_id).map(|s| s.grasp_type.index()).unwrap_or(0) as f64;
        let option = grasp_type.index() as u32;
        out.publish::<Outcome>(e, |m| {
            m.option = option;
            // The grasp location, and with grasp.context_height the perceived height the
            // action carried as s's 13th entry.
            m.context_len = c.max(12) as u32;
            m.context = context;
            m.omega_len = 10;
            m.omega[..10].copy_from_slice(&omega);
            m.outcome_len = 3;
            m.outcome[..3].copy_from_slice(&outcome);
            m.lifted = lifted as u32;
            m.n_contacts = n as u32;
            m.contacts[..n].copy_from_slice(&contacts[..n]);
            m.measured_omega[..10].copy_from_slice(&executed);
        });
        out.publish::<GroundTruth>(e, |m| {
            m.option = option;
            m.omega_len = 10;
            m.true_reward = reward;
            m.executed_omega[..10].copy_from_slice(&executed);
            m.detail = [gamma.0 as f64, gamma.1 as f64, lifted as u32 as f64, object_type];
            m.view = view;
        });
        self.done = e + 1;
        self.pending.pop_front();
        self.publish_scenes(out);
    }
}

impl StateMachine for GraspPhysics {
    fn process(&self) -> ProcessId {
        ProcessId::Physics
    }

    fn subscriptions(&self) -> &'static [Topic] {
        &[Topic::RunControl, Topic::Action]
    }

    fn handle<O: Outbox>(&mut self, input: Input<'_>, out: &mut O) {
        match input {
            Input::RunControl(c) if c.command == Command::Start as u32 && self.total == 0 && c.value > 0 => {
                self.total = c.value;
                self.publish_scenes(out);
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

    /// Scenes and outcomes as sent: (episode, s̃ and cloud) and (episode, o, lifted).
    #[derive(Debug, PartialEq)]
    struct Sent {
        scenes: Vec<(u64, Vec<f64>, Vec<[f32; 3]>)>,
        outcomes: Vec<(u64, Vec<f64>, u32)>,
    }

    fn scenes_of(out: &SentLog) -> Vec<(u64, Vec<f64>, Vec<[f32; 3]>)> {
        out.of::<Scene>()
            .map(|s| (s.header.episode, s.global_context[..s.global_context_len as usize].to_vec(), s.cloud[..s.n_points as usize].to_vec()))
            .collect()
    }

    fn sent(out: &SentLog) -> Sent {
        Sent {
            scenes: scenes_of(out),
            outcomes: out.of::<Outcome>().map(|o| (o.header.episode, o.outcome[..o.outcome_len as usize].to_vec(), o.lifted)).collect(),
        }
    }

    /// The scenes and outcomes of `total` episodes with F in flight, actions sent as soon as
    /// their scene is out (the demonstrations ignore the action's ω).
    fn run_with_in_flight(f: u32, total: u64) -> Sent {
        let mut c = Config::default();
        c.run.task = prefhrl_config::Task::Grasp;
        c.run.episodes_in_flight = f;
        let mut m = GraspPhysics::new(&c, 1).unwrap();
        let mut out = SentLog::default();
        let mut start = RunControl::boxed_zeroed();
        start.command = Command::Start as u32;
        start.value = total;
        m.handle(Input::RunControl(&start), &mut out);
        for e in 0..total {
            let out_ahead = scenes_of(&out).iter().filter(|s| s.0 >= e).count() as u64;
            assert_eq!(out_ahead, u64::from(f).min(total - e), "F = {f}: scenes out before the action of {e}");
            let mut a = Action::boxed_zeroed();
            a.header.episode = e;
            a.omega_len = 10;
            m.handle(Input::Action(&a), &mut out);
        }
        assert!(m.finished());
        sent(&out)
    }

    #[test]
    fn the_pinch_demonstrations_are_made_on_the_configured_pinch_objects() {
        let mut c = Config::default();
        c.run.task = prefhrl_config::Task::Grasp;
        let pinch_objects = |c: &Config| -> Vec<u32> {
            GraspSettings::from_config(c).demonstrations().iter().filter(|d| d.grasp_type == GraspType::Pinch).map(|d| d.object_id).collect()
        };
        assert_eq!(pinch_objects(&c), [0, 0, 0, 0, 0, 0, 1, 1, 1, 1, 1, 1], "default: the small box and the small cylinder");
        c.grasp.pinch_demo_objects = vec![0, 2];
        assert_eq!(pinch_objects(&c), [0, 0, 0, 0, 0, 0, 2, 2, 2, 2, 2, 2]);
        assert!(GraspPhysics::new(&c, 1).is_ok());
        // The other types' demonstrations do not change.
        let others = |c: &Config| -> Vec<Demonstration> { GraspSettings::from_config(c).demonstrations().into_iter().filter(|d| d.grasp_type != GraspType::Pinch).collect() };
        assert_eq!(others(&c), others(&Config::default()));
        c.grasp.pinch_demo_objects = vec![0, 4];
        assert!(GraspPhysics::new(&c, 1).is_err(), "the large cylinder is no pinch object");
    }

    /// `grasp.pinch_demo_parts_at_plan`: the deeper pinch demonstrations report their contacts
    /// `pinch_demo_depth` higher (object-frame z), and the grasp location s computed from them;
    /// the executed demonstration, its outcome and the other types' demonstrations are unchanged.
    #[test]
    fn the_pinch_demonstrations_report_the_planner_s_contacts_when_asked() {
        let d = 0.004;
        let run = |at_plan: bool| -> Vec<(u32, Vec<[f32; 3]>, Vec<f64>, Vec<f64>, u32)> {
            let mut c = Config::default();
            c.run.task = prefhrl_config::Task::Grasp;
            (c.grasp.pinch_demo_depth, c.grasp.pinch_demo_parts_at_plan) = (d, at_plan);
            let mut m = GraspPhysics::new(&c, 1).unwrap();
            let mut out = SentLog::default();
            let mut start = RunControl::boxed_zeroed();
            start.command = Command::Start as u32;
            start.value = 3;
            m.handle(Input::RunControl(&start), &mut out);
            for e in 0..3 {
                let mut a = Action::boxed_zeroed();
                a.header.episode = e;
                a.omega_len = 10;
                m.handle(Input::Action(&a), &mut out);
            }
            out.of::<Outcome>()
                .map(|o| (o.option, o.contacts[..o.n_contacts as usize].to_vec(), o.context[..12].to_vec(), o.outcome[..3].to_vec(), o.lifted))
                .collect()
        };
        let (off, on) = (run(false), run(true));
        assert_eq!(off.len(), 3);
        for (a, b) in off.iter().zip(&on) {
            assert_eq!((a.0, &a.3, a.4), (b.0, &b.3, b.4), "the same executed demonstration and outcome");
            if a.0 == GraspType::Pinch.index() as u32 {
                assert!(!a.1.is_empty() && a.1.len() == b.1.len());
                for (p, q) in a.1.iter().zip(&b.1) {
                    assert_eq!([p[0], p[1], p[2] + d as f32], *q, "a pinch contact raised by d");
                }
                assert_ne!(a.2, b.2, "s from the raised contacts");
            } else {
                assert_eq!((&a.1, &a.2), (&b.1, &b.2), "other types unchanged");
            }
        }
    }

    #[test]
    fn scenes_of_the_next_f_episodes_are_out_ahead_and_the_same_for_every_f() {
        let one = run_with_in_flight(1, 4);
        let three = run_with_in_flight(3, 4);
        assert_eq!(one.scenes.len(), 4);
        assert_eq!(one.scenes, three.scenes, "the same scenes, byte for byte");
        assert_eq!(one.outcomes, three.outcomes);
        assert!(one.outcomes.iter().all(|o| o.2 == 1), "the demonstrations lift");
    }
}
