//! Grasping (paper Sec. IV-B): the rapier3d world of [`prefhrl_grasp`] behind the pipeline's
//! messages.
//!
//! Per episode e the machine
//! - publishes `Scene(e)`: the global context s̃ = (object id, x, y, yaw) and the depth camera's
//!   partial point cloud of the object (world frame, ≤ [`MAX_CLOUD_POINTS`] points);
//! - executes `Action(e)`: ω (object frame, [`prefhrl_grasp`]'s layout) with the grasp type of
//!   the action's option, one [`prefhrl_grasp::rollout`]; the physics alone decides success;
//! - publishes `Outcome(e)`: o = (Δp_xy, Δp_z, Δq), `lifted` = δ_lift, and the hand–object
//!   contact points (object frame) of a successful grasp; no reward;
//! - publishes `GroundTruth(e)`: the true reward (Eq. 19) and `detail` = (γ_grasp, γ_lift,
//!   success, the object's grasp type index), for the oracle and the recorder only.
//!
//! # Demonstrations
//! Episodes `0..3·n` (n = `grasp.demonstrations_per_type`, 12 by default: 36 demonstrations)
//! are the demonstrations of the paper's protocol, **round-robin** over the grasp types: episode
//! e demonstrates type e mod 3 with that type's demonstration ⌊e/3⌋ of
//! [`prefhrl_grasp::demonstrations`] (six variants on each of the type's first two objects, at
//! fixed poses), each in the canonical form of [`demonstrations_of`] (the equivalent grasp,
//! under the object's symmetry about z, closest to the type's first demonstration). The scene shows the demonstration's object at its pose, with the type as the
//! forced option. The physics plays the scripted planner: it executes the demonstration's ω
//! whatever the action says, and reports that ω as the commanded ω of the Outcome, with the
//! demonstration's own grasp location as the context: s = [`demonstration_location`] of the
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
//! next F episodes are out at any time: Scene(e + F) goes out right after the rollout of e
//! (F = 1: Scene(e + 1), Algorithm 1), and the perception can match them while the robot
//! works. The random stream draws every scene (object, pose, camera noise) in episode order and
//! the rollouts draw nothing, so the scenes are the same whatever F and the timing.


// NaN-rejecting `!(x > 0)` checks are intended.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use std::collections::VecDeque;

use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use prefhrl_config::Config;
use prefhrl_grasp::{Demonstration, GraspParams, GraspType, ObjectPose};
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
        }
    }

    /// The simulator's parameters for these settings.
    pub fn grasp_params(&self) -> GraspParams {
        let mut p = GraspParams::default();
        p.camera.noise_std = self.camera_noise_std;
        p.camera.resolution = self.camera_resolution;
        p
    }
}

/// Rotations θ about the object's z axis that map the object onto itself (all nine objects are
/// symmetric): a square cuboid's quarter turns, any cuboid's half turn, and for cylinders and
/// the ball every rotation (sampled every 5°).
fn z_symmetries(object_id: u32) -> Vec<f64> {
    use prefhrl_grasp::ObjectShape;
    let Ok(spec) = prefhrl_grasp::object(object_id) else { return vec![0.0] };
    let n = match spec.shape {
        ObjectShape::Cuboid { half_extents: h } if (h[0] - h[1]).abs() < 1e-9 => 4,
        ObjectShape::Cuboid { .. } => 2,
        ObjectShape::Cylinder { .. } | ObjectShape::Sphere { .. } => 72,
    };
    (0..n).map(|j| std::f64::consts::TAU * j as f64 / n as f64).collect()
}

/// ω (object frame) rotated by θ about the object's z axis: positions turned, q ← q_z(θ)·q.
pub fn rotate_omega_about_z(omega: &[f64; 10], theta: f64) -> [f64; 10] {
    let r = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), theta);
    let pre = r * Vector3::new(omega[0], omega[1], omega[2]);
    let grasp = r * Vector3::new(omega[3], omega[4], omega[5]);
    let q = r.quaternion() * Quaternion::new(omega[6], omega[7], omega[8], omega[9]);
    [pre.x, pre.y, pre.z, grasp.x, grasp.y, grasp.z, q.w, q.i, q.j, q.k]
}

