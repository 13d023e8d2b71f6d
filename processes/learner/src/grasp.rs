//! Grasping's lower-level policies: one per grasp type, on the grasp location s ∈ R¹² (R¹³ with
//! `grasp.context_height`: s₁₃ = h, the object's perceived height above the table, m).
//!
//! **Initial policies** (published on Start): [`prefhrl_policy::initial`].
//!
//! **Features** from the first contexts: at the first REPS update (after the demonstrations),
//! before REPS runs, each option's features ψ(s) = (1, ψ_1(s), …, ψ_M(s)),
//! ψ_m(s) = exp(−½ Σ_d (s_d − c_{m,d})² / b_d²), are set by [`Features`]:
//! * **location** (`learner.grasp_features = "location"`, the default): the M centres c_m are
//!   drawn without replacement from the contexts of the option's real rollouts in the dataset
//!   (the demonstrations' grasp locations; M is capped by their number), with the learner's
//!   seeded RNG, and b_d = `learner.feature_bandwidth` × the standard deviation of those
//!   contexts along dimension d (at least 1 mm), so one bandwidth setting fits the position (m)
//!   and normal (unit) entries of s alike. An object the demonstrations do not show lies far
//!   from every centre (ψ_m ≈ 0), so it gets the bias ω, the type's common one.
//! * **height** (`"height"`): the centres lie on the perceived height alone, c_{m,13} = h_lo +
//!   (m − 1)(h_hi − h_lo)/(M − 1) over `learner.height_range` = [h_lo, h_hi] (M = 1: the midpoint),
//!   b_13 = `learner.height_bandwidth`, and the grasp-location entries do not count: b_d =
//!   [`IGNORED_BANDWIDTH`] for d ≤ 12 (|s_d| ≤ 2 there, so their factor is ≥ 1 − 2.4·10⁻¹¹).
//!   Every height, an object the demonstrations do not show included, then has features of
//!   its own: REPS fits its ω from its own rollouts (the bias is not shrunk, the centres'
//!   weights are, so a height without rollouts keeps the bias ω), and the value function of
//!   C-REPS's dual, on the same features, gives each height its own baseline.
//!
//! Either way the policy is still context-independent then, so this changes no density; REPS
//! then fits the weights.

use prefhrl_config::{Config, GraspFeatures};
use prefhrl_protocol::DatasetRow;
use prefhrl_reps::{ContextFeatures, LinearGaussianPolicy, RepsError};
use rand::Rng;

/// Dimension of the grasp location s (the context may add the perceived height).
pub const CONTEXT_DIM: usize = prefhrl_policy::initial::GRASP_CONTEXT_DIM;

/// Bandwidth (context units) of the grasp-location entries of s under height features: large
/// enough that they do not change a feature (module docs).
pub const IGNORED_BANDWIDTH: f64 = 1e6;

/// How the first update sets an option's features (module docs).
#[derive(Debug, Clone, PartialEq)]
pub enum Features {
    /// M centres from the option's first contexts, bandwidth `scale` × their spread.
    Location { m: usize, bandwidth_scale: f64 },
    /// M centres on the perceived height, evenly over `range` (m), bandwidth `bandwidth` (m).
    Height { m: usize, range: [f64; 2], bandwidth: f64 },
}

impl Features {
    /// The features a run's configuration asks for (`learner.features`, `feature_bandwidth`,
    /// `grasp_features`, `height_range`, `height_bandwidth`; validated by prefhrl-config).
    pub fn from_config(config: &Config) -> Self {
        let l = &config.learner;
        match l.grasp_features {
            GraspFeatures::Location => Features::Location { m: l.features as usize, bandwidth_scale: l.feature_bandwidth },
            GraspFeatures::Height => Features::Height { m: l.features as usize, range: l.height_range, bandwidth: l.height_bandwidth },
        }
    }
}

