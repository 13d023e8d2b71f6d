//! Physics tests: the simulation decides, nothing is scripted. Run with `--release` for speed.

use prefhrl_grasp::*;

fn params() -> GraspParams {
    GraspParams::default()
}

/// Every object is lifted by the planner's grasp of its own type (the demonstration planner),
/// at several poses: δ_lift = 1 and the object rose with the hand by ≈ 0.2 m.
#[test]
fn every_object_lifts_with_its_planned_grasp() {
    let p = params();
    let poses = [ObjectPose::new(0.03, -0.02, 0.3), ObjectPose::new(-0.07, 0.05, -2.0)];
    let mut failures = Vec::new();
    for spec in objects() {
        for pose in &poses {
            let omega = plan_grasp(spec.id, spec.grasp_type, &PlanVariant::default()).unwrap();
            let r = rollout(&p, spec.id, pose, spec.grasp_type, &omega).unwrap();
            if !r.lifted || (r.outcome[1] - p.lift_height).abs() > 0.07 {
                failures.push(format!("{} at {:?}: lifted {} o={:?} γ=({}, {})", spec.name, pose, r.lifted, r.outcome, r.gamma_grasp, r.gamma_lift));
            } else {
                assert!(!r.contacts_object_frame.is_empty() && r.contacts_object_frame.len() <= 64);
                assert!(r.true_reward > p.c1 - p.c2 * r.outcome[2]);
            }
        }
    }
    assert!(failures.is_empty(), "not lifted: {failures:#?}");
}

/// All 36 demonstrations (12 per grasp type on two objects each) lift their object.
#[test]
fn all_demonstrations_lift() {
    let p = params();
    for gt in GraspType::ALL {
        let demos = demonstrations(gt);
        assert_eq!(demos.len(), 12);
        let ids: std::collections::BTreeSet<u32> = demos.iter().map(|d| d.object_id).collect();
        assert_eq!(ids.len(), 2, "{} demonstrations use two objects", gt.name());
        for d in &demos {
            assert_eq!(object(d.object_id).unwrap().grasp_type, gt);
            let r = rollout(&p, d.object_id, &d.pose, gt, &d.omega).unwrap();
            assert!(r.lifted, "{} demo on object {} at {:?} failed: {:?}", gt.name(), d.object_id, d.pose, r.outcome);
            assert!((r.outcome[1] - p.lift_height).abs() < 0.07, "Δp_z = {}", r.outcome[1]);
        }
    }
}

/// The same grasp moved 15 cm to the side of the object touches nothing: the object stays
/// where it was (δ_lift = 0, γ = 0, Δp = 0, Δq = 0).
#[test]
fn a_grasp_beside_the_object_does_not_lift_it() {
    let p = params();
    let pose = ObjectPose::new(0.02, 0.01, 0.4);
    for spec in objects() {
        let mut omega = plan_grasp(spec.id, spec.grasp_type, &PlanVariant::default()).unwrap();
        // 15 cm along the object's y axis, pre-grasp and grasp alike.
        omega[1] += 0.15;
        omega[4] += 0.15;
        let r = rollout(&p, spec.id, &pose, spec.grasp_type, &omega).unwrap();
        assert!(!r.lifted, "{}", spec.name);
        assert_eq!(r.gamma_grasp, 0, "{}", spec.name);
        assert_eq!(r.gamma_lift, 0, "{}", spec.name);
        assert!(r.outcome[0] < 1e-3 && r.outcome[1].abs() < 1e-3 && r.outcome[2] < 1e-2, "{}: {:?}", spec.name, r.outcome);
        assert!(r.contacts_object_frame.is_empty());
        // R = 0 − c2·Δq + 0 (log(0) := 0).
        assert!((r.true_reward + p.c2 * r.outcome[2]).abs() < 1e-12);
    }
}

