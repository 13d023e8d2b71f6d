//! The initial lower-level policies of a run (published by the learner on Start; gating's tests
//! build the same ones).
//!
//! # Ball throwing
//! Context-independent (zero weights on the context features), the means and standard
//! deviations of docs/TASKS.md per base (`prefhrl_ball::BallParams::initial_policy_means` /
//! `initial_policy_stds`).
//!
//! # Grasping
//! One per grasp type, on the 12-D grasp location s (13-D with `grasp.context_height`, whose last
//! entry is the perceived object height): context-independent, the mean of the
//! type's demonstrations' ω (the run's demonstrations, [`prefhrl_grasp::demonstrations_of`],
//! quaternion signs aligned) and per ω dimension the standard deviation of the demonstrations
//! plus a floor, √(σ_demo² + σ_min²) (σ_min: `learner.min_std_per_dim`, or `learner.min_std` for
//! every dimension). Their features are provisional (M centres at s = 0, unit bandwidth; the
//! weights on them are zero): the learner re-centres them on the first contexts.

use prefhrl_ball::BallParams;
use prefhrl_config::{Config, Task};
use prefhrl_grasp::GraspType;
use prefhrl_reps::{ContextFeatures, LinearGaussianPolicy};

use crate::PolicyError;

/// The initial lower-level policies of a run, one per option, and their feature map.
/// Grasping: [`grasp_initial_policies`] (the demonstrations' ω statistics).
///
/// The M feature centres are spread evenly over the context range (a deterministic replacement for
/// "M random context samples" that covers the 1-D ball context uniformly), with bandwidth
/// `learner.feature_bandwidth`.
pub fn initial_policies(config: &Config) -> Result<Vec<LinearGaussianPolicy>, PolicyError> {
    if config.run.task == Task::Grasp {
        return grasp_initial_policies(config);
    }
    let ball = BallParams::default();
    let m = config.learner.features as usize;
    let [lo, hi] = config.ball.context_range;
    let centres: Vec<f64> = (0..m).map(|i| if m == 1 { 0.5 * (lo + hi) } else { lo + (hi - lo) * i as f64 / (m - 1) as f64 }).collect();
    let features = ContextFeatures::new(1, centres, vec![config.learner.feature_bandwidth])?;
    (0..config.ball.options as usize)
        .map(|k| Ok(LinearGaussianPolicy::context_independent(features.clone(), &ball.initial_policy_means[k], &ball.initial_policy_stds[k])?))
        .collect()
}

/// Dimension of the grasp location s (the run's context has one more entry, the perceived
/// object height, with `grasp.context_height`: `Config::dims`).
pub const GRASP_CONTEXT_DIM: usize = 12;
/// Dimension of the grasp ω.
pub const GRASP_OMEGA_DIM: usize = 10;

/// Per-dimension mean and standard deviation (with the per-dimension floor) of ω over
/// demonstrations.
pub fn demo_statistics(omegas: &[[f64; GRASP_OMEGA_DIM]], floor: &[f64]) -> ([f64; GRASP_OMEGA_DIM], [f64; GRASP_OMEGA_DIM]) {
    let n = omegas.len().max(1) as f64;
    let mut mean = [0.0; GRASP_OMEGA_DIM];
    let mut std = [0.0; GRASP_OMEGA_DIM];
    for d in 0..GRASP_OMEGA_DIM {
        mean[d] = omegas.iter().map(|w| w[d]).sum::<f64>() / n;
        let var = omegas.iter().map(|w| (w[d] - mean[d]).powi(2)).sum::<f64>() / n;
        std[d] = (var + floor[d] * floor[d]).sqrt();
    }
    (mean, std)
}

/// The initial policies of a grasping run (module docs, "Grasping").
pub fn grasp_initial_policies(config: &Config) -> Result<Vec<LinearGaussianPolicy>, PolicyError> {
    let m = config.learner.features as usize;
    let c = config.dims().context as usize;
    let features = ContextFeatures::new(c, vec![0.0; m * c], vec![1.0; c])?;
    let per_type = config.grasp.demonstrations_per_type as usize;
    GraspType::ALL
        .iter()
        .map(|&t| {
            let omegas: Vec<[f64; GRASP_OMEGA_DIM]> = prefhrl_grasp::demonstrations_of(t, per_type).iter().map(|d| d.omega).collect();
            if omegas.is_empty() {
                return Err(PolicyError::NoDemonstrations(t));
            }
            let (mean, std) = demo_statistics(&omegas, &config.learner.std_floors(GRASP_OMEGA_DIM));
            Ok(LinearGaussianPolicy::context_independent(features.clone(), &mean, &std)?)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn initial_policies_are_the_demonstrations_statistics() {
        let mut c = Config::default();
        c.run.task = prefhrl_config::Task::Grasp;
        let ps = grasp_initial_policies(&c).unwrap();
        assert_eq!(ps.len(), 3);
        for (p, t) in ps.iter().zip(GraspType::ALL) {
            let omegas: Vec<_> = prefhrl_grasp::demonstrations_of(t, 12).iter().map(|d| d.omega).collect();
            let (mean, std) = demo_statistics(&omegas, &c.learner.std_floors(GRASP_OMEGA_DIM));
            let m = p.mean(&[0.3; 12]).unwrap();
            for d in 0..10 {
                assert!((m[d] - mean[d]).abs() < 1e-12);
                assert!((p.std_devs()[d] - std[d]).abs() < 1e-12);
                assert!(std[d] >= c.learner.min_std);
            }
        }
    }

    #[test]
    fn ball_initial_policies_are_the_task_s() {
        let c = Config::default();
        let ps = initial_policies(&c).unwrap();
        let ball = BallParams::default();
        assert_eq!(ps.len(), 2);
        for (k, p) in ps.iter().enumerate() {
            for s in [2.0, 6.0, 10.0] {
                assert_eq!(p.mean(&[s]).unwrap(), ball.initial_policy_means[k].to_vec());
            }
            for d in 0..6 {
                assert!((p.std_devs()[d] - ball.initial_policy_stds[k][d]).abs() < 1e-12);
            }
        }
    }
}
