//! Reward ceiling: hand-computed flat-ground value, agreement of the optimal ω with `throw`,
//! the correct option, no throw beating the ceiling, and the blocked-arc search.

use prefhrl_ball::{
    BallOption, BallParams, CeilingSettings, CeilingTable, SineTerm, solve_ceiling, throw,
    throw_from_release,
};
use rand::rngs::StdRng;
use rand::{RngExt, SeedableRng};
use std::f64::consts::PI;

/// Flat ground, left base (−4, 0), s = 6, goal (6, 0). From p = b + 3 (cos φ, sin φ) the
/// least speed through the goal is v² = g (Δz + √(Δx² + Δz²)) = g F(φ) with
/// F(φ) = −3 sin φ + √(100 − 60 cos φ + 9). A dense scan (2·10⁶ angles, done by hand in
/// Python) gives φ* = 0.666366 rad, F = 6.009161784, v² = 58.949877105, ceiling
/// 3 − 0.01 v² = 2.410501229, release (−1.641781, 1.854401). (φ* is the direction of the
/// bisector of "up" and "towards the goal" from p: (90° − 13.64°)/2 = 38.18°.)
#[test]
fn flat_ground_ceiling_by_hand() {
    let params = BallParams::default().with_flat_landscape();
    let sol = solve_ceiling(&params, BallOption::Left, 6.0, &CeilingSettings::default())
        .expect("feasible");
    assert!(
        (sol.ceiling - 2.410_501_228_951_646_5).abs() < 1e-5,
        "{}",
        sol.ceiling
    );
    assert!(
        (sol.release[0] + 1.641_781_221).abs() < 1e-4
            && (sol.release[1] - 1.854_401_302).abs() < 1e-4,
        "{:?}",
        sol.release
    );
    assert!(!sol.min_speed_arc_blocked);
    assert!(
        (sol.omega_reward - sol.ceiling).abs() < 1e-4,
        "{} vs {}",
        sol.omega_reward,
        sol.ceiling
    );
    // The same by an independent dense scan here, for other contexts and the right base.
    for &(option, s) in &[
        (BallOption::Left, 2.0),
        (BallOption::Left, 10.0),
        (BallOption::Right, 3.0),
        (BallOption::Right, 9.5),
    ] {
        let b = params.base(option);
        let mut best = f64::INFINITY;
        for k in 0..200_000 {
            let phi = PI * k as f64 / 200_000.0;
            let (px, pz) = (b[0] + 3.0 * phi.cos(), b[1] + 3.0 * phi.sin());
            let (dx, dz) = (s - px, -pz);
            best = best.min(params.gravity * (dz + dx.hypot(dz)));
        }
        let sol = solve_ceiling(&params, option, s, &CeilingSettings::default()).expect("feasible");
        assert!(
            (sol.ceiling - (3.0 - 0.01 * best)).abs() < 1e-5,
            "{option:?} s {s}: {} vs {}",
            sol.ceiling,
            3.0 - 0.01 * best
        );
    }
}

#[test]
fn table_on_the_task_landscape() {
    let params = BallParams::default();
    let t0 = std::time::Instant::now();
    let table = CeilingTable::compute(&params, 200).expect("table");
    println!(
        "200-context table in {:.3} s (test profile)",
        t0.elapsed().as_secs_f64()
    );
    for option in BallOption::ALL {
        for sol in table.solutions(option) {
            assert!(sol.ceiling <= params.c2);
            // The optimal ω really achieves the ceiling through `throw`.
            let r = throw(&params, option, &sol.omega, sol.context)
                .expect("valid")
                .true_reward;
            assert!(
                (r - sol.ceiling).abs() < 1e-3,
                "{option:?} s {}: R(ω*) {r} vs ceiling {}",
                sol.context,
                sol.ceiling
            );
            let b = params.base(option);
            assert!((sol.release[0] - b[0]).hypot(sol.release[1] - b[1]) <= params.reach());
        }
    }
    // Left below 6, right above; the bases are symmetric about x = 6 and no minimum-speed arc
    // is blocked, so the switch is at s = 6 (to grid interpolation accuracy).
    assert_eq!(table.correct_option(2.0), BallOption::Left);
    assert_eq!(table.correct_option(5.8), BallOption::Left);
    assert_eq!(table.correct_option(6.2), BallOption::Right);
    assert_eq!(table.correct_option(10.0), BallOption::Right);
    let sw = table.switch_points();
    println!("switch points {sw:?}");
    assert_eq!(sw.len(), 1);
    assert!((sw[0] - 6.0).abs() < 1e-3, "{sw:?}");
    // Interpolation and fractions.
    let s = 4.123;
    let direct =
        solve_ceiling(&params, BallOption::Left, s, &CeilingSettings::default()).expect("feasible");
    assert!((table.ceiling(s, BallOption::Left) - direct.ceiling).abs() < 1e-3);
    assert!((table.fraction_of_ceiling(direct.ceiling, s, BallOption::Left) - 1.0).abs() < 1e-3);
    assert!((table.fraction_of_best(table.best_ceiling(s) / 2.0, s) - 0.5).abs() < 1e-12);
}