/// `policy` with its features set for option `k` by `features` (module docs), keeping its mean
/// and covariance; `None` if it is not context-independent or (location features) `k` has no
/// context yet, or (height features) the policy's context has no height entry.
pub fn refeature<R: Rng + ?Sized>(
    policy: &LinearGaussianPolicy,
    rows: &[DatasetRow],
    k: usize,
    features: &Features,
    rng: &mut R,
) -> Option<Result<LinearGaussianPolicy, RepsError>> {
    let (d, c) = (policy.omega_dim(), policy.context_dim());
    if c < CONTEXT_DIM || policy.weights()[d..].iter().any(|&w| w != 0.0) {
        return None;
    }
    let built = match *features {
        Features::Location { m, bandwidth_scale } => {
            let contexts: Vec<&[f64]> = rows.iter().filter(|r| r.option as usize == k && r.is_real()).map(|r| &r.context[..c]).collect();
            if contexts.is_empty() {
                return None;
            }
            let n = contexts.len() as f64;
            let bandwidth: Vec<f64> = (0..c)
                .map(|j| {
                    let mean = contexts.iter().map(|s| s[j]).sum::<f64>() / n;
                    let sd = (contexts.iter().map(|s| (s[j] - mean).powi(2)).sum::<f64>() / n).sqrt();
                    bandwidth_scale * sd.max(1e-3)
                })
                .collect();
            ContextFeatures::from_context_samples(&contexts, m.min(contexts.len()), bandwidth, rng)
        }
        Features::Height { m, range: [lo, hi], bandwidth } => {
            if c <= CONTEXT_DIM {
                return None;
            }
            let mut centres = vec![0.0; m * c];
            for i in 0..m {
                centres[i * c + CONTEXT_DIM] = if m == 1 { 0.5 * (lo + hi) } else { lo + (hi - lo) * i as f64 / (m - 1) as f64 };
            }
            let mut b = vec![IGNORED_BANDWIDTH; c];
            b[CONTEXT_DIM] = bandwidth;
            ContextFeatures::new(c, centres, b)
        }
    };
    let result = built.and_then(|f| {
        let mut w = vec![0.0; (1 + f.n_centres()) * d];
        w[..d].copy_from_slice(&policy.weights()[..d]);
        LinearGaussianPolicy::from_parts(f, w, policy.covariance().to_vec())
    });
    Some(result)
}

#[cfg(test)]
mod tests {
    use super::*;
    use prefhrl_config::Config;
    use prefhrl_policy::initial_policies;
    use prefhrl_protocol::{MAX_CONTEXT_DIM, MAX_OMEGA_DIM};
    use prefhrl_reps::FeatureMap;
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
        let loc = Features::Location { m: 4, bandwidth_scale: 3.0 };
        let q = refeature(&p, &rows, 1, &loc, &mut rng).unwrap().unwrap();
        assert_eq!(q.n_features(), 5);
        let s = [0.02, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        assert_eq!(q.mean(&s).unwrap(), p.mean(&s).unwrap());
        assert_eq!(q.covariance(), p.covariance());
        for m in 1..=4 {
            assert!(rows.iter().any(|r| &r.context[..12] == q.features().centre(m).unwrap()));
        }
        assert!(refeature(&p, &rows, 0, &loc, &mut rng).is_none(), "no contexts of option 0");
        assert!(refeature(&q, &rows, 1, &loc, &mut rng).is_some(), "still context-independent");
    }