/// `a` wrapped into (−π, π].
fn wrap_angle(a: f64) -> f64 {
    let w = a.rem_euclid(std::f64::consts::TAU);
    if w > std::f64::consts::PI { w - std::f64::consts::TAU } else { w }
}

/// Distance between two ω: positions in cm plus the quaternion distance min(‖q−p‖, ‖q+p‖).
fn omega_distance(a: &[f64; 10], b: &[f64; 10]) -> f64 {
    let pos: f64 = (0..6).map(|i| (100.0 * (a[i] - b[i])).powi(2)).sum();
    let qm: f64 = (6..10).map(|i| (a[i] - b[i]).powi(2)).sum();
    let qp: f64 = (6..10).map(|i| (a[i] + b[i]).powi(2)).sum();
    pos + qm.min(qp)
}

/// The first `per_type` demonstrations of a grasp type in a **canonical form**: each ω is
/// replaced by the equivalent grasp, under a rotation about the object's z axis that maps the
/// object onto itself ([`z_symmetries`]), closest to the type's first demonstration, and its
/// quaternion's sign is chosen to agree with the first's. The planner's demonstrations approach
/// each object from several azimuths; averaging or regressing ω over them would give a grasp
/// that fits none (a mean palm position inside a cylinder, a half-way yaw). Equivalent grasps of
/// a symmetric object lift alike, and the physics executes the canonical ω. The demonstration's
/// pose is turned by −θ so that the grasp keeps its place in the world frame (and its contacts
/// stay on the side of the object the camera sees).
pub fn demonstrations_of(grasp_type: GraspType, per_type: usize) -> Vec<Demonstration> {
    let mut ds: Vec<Demonstration> = prefhrl_grasp::demonstrations(grasp_type).into_iter().take(per_type).collect();
    let Some(first) = ds.first().map(|d| d.omega) else { return ds };
    for d in &mut ds {
        let mut best = d.omega;
        let mut best_theta = 0.0;
        for theta in z_symmetries(d.object_id) {
            let w = rotate_omega_about_z(&d.omega, theta);
            if omega_distance(&w, &first) < omega_distance(&best, &first) {
                best = w;
                best_theta = theta;
            }
        }
        // The object is turned back by θ on the table, so the grasp stays where it was in the
        // world (facing the camera as the planner chose it) and the object, symmetric under θ,
        // looks the same: the contact part cut from the demonstration's cloud is then a part
        // the camera saw.
        d.pose.yaw = wrap_angle(d.pose.yaw - best_theta);
        let dot: f64 = (6..10).map(|i| best[i] * first[i]).sum();
        if dot < 0.0 {
            for v in &mut best[6..10] {
                *v = -*v;
            }
        }
        d.omega = best;
    }
    ds
}

/// The demonstrations of a run in episode order (round-robin over the grasp types, module
/// docs), with [`demonstrations_of`]'s quaternion signs.
pub fn demonstration_schedule(per_type: usize) -> Vec<Demonstration> {
    let per: Vec<Vec<Demonstration>> = GraspType::ALL.iter().map(|&t| demonstrations_of(t, per_type)).collect();
    let n = per.iter().map(Vec::len).min().unwrap_or(0).min(per_type);
    let mut out = Vec::with_capacity(3 * n);
    for i in 0..n {
        for list in &per {
            out.push(list[i]);
        }
    }
    out
}

/// Contact points (object frame) within this distance of the palm's face plane, in the palm
/// frame's z, are palm contacts and belong to neither finger (m).
const PALM_FACE_MARGIN: f64 = 0.006;

