//! Closed-form and geometric tests: reward, frames, objects, surface sampling, depth camera.

use prefhrl_grasp::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

#[test]
fn reward_matches_eq_19_on_known_counts() {
    // R = c1·δ − c2·Δq + ½·log(γg·γl)
    let r = true_reward(2.0, 1.0, true, 0.25, 8, 12);
    assert!((r - (2.0 - 0.25 + 0.5 * 96f64.ln())).abs() < 1e-12);
    let r = true_reward(2.0, 1.0, false, 0.5, 3, 4);
    assert!((r - (-0.5 + 0.5 * 12f64.ln())).abs() < 1e-12);
    // log(0) := 0: no contacts at grasp or at lift.
    assert_eq!(true_reward(2.0, 1.0, false, 0.1, 0, 7), -0.1);
    assert_eq!(true_reward(2.0, 1.0, false, 0.0, 9, 0), 0.0);
    // One contact each: log 1 = 0.
    assert_eq!(true_reward(2.0, 1.0, false, 0.0, 1, 1), 0.0);
}

#[test]
fn outcome_features_of_known_poses() {
    let before = ([0.0, 0.0, 0.05], [1.0, 0.0, 0.0, 0.0]);
    let half = std::f64::consts::FRAC_PI_8; // rotation by π/4 about x
    let after = ([0.03, 0.04, 0.25], [half.cos(), half.sin(), 0.0, 0.0]);
    let o = rollout::outcome_between(&before, &after);
    assert!((o[0] - 0.05).abs() < 1e-12);
    assert!((o[1] - 0.2).abs() < 1e-12);
    assert!((o[2] - std::f64::consts::FRAC_PI_4).abs() < 1e-12);
    // q and −q are the same orientation.
    assert!(rollout::rotation_angle([1.0, 0.0, 0.0, 0.0], [-1.0, 0.0, 0.0, 0.0]) < 1e-12);
}

#[test]
fn objects_are_three_per_grasp_type_with_ids_in_order() {
    assert!(objects().len() >= 9);
    for (i, o) in objects().iter().enumerate() {
        assert_eq!(o.id as usize, i);
        assert!(o.mass > 0.0 && o.friction > 0.0);
    }
    for gt in GraspType::ALL {
        assert!(objects_of_type(gt).len() >= 3);
        assert_eq!(GraspType::from_index(gt.index()), Some(gt));
    }
}

#[test]
fn omega_frame_maps_round_trip() {
    let spec = object(6).unwrap();
    let pose = ObjectPose::new(0.05, -0.03, 1.1);
    let omega = plan_grasp(6, GraspType::MediumWrap, &PlanVariant { azimuth: 0.7, height: 0.01 }).unwrap();
    let w = omega_object_to_world(spec, &pose, &omega);
    let back = omega_world_to_object(spec, &pose, &w);
    for k in 0..10 {
        assert!((omega[k] - back[k]).abs() < 1e-12);
    }
    // The object's centre maps to (x, y, rest height).
    let c = objects::object_to_world(spec, &pose, [0.0, 0.0, 0.0]);
    assert!((c[0] - 0.05).abs() < 1e-12 && (c[1] + 0.03).abs() < 1e-12 && (c[2] - spec.rest_height()).abs() < 1e-12);
}

#[test]
fn surface_points_lie_on_the_surface() {
    for spec in objects() {
        let pts = object_surface_points(spec.id, 500).unwrap();
        assert_eq!(pts.len(), 500);
        for p in &pts {
            let d = spec.signed_distance([p[0] as f64, p[1] as f64, p[2] as f64]);
            assert!(d.abs() < 1e-4, "{}: {:?} at distance {d}", spec.name, p);
        }
    }
    assert!(object_surface_points(42, 10).is_err());
}

