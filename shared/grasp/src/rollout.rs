//! One grasp rollout: ω → outcome o, contact counts, success and true reward.
//!
//! The script ([`rollout()`]), all positions converted from the object frame to the world with
//! the object's nominal pose s̃:
//! 1. build the world with the hand at the start pose: p_pre raised by
//!    [`GraspParams::start_clearance`] (world z), orientation q_grasp, fingers in the open
//!    preshape of the grasp type; let the object settle ([`GraspParams::settle_time`]) and
//!    record its pose (the "before" pose);
//! 2. move the palm to p_pre ([`GraspParams::pre_time`]), then to p_grasp
//!    ([`GraspParams::approach_time`]);
//! 3. close the fingers (the grasp type's closing motion, [`GraspParams::close_time`]), rest
//!    ([`GraspParams::close_settle_time`]) and count γ_grasp;
//! 4. lift the palm by [`GraspParams::lift_height`] along world z ([`GraspParams::lift_time`]),
//!    hold ([`GraspParams::hold_time`]), count γ_lift and record the object's "after" pose.
//!
//! Outcome ([`OutcomeKind`], `grasp.outcome` of the run configuration):
//! * [`OutcomeKind::Tasks`] (docs/TASKS.md, the default): o = (Δp_xy, Δp_z, Δq), the horizontal
//!   distance (m) and the vertical displacement (m, signed) of the object's centre between
//!   "before" and "after", and the angle of the relative rotation q_after·q_before⁻¹,
//!   Δq = 2·atan2(|v|, |w|) ∈ [0, π] (rad).
//! * [`OutcomeKind::Hand`]: o = (slip, tilt, Δq), what a person watching the lift sees of the
//!   object *in the hand*: with T_c = P_c⁻¹·O_c the object's pose in the palm frame when the
//!   fingers have closed (step 3, P the palm's and O the object's pose in the world) and T_a
//!   the same after the hold, slip = ‖t(T_a) − t(T_c)‖ (m: how far the object's centre moved
//!   relative to the palm during the lift and the hold) and tilt = ∠(R(T_a)·R(T_c)⁻¹) ∈ [0, π]
//!   (rad: how far it turned in the hand); Δq as above (the true reward's term). The outcome's
//!   slip is capped at the lift height h (0.2 m): the object fully out of the hand, whether it
//!   stayed on the table or was knocked off it and fell (an uncapped slip, and the TASKS
//!   outcome's Δp_z, are then tens of metres, and a preference GP whose length-scales follow
//!   the outcomes' span could no longer resolve the millimetres that tell a firm hold from a
//!   loose one). A rigid hold gives slip = tilt = 0; an object left on the table gives slip =
//!   h; one that slid 3 cm down the fingers gives 0.03. (slip, tilt) uncapped are computed in
//!   every rollout ([`GraspRollout::hand_motion`]); the true reward does not depend on the
//!   choice.
//!
//! γ counts hand–object contact points ([`crate::GraspSim::hand_contacts`]); δ_lift = 1 iff
//! γ_lift > 5; the true reward is Eq. 19, see [`true_reward`].

use std::time::Instant;

use nalgebra::{Isometry3, Quaternion, UnitQuaternion};

use crate::demo::omega_object_to_world;
use crate::error::GraspError;
use crate::hand::GraspType;
use crate::objects::{object, ObjectPose};
use crate::params::GraspParams;
use crate::world::{GraspSim, PalmPose};

/// Largest number of contact points reported with a successful grasp.
pub const MAX_REPORTED_CONTACTS: usize = 64;

/// Which outcome o = φ(τ) a rollout reports (module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum OutcomeKind {
    /// docs/TASKS.md: (Δp_xy m, Δp_z m, Δq rad) of the object relative to the table.
    #[default]
    Tasks,
    /// (slip m, tilt rad) of the object relative to the palm during the lift and the hold, and
    /// Δq rad relative to the table.
    Hand,
}