/// A push: the palm (fingers open, power preshape, palm normal +x, index finger up) starts with
/// its face g = 3 cm in front of the large box's −x face at table height and moves D = 10 cm
/// along +x in 2 s (smoothstep: peak deceleration 6D/T² = 0.15 m/s², far below the table
/// friction's μg ≈ 6.4 m/s², so the box stays on the palm and stops with it).
/// Hand calculation: the box travels D − g = 7 cm along x, does not rise (Δp_z = 0) and, pushed
/// face-on through the palm's symmetric face below μ·h < half width (no tipping: 0.65·4.8 cm <
/// 3.5 cm), does not turn (Δq = 0).
#[test]
fn a_push_moves_the_box_by_the_push_distance_minus_the_gap() {
    let p = params();
    let id = 3;
    let spec = object(id).unwrap();
    let half = spec.half_extents();
    let pose = ObjectPose::new(0.0, 0.0, 0.0);
    let (g, d) = (0.03, 0.10);
    // Palm frame: z_p = +x, y_p = +z, x_p = y_p × z_p = +y: rotation matrix columns (y, z, x).
    let q = {
        use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
        let m = Matrix3::from_columns(&[Vector3::y(), Vector3::z(), Vector3::x()]);
        let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m));
        [q.w, q.i, q.j, q.k]
    };
    let palm_z = hand::PALM_HALF_EXTENTS[1] + 0.003;
    let start = PalmPose { position: [-half[0] - g, 0.0, palm_z], orientation: q };
    let mut sim = GraspSim::new(&p, id, &pose, GraspType::Power, &start).unwrap();
    sim.wait(0.05).unwrap();
    let before = sim.object_pose();
    sim.translate_palm([d, 0.0, 0.0], 2.0).unwrap();
    sim.wait(0.5).unwrap();
    let after = sim.object_pose();
    let o = rollout::outcome_between(&before, &after);
    let dx = after.0[0] - before.0[0];
    eprintln!("push: Δx = {dx:.5} (hand calc {:.5}), o = {o:?}", d - g);
    assert!((dx - (d - g)).abs() < 0.005, "Δx = {dx}, expected {}", d - g);
    assert!((o[0] - (d - g)).abs() < 0.005, "Δp_xy = {}", o[0]);
    assert!(o[1].abs() < 0.002, "Δp_z = {}", o[1]);
    assert!(o[2] < 0.05, "Δq = {}", o[2]);
}

/// Same ω twice → bit-identical results (wall time aside).
#[test]
fn rollouts_are_deterministic() {
    let p = params();
    for gt in GraspType::ALL {
        let d = demonstrations(gt)[3];
        let a = rollout(&p, d.object_id, &d.pose, gt, &d.omega).unwrap();
        let b = rollout(&p, d.object_id, &d.pose, gt, &d.omega).unwrap();
        assert_eq!(a.outcome, b.outcome);
        assert_eq!((a.gamma_grasp, a.gamma_lift), (b.gamma_grasp, b.gamma_lift));
        assert_eq!(a.contacts_object_frame, b.contacts_object_frame);
        assert_eq!(a.object_after, b.object_after);
        assert_eq!(a.true_reward.to_bits(), b.true_reward.to_bits());
    }
}

/// The quaternion of ω is normalised: a scaled quaternion gives the same rollout.
#[test]
fn the_quaternion_is_normalised() {
    let p = params();
    let d = demonstrations(GraspType::MediumWrap)[0];
    let mut scaled = d.omega;
    for v in &mut scaled[6..] {
        *v *= 3.0;
    }
    let a = rollout(&p, d.object_id, &d.pose, GraspType::MediumWrap, &d.omega).unwrap();
    let b = rollout(&p, d.object_id, &d.pose, GraspType::MediumWrap, &scaled).unwrap();
    let n: f64 = b.executed_omega[6..].iter().map(|v| v * v).sum();
    assert!((n - 1.0).abs() < 1e-12);
    assert!(a.lifted && b.lifted);
    for k in 0..3 {
        assert!((a.outcome[k] - b.outcome[k]).abs() < 1e-3, "{:?} vs {:?}", a.outcome, b.outcome);
    }
}

/// Bad input is rejected with typed errors.
#[test]
fn bad_input_is_rejected() {
    let p = params();
    let pose = ObjectPose::default();
    let mut omega = plan_grasp(0, GraspType::Pinch, &PlanVariant::default()).unwrap();
    omega[4] = f64::NAN;
    assert!(matches!(rollout(&p, 0, &pose, GraspType::Pinch, &omega), Err(GraspError::NonFiniteOmega { index: 4, .. })));
    let mut omega = plan_grasp(0, GraspType::Pinch, &PlanVariant::default()).unwrap();
    omega[6..].copy_from_slice(&[0.0; 4]);
    assert!(matches!(rollout(&p, 0, &pose, GraspType::Pinch, &omega), Err(GraspError::DegenerateQuaternion { .. })));
    let omega = plan_grasp(0, GraspType::Pinch, &PlanVariant::default()).unwrap();
    assert!(matches!(rollout(&p, 99, &pose, GraspType::Pinch, &omega), Err(GraspError::UnknownObject { id: 99, .. })));
    let bad_pose = ObjectPose::new(f64::INFINITY, 0.0, 0.0);
    assert!(matches!(rollout(&p, 0, &bad_pose, GraspType::Pinch, &omega), Err(GraspError::NonFinitePose { .. })));
    let mut bad = p.clone();
    bad.dt = 0.0;
    assert!(matches!(rollout(&bad, 0, &pose, GraspType::Pinch, &omega), Err(GraspError::InvalidParams { name: "dt", .. })));
}
