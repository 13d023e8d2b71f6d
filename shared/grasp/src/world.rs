//! The rapier3d world of one grasp: table, object, hand, and a scripted-motion API.
//!
//! [`GraspSim`] owns a [`rapier3d::prelude::PhysicsWorld`] stepped at a fixed `dt` (1/240 s by
//! default) with gravity along −z:
//! * the table: a fixed 1 × 1 m box whose top face is z = 0;
//! * the object: a dynamic body resting on the table at its [`ObjectPose`];
//! * the hand: a kinematic (position-based) palm and six dynamic finger links hanging on
//!   revolute impulse joints with force-based, torque-limited position motors.
//!
//! Hand parts never collide with each other (collision groups); they collide with the object and
//! the table. Bodies never sleep. Contact clustering is off, so every contact point of a
//! manifold carries its own solver impulse and contact counts are taken from the manifolds.
//!
//! The palm only moves when told to: [`GraspSim::move_palm`] interpolates position (smoothstep)
//! and orientation (slerp, same smoothstep) over a duration, [`GraspSim::close_fingers`] ramps
//! the joint targets of the grasp type's closing motion, [`GraspSim::wait`] steps with nothing
//! commanded. [`crate::rollout()`] is a script of these calls; tests script pushes with them.

use nalgebra::{Isometry3, Point3, Quaternion, Translation3, UnitQuaternion, Vector3};
use rapier3d::prelude::*;

use crate::error::GraspError;
use crate::hand::{
    finger_axis, finger_link_poses, ClosingMotion, GraspType, DISTAL_LENGTH, JOINT_LIMITS,
    LINK_DENSITY, LINK_THICKNESS, LINK_WIDTH, PADS_PER_LINK, PALM_HALF_EXTENTS, PROXIMAL_LENGTH,
};
use crate::objects::{object, ObjectPose, ObjectSpec};
use crate::params::GraspParams;

const GROUP_TABLE: Group = Group::GROUP_1;
const GROUP_OBJECT: Group = Group::GROUP_2;
const GROUP_HAND: Group = Group::GROUP_3;

/// Half extents of the table box, m; its top face is z = 0.
pub const TABLE_HALF_EXTENTS: [f64; 3] = [0.5, 0.5, 0.025];

/// A palm pose in the world: position of the palm-face centre (m) and orientation as a unit
/// quaternion `[w, x, y, z]` of the palm frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PalmPose {
    /// Palm-face centre, m.
    pub position: [f64; 3],
    /// Unit quaternion (w, x, y, z).
    pub orientation: [f64; 4],
}

impl PalmPose {
    /// As an isometry (palm frame → world).
    pub fn isometry(&self) -> Isometry3<f64> {
        let q = self.orientation;
        Isometry3::from_parts(
            Translation3::new(self.position[0], self.position[1], self.position[2]),
            UnitQuaternion::from_quaternion(Quaternion::new(q[0], q[1], q[2], q[3])),
        )
    }

    /// From an isometry.
    pub fn from_isometry(iso: &Isometry3<f64>) -> Self {
        let q = iso.rotation.quaternion();
        Self {
            position: [iso.translation.x, iso.translation.y, iso.translation.z],
            orientation: [q.w, q.i, q.j, q.k],
        }
    }
}

pub(crate) fn to_pose(iso: &Isometry3<f64>) -> Pose {
    let t = iso.translation.vector;
    let q = iso.rotation.quaternion();
    Pose::from_parts(
        Vector::new(t.x as f32, t.y as f32, t.z as f32),
        Rotation::from_xyzw(q.i as f32, q.j as f32, q.k as f32, q.w as f32).normalize(),
    )
}

pub(crate) fn from_pose(p: &Pose) -> Isometry3<f64> {
    let t = p.translation;
    let q = p.rotation;
    Isometry3::from_parts(
        Translation3::new(t.x as f64, t.y as f64, t.z as f64),
        UnitQuaternion::from_quaternion(Quaternion::new(q.w as f64, q.x as f64, q.y as f64, q.z as f64)),
    )
}