/// The result of one rollout.
#[derive(Debug, Clone, PartialEq)]
pub struct GraspRollout {
    /// o: (Δp_xy m, Δp_z m, Δq rad) with [`OutcomeKind::Tasks`], (slip m, tilt rad, Δq rad)
    /// with [`OutcomeKind::Hand`].
    pub outcome: [f64; 3],
    /// (Δp_xy m, Δp_z m, Δq rad) of the object relative to the table, whatever the outcome kind.
    pub table_motion: [f64; 3],
    /// (slip m, tilt rad) of the object relative to the palm from the closed fingers to the
    /// end of the hold ([`hand_motion`]), whatever the outcome kind.
    pub hand_motion: [f64; 2],
    /// Hand–object contact points when the fingers have closed.
    pub gamma_grasp: u32,
    /// Hand–object contact points after the hold.
    pub gamma_lift: u32,
    /// δ_lift: γ_lift > 5. Success.
    pub lifted: bool,
    /// R = c1·δ_lift − c2·Δq + ½·log(γ_grasp·γ_lift), log(0) := 0.
    pub true_reward: f64,
    /// Contact points after the hold in the object frame, m (successful grasps only, ≤ 64,
    /// evenly subsampled when there are more).
    pub contacts_object_frame: Vec<[f32; 3]>,
    /// Object centre (m) and orientation (w, x, y, z) before the grasp, world frame.
    pub object_before: ([f64; 3], [f64; 4]),
    /// Object centre and orientation after the hold, world frame.
    pub object_after: ([f64; 3], [f64; 4]),
    /// ω as executed (quaternion normalised), object frame.
    pub executed_omega: [f64; 10],
    /// Finger joint angles (θ₁, θ₂) of thumb, index, middle when closed, rad.
    pub closed_angles: [[f64; 2]; 3],
    /// Simulated time, s.
    pub sim_time: f64,
    /// Physics steps taken.
    pub steps: u64,
    /// Wall time of the rollout, s (not deterministic; everything else is).
    pub wall_time: f64,
}

/// Eq. 19: R = c1·δ_lift − c2·Δq + ½·log(γ_grasp·γ_lift), with log(0) := 0.
pub fn true_reward(c1: f64, c2: f64, lifted: bool, delta_q: f64, gamma_grasp: u32, gamma_lift: u32) -> f64 {
    let product = gamma_grasp as f64 * gamma_lift as f64;
    let log_term = if product > 0.0 { 0.5 * product.ln() } else { 0.0 };
    c1 * if lifted { 1.0 } else { 0.0 } - c2 * delta_q + log_term
}

/// Checks ω (finite) and returns it with a unit quaternion.
pub fn normalise_omega(omega: &[f64; 10]) -> Result<[f64; 10], GraspError> {
    for (index, &value) in omega.iter().enumerate() {
        if !value.is_finite() {
            return Err(GraspError::NonFiniteOmega { index, value });
        }
    }
    let norm = omega[6..].iter().map(|v| v * v).sum::<f64>().sqrt();
    if !(norm > 1e-9) {
        return Err(GraspError::DegenerateQuaternion { norm });
    }
    let mut out = *omega;
    for v in &mut out[6..] {
        *v /= norm;
    }
    Ok(out)
}

/// The angle (rad, [0, π]) of the rotation taking orientation `a` to `b` (quaternions w, x, y, z).
pub fn rotation_angle(a: [f64; 4], b: [f64; 4]) -> f64 {
    let qa = UnitQuaternion::from_quaternion(Quaternion::new(a[0], a[1], a[2], a[3]));
    let qb = UnitQuaternion::from_quaternion(Quaternion::new(b[0], b[1], b[2], b[3]));
    let rel = qb * qa.inverse();
    let q = rel.quaternion();
    2.0 * q.imag().norm().atan2(q.w.abs())
}

/// Outcome features between two object poses: (Δp_xy, Δp_z, Δq).
pub fn outcome_between(before: &([f64; 3], [f64; 4]), after: &([f64; 3], [f64; 4])) -> [f64; 3] {
    let dx = after.0[0] - before.0[0];
    let dy = after.0[1] - before.0[1];
    [dx.hypot(dy), after.0[2] - before.0[2], rotation_angle(before.1, after.1)]
}