/// No throw beats the ceiling: random local perturbations of the optimal release state
/// (release point inside the reach, any velocity, hitting the goal or not) and broad random ω.
#[test]
fn nothing_beats_the_ceiling() {
    let params = BallParams::default();
    let mut rng = StdRng::seed_from_u64(5);
    for &(option, s) in &[
        (BallOption::Left, 2.5),
        (BallOption::Left, 5.0),
        (BallOption::Right, 7.0),
        (BallOption::Right, 9.7),
    ] {
        let sol = solve_ceiling(&params, option, s, &CeilingSettings::default()).expect("feasible");
        let b = params.base(option);
        let mut best = f64::NEG_INFINITY;
        for k in 0..20_000 {
            let scale = [1e-1, 1e-2, 1e-3, 1e-4][k % 4];
            let mut p = [
                sol.release[0] + scale * rng.random_range(-1.0..1.0),
                sol.release[1] + scale * rng.random_range(-1.0..1.0),
            ];
            let d = (p[0] - b[0]).hypot(p[1] - b[1]);
            if d > params.reach() {
                p = [
                    b[0] + (p[0] - b[0]) * params.reach() / d,
                    b[1] + (p[1] - b[1]) * params.reach() / d,
                ];
            }
            let v = [
                sol.release_velocity[0] + 10.0 * scale * rng.random_range(-1.0..1.0),
                sol.release_velocity[1] + 10.0 * scale * rng.random_range(-1.0..1.0),
            ];
            best = best.max(
                throw_from_release(&params, p, v, s)
                    .expect("valid")
                    .true_reward,
            );
        }
        for _ in 0..20_000 {
            let mut omega = [0.0; 6];
            for (j, w) in omega.iter_mut().enumerate() {
                *w = if j < 3 {
                    rng.random_range(-PI..PI)
                } else {
                    rng.random_range(-8.0..8.0)
                };
            }
            best = best.max(
                throw(&params, option, &omega, s)
                    .expect("valid")
                    .true_reward,
            );
        }
        // The closed disk's supremum exceeds the table's value by ≤ 2 c1 g · margin ≈ 2e-7.
        assert!(
            best <= sol.ceiling + 1e-6,
            "{option:?} s {s}: found {best} > ceiling {}",
            sol.ceiling
        );
        println!(
            "{option:?} s {s}: ceiling {:.6}, best random {best:.6}",
            sol.ceiling
        );
    }
}

/// A landscape with a tall hill in the way blocks the minimum-speed arc; the search must then
/// find the least-speed unblocked arc. Checked against an independent brute-force search over
/// release points and launch angles.
#[test]
fn blocked_arc_search_matches_brute_force() {
    let mut params = BallParams::default();
    params.landscape.terms = vec![SineTerm {
        amplitude: 2.0,
        frequency: 0.8,
        phase: PI / 2.0 - 0.8 * 1.5,
    }];
    let (option, s) = (BallOption::Left, 3.7);
    let sol = solve_ceiling(&params, option, s, &CeilingSettings::default()).expect("feasible");
    println!("blocked case: {sol:?}");
    assert!(
        sol.min_speed_arc_blocked,
        "the test landscape should block the minimum-speed arc"
    );
    let t = throw(&params, option, &sol.omega, s).expect("valid");
    assert!(
        t.outcome[0] < 1e-6,
        "optimal ω misses the goal by {}",
        t.outcome[0]
    );
    assert!((t.true_reward - sol.ceiling).abs() < 1e-3);
    // Brute force: release points on a polar grid, launch angles on a fine grid; v² for the
    // arc through the goal at angle α: g Δx² / (2 cos²α (Δx tan α − Δz)).
    let b = params.base(option);
    let goal = params.goal(s);
    let g = params.gravity;
    let mut best_v2 = f64::INFINITY;
    for &r in &[2.999_999, 2.9, 2.7, 2.4, 2.0, 1.5] {
        for k in 0..180 {
            let phi = PI * k as f64 / 180.0;
            let p = [b[0] + r * phi.cos(), b[1] + r * phi.sin()];
            if p[1] <= params.landscape.height(p[0]) {
                continue;
            }
            let (dx, dz) = (goal[0] - p[0], goal[1] - p[1]);
            let a_low = dz.atan2(dx.abs());
            for m in 1..600 {
                let alpha = a_low + (PI / 2.0 - a_low) * m as f64 / 600.0;
                let denom = 2.0 * alpha.cos().powi(2) * (dx.abs() * alpha.tan() - dz);
                let v2 = g * dx * dx / denom;
                if v2 >= best_v2 {
                    continue;
                }
                let v = v2.sqrt();
                let vel = [dx.signum() * v * alpha.cos(), v * alpha.sin()];
                let tr = throw_from_release(&params, p, vel, s).expect("valid");
                if tr.outcome[0] < 1e-7 {
                    best_v2 = v2;
                }
            }
        }
    }
    let brute = params.c2 - params.c1 * best_v2;
    println!(
        "blocked case: search {} vs brute force {brute}",
        sol.ceiling
    );
    assert!(
        sol.ceiling >= brute - 1e-9,
        "search {} worse than brute force {brute}",
        sol.ceiling
    );
    assert!(
        sol.ceiling - brute < 0.05,
        "search {} suspiciously far above brute force {brute}",
        sol.ceiling
    );
}
