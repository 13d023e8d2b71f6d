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

/// The physics decides. The planner's power grasp of the large cylinder holds it: the object
/// moves with the palm (slip < 1 cm, tilt < 0.1 rad). With the hand's friction cut to a
/// twentieth the same grasp still lifts it, but it turns in the hand (tilt > 0.5 rad) — the
/// TASKS outcome sees that only as Δq, the hand outcome as tilt. A grasp 15 cm beside the
/// object leaves it on the table: slip = the lift height (0.2 m, capped there in o).
#[test]
fn the_hand_outcome_is_small_for_a_firm_hold_and_large_for_a_slip() {
    let p = GraspParams { outcome: OutcomeKind::Hand, ..GraspParams::default() };
    let pose = ObjectPose::new(0.03, -0.02, 0.3);
    let spec = objects().iter().find(|s| s.name == "large cylinder").expect("large cylinder");
    let omega = plan_grasp(spec.id, spec.grasp_type, &PlanVariant::default()).unwrap();
    let firm = rollout(&p, spec.id, &pose, spec.grasp_type, &omega).unwrap();
    assert!(firm.lifted, "{firm:?}");
    assert!(firm.outcome[0] < 0.01 && firm.outcome[1] < 0.1, "firm hold: o = {:?}", firm.outcome);
    assert_eq!(firm.outcome, [firm.hand_motion[0], firm.hand_motion[1], firm.table_motion[2]]);
    let slippery = GraspParams { hand_friction: 0.05, ..p.clone() };
    let turned = rollout(&slippery, spec.id, &pose, spec.grasp_type, &omega).unwrap();
    assert!(turned.outcome[1] > 0.5 && turned.outcome[1] > 5.0 * firm.outcome[1], "slippery hold: o = {:?}", turned.outcome);
    let mut beside = omega;
    for i in [1, 4] {
        beside[i] += 0.15;
    }
    let missed = rollout(&p, spec.id, &pose, spec.grasp_type, &beside).unwrap();
    assert!(!missed.lifted && missed.gamma_lift == 0, "{missed:?}");
    assert!((missed.hand_motion[0] - p.lift_height).abs() < 2e-3, "{missed:?}");
    assert!((missed.outcome[0] - p.lift_height).abs() < 2e-3 && missed.outcome[0] <= p.lift_height);
    // The TASKS outcome of the same rollouts: Δp_z ≈ h held, ≈ 0 missed; the true reward is the
    // same for both outcome kinds.
    let tasks = rollout(&GraspParams::default(), spec.id, &pose, spec.grasp_type, &omega).unwrap();
    assert_eq!(tasks.outcome, tasks.table_motion);
    assert_eq!(tasks.true_reward, firm.true_reward);
}
