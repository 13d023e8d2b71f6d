//! Demonstrations in canonical form and their schedule over a run.
//!
//! The planner's demonstrations ([`crate::demonstrations`]) approach each object from several
//! azimuths. Every object is symmetric about its z axis, so a demonstration ω has equivalent
//! grasps ω_θ = R_z(θ)·ω for the rotations θ that map the object onto itself
//! ([`z_symmetries`]); [`demonstrations_of`] picks, per demonstration, the ω_θ nearest the
//! type's first demonstration, so that averaging or regressing ω over the demonstrations gives a
//! grasp that fits them (the lower-level policy's initial mean). [`demonstration_schedule`] is
//! the order in which a run's first 3·n episodes demonstrate them (round-robin over the types).

use nalgebra::{Quaternion, UnitQuaternion, Vector3};

use crate::{Demonstration, GraspType};

/// Rotations θ about the object's z axis that map the object onto itself (all nine objects are
/// symmetric): a square cuboid's quarter turns, any cuboid's half turn, and for cylinders and
/// the ball every rotation (sampled every 5°).
pub fn z_symmetries(object_id: u32) -> Vec<f64> {
    use crate::ObjectShape;
    let Ok(spec) = crate::object(object_id) else { return vec![0.0] };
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
    demonstrations_of_with(grasp_type, per_type, &crate::DemoPlan::default())
}

/// [`demonstrations_of`] on [`crate::demonstrations_with`]`(grasp_type, plan)`.
pub fn demonstrations_of_with(grasp_type: GraspType, per_type: usize, plan: &crate::DemoPlan) -> Vec<Demonstration> {
    let mut ds: Vec<Demonstration> = crate::demonstrations_with(grasp_type, plan).into_iter().take(per_type).collect();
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
    demonstration_schedule_with(per_type, &crate::DemoPlan::default())
}

/// [`demonstration_schedule`] of [`demonstrations_of_with`]`(·, per_type, plan)`.
pub fn demonstration_schedule_with(per_type: usize, plan: &crate::DemoPlan) -> Vec<Demonstration> {
    let per: Vec<Vec<Demonstration>> = GraspType::ALL.iter().map(|&t| demonstrations_of_with(t, per_type, plan)).collect();
    let n = per.iter().map(Vec::len).min().unwrap_or(0).min(per_type);
    let mut out = Vec::with_capacity(3 * n);
    for i in 0..n {
        for list in &per {
            out.push(list[i]);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{GraspParams, ObjectPose};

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
        let params = GraspParams::default();
        for t in GraspType::ALL {
            for d in demonstrations_of(t, 12) {
                let r = crate::rollout(&params, d.object_id, &d.pose, t, &d.omega).unwrap();
                assert!(r.lifted, "{t:?} on object {}: canonical demonstration does not lift", d.object_id);
            }
        }
    }

    #[test]
    fn deeper_pinch_demonstrations_are_the_planner_s_lowered_and_still_lift() {
        let depth = 0.004;
        let params = GraspParams::default();
        let plan = crate::DemoPlan { pinch_depth: depth, ..Default::default() };
        let (base, deep) = (demonstration_schedule(12), demonstration_schedule_with(12, &plan));
        assert_eq!(base.len(), deep.len());
        for (b, d) in base.iter().zip(&deep) {
            assert_eq!((b.object_id, b.grasp_type), (d.object_id, d.grasp_type));
            if b.grasp_type != GraspType::Pinch {
                assert_eq!(b, d, "only the pinch demonstrations change");
                continue;
            }
            // Palm from above: p_pre and p_grasp lowered by the depth, all else the same.
            for i in [2, 5] {
                assert!((b.omega[i] - d.omega[i] - depth).abs() < 1e-12, "object {}: z[{i}] {} -> {}", b.object_id, b.omega[i], d.omega[i]);
            }
            for i in [0, 1, 3, 4, 6, 7, 8, 9] {
                assert!((b.omega[i] - d.omega[i]).abs() < 1e-12, "object {}: omega[{i}] changed", b.object_id);
            }
            let r = crate::rollout(&params, d.object_id, &d.pose, d.grasp_type, &d.omega).unwrap();
            assert!(r.lifted, "deeper pinch demonstration on object {} does not lift", d.object_id);
        }
        assert_eq!(demonstration_schedule_with(12, &crate::DemoPlan::default()), base);
    }

    #[test]
    fn canonical_demonstrations_keep_the_grasp_in_the_world_frame() {
        // World position of an object-frame point: R_z(yaw)·p + (x, y).
        let world = |pose: &ObjectPose, p: [f64; 3]| {
            let (s, c) = pose.yaw.sin_cos();
            [c * p[0] - s * p[1] + pose.x, s * p[0] + c * p[1] + pose.y, p[2]]
        };
        for t in GraspType::ALL {
            let originals = crate::demonstrations(t);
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
}