/// One contact point between the hand and the object.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandContact {
    /// Point on the object's surface, world frame, m.
    pub world: [f64; 3],
    /// The same point in the object's (current) body frame, m.
    pub object_frame: [f64; 3],
    /// Normal impulse of the last step, N·s.
    pub impulse: f64,
    /// Signed distance of the contact (negative: penetrating), m.
    pub distance: f64,
}

/// The simulation of one grasp.
pub struct GraspSim {
    world: PhysicsWorld,
    dt: f64,
    object_spec: ObjectSpec,
    object: RigidBodyHandle,
    object_collider: ColliderHandle,
    palm: RigidBodyHandle,
    hand_colliders: Vec<ColliderHandle>,
    joints: [[ImpulseJointHandle; 2]; 3],
    motion: ClosingMotion,
    gains: crate::params::MotorGains,
    closure: f64,
    palm_pose: Isometry3<f64>,
    steps: u64,
}

impl GraspSim {
    /// Builds the world: the object at rest at `pose`, the hand at `palm` with its fingers in the
    /// open preshape of `grasp_type`.
    pub fn new(
        params: &GraspParams,
        object_id: u32,
        pose: &ObjectPose,
        grasp_type: GraspType,
        palm: &PalmPose,
    ) -> Result<Self, GraspError> {
        params.validate()?;
        pose.validate()?;
        if !palm.position.iter().chain(palm.orientation.iter()).all(|v| v.is_finite()) {
            return Err(GraspError::InvalidParams { name: "palm", reason: "non-finite palm pose".into() });
        }
        let spec = *object(object_id)?;
        let mut world = PhysicsWorld::new();
        world.gravity = Vector::new(0.0, 0.0, -params.gravity as f32);
        let ip = &mut world.integration_parameters;
        ip.dt = params.dt as f32;
        ip.num_solver_iterations = params.solver_iterations;
        ip.length_unit = 0.1;
        ip.contact_clustering = false;
        ip.contact_softness = SpringCoefficients::new(
            params.contact_frequency as f32,
            params.contact_damping_ratio as f32,
        );
        ip.static_contact_softness = SpringCoefficients::new(
            2.0 * params.contact_frequency as f32,
            params.contact_damping_ratio as f32,
        );

        // Table.
        let th = TABLE_HALF_EXTENTS;
        let table = world.insert_body(RigidBodyBuilder::fixed().translation(Vector::new(0.0, 0.0, -th[2] as f32)));
        world.insert_collider(
            ColliderBuilder::cuboid(th[0] as f32, th[1] as f32, th[2] as f32)
                .friction(params.table_friction as f32)
                .collision_groups(InteractionGroups::new(GROUP_TABLE, GROUP_OBJECT | GROUP_HAND, InteractionTestMode::And)),
            Some(table),
        );

        // Object.
        let obj_iso = spec.isometry(pose);
        let object = world.insert_body(RigidBodyBuilder::dynamic().pose(to_pose(&obj_iso)).can_sleep(false));
        let object_collider = world.insert_collider(
            ColliderBuilder::new(spec.shared_shape())
                .position(spec.collider_local_pose())
                .mass(spec.mass as f32)
                .friction(spec.friction as f32)
                .collision_groups(InteractionGroups::new(GROUP_OBJECT, GROUP_TABLE | GROUP_HAND, InteractionTestMode::And)),
            Some(object),
        );

        // Hand.
        let motion = grasp_type.closing_motion();
        let hand_groups = InteractionGroups::new(GROUP_HAND, GROUP_TABLE | GROUP_OBJECT, InteractionTestMode::And);
        let hand_friction = params.hand_friction as f32;
        let palm_iso = palm.isometry();
        let palm_body = world.insert_body(RigidBodyBuilder::kinematic_position_based().pose(to_pose(&palm_iso)));
        let ph = PALM_HALF_EXTENTS;
        let mut hand_colliders = vec![world.insert_collider(
            ColliderBuilder::cuboid(ph[0] as f32, ph[1] as f32, ph[2] as f32)
                .translation(Vector::new(0.0, 0.0, -ph[2] as f32))
                .friction(hand_friction)
                .collision_groups(hand_groups),
            Some(palm_body),
        )];
        let gains = params.motors;
        let mut joints = Vec::with_capacity(3);
        for i in 0..3 {
            let fm = motion.fingers[i];
            let link_poses = finger_link_poses(&motion, i, fm.open);
            let axis = finger_axis(i);
            let axis = Vector::new(axis.x as f32, axis.y as f32, axis.z as f32);
            let mut parent = palm_body;
            let mut handles = [ImpulseJointHandle::invalid(); 2];
            for (l, link_pose) in link_poses.iter().enumerate() {
                let len = if l == 0 { PROXIMAL_LENGTH } else { DISTAL_LENGTH };
                let body = world.insert_body(
                    RigidBodyBuilder::dynamic().pose(to_pose(&(palm_iso * link_pose))).can_sleep(false),
                );
                let pad_w = LINK_WIDTH / PADS_PER_LINK as f64;
                for p in 0..PADS_PER_LINK {
                    let y = -LINK_WIDTH / 2.0 + pad_w * (p as f64 + 0.5);
                    hand_colliders.push(world.insert_collider(
                        ColliderBuilder::cuboid(
                            (LINK_THICKNESS / 2.0) as f32,
                            (pad_w / 2.0 * 0.9) as f32,
                            (len / 2.0) as f32,
                        )
                        .translation(Vector::new(0.0, y as f32, (len / 2.0) as f32))
                        .density(LINK_DENSITY as f32)
                        .friction(hand_friction)
                        .collision_groups(hand_groups),
                        Some(body),
                    ));
                }
                let anchor1 = if l == 0 {
                    let b = motion.finger_base(i);
                    Vector::new(b.x as f32, b.y as f32, b.z as f32)
                } else {
                    Vector::new(0.0, 0.0, PROXIMAL_LENGTH as f32)
                };
                let (k, d, tmax) = if l == 0 {
                    (gains.proximal_stiffness, gains.proximal_damping, gains.proximal_max_torque)
                } else {
                    (gains.distal_stiffness, gains.distal_damping, gains.distal_max_torque)
                };
                let s = if l == 0 { fm.torque_scale } else { fm.torque_scale * fm.distal_scale };
                let joint = RevoluteJointBuilder::new(axis)
                    .local_anchor1(anchor1)
                    .local_anchor2(Vector::ZERO)
                    .contacts_enabled(false)
                    .limits([JOINT_LIMITS[l][0] as f32, JOINT_LIMITS[l][1] as f32])
                    .motor_model(MotorModel::ForceBased)
                    .motor_position(
                        fm.open[l] as f32,
                        (k * s * if l == 0 { fm.stiffness_scale } else { 1.0 }) as f32,
                        (d * s * if l == 0 { fm.stiffness_scale } else { 1.0 }) as f32,
                    )
                    .motor_max_force((tmax * s) as f32);
                handles[l] = world.insert_impulse_joint(parent, body, joint);
                parent = body;
            }
            joints.push(handles);
        }
        let joints = [joints[0], joints[1], joints[2]];
        Ok(Self {
            world,
            dt: params.dt,
            object_spec: spec,
            object,
            object_collider,
            palm: palm_body,
            hand_colliders,
            joints,
            motion,
            gains,
            closure: 0.0,
            palm_pose: palm_iso,
            steps: 0,
        })
    }

