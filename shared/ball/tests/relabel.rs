//! Relabelled outcomes equal the physics' own outcome: for many commanded ω (from both initial
//! policies and broadened around them), one noisy throw at a context s gives the context-free
//! part (p_hit, v0); its outcome at every other context s′ must equal the outcome and true
//! reward of the same executed ω thrown at s′ by the simulator.

use prefhrl_ball::{BallOption, BallParams, ContextFreeOutcome, throw, throw_noisy, true_reward};
use rand::rngs::StdRng;
use rand::{RngExt, SeedableRng};
use rand_distr::{Distribution, StandardNormal};

#[test]
fn relabelled_outcome_equals_the_physics_outcome_at_that_context() {
    let params = BallParams::default();
    let mut rng = StdRng::seed_from_u64(11);
    let mut checked = 0;
    for k in 0..2 {
        let option = BallOption::from_index(k).expect("0 or 1");
        for _ in 0..150 {
            let mut omega = params.initial_policy_means[k];
            for (w, sd) in omega.iter_mut().zip(params.initial_policy_stds[k]) {
                let z: f64 = StandardNormal.sample(&mut rng);
                *w += 2.0 * sd * z;
            }
            let s = 2.0 + 8.0 * rng.random::<f64>();
            let real = throw_noisy(&params, option, &omega, s, &mut rng).expect("finite input");
            let cf = ContextFreeOutcome::of_throw(&real.throw);
            for _ in 0..8 {
                let s2 = 2.0 + 8.0 * rng.random::<f64>();
                let relabelled = cf.outcome_at(&params, s2).expect("finite context");
                let physics = throw(&params, option, &real.executed_omega, s2).expect("finite input");
                for j in 0..2 {
                    assert!(
                        (relabelled[j] - physics.outcome[j]).abs() <= 1e-12 * (1.0 + physics.outcome[j].abs()),
                        "ω {:?}, s {s} → s′ {s2}: relabelled {relabelled:?}, physics {:?}",
                        real.executed_omega,
                        physics.outcome
                    );
                }
                let r = true_reward(&params, relabelled);
                assert!((r - physics.true_reward).abs() <= 1e-12 * (1.0 + r.abs()));
                checked += 1;
            }
            // At its own context the relabelled outcome is the real one.
            let own = cf.outcome_at(&params, s).expect("finite");
            assert!((own[0] - real.throw.outcome[0]).abs() <= 1e-12 && (own[1] - real.throw.outcome[1]).abs() <= 1e-12);
        }
    }
    assert_eq!(checked, 2 * 150 * 8);
}

#[test]
fn rejects_non_finite_input() {
    let params = BallParams::default();
    assert!(ContextFreeOutcome::new([f64::NAN, 0.0], 1.0).is_err());
    assert!(ContextFreeOutcome::new([0.0, 0.0], -1.0).is_err());
    let cf = ContextFreeOutcome::new([3.0, 0.2], 5.0).expect("finite");
    assert!(cf.outcome_at(&params, f64::INFINITY).is_err());
    // Δp′ at the hit point's own x is its height difference to the landscape there.
    let o = cf.outcome_at(&params, 3.0).expect("finite");
    assert!((o[0] - (params.goal(3.0)[1] - 0.2).abs()).abs() < 1e-15 && o[1] == 5.0);
}