/// The centres (object frame, m) of the thumb's and the index finger's contacts of a grasp
/// executed with `omega` (object frame).
///
/// The contacts are expressed in the palm frame of ω's grasp pose (+x from the thumb towards
/// the fingers, the index finger at +y, +z the palm normal, [`prefhrl_grasp`]'s crate docs);
/// contacts on the palm's face (palm z < 6 mm) are set aside unless nothing else touched. The
/// rest split at the middle of their x range: the −x side is the thumb's, the +x side the two
/// fingers', of which those at or above the side's mean y are the index finger's. Each centre is
/// the group's medoid (the contact nearest its mean, so it lies on the surface). `None` if
/// there are no contacts or one side is empty.
pub fn finger_contact_centres(contacts: &[[f32; 3]], omega: &[f64; 10]) -> Option<([f64; 3], [f64; 3])> {
    if contacts.is_empty() || !omega.iter().all(|v| v.is_finite()) {
        return None;
    }
    let q = Quaternion::new(omega[6], omega[7], omega[8], omega[9]);
    if !(q.norm() > 1e-9) {
        return None;
    }
    let q = UnitQuaternion::from_quaternion(q);
    let p = Vector3::new(omega[3], omega[4], omega[5]);
    let all: Vec<(Vector3<f64>, Vector3<f64>)> = contacts
        .iter()
        .filter(|c| c.iter().all(|v| v.is_finite()))
        .map(|c| {
            let o = Vector3::new(c[0] as f64, c[1] as f64, c[2] as f64);
            (o, q.inverse_transform_vector(&(o - p)))
        })
        .collect();
    let fingers: Vec<_> = all.iter().filter(|(_, l)| l.z >= PALM_FACE_MARGIN).copied().collect();
    let pts = if fingers.len() >= 2 { fingers } else { all };
    let (lo, hi) = pts.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), (_, l)| (a.min(l.x), b.max(l.x)));
    if !(hi > lo) {
        return None;
    }
    let mid = 0.5 * (lo + hi);
    let thumb: Vec<_> = pts.iter().filter(|(_, l)| l.x < mid).collect();
    let side: Vec<_> = pts.iter().filter(|(_, l)| l.x >= mid).collect();
    if thumb.is_empty() || side.is_empty() {
        return None;
    }
    let mean_y = side.iter().map(|(_, l)| l.y).sum::<f64>() / side.len() as f64;
    let index: Vec<_> = side.iter().filter(|(_, l)| l.y >= mean_y).copied().collect();
    let index = if index.is_empty() { side } else { index };
    // The medoid: the contact nearest the group's mean (on the surface, unlike the mean of
    // contacts spread around a curved mantle).
    let centre = |xs: &[&(Vector3<f64>, Vector3<f64>)]| {
        let mean = xs.iter().fold(Vector3::zeros(), |a, (o, _)| a + o) / xs.len() as f64;
        let mut best = xs[0].0;
        for (o, _) in xs {
            if (o - mean).norm_squared() < (best - mean).norm_squared() {
                best = *o;
            }
        }
        [best.x, best.y, best.z]
    };
    Some((centre(&thumb), centre(&index)))
}

/// Outward unit surface normal of object `object_id` at `p` (object frame): the normalised
/// central-difference gradient of its signed distance (2 mm steps).
pub fn surface_normal(object_id: u32, p: [f64; 3]) -> Option<[f64; 3]> {
    let spec = prefhrl_grasp::object(object_id).ok()?;
    let h = 0.002;
    let mut g = [0.0; 3];
    for (d, gd) in g.iter_mut().enumerate() {
        let (mut a, mut b) = (p, p);
        a[d] += h;
        b[d] -= h;
        *gd = (spec.signed_distance(a) - spec.signed_distance(b)) / (2.0 * h);
    }
    let n = (g[0] * g[0] + g[1] * g[1] + g[2] * g[2]).sqrt();
    (n > 1e-9 && n.is_finite()).then(|| [g[0] / n, g[1] / n, g[2] / n])
}

