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
//! * [`rollout`]: one grasp ω → outcome o, contact counts, true reward ([`rollout()`]).
//! * [`demo`]: the scripted demonstration planner and object ↔ world maps of ω.
//! * [`camera`]: the virtual depth camera ([`depth_cloud`]).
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

pub mod camera;
pub mod demo;
mod error;
pub mod hand;
pub mod objects;
mod params;
pub mod rollout;
pub mod world;

pub use camera::{depth_cloud, depth_cloud_with_normals, CameraParams, CloudPoint};
pub use demo::{
    demonstrations, omega_object_to_world, omega_world_to_object, plan_grasp, Demonstration,
    PlanVariant,
};
pub use error::GraspError;
pub use hand::{ClosingMotion, FingerMotion, GraspType};
pub use objects::{
    object, object_surface_points, objects, objects_of_type, sample_context, ObjectPose, ObjectShape, ObjectSpec,
};
pub use params::{GraspParams, MotorGains};
pub use rollout::{true_reward, rollout, GraspRollout};
pub use world::{GraspSim, PalmPose};