    /// Height features: the policy keeps its density, its features depend on the height
    /// entry alone, and REPS then gives an object height the demonstrations never showed its
    /// own ω: with the demonstrations' contexts at 5–6 cm and rollouts at 2 cm whose best ω
    /// lies 8 mm higher than the demonstrations', at the same grasp locations, a weighted fit
    /// moves the mean at 2 cm there and keeps it at 5–6 cm; the default location features on the
    /// 12-D s cannot tell the heights apart.
    #[test]
    fn height_features_give_an_undemonstrated_height_its_own_omega() {
        let mut c = Config::default();
        c.run.task = prefhrl_config::Task::Grasp;
        c.grasp.context_height = true;
        c.learner.features = 10;
        c.learner.grasp_features = GraspFeatures::Height;
        c.learner.height_range = [0.02, 0.2];
        c.learner.height_bandwidth = 0.01;
        let p = initial_policies(&c).unwrap().remove(0);
        assert_eq!(p.context_dim(), 13);
        let row = |h: f64, loc: f64| {
            let mut r = DatasetRow { option: 0, kind: 0, context: [0.0; MAX_CONTEXT_DIM], omega: [0.0; MAX_OMEGA_DIM], reward: 0.0 };
            r.context[0] = loc;
            r.context[12] = h;
            r
        };
        let rows: Vec<DatasetRow> = (0..12).map(|i| row(if i < 6 { 0.06 } else { 0.05 }, 0.01 * i as f64)).collect();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let q = refeature(&p, &rows, 0, &Features::from_config(&c), &mut rng).unwrap().unwrap();
        assert_eq!(q.n_features(), 11);
        let mut s = [0.0; 13];
        s[12] = 0.02;
        assert_eq!(q.mean(&s).unwrap(), p.mean(&s).unwrap());
        let mut far = s;
        far[..12].copy_from_slice(&[0.3, -0.2, 0.1, 1.0, -1.0, 0.5, 0.2, 0.2, -0.1, -0.7, 0.7, 0.0]);
        let (a, b) = (q.features().eval(&s).unwrap(), q.features().eval(&far).unwrap());
        assert!(a.iter().zip(&b).all(|(x, y)| (x - y).abs() < 1e-9), "the location entries do not count");
        assert!(refeature(&q, &rows, 0, &Features::from_config(&c), &mut rng).is_some());
        let mut twelve = c.clone();
        twelve.grasp.context_height = false;
        let p12 = initial_policies(&twelve).unwrap().remove(0);
        assert!(refeature(&p12, &rows, 0, &Features::from_config(&c), &mut rng).is_none(), "no height entry");

        // Weighted ML on the demonstrations (ω₀ = 0.10 at 5–6 cm) and on rollouts at 2 cm
        // (ω₀ = 0.108), equal weights: the means at each height follow their own rollouts.
        // The rollouts' grasp locations are the same at every height (a flat block matched by
        // the demonstrations' parts lies where they do).
        let fit = |policy: &LinearGaussianPolicy| {
            let mut samples = Vec::new();
            for h in [0.06, 0.05, 0.02] {
                for j in 0..6 {
                    let mut s = vec![0.0; policy.context_dim()];
                    s[0] = 0.01 * (2 * j) as f64;
                    if let Some(x) = s.get_mut(12) {
                        *x = h;
                    }
                    let mut w = policy.mean(&s).unwrap();
                    w[0] = if h == 0.02 { 0.108 } else { 0.10 };
                    samples.push(prefhrl_reps::Sample { context: s, omega: w, reward: 0.0 });
                }
            }
            let cfg = crate::reps_config(&c);
            prefhrl_reps::fit_weighted_ml(policy.features(), &samples, &vec![1.0; samples.len()], &cfg, None).unwrap()
        };
        let at = |policy: &LinearGaussianPolicy, h: f64| {
            let mut s = vec![0.0; policy.context_dim()];
            if let Some(x) = s.get_mut(12) {
                *x = h;
            }
            policy.mean(&s).unwrap()[0]
        };
        let fitted = fit(&q);
        assert!((at(&fitted, 0.02) - 0.108).abs() < 1e-3, "2 cm: {}", at(&fitted, 0.02));
        assert!((at(&fitted, 0.055) - 0.10).abs() < 1e-3, "5.5 cm: {}", at(&fitted, 0.055));
        // The default, location features on the 12-D s: the three heights share their locations,
        // so 2 cm gets the mixture of the heights' ω, not its own.
        let mut loc_c = c.clone();
        (loc_c.grasp.context_height, loc_c.learner.grasp_features) = (false, GraspFeatures::Location);
        let loc = refeature(&p12, &rows, 0, &Features::from_config(&loc_c), &mut rng).unwrap().unwrap();
        let loc_fit = fit(&loc);
        assert!((at(&loc_fit, 0.02) - 0.108).abs() > 2e-3, "location features: {}", at(&loc_fit, 0.02));
    }
}
