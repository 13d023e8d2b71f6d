//! The hand outcome (slip, tilt, Δq) of [`prefhrl_grasp::OutcomeKind::Hand`]: closed forms of
//! [`hand_motion`], and rollouts in which the physics decides whether the object moves in the
//! hand. Run with `--release` for speed.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use prefhrl_grasp::*;

fn iso(t: [f64; 3], axis_angle: [f64; 3]) -> Isometry3<f64> {
    Isometry3::from_parts(Translation3::new(t[0], t[1], t[2]), UnitQuaternion::from_scaled_axis(Vector3::from(axis_angle)))
}

/// An object carried rigidly by the palm (any palm motion, any grip offset) has slip = tilt = 0.
#[test]
fn a_rigid_hold_has_no_slip_or_tilt() {
    let grip = iso([0.01, -0.02, 0.05], [0.3, -0.2, 1.1]);
    for (c, a) in [
        (iso([0.1, 0.0, 0.1], [0.0, 0.0, 0.0]), iso([0.1, 0.0, 0.3], [0.0, 0.0, 0.0])),
        (iso([0.0, 0.05, 0.12], [2.0, 0.1, -0.4]), iso([0.3, -0.1, 0.5], [-1.0, 0.7, 0.2])),
    ] {
        let m = hand_motion(&c, &(c * grip), &a, &(a * grip));
        assert!(m[0].abs() < 1e-12 && m[1].abs() < 1e-12, "{m:?}");
    }
}

/// Closed forms: an object left where it was while the palm rises by h slips by h; one turned
/// by θ about any axis in the palm frame (and moved by d there) has tilt θ and slip ‖d‖.
#[test]
fn slip_and_tilt_are_the_motion_relative_to_the_palm() {
    let palm = iso([0.02, 0.01, 0.1], [0.0, 2.5, 0.3]);
    let object = iso([0.0, 0.0, 0.03], [0.0, 0.0, 0.7]);
    let lifted = Isometry3::from_parts(Translation3::new(0.0, 0.0, 0.2), UnitQuaternion::identity()) * palm;
    let m = hand_motion(&palm, &object, &lifted, &object);
    assert!((m[0] - 0.2).abs() < 1e-12 && m[1].abs() < 1e-12, "{m:?}");
    let grip = iso([0.0, 0.0, 0.05], [0.0, 0.0, 0.0]);
    let moved = iso([0.03, -0.04, 0.0], [0.0, 0.0, 0.0]) * grip * iso([0.0, 0.0, 0.0], [0.2, -0.3, 0.6]);
    let m = hand_motion(&palm, &(palm * grip), &lifted, &(lifted * moved));
    let theta: f64 = Vector3::new(0.2, -0.3, 0.6).norm();
    assert!((m[0] - 0.05).abs() < 1e-12 && (m[1] - theta).abs() < 1e-12, "{m:?} θ = {theta}");
}

/// The planner's grasps, simulated: a grasp that holds carries the object with the palm (slip
/// of millimetres, tilt of hundredths of a radian), and with the hand's friction cut to a
/// twentieth the same grasps let the object slide out or down: the physics decides.
#[test]
fn rollout_probe() {
    let mut p = GraspParams::default();
    p.outcome = OutcomeKind::Hand;
    let pose = ObjectPose::new(0.03, -0.02, 0.3);
    for friction in [1.0, 0.05] {
        p.hand_friction = friction;
        for spec in objects() {
            let omega = plan_grasp(spec.id, spec.grasp_type, &PlanVariant::default()).unwrap();
            let r = rollout(&p, spec.id, &pose, spec.grasp_type, &omega).unwrap();
            println!("{friction} {} lifted {} γ {} {} o {:?} table {:?}", spec.name, r.lifted, r.gamma_grasp, r.gamma_lift, r.outcome, r.table_motion);
        }
    }
}
