//! The simulated grasping task of Pinsler et al. (ICRA 2018), Sec. IV-B, on rapier3d.
//!
//! A static table, one rigid object resting on it and a three-fingered hand (a thumb and two
//! fingers, two links each, on motorised revolute joints) attached to a kinematically moved
//! palm. The physics alone decides whether the object is held: gravity, friction and the
//! contacts the fingers make. Nothing in the success test is scripted.
//!
//! # Frames and units
//! * World: z up, the table top is the plane z = 0, metres, radians, seconds, kilograms.
//! * Object frame: origin at the object's centre as it rests on the table, z up, rotated by the
//!   object's yaw about z ([`ObjectPose`]). ω's positions and orientation are in this frame.
//! * Palm frame: origin at the centre of the palm's contact face, +z the palm normal (the
//!   approach direction, pointing away from the palm towards the object), +x from the thumb
//!   towards the two fingers, y = z × x (the index finger sits at +y, the middle finger at −y).
//!
//! # Motion parameters
//! ω = (p_pre, p_grasp, q_grasp) ∈ R¹⁰ laid out as
//! `[pre_x, pre_y, pre_z, grasp_x, grasp_y, grasp_z, q_w, q_x, q_y, q_z]`: pre-grasp and grasp
//! palm positions and the palm orientation (unit quaternion, normalised by [`rollout`]), all in
//! the object frame.
//!
//! # Modules
//! * [`objects`]: the object set ([`objects()`]), shapes, surface sampling, poses.
//! * [`hand`]: hand geometry and the fixed closing motion of every [`GraspType`].
//! * [`world`]: the rapier world ([`GraspSim`]) with a scripted-motion API.
//! * [`rollout`]: one grasp ω → outcome o (docs/TASKS.md's, or the object's slip and tilt in
//!   the hand: [`OutcomeKind`]), contact counts, true reward ([`rollout()`]).
//! * [`demo`]: the scripted demonstration planner and object ↔ world maps of ω.
//! * [`canonical`]: demonstrations in canonical form under the objects' symmetries, and their
//!   schedule over a run's first episodes.
//! * [`contacts`]: thumb and index contact centres, surface normals, the grasp location s ∈ R¹².
//! * [`camera`]: the virtual depth camera ([`depth_cloud`]).
//!
//! # Measured (release build, this machine)
//! * Demonstrations: 36/36 lift (12 per grasp type). The planner's grasp of every object at
//!   16 poses × azimuths: 15/16 small box, 16/16 small cylinder, 16/16 flat block, 16/16 large
//!   box, 16/16 large cylinder, 15/16 ball, 16/16 bottle, slim bottle and can.
//! * A grasp 15 cm beside any object: γ = 0, Δp = 0. A 10 cm push with a 3 cm gap: Δx = 0.06999 m
//!   (hand calculation 0.07), Δp_z ≈ −1e-6 m, Δq ≈ 6e-4 rad.
//! * A rollout (3.8 s simulated, 912 steps): 64–78 ms; a 64 × 64 depth image: 3.3 ms.
//!
//! # Known fragilities
//! * The large box from above often slips a few centimetres down the fingers while still held
//!   (Δp_z ≈ 0.14 m instead of 0.2 in some demonstrations); the large cylinder often spins
//!   about its own axis in a side power grasp (Δq up to ≈ 1.9 rad, still held).
//! * Pinch grasps hold with few contact points (γ_lift ≈ 6–12, threshold > 5).
//! * Rapier is deterministic for the same build on the same machine, not across builds.
//!
//! # Example
//! ```
//! use prefhrl_grasp::*;
//! let params = GraspParams::default();
//! let demos = demonstrations(GraspType::Pinch);
//! let d = &demos[0];
//! let r = rollout(&params, d.object_id, &d.pose, GraspType::Pinch, &d.omega).unwrap();
//! assert!(r.outcome[0].is_finite());
//! ```

// NaN-rejecting `!(x > 0)` checks are intended; index loops over [finger][link] read better.
#![allow(clippy::neg_cmp_op_on_partial_ord, clippy::needless_range_loop)]

pub mod camera;
pub mod canonical;
pub mod contacts;
pub mod demo;
mod error;
pub mod hand;
pub mod objects;
mod params;
pub mod rollout;
pub mod world;

pub use canonical::{demonstration_schedule, demonstration_schedule_with, demonstrations_of, demonstrations_of_with, rotate_omega_about_z, z_symmetries};
pub use contacts::{demonstration_location, finger_contact_centres, surface_normal};
pub use camera::{depth_cloud, depth_cloud_with_normals, CameraParams, CloudPoint};
pub use demo::{
    demonstrations, demonstrations_with, DemoPlan, omega_object_to_world, omega_world_to_object, plan_grasp, Demonstration,
    PlanVariant,
};
pub use error::GraspError;
pub use hand::{ClosingMotion, FingerMotion, GraspType};
pub use objects::{
    object, object_surface_points, objects, objects_of_type, sample_context, ObjectPose, ObjectShape, ObjectSpec,
};
pub use params::{GraspParams, MotorGains};
pub use rollout::{hand_motion, true_reward, rollout, GraspRollout, OutcomeKind};
pub use world::{GraspSim, PalmPose};
