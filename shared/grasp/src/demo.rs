//! The scripted demonstration planner and the maps of ω between object and world frames.
//!
//! [`plan_grasp`] knows the object's shape and returns ω (object frame) for a grasp type:
//! * **pinch**, from above: palm normal −z, thumb → index direction across the object's
//!   narrowest horizontal extent w. The fingertip pads meet the object when
//!   sin θ₁ = (b_x − t/2 − w/2)/L₁ (b_x finger base offset, t link thickness, L₁ proximal length,
//!   distal link parallel to the approach), i.e. at depth d = L₁·cos θ₁ + L₂ below the palm;
//!   the palm is placed so the pad tips end 6 mm above the table (or 5 mm below the top of a
//!   taller part), with the pinch line (palm y = +2.2 cm) through the object's centre;
//! * **power**, boxes and balls from above with the palm 2 mm over the top face; cylinders from
//!   the side, palm 2 mm from the mantle, index finger up, palm bottom 8 mm above the table;
//! * **medium wrap**, from the side with the palm 6 mm from the mantle, 5.5 cm above the table
//!   (or at mid-height of a shorter object).
//!
//! p_pre backs off 6 cm (pinch, above) or 8 cm (along the approach) from p_grasp.
//! [`demonstrations`] gives 12 per grasp type on the first two objects of the type, six each,
//! with varied approach azimuth and height, at fixed poses on the table.

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};

use crate::error::GraspError;
use crate::hand::{
    GraspType, DISTAL_LENGTH, PINCH_TILT, FINGER_BASE_X, FINGER_BASE_Y, LINK_THICKNESS, PALM_HALF_EXTENTS,
    PROXIMAL_LENGTH,
};
use crate::objects::{object, objects_of_type, ObjectPose, ObjectShape, ObjectSpec};

/// Variation of a planned grasp.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PlanVariant {
    /// Rotation of the approach about the object's z axis, rad.
    pub azimuth: f64,
    /// Offset of the grasp height (object-frame z), m.
    pub height: f64,
}

/// A demonstration: the object, its pose on the table, the grasp type and ω (object frame).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Demonstration {
    /// Object id.
    pub object_id: u32,
    /// Pose on the table.
    pub pose: ObjectPose,
    /// Grasp type demonstrated.
    pub grasp_type: GraspType,
    /// ω in the object frame.
    pub omega: [f64; 10],
}

fn quat_from_axes(x: Vector3<f64>, y: Vector3<f64>, z: Vector3<f64>) -> UnitQuaternion<f64> {
    let m = Matrix3::from_columns(&[x, y, z]);
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m))
}

fn pack(pre: Vector3<f64>, grasp: Vector3<f64>, q: UnitQuaternion<f64>) -> [f64; 10] {
    let q = q.quaternion();
    [pre.x, pre.y, pre.z, grasp.x, grasp.y, grasp.z, q.w, q.i, q.j, q.k]
}

/// Horizontal half extent of the object along the unit direction `u` (object frame), m.
fn half_width_along(spec: &ObjectSpec, u: Vector3<f64>) -> f64 {
    match spec.shape {
        ObjectShape::Cuboid { half_extents: h } => h[0] * u.x.abs() + h[1] * u.y.abs(),
        ObjectShape::Cylinder { radius, .. } | ObjectShape::Sphere { radius } => radius,
    }
}