    /// Simulated time, s.
    pub fn time(&self) -> f64 {
        self.steps as f64 * self.dt
    }

    /// Number of steps taken.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// The object being grasped.
    pub fn object_spec(&self) -> &ObjectSpec {
        &self.object_spec
    }

    /// Current closing fraction s ∈ [0, 1] of the fingers' motor targets.
    pub fn closure(&self) -> f64 {
        self.closure
    }

    /// One physics step with the palm commanded to `palm` at the end of it.
    fn step_to(&mut self, palm: Isometry3<f64>) -> Result<(), GraspError> {
        self.palm_pose = palm;
        self.update_coupled_distals();
        if let Some(rb) = self.world.bodies.get_mut(self.palm) {
            rb.set_next_kinematic_position(to_pose(&palm));
        }
        self.world.step();
        self.steps += 1;
        let t = self.world.bodies[self.object].translation();
        if !(t.x.is_finite() && t.y.is_finite() && t.z.is_finite()) {
            return Err(GraspError::Diverged(format!("object position non-finite at step {}", self.steps)));
        }
        Ok(())
    }

    fn steps_for(&self, duration: f64) -> u64 {
        (duration / self.dt).round().max(0.0) as u64
    }

    /// Steps for `duration` s with the palm held where it is.
    pub fn wait(&mut self, duration: f64) -> Result<(), GraspError> {
        let palm = self.palm_pose;
        for _ in 0..self.steps_for(duration) {
            self.step_to(palm)?;
        }
        Ok(())
    }