/// The grasp location vector s ∈ R¹² of a grasp that made `contacts` (object frame) with
/// `omega`: thumb centre, thumb normal, index centre, index normal (module docs).
pub fn demonstration_location(object_id: u32, contacts: &[[f32; 3]], omega: &[f64; 10]) -> Option<[f64; 12]> {
    let (t, i) = finger_contact_centres(contacts, omega)?;
    let (tn, inn) = (surface_normal(object_id, t)?, surface_normal(object_id, i)?);
    let mut s = [0.0; 12];
    s[0..3].copy_from_slice(&t);
    s[3..6].copy_from_slice(&tn);
    s[6..9].copy_from_slice(&i);
    s[9..12].copy_from_slice(&inn);
    Some(s)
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
    window: u64,
    /// The episodes whose scene is out and whose action is awaited, oldest first (at most F).
    pending: VecDeque<Current>,
    /// The next episode whose scene is to be published.
    next_scene: u64,
    rng: ChaCha8Rng,
    done: u64,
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
        let demos = demonstration_schedule(settings.demonstrations_per_type);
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
            window: u64::from(config.run.episodes_in_flight.max(1)),
            pending: VecDeque::new(),
            next_scene: 0,
            rng: ChaCha8Rng::seed_from_u64(stream_seed(config.run.seed, ProcessId::Physics)),
            done: 0,
        })
    }

    /// Publishes scenes until F are awaiting their action (or the run's scenes are all out).
    fn publish_scenes<O: Outbox>(&mut self, out: &mut O) {
        while self.next_scene < self.total && (self.pending.len() as u64) < self.window {
            let e = self.next_scene;
            self.publish_scene(e, out);
            self.next_scene += 1;
        }
    }

    fn publish_scene<O: Outbox>(&mut self, e: u64, out: &mut O) {
        let demo = self.demos.get(e as usize).copied();
        let (object_id, pose, forced) = match demo {
            Some(d) => (d.object_id, d.pose, d.grasp_type.index() as u32),
            None => {
                let s = &self.settings;
                let id = s.objects[self.rng.random_range(0..s.objects.len())];
                let [xl, xh] = s.position_range;
                let [yl, yh] = s.yaw_range;
                let x = if xh > xl { self.rng.random_range(xl..xh) } else { xl };
                let y = if xh > xl { self.rng.random_range(xl..xh) } else { xl };
                let yaw = if yh > yl { self.rng.random_range(yl..yh) } else { yl };
                (id, ObjectPose::new(x, y, yaw), u32::MAX)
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
            m.forced_option = forced;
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
        let (outcome, lifted, gamma, reward, executed, contacts) =
            match prefhrl_grasp::rollout(&self.params, cur.object_id, &cur.pose, grasp_type, &omega) {
                Ok(r) => (r.outcome, r.lifted, (r.gamma_grasp, r.gamma_lift), r.true_reward, r.executed_omega, r.contacts_object_frame),
                Err(err) => {
                    tracing::warn!(episode = e, %err, "rollout rejected; counted as a grasp that never touched the object");
                    ([0.0; 3], false, (0, 0), 0.0, omega, Vec::new())
                }
            };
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
            m.context_len = 12;
            m.context = context;
            m.omega_len = 10;
            m.omega[..10].copy_from_slice(&omega);
            m.outcome_len = 3;
            m.outcome[..3].copy_from_slice(&outcome);
            m.lifted = lifted as u32;
            m.n_contacts = n as u32;
            m.contacts[..n].copy_from_slice(&contacts[..n]);
        });
        out.publish::<GroundTruth>(e, |m| {
            m.option = option;
            m.omega_len = 10;
            m.true_reward = reward;
            m.executed_omega[..10].copy_from_slice(&executed);
            m.detail = [gamma.0 as f64, gamma.1 as f64, lifted as u32 as f64, object_type];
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
    #[derive(Default)]
    struct Sent {
        scenes: Vec<(u64, Vec<f64>, Vec<[f32; 3]>)>,
        outcomes: Vec<(u64, Vec<f64>, u32)>,
    }

    impl Outbox for Sent {
        fn publish<T: Message>(&mut self, episode: u64, fill: impl FnOnce(&mut T)) {
            let mut m = T::boxed_zeroed();
            fill(&mut m);
            let any = m as Box<dyn std::any::Any>;
            if let Some(s) = any.downcast_ref::<Scene>() {
                let gc = s.global_context[..s.global_context_len as usize].to_vec();
                self.scenes.push((episode, gc, s.cloud[..s.n_points as usize].to_vec()));
            } else if let Some(o) = any.downcast_ref::<Outcome>() {
                self.outcomes.push((episode, o.outcome[..o.outcome_len as usize].to_vec(), o.lifted));
            }
        }
    }

    /// The scenes and outcomes of `total` episodes with F in flight, actions sent as soon as
    /// their scene is out (the demonstrations ignore the action's ω).
    fn run_with_in_flight(f: u32, total: u64) -> Sent {
        let mut c = Config::default();
        c.run.task = prefhrl_config::Task::Grasp;
        c.run.episodes_in_flight = f;
        let mut m = GraspPhysics::new(&c, 1).unwrap();
        let mut out = Sent::default();
        let mut start = RunControl::boxed_zeroed();
        start.command = Command::Start as u32;
        start.value = total;
        m.handle(Input::RunControl(&start), &mut out);
        for e in 0..total {
            let out_ahead = out.scenes.iter().filter(|s| s.0 >= e).count() as u64;
            assert_eq!(out_ahead, u64::from(f).min(total - e), "F = {f}: scenes out before the action of {e}");
            let mut a = Action::boxed_zeroed();
            a.header.episode = e;
            a.omega_len = 10;
            m.handle(Input::Action(&a), &mut out);
        }
        assert!(m.finished());
        out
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

    #[test]
    fn the_schedule_is_round_robin_over_types() {
        let d = demonstration_schedule(12);
        assert_eq!(d.len(), 36);
        for (e, demo) in d.iter().enumerate() {
            assert_eq!(demo.grasp_type.index(), e % 3);
        }
        assert_eq!(demonstration_schedule(2).len(), 6);
    }

    #[test]
    fn canonical_demonstrations_all_lift() {
        let params = GraspSettings::default().grasp_params();
        for t in GraspType::ALL {
            for d in demonstrations_of(t, 12) {
                let r = prefhrl_grasp::rollout(&params, d.object_id, &d.pose, t, &d.omega).unwrap();
                assert!(r.lifted, "{t:?} on object {}: canonical demonstration does not lift", d.object_id);
            }
        }
    }

    #[test]
    fn canonical_demonstrations_keep_the_grasp_in_the_world_frame() {
        // World position of an object-frame point: R_z(yaw)·p + (x, y).
        let world = |pose: &ObjectPose, p: [f64; 3]| {
            let (s, c) = pose.yaw.sin_cos();
            [c * p[0] - s * p[1] + pose.x, s * p[0] + c * p[1] + pose.y, p[2]]
        };
        for t in GraspType::ALL {
            let originals = prefhrl_grasp::demonstrations(t);
            for (d, o) in demonstrations_of(t, 12).iter().zip(&originals) {
                assert!(d.pose.yaw > -std::f64::consts::PI - 1e-12 && d.pose.yaw <= std::f64::consts::PI + 1e-12);
                for i in [0, 3] {
                    let a = world(&d.pose, [d.omega[i], d.omega[i + 1], d.omega[i + 2]]);
                    let b = world(&o.pose, [o.omega[i], o.omega[i + 1], o.omega[i + 2]]);
                    let err = (0..3).map(|j| (a[j] - b[j]).powi(2)).sum::<f64>().sqrt();
                    assert!(err < 1e-9, "{t:?} on object {}: palm moved {err} m in the world", d.object_id);
                }
            }
        }
    }

    #[test]
    fn demonstration_contacts_split_into_thumb_and_index() {
        let params = GraspSettings::default().grasp_params();
        for t in GraspType::ALL {
            let d = prefhrl_grasp::demonstrations(t)[0];
            let r = prefhrl_grasp::rollout(&params, d.object_id, &d.pose, t, &d.omega).unwrap();
            assert!(r.lifted, "{t:?} demonstration lifts");
            let s = demonstration_location(d.object_id, &r.contacts_object_frame, &d.omega).expect("location");
            // Thumb and index are on (near) the surface, apart, with unit normals.
            let spec = prefhrl_grasp::object(d.object_id).unwrap();
            for c in [[s[0], s[1], s[2]], [s[6], s[7], s[8]]] {
                assert!(spec.signed_distance(c).abs() < 0.01, "{t:?}: contact centre {c:?} off the surface");
            }
            let gap = ((s[0] - s[6]).powi(2) + (s[1] - s[7]).powi(2) + (s[2] - s[8]).powi(2)).sqrt();
            assert!(gap > 0.005, "{t:?}: thumb and index {gap} m apart");
            for n in [&s[3..6], &s[9..12]] {
                assert!((n.iter().map(|v| v * v).sum::<f64>().sqrt() - 1.0).abs() < 1e-9);
            }
        }
    }
}