/// Plans ω (object frame) for grasping object `object_id` with `grasp_type`.
pub fn plan_grasp(object_id: u32, grasp_type: GraspType, variant: &PlanVariant) -> Result<[f64; 10], GraspError> {
    let spec = object(object_id)?;
    let h = spec.half_extents();
    let bottom = -spec.rest_height();
    let top = h[2];
    let (ca, sa) = (variant.azimuth.cos(), variant.azimuth.sin());
    let z = Vector3::z();
    match grasp_type {
        GraspType::Pinch => {
            // Pinch across the narrower horizontal axis.
            let base: Vector3<f64> = if h[1] <= h[0] { Vector3::y() } else { Vector3::x() };
            let u = Vector3::new(base.x * ca - base.y * sa, base.x * sa + base.y * ca, 0.0);
            let w = half_width_along(spec, u);
            let s = ((FINGER_BASE_X - LINK_THICKNESS / 2.0 - w) / PROXIMAL_LENGTH).clamp(-1.0, 1.0);
            let theta_c = s.asin();
            let reach = DISTAL_LENGTH * PINCH_TILT.cos();
            let depth = PROXIMAL_LENGTH * theta_c.cos() + reach;
            // Deepest tip during the sweep (θ₁ passes 0 when θ_c > 0): keep it 3 mm off the table.
            let deepest = if theta_c > 0.0 { PROXIMAL_LENGTH + reach } else { depth };
            let tip = (bottom + 0.006)
                .max(top - DISTAL_LENGTH + 0.005)
                .max(bottom + 0.003 + deepest - depth)
                + variant.height;
            let zp = -z;
            let xp = u;
            let yp = zp.cross(&xp);
            let q = quat_from_axes(xp, yp, zp);
            let grasp = Vector3::new(0.0, 0.0, tip + depth) - yp * FINGER_BASE_Y;
            let pre = grasp + z * 0.06;
            Ok(pack(pre, grasp, q))
        }
        GraspType::Power if !matches!(spec.shape, ObjectShape::Cylinder { .. }) => {
            let u = Vector3::new(ca, sa, 0.0);
            let zp = -z;
            let yp = zp.cross(&u);
            let q = quat_from_axes(u, yp, zp);
            let grasp = Vector3::new(0.0, 0.0, top + 0.002 + variant.height);
            let pre = grasp + z * 0.08;
            Ok(pack(pre, grasp, q))
        }
        GraspType::Power | GraspType::MediumWrap => {
            let a = Vector3::new(ca, sa, 0.0);
            let r = half_width_along(spec, a);
            let (gap, height) = if grasp_type == GraspType::Power {
                (0.002, bottom + PALM_HALF_EXTENTS[1] + 0.008)
            } else {
                (0.006, (bottom + 0.055).min(0.0))
            };
            let zp = a;
            let yp = z;
            let xp = yp.cross(&zp);
            let q = quat_from_axes(xp, yp, zp);
            let grasp = -a * (r + gap) + z * (height + variant.height);
            let pre = grasp - a * 0.08;
            Ok(pack(pre, grasp, q))
        }
    }
}

/// ω from the object frame to the world for the object resting at `pose`:
/// p_w = T·p_o (T includes the rest height), q_w = q_yaw·q_o.
pub fn omega_object_to_world(spec: &ObjectSpec, pose: &ObjectPose, omega: &[f64; 10]) -> [f64; 10] {
    map_omega(&spec.isometry(pose), omega)
}

/// ω from the world to the object frame: the inverse of [`omega_object_to_world`].
pub fn omega_world_to_object(spec: &ObjectSpec, pose: &ObjectPose, omega: &[f64; 10]) -> [f64; 10] {
    map_omega(&spec.isometry(pose).inverse(), omega)
}

fn map_omega(t: &nalgebra::Isometry3<f64>, omega: &[f64; 10]) -> [f64; 10] {
    let pre = t * nalgebra::Point3::new(omega[0], omega[1], omega[2]);
    let grasp = t * nalgebra::Point3::new(omega[3], omega[4], omega[5]);
    let q = nalgebra::Quaternion::new(omega[6], omega[7], omega[8], omega[9]);
    let q = t.rotation.quaternion() * q;
    [pre.x, pre.y, pre.z, grasp.x, grasp.y, grasp.z, q.w, q.i, q.j, q.k]
}

/// Number of demonstrations per grasp type.
pub const DEMOS_PER_TYPE: usize = 12;

