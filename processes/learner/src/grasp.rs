//! Grasping's lower-level policies: one per grasp type, on the 12-D grasp location s.
//!
//! **Initial policies** (published on Start): [`prefhrl_policy::initial`].
//!
//! **Features** from the first contexts: at the first REPS update (after the demonstrations),
//! before REPS runs, each option's M centres are drawn without replacement from the contexts of
//! its real rollouts in the dataset (the demonstrations' grasp locations; M is capped by their
//! number), with the learner's seeded RNG, and bandwidth b_d = `learner.feature_bandwidth` × the
//! standard deviation of those contexts along dimension d (at least 1 mm), so one bandwidth
//! setting fits the position (m) and normal (unit) entries of s alike. The policy is still
//! context-independent then, so this changes no density; REPS then fits the weights.

use prefhrl_protocol::DatasetRow;
use prefhrl_reps::{ContextFeatures, LinearGaussianPolicy, RepsError};
use rand::Rng;

/// Dimension of the grasp location s.
pub const CONTEXT_DIM: usize = prefhrl_policy::initial::GRASP_CONTEXT_DIM;

/// `policy` with its features re-centred on option `k`'s real contexts in `rows` (module docs),
/// keeping its mean and covariance; `None` if it is not context-independent or `k` has no
/// context yet.
pub fn refeature<R: Rng + ?Sized>(
    policy: &LinearGaussianPolicy,
    rows: &[DatasetRow],
    k: usize,
    m: usize,
    bandwidth_scale: f64,
    rng: &mut R,
) -> Option<Result<LinearGaussianPolicy, RepsError>> {
    let d = policy.omega_dim();
    if policy.context_dim() != CONTEXT_DIM || policy.weights()[d..].iter().any(|&w| w != 0.0) {
        return None;
    }
    let contexts: Vec<&[f64]> = rows.iter().filter(|r| r.option as usize == k && r.is_real()).map(|r| &r.context[..CONTEXT_DIM]).collect();
    if contexts.is_empty() {
        return None;
    }
    let n = contexts.len() as f64;
    let bandwidth: Vec<f64> = (0..CONTEXT_DIM)
        .map(|j| {
            let mean = contexts.iter().map(|c| c[j]).sum::<f64>() / n;
            let sd = (contexts.iter().map(|c| (c[j] - mean).powi(2)).sum::<f64>() / n).sqrt();
            bandwidth_scale * sd.max(1e-3)
        })
        .collect();
    let result = ContextFeatures::from_context_samples(&contexts, m.min(contexts.len()), bandwidth, rng).and_then(|features| {
        let mut w = vec![0.0; features_len(&features) * d];
        w[..d].copy_from_slice(&policy.weights()[..d]);
        LinearGaussianPolicy::from_parts(features, w, policy.covariance().to_vec())
    });
    Some(result)
}

fn features_len(f: &ContextFeatures) -> usize {
    1 + f.n_centres()
}

#[cfg(test)]
mod tests {
    use super::*;
    use prefhrl_config::Config;
    use prefhrl_policy::initial_policies;
    use prefhrl_protocol::{MAX_CONTEXT_DIM, MAX_OMEGA_DIM};
    use rand::SeedableRng;

    #[test]
    fn per_dimension_floors_reach_the_initial_policies_and_reps() {
        let mut c = Config::default();
        c.run.task = prefhrl_config::Task::Grasp;
        c.learner.min_std_per_dim = vec![0.002, 0.002, 0.002, 0.002, 0.002, 0.002, 0.05, 0.05, 0.05, 0.05];
        for p in initial_policies(&c).unwrap() {
            for d in 0..prefhrl_policy::initial::GRASP_OMEGA_DIM {
                assert!(p.std_devs()[d] >= c.learner.min_std_per_dim[d] - 1e-15, "dimension {d}");
            }
            // The quaternion entries start at least at their 0.05 floor, far above min_std.
            assert!(p.std_devs()[6..].iter().all(|&s| s >= 0.05 - 1e-15));
        }
        let reps = crate::reps_config(&c);
        assert_eq!(reps.min_variance, c.learner.min_std_per_dim.iter().map(|v| v * v).collect::<Vec<_>>());
        c.learner.min_std_per_dim.clear();
        assert_eq!(crate::reps_config(&c).min_variance, vec![c.learner.min_std * c.learner.min_std]);
    }

    #[test]
    fn refeaturing_keeps_the_density_and_centres_on_the_contexts() {
        let mut c = Config::default();
        c.run.task = prefhrl_config::Task::Grasp;
        c.learner.features = 4;
        let p = initial_policies(&c).unwrap().remove(1);
        let rows: Vec<DatasetRow> = (0..6)
            .map(|i| {
                let mut r = DatasetRow { option: 1, kind: 0, context: [0.0; MAX_CONTEXT_DIM], omega: [0.0; MAX_OMEGA_DIM], reward: 0.0 };
                r.context[0] = 0.01 * i as f64;
                r.context[5] = 1.0;
                r
            })
            .collect();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let q = refeature(&p, &rows, 1, 4, 3.0, &mut rng).unwrap().unwrap();
        assert_eq!(q.n_features(), 5);
        let s = [0.02, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        assert_eq!(q.mean(&s).unwrap(), p.mean(&s).unwrap());
        assert_eq!(q.covariance(), p.covariance());
        for m in 1..=4 {
            assert!(rows.iter().any(|r| &r.context[..12] == q.features().centre(m).unwrap()));
        }
        assert!(refeature(&p, &rows, 0, 4, 3.0, &mut rng).is_none(), "no contexts of option 0");
        assert!(refeature(&q, &rows, 1, 4, 3.0, &mut rng).is_some(), "still context-independent");
    }
}