    /// Moves the palm from its current pose to `target` in `duration` s: position along the
    /// straight line and orientation by slerp, both with the smoothstep profile
    /// s(u) = 3u² − 2u³, u = t/duration (zero velocity at both ends).
    pub fn move_palm(&mut self, target: &PalmPose, duration: f64) -> Result<(), GraspError> {
        let start = self.palm_pose;
        let goal = target.isometry();
        let n = self.steps_for(duration).max(1);
        for k in 1..=n {
            let u = k as f64 / n as f64;
            let s = u * u * (3.0 - 2.0 * u);
            let t = start.translation.vector.lerp(&goal.translation.vector, s);
            let r = start.rotation.try_slerp(&goal.rotation, s, 1e-9).unwrap_or(goal.rotation);
            self.step_to(Isometry3::from_parts(Translation3::from(t), r))?;
        }
        Ok(())
    }

    /// Moves the palm by `delta` (world frame, m) in `duration` s, orientation unchanged.
    pub fn translate_palm(&mut self, delta: [f64; 3], duration: f64) -> Result<(), GraspError> {
        let mut target = self.palm_pose;
        target.translation.vector += Vector3::new(delta[0], delta[1], delta[2]);
        self.move_palm(&PalmPose::from_isometry(&target), duration)
    }

    /// θ₂* = α − θ₁ for fingers with a coupled distal joint.
    fn update_coupled_distals(&mut self) {
        for i in 0..3 {
            let fm = self.motion.fingers[i];
            let Some(tilt) = fm.distal_tilt else { continue };
            let theta1 = self.joint_angle(self.joints[i][0]);
            let target = tilt - theta1;
            if let Some(j) = self.world.impulse_joints.get_mut(self.joints[i][1], true) {
                j.data.set_motor_position(
                    JointAxis::AngX,
                    target as f32,
                    (self.gains.distal_stiffness * fm.torque_scale * fm.distal_scale) as f32,
                    (self.gains.distal_damping * fm.torque_scale * fm.distal_scale) as f32,
                );
            }
        }
    }

    fn joint_angle(&self, handle: ImpulseJointHandle) -> f64 {
        match self.world.impulse_joints.get(handle) {
            Some(j) => {
                let r1 = self.world.bodies[j.body1()].rotation();
                let r2 = self.world.bodies[j.body2()].rotation();
                RevoluteJoint { data: j.data }.angle(r1, r2) as f64
            }
            None => 0.0,
        }
    }

    fn set_closure(&mut self, s: f64) {
        self.closure = s.clamp(0.0, 1.0);
        for i in 0..3 {
            let fm = self.motion.fingers[i];
            let targets = fm.targets(self.closure);
            let joints = if fm.distal_tilt.is_some() { 1 } else { 2 };
            for l in 0..joints {
                let (k, d, sc) = if l == 0 {
                    (
                        self.gains.proximal_stiffness,
                        self.gains.proximal_damping,
                        fm.torque_scale * fm.stiffness_scale,
                    )
                } else {
                    (self.gains.distal_stiffness, self.gains.distal_damping, fm.torque_scale * fm.distal_scale)
                };
                if let Some(j) = self.world.impulse_joints.get_mut(self.joints[i][l], true) {
                    j.data.set_motor_position(
                        JointAxis::AngX,
                        targets[l] as f32,
                        (k * sc) as f32,
                        (d * sc) as f32,
                    );
                }
            }
        }
    }