/// Outward normal of a box face containing object-frame point `p`.
fn box_normal(h: [f64; 3], p: [f64; 3]) -> [f64; 3] {
    let mut best = 0;
    for k in 1..3 {
        if p[k].abs() / h[k] > p[best].abs() / h[best] {
            best = k;
        }
    }
    let mut n = [0.0; 3];
    n[best] = p[best].signum();
    n
}

fn to_object_frame(spec: &ObjectSpec, pose: &ObjectPose, p: [f32; 3]) -> [f64; 3] {
    let iso = spec.isometry(pose);
    let q = iso.inverse() * nalgebra::Point3::new(p[0] as f64, p[1] as f64, p[2] as f64);
    [q.x, q.y, q.z]
}

#[test]
fn depth_camera_sees_only_the_camera_facing_side_on_the_surface() {
    let mut params = GraspParams::default();
    let eye = params.camera.eye;
    for (id, pose) in [(3u32, ObjectPose::new(0.04, 0.02, 0.7)), (0, ObjectPose::new(-0.05, 0.06, -1.2))] {
        let spec = object(id).unwrap();
        let h = spec.half_extents();
        let inv = spec.isometry(&pose).inverse();
        let eye_obj = inv * nalgebra::Point3::new(eye[0], eye[1], eye[2]);
        // Without noise: on the surface, on faces that face the camera.
        params.camera.noise_std = 0.0;
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let cloud = depth_cloud(&params, id, &pose, &mut rng).unwrap();
        assert!(cloud.len() > 200 && cloud.len() <= 4096, "{} points", cloud.len());
        let mut faces = std::collections::BTreeSet::new();
        for p in &cloud {
            let q = to_object_frame(spec, &pose, *p);
            assert!(spec.signed_distance(q).abs() < 2e-5, "off the surface: {q:?}");
            let n = box_normal(h, q);
            let to_eye = [eye_obj.x - q[0], eye_obj.y - q[1], eye_obj.z - q[2]];
            assert!(n[0] * to_eye[0] + n[1] * to_eye[1] + n[2] * to_eye[2] > 0.0, "back face seen: {q:?} n={n:?}");
            faces.insert(n.map(|v| v as i8));
        }
        // A box seen from above and aside shows its top and two or three side faces, never more
        // than three faces.
        assert!(faces.len() >= 2 && faces.len() <= 3, "faces {faces:?}");
        // With noise σ = 1.5 mm: within 5σ of the surface, mean |distance| about σ·E|cos|.
        params.camera.noise_std = 0.0015;
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let noisy = depth_cloud(&params, id, &pose, &mut rng).unwrap();
        assert_eq!(noisy.len(), cloud.len(), "noise moves points along their rays only");
        let mut mean = 0.0;
        for p in &noisy {
            let d = spec.signed_distance(to_object_frame(spec, &pose, *p)).abs();
            assert!(d < 5.0 * 0.0015, "{d}");
            mean += d / noisy.len() as f64;
        }
        assert!(mean > 0.0002 && mean < 0.0015, "mean |d| = {mean}");
    }
}

#[test]
fn depth_camera_normals_face_the_camera_and_clouds_are_deterministic() {
    let params = GraspParams::default();
    let eye = params.camera.eye;
    for spec in objects() {
        let pose = ObjectPose::new(0.0, 0.05, 0.3);
        let mut r1 = ChaCha8Rng::seed_from_u64(7);
        let mut r2 = ChaCha8Rng::seed_from_u64(7);
        let a = depth_cloud_with_normals(&params, spec.id, &pose, &mut r1).unwrap();
        let b = depth_cloud_with_normals(&params, spec.id, &pose, &mut r2).unwrap();
        assert_eq!(a, b);
        assert!(!a.is_empty() && a.len() <= 4096);
        for c in &a {
            let v = [eye[0] as f32 - c.point[0], eye[1] as f32 - c.point[1], eye[2] as f32 - c.point[2]];
            assert!(c.normal[0] * v[0] + c.normal[1] * v[1] + c.normal[2] * v[2] > 0.0, "{}", spec.name);
        }
    }
}