/// The six variants used on each demonstration object.
fn variants(spec: &ObjectSpec, grasp_type: GraspType) -> [PlanVariant; 6] {
    let symmetric = matches!(spec.shape, ObjectShape::Cylinder { .. } | ObjectShape::Sphere { .. });
    let mut out = [PlanVariant::default(); 6];
    for (k, v) in out.iter_mut().enumerate() {
        let az = if symmetric {
            k as f64 * std::f64::consts::FRAC_PI_3 + 0.05
        } else if grasp_type == GraspType::Power {
            // A square box: any quarter turn.
            (k % 4) as f64 * std::f64::consts::FRAC_PI_2 + 0.04 * (k as f64 - 2.5)
        } else {
            (k % 2) as f64 * std::f64::consts::PI + 0.04 * (k as f64 - 2.5)
        };
        *v = PlanVariant { azimuth: az, height: 0.002 * ((k % 3) as f64 - 1.0) };
    }
    out
}

/// The 12 demonstrations of a grasp type: six variants on each of the first two objects of
/// the type, at fixed poses spread over the table.
pub fn demonstrations(grasp_type: GraspType) -> Vec<Demonstration> {
    demonstrations_with(grasp_type, &DemoPlan::default())
}

/// How the scripted planner's demonstrations differ from its defaults (grasp.pinch_demo_depth,
/// grasp.pinch_demo_objects, grasp.pinch_demo_parts_at_plan of the run configuration).
/// `Default`: the planner's own.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct DemoPlan {
    /// The pinch demonstrations' palm placed this much deeper, m (every variant's height
    /// lowered by it; other grasp types unchanged). The planner's pinch puts the pad tips 5 mm
    /// below the top of a tall part.
    pub pinch_depth: f64,
    /// The objects the pinch demonstrations are made on (six variants each, in this order);
    /// empty: the type's first two (the small box and the small cylinder). The policy fitted to
    /// the default demonstrations holds the 2 cm flat block, which they never show, at the tall
    /// parts' palm height, near the pad tips' lower edge, where the hold keeps more than 5
    /// contacts in only about half the lifts (docs/RESULTS.md "Issue 13, session 13").
    pub pinch_objects: Vec<u32>,
    /// The deeper pinch demonstrations report their contacts where the planner's own pinch
    /// puts them, `pinch_depth` higher (object-frame z) than the executed ones
    /// ([`DemoPlan::report_contacts`]); false: the executed contacts.
    pub parts_at_plan: bool,
}

impl DemoPlan {
    /// The contacts a demonstration of `grasp_type` reports, from its executed ones (object
    /// frame, m): with `parts_at_plan`, a pinch's raised by `pinch_depth` in z; otherwise, and
    /// for the other types, unchanged.
    pub fn report_contacts(&self, grasp_type: GraspType, contacts: &mut [[f32; 3]]) {
        if self.parts_at_plan && self.pinch_depth > 0.0 && grasp_type == GraspType::Pinch {
            let raise = self.pinch_depth as f32;
            contacts.iter_mut().for_each(|p| p[2] += raise);
        }
    }
}

/// [`demonstrations`] under `plan` ([`DemoPlan`]).
pub fn demonstrations_with(grasp_type: GraspType, plan: &DemoPlan) -> Vec<Demonstration> {
    let ids = if grasp_type == GraspType::Pinch && !plan.pinch_objects.is_empty() {
        plan.pinch_objects.clone()
    } else {
        objects_of_type(grasp_type).into_iter().take(2).collect()
    };
    let pinch_depth = if grasp_type == GraspType::Pinch { plan.pinch_depth } else { 0.0 };
    let mut out = Vec::with_capacity(DEMOS_PER_TYPE);
    for (j, &id) in ids.iter().enumerate() {
        let Ok(spec) = object(id) else { continue };
        for (k, v) in variants(spec, grasp_type).iter().enumerate() {
            let n = (j * 6 + k) as f64;
            let pose = ObjectPose {
                x: 0.08 * (0.7 * n + 0.3).sin(),
                y: 0.08 * (1.3 * n + 0.1).cos(),
                yaw: (2.1 * n).sin() * std::f64::consts::PI,
            };
            let v = PlanVariant { height: v.height - pinch_depth, ..*v };
            if let Ok(omega) = plan_grasp(id, grasp_type, &v) {
                out.push(Demonstration { object_id: id, pose, grasp_type, omega });
            }
        }
    }
    out
}