    /// Ramps the finger targets linearly from the current closing fraction to 1 (closed) in
    /// `duration` s, palm held still.
    pub fn close_fingers(&mut self, duration: f64) -> Result<(), GraspError> {
        self.close_to(1.0, duration)
    }

    /// Ramps the closing fraction linearly from its current value to `target` ∈ [0, 1] in
    /// `duration` s, palm held still.
    pub fn close_to(&mut self, target: f64, duration: f64) -> Result<(), GraspError> {
        let s0 = self.closure;
        let target = target.clamp(0.0, 1.0);
        let n = self.steps_for(duration).max(1);
        let palm = self.palm_pose;
        for k in 1..=n {
            self.set_closure(s0 + (target - s0) * k as f64 / n as f64);
            self.step_to(palm)?;
        }
        Ok(())
    }

    /// Object pose: centre (m) and orientation quaternion (w, x, y, z), world frame.
    pub fn object_pose(&self) -> ([f64; 3], [f64; 4]) {
        let iso = from_pose(self.world.bodies[self.object].position());
        let q = iso.rotation.quaternion();
        ([iso.translation.x, iso.translation.y, iso.translation.z], [q.w, q.i, q.j, q.k])
    }

    /// The object's pose as an isometry (object frame → world).
    pub fn object_isometry(&self) -> Isometry3<f64> {
        from_pose(self.world.bodies[self.object].position())
    }

    /// The palm's commanded pose.
    pub fn palm_pose(&self) -> PalmPose {
        PalmPose::from_isometry(&self.palm_pose)
    }

    /// Current joint angles (θ₁, θ₂) of thumb, index, middle, rad.
    pub fn finger_angles(&self) -> [[f64; 2]; 3] {
        let mut out = [[0.0; 2]; 3];
        for i in 0..3 {
            for l in 0..2 {
                out[i][l] = self.joint_angle(self.joints[i][l]);
            }
        }
        out
    }

    /// Hand–object contact points: every point of every contact manifold between a hand
    /// collider (palm or finger pad) and the object whose normal impulse of the last step is
    /// positive or whose distance is negative. The count of this list is γ.
    pub fn hand_contacts(&self) -> Vec<HandContact> {
        let obj_col = &self.world.colliders[self.object_collider];
        let obj_pose = from_pose(obj_col.position());
        let body_inv = self.object_isometry().inverse();
        let mut out = Vec::new();
        for pair in self.world.narrow_phase.contact_pairs_with(self.object_collider) {
            let (other, object_is_first) = if pair.collider1 == self.object_collider {
                (pair.collider2, true)
            } else {
                (pair.collider1, false)
            };
            if !self.hand_colliders.contains(&other) {
                continue;
            }
            for m in pair.manifolds() {
                for p in &m.points {
                    if !(p.data.impulse > 0.0 || p.dist < 0.0) {
                        continue;
                    }
                    let local = if object_is_first { p.local_p1 } else { p.local_p2 };
                    let w = obj_pose * Point3::new(local.x as f64, local.y as f64, local.z as f64);
                    let o = body_inv * w;
                    out.push(HandContact {
                        world: [w.x, w.y, w.z],
                        object_frame: [o.x, o.y, o.z],
                        impulse: p.data.impulse as f64,
                        distance: p.dist as f64,
                    });
                }
            }
        }
        out
    }

    /// World poses of the finger links, `[finger][link]`.
    pub fn link_poses(&self) -> [[Isometry3<f64>; 2]; 3] {
        let mut out = [[Isometry3::identity(); 2]; 3];
        for i in 0..3 {
            for l in 0..2 {
                if let Some(j) = self.world.impulse_joints.get(self.joints[i][l]) {
                    out[i][l] = from_pose(self.world.bodies[j.body2()].position());
                }
            }
        }
        out
    }

    /// Read access to the rapier world (for inspection and debugging).
    pub fn physics(&self) -> &PhysicsWorld {
        &self.world
    }
}
