//! Hand-computed throws, flight-rule edge cases, IK round trips, noise statistics and the
//! initial policies' figures.

use prefhrl_ball::{
    BallError, BallOption, BallParams, Landing, Redundancy, end_effector_velocity, fly,
    forward_kinematics, inverse_kinematics, throw, throw_from_release, throw_noisy,
};
use rand::rngs::StdRng;
use rand::{RngExt, SeedableRng};
use rand_distr::{Distribution, StandardNormal};
use std::f64::consts::{FRAC_PI_2, PI};

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol
}

/// Flat ground, left base (−4, 0), ω = (π/2, −π/2, 0, −5, 4, 4), context s = 3.
///
/// Link angles θ = (π/2, 0, 0): p = (−4, 0) + (0, 1) + (1, 0) + (1, 0) = (−2, 1).
/// Jacobian columns (Σ_{i≥j} e⊥(θ_i), e⊥(θ) = (−sin θ, cos θ)):
///   J₁ = (−1, 0) + (0, 1) + (0, 1) = (−1, 2), J₂ = (0, 2), J₃ = (0, 1);
/// ṗ = −5 J₁ + 4 J₂ + 4 J₃ = (5, −10 + 8 + 4) = (5, 2), v0 = √29 = 5.385164807.
/// Flight: 1 + 2t − 4.905 t² = 0 → t = (2 + √(4 + 19.62)) / 9.81 = 0.699290637 s,
/// x = −2 + 5t = 1.496453187 (the closed-form range formula for a launch from height 1).
/// Δp = 3 − 1.496453187 = 1.503546813; R = −1.503546813 − 0.01·29 + 3 = 1.206453187.
#[test]
fn hand_computed_throw_on_flat_ground() {
    let params = BallParams::default().with_flat_landscape();
    let omega = [FRAC_PI_2, -FRAC_PI_2, 0.0, -5.0, 4.0, 4.0];
    let t = throw(&params, BallOption::Left, &omega, 3.0).expect("valid");
    assert!(
        close(t.release[0], -2.0, 1e-12) && close(t.release[1], 1.0, 1e-12),
        "{:?}",
        t.release
    );
    assert!(close(t.release_velocity[0], 5.0, 1e-12) && close(t.release_velocity[1], 2.0, 1e-12));
    assert_eq!(t.landing, Landing::Ground);
    assert!(
        close(t.flight_time, 0.699_290_637_317_955_8, 1e-10),
        "{}",
        t.flight_time
    );
    assert!(close(t.hit[0], 1.496_453_186_589_779, 1e-10), "{:?}", t.hit);
    assert!(close(t.hit[1], 0.0, 1e-10));
    assert!(close(t.outcome[0], 1.503_546_813_410_221, 1e-10));
    assert!(close(t.outcome[1], 5.385_164_807_134_504, 1e-12));
    assert!(close(t.true_reward, 1.206_453_186_589_779, 1e-10));
}

/// Flat-ground range formula from height 0 at 45°: R = v²/g. Release point on the ground is
/// "at or below" it, so lift it by a hair and compare with the general formula
/// x = v cosα (v sinα + √(v² sin²α + 2 g z0)) / g.
#[test]
fn range_formula_on_flat_ground() {
    let params = BallParams::default().with_flat_landscape();
    let g = params.gravity;
    for &(v, alpha, z0) in &[
        (8.0, PI / 4.0, 1e-9),
        (12.0, 0.3, 2.0),
        (6.0, 1.2, 0.5),
        (10.0, -0.2, 2.5),
    ] {
        let (vx, vz) = (v * f64::cos(alpha), v * f64::sin(alpha));
        let f = fly(&params, [0.0, z0], [vx, vz]);
        let x = vx * (vz + (vz * vz + 2.0 * g * z0).sqrt()) / g;
        assert_eq!(f.landing, Landing::Ground);
        assert!(
            close(f.hit[0], x, 1e-9),
            "v {v} α {alpha}: {} vs {x}",
            f.hit[0]
        );
    }
}

/// A release point below the landscape is its own landing point: ω = (−π/2, 0, 0) puts the
/// end effector at (−4, −3), far below h(−4) ≈ −0.004.
#[test]
fn release_below_ground_is_its_own_hit() {
    let params = BallParams::default();
    let t = throw(
        &params,
        BallOption::Left,
        &[-FRAC_PI_2, 0.0, 0.0, 1.0, 1.0, 1.0],
        5.0,
    )
    .expect("valid");
    assert_eq!(t.landing, Landing::ReleasedBelowGround);
    assert!(close(t.hit[0], -4.0, 1e-12) && close(t.hit[1], -3.0, 1e-12));
    assert_eq!(t.flight_time, 0.0);
    let goal_z = params.landscape.height(5.0);
    assert!(close(t.outcome[0], (9.0f64).hypot(goal_z + 3.0), 1e-12));
}