/// The object's motion relative to the palm between two instants c and a (module docs):
/// with T = P⁻¹·O the object's pose in the palm frame, slip = ‖t(T_a) − t(T_c)‖ (m) and
/// tilt = the angle of R(T_a)·R(T_c)⁻¹ (rad, [0, π]). Zero when the object moved rigidly with
/// the palm; the palm's own travel when the object stayed where it was and the palm only
/// translated.
pub fn hand_motion(palm_c: &Isometry3<f64>, object_c: &Isometry3<f64>, palm_a: &Isometry3<f64>, object_a: &Isometry3<f64>) -> [f64; 2] {
    let tc = palm_c.inverse() * object_c;
    let ta = palm_a.inverse() * object_a;
    let slip = (ta.translation.vector - tc.translation.vector).norm();
    let rel = ta.rotation * tc.rotation.inverse();
    let q = rel.quaternion();
    [slip, 2.0 * q.imag().norm().atan2(q.w.abs())]
}

/// Executes ω with grasp type `grasp_type` on object `object_id` resting at `pose`.
pub fn rollout(
    params: &GraspParams,
    object_id: u32,
    pose: &ObjectPose,
    grasp_type: GraspType,
    omega: &[f64; 10],
) -> Result<GraspRollout, GraspError> {
    let started = Instant::now();
    let omega = normalise_omega(omega)?;
    pose.validate()?;
    let spec = object(object_id)?;
    let world = omega_object_to_world(spec, pose, &omega);
    let q = [world[6], world[7], world[8], world[9]];
    let pre = PalmPose { position: [world[0], world[1], world[2]], orientation: q };
    let grasp = PalmPose { position: [world[3], world[4], world[5]], orientation: q };
    let start = PalmPose {
        position: [world[0], world[1], world[2] + params.start_clearance],
        orientation: q,
    };
    let mut sim = GraspSim::new(params, object_id, pose, grasp_type, &start)?;
    sim.wait(params.settle_time)?;
    let before = sim.object_pose();
    sim.move_palm(&pre, params.pre_time)?;
    sim.move_palm(&grasp, params.approach_time)?;
    sim.close_fingers(params.close_time)?;
    sim.wait(params.close_settle_time)?;
    let closed_angles = sim.finger_angles();
    let gamma_grasp = sim.hand_contacts().len() as u32;
    let (palm_closed, object_closed) = (sim.palm_pose().isometry(), sim.object_isometry());
    sim.translate_palm([0.0, 0.0, params.lift_height], params.lift_time)?;
    sim.wait(params.hold_time)?;
    let lift_contacts = sim.hand_contacts();
    let gamma_lift = lift_contacts.len() as u32;
    let after = sim.object_pose();
    let table_motion = outcome_between(&before, &after);
    let hand_motion = hand_motion(&palm_closed, &object_closed, &sim.palm_pose().isometry(), &sim.object_isometry());
    let outcome = match params.outcome {
        OutcomeKind::Tasks => table_motion,
        OutcomeKind::Hand => [hand_motion[0].min(params.lift_height), hand_motion[1], table_motion[2]],
    };
    let lifted = gamma_lift > params.lift_contact_threshold;
    let true_reward = true_reward(params.c1, params.c2, lifted, table_motion[2], gamma_grasp, gamma_lift);
    let contacts_object_frame = if lifted {
        let n = lift_contacts.len();
        let take = n.min(MAX_REPORTED_CONTACTS);
        (0..take)
            .map(|k| {
                let c = lift_contacts[k * n / take].object_frame;
                [c[0] as f32, c[1] as f32, c[2] as f32]
            })
            .collect()
    } else {
        Vec::new()
    };
    Ok(GraspRollout {
        outcome,
        table_motion,
        hand_motion,
        gamma_grasp,
        gamma_lift,
        lifted,
        true_reward,
        contacts_object_frame,
        object_before: before,
        object_after: after,
        executed_omega: omega,
        closed_angles,
        sim_time: sim.time(),
        steps: sim.steps(),
        wall_time: started.elapsed().as_secs_f64(),
    })
}