/// Leaving the range: ω = (π/2, π/2, 0, 20, −20, 0) releases at (−6, 1) with ṗ = (−20, 0)
/// (J₁ = (−1, −2), J₂ = (0, −2)); x reaches −8 at t = 0.1 s where z = 1 − 4.905·0.01 = 0.95095,
/// above every hill (|h| ≤ 0.9): the ball lands at its last point (−8, 0.95095).
#[test]
fn leaving_the_range_lands_at_the_boundary() {
    let params = BallParams::default();
    let t = throw(
        &params,
        BallOption::Left,
        &[FRAC_PI_2, FRAC_PI_2, 0.0, 20.0, -20.0, 0.0],
        4.0,
    )
    .expect("valid");
    assert!(close(t.release[0], -6.0, 1e-12) && close(t.release[1], 1.0, 1e-12));
    assert!(close(t.release_velocity[0], -20.0, 1e-12) && close(t.release_velocity[1], 0.0, 1e-12));
    assert_eq!(t.landing, Landing::LeftRange);
    assert!(close(t.flight_time, 0.1, 1e-12));
    assert!(
        close(t.hit[0], -8.0, 0.0) && close(t.hit[1], 0.95095, 1e-12),
        "{:?}",
        t.hit
    );
}

/// Time limit: straight up at 50 m/s from (0, 3) would fly ≈ 10.25 s; at t = 10 s the ball
/// is at z = 3 + 500 − 490.5 = 12.5.
#[test]
fn timeout_lands_at_the_last_point() {
    let params = BallParams::default();
    let t = throw_from_release(&params, [0.0, 3.0], [0.0, 50.0], 5.0).expect("valid");
    assert_eq!(t.landing, Landing::Timeout);
    assert!(
        close(t.hit[0], 0.0, 0.0) && close(t.hit[1], 12.5, 1e-9),
        "{:?}",
        t.hit
    );
    assert!(close(t.flight_time, 10.0, 0.0));
}

/// The certified search finds the first crossing: compare with brute-force stepping at
/// 1e-5 s followed by bisection, on random throws (including flat, grazing ones).
#[test]
fn first_crossing_matches_brute_force() {
    let params = BallParams::default();
    let g = params.gravity;
    let h = |x: f64| params.landscape.height(x);
    let mut rng = StdRng::seed_from_u64(7);
    for _ in 0..300 {
        let p = [rng.random_range(-7.0..19.0), rng.random_range(1.0..3.0)];
        let v = [rng.random_range(-15.0..15.0), rng.random_range(-3.0..10.0)];
        if p[1] <= h(p[0]) {
            continue;
        }
        let f = fly(&params, p, v);
        let clear = |t: f64| p[1] + v[1] * t - 0.5 * g * t * t - h(p[0] + v[0] * t);
        let dt = 1e-5;
        let mut t = 0.0;
        let mut found = None;
        while t < 10.0 {
            let x = p[0] + v[0] * (t + dt);
            if !(-8.0..=20.0).contains(&x) {
                break;
            }
            if clear(t + dt) <= 0.0 {
                let (mut a, mut b) = (t, t + dt);
                for _ in 0..60 {
                    let m = 0.5 * (a + b);
                    if clear(m) > 0.0 { a = m } else { b = m }
                }
                found = Some(b);
                break;
            }
            t += dt;
        }
        match found {
            Some(tb) => {
                assert_eq!(f.landing, Landing::Ground, "p {p:?} v {v:?}");
                assert!(
                    close(f.time, tb, 1e-9),
                    "p {p:?} v {v:?}: {} vs {tb}",
                    f.time
                );
            }
            None => assert_ne!(f.landing, Landing::Ground, "p {p:?} v {v:?}: {f:?}"),
        }
    }
}

#[test]
fn non_finite_input_is_an_error() {
    let params = BallParams::default();
    let r = throw(
        &params,
        BallOption::Left,
        &[f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0],
        3.0,
    );
    assert!(matches!(r, Err(BallError::NonFinite { .. })));
    assert!(matches!(
        BallOption::from_index(2),
        Err(BallError::InvalidOption(2))
    ));
}

#[test]
fn ik_round_trip() {
    let params = BallParams::default();
    let mut rng = StdRng::seed_from_u64(11);
    for k in 0..2000 {
        let option = BallOption::ALL[k % 2];
        let b = params.base(option);
        let r = rng.random_range(0.05..2.999);
        let phi = rng.random_range(-PI..PI);
        let p = [b[0] + r * phi.cos(), b[1] + r * phi.sin()];
        let v = [rng.random_range(-12.0..12.0), rng.random_range(-12.0..12.0)];
        let red = if k % 3 == 0 {
            Redundancy::EndLinkAngle {
                theta3: phi + rng.random_range(-0.5..0.5),
                elbow_up: k % 2 == 0,
            }
        } else {
            Redundancy::Symmetric
        };
        let omega = match inverse_kinematics(&params, option, p, v, red) {
            Ok(o) => o,
            Err(BallError::Unreachable { .. })
                if matches!(red, Redundancy::EndLinkAngle { .. }) =>
            {
                continue;
            }
            Err(e) => panic!("r {r} φ {phi}: {e}"),
        };
        let q = [omega[0], omega[1], omega[2]];
        let fk = forward_kinematics(&params, option, &q);
        let vel = end_effector_velocity(&params, &q, &[omega[3], omega[4], omega[5]]);
        assert!(
            (fk[0] - p[0]).hypot(fk[1] - p[1]) < 1e-9,
            "FK {fk:?} vs {p:?}"
        );
        assert!(
            (vel[0] - v[0]).hypot(vel[1] - v[1]) < 1e-8 * (1.0 + v[0].hypot(v[1])),
            "J q̇ {vel:?} vs {v:?}"
        );
    }
    // Full extension is singular: only velocities perpendicular to the arm exist.
    let b = params.base(BallOption::Left);
    let r = inverse_kinematics(
        &params,
        BallOption::Left,
        [b[0] + 3.0, b[1]],
        [1.0, 0.0],
        Redundancy::Symmetric,
    );
    assert!(
        matches!(r, Err(BallError::SingularJacobian { .. })),
        "{r:?}"
    );
    let r = inverse_kinematics(
        &params,
        BallOption::Left,
        [b[0] + 3.1, b[1]],
        [1.0, 0.0],
        Redundancy::Symmetric,
    );
    assert!(matches!(r, Err(BallError::Unreachable { .. })), "{r:?}");
}

/// Executed q̇ − commanded q̇ has mean 0 and std 0.05 per joint; q is untouched.
#[test]
fn execution_noise_has_the_right_std() {
    let params = BallParams::default();
    let mut rng = StdRng::seed_from_u64(3);
    let omega = params.initial_policy_means[0];
    let n = 20_000;
    let (mut s1, mut s2) = ([0.0; 3], [0.0; 3]);
    for _ in 0..n {
        let nt = throw_noisy(&params, BallOption::Left, &omega, 4.0, &mut rng).expect("valid");
        for j in 0..3 {
            assert_eq!(nt.executed_omega[j], omega[j]);
            let e = nt.executed_omega[3 + j] - omega[3 + j];
            s1[j] += e;
            s2[j] += e * e;
        }
        let again = throw(&params, BallOption::Left, &nt.executed_omega, 4.0).expect("valid");
        assert_eq!(again, nt.throw);
    }
    for j in 0..3 {
        let mean = s1[j] / n as f64;
        let std = (s2[j] / n as f64 - mean * mean).sqrt();
        // Standard error of the std ≈ 0.05/√(2n) = 2.5e-4; allow 4 of them.
        assert!((std - 0.05).abs() < 1e-3, "joint {j}: std {std}");
        assert!(
            mean.abs() < 4.0 * 0.05 / (n as f64).sqrt(),
            "joint {j}: mean {mean}"
        );
    }
}

/// The initial policies (docs/TASKS.md): ω ~ N(mean, diag(std²)), noisy throws. docs/TASKS.md says they
/// land inside the range with a mean true reward of about −2.3.
///
/// Measured (seed 2018, 20 000 throws per option and context distribution): contexts from the
/// initial-rollout ranges (left U(2, 6), right U(6, 10)) give a mean of about −1.21; contexts
/// from the full U(2, 10) give about −2.49 (left −2.47, right −2.51). So "≈ −2.3" matches the
/// full context range, not the initial-rollout ranges; both figures are pinned here.
#[test]
fn initial_policies_land_in_range_and_their_mean_reward() {
    let params = BallParams::default();
    let mut rng = StdRng::seed_from_u64(2018);
    let n = 20_000;
    let mut report = Vec::new();
    let (mut own_total, mut full_total) = (0.0, 0.0);
    for option in BallOption::ALL {
        let k = option.index();
        let (mean, std) = (
            params.initial_policy_means[k],
            params.initial_policy_stds[k],
        );
        for (label, [lo, hi]) in [
            ("initial", params.initial_context_ranges[k]),
            ("U(2,10)", params.context_range),
        ] {
            let mut sum = 0.0;
            let mut off_ground = 0;
            for _ in 0..n {
                let mut omega = mean;
                for j in 0..6 {
                    let z: f64 = StandardNormal.sample(&mut rng);
                    omega[j] += std[j] * z;
                }
                let s = rng.random_range(lo..hi);
                let t = throw_noisy(&params, option, &omega, s, &mut rng)
                    .expect("valid")
                    .throw;
                if t.landing != Landing::Ground {
                    off_ground += 1;
                }
                sum += t.true_reward;
            }
            let m = sum / n as f64;
            if label == "initial" {
                own_total += m
            } else {
                full_total += m
            }
            report.push(format!(
                "{option:?}/{label}: mean R {m:.3}, not landing on the ground {off_ground}/{n}"
            ));
            assert!(
                off_ground <= n / 200,
                "{option:?}: {off_ground} of {n} throws leave the landscape"
            );
        }
    }
    let (own, full) = (own_total / 2.0, full_total / 2.0);
    println!(
        "initial policies: {} | mean over options: initial ranges {own:.3}, U(2,10) {full:.3}",
        report.join(" | ")
    );
    assert!(
        (full + 2.3).abs() < 0.25,
        "mean reward over s ~ U(2,10): {full}, docs/TASKS.md says ≈ −2.3"
    );
    assert!(
        (own + 1.2).abs() < 0.15,
        "mean reward over the initial ranges: {own}"
    );
}
