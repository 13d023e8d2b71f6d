//! Model-based policy improvement (`learner.model_iterations`, not the paper): C-REPS iterated
//! on ω the learner draws itself and scores through the [`Surrogate`] gating sends with each
//! update's [`Dataset`].
//!
//! One update of option k with N = `model_iterations`, V = `model_samples`:
//!
//! ```text
//! π⁰ = π_k
//! for n in 1..=N:
//!     D = the option's real rollouts (the dataset's rows, the REPS window)
//!       ∪ { (s_j, ω_j, R̄(o(ω_j, s_j))) : s_j one of the option's real contexts drawn at
//!           random, ω_j ~ πⁿ⁻¹(·|s_j), j ≤ V }
//!     πⁿ = C-REPS(πⁿ⁻¹, D; ε = model_epsilon, γ = model_max_entropy_decrease)
//! π_k ← πᴺ
//! ```
//!
//! o(ω, s) is the ball task's outcome at context s of the context-free outcome
//! c = (p_hit, v0) the option's forward model predicts for ω (gating's
//! [`ForwardModel`], on the arm's release state): o = (‖p_goal(s) − p_hit‖, v0)
//! ([`prefhrl_ball::ContextFreeOutcome::outcome_at`]). R̄ is the preference model's posterior
//! mean ([`Surrogate::preference_mean`]); for the true-reward reference, R(o).
//!
//! Each iteration moves the policy by at most ε in KL, so N iterations reach further than the
//! paper's single step on the same real data; the entropy bound keeps the search broad enough
//! for the next real rollouts to correct the model.

use prefhrl_ball::BallParams;
use prefhrl_policy::surrogate::{FittedModel, OutcomeScore, ball_outcome_with, ball_score_with, model_at};
use prefhrl_policy::tabulated::TabulatedReward;
use prefhrl_protocol::*;
use prefhrl_reps::{FeatureMap, LinearGaussianPolicy, RepsConfig, RepsError, RepsWorkspace, Sample, reps_update_grouped, reps_update_with_features};
use rand::{Rng, RngExt};

/// The settings of the model iterations of one run.
#[derive(Debug, Clone)]
pub struct ModelSearch {
    pub iterations: usize,
    pub samples: usize,
    pub reps: RepsConfig,
    pub params: BallParams,
    /// `learner.model_warm_eta`: each iteration after the first starts its temperature search
    /// at the previous iteration's η (normalised rewards) with first steps of this factor
    /// ([`RepsConfig::initial_eta`]), and every iteration's search aims its secant inside the
    /// KL band ([`RepsConfig::secant_in_band`]); `None`: the default search.
    pub warm_eta_factor: Option<f64>,
    /// `learner.model_outcomes`: `seen` scores a predicted outcome at its nearest point in the
    /// box of the outcomes the reward model has seen ([`RewardFunction::within_support`]),
    /// `answered` in the box of those an answered preference names
    /// ([`RewardFunction::within_answers`]), `any` as predicted.
    ///
    /// [`RewardFunction::within_support`]: prefhrl_policy::surrogate::RewardFunction::within_support
    /// [`RewardFunction::within_answers`]: prefhrl_policy::surrogate::RewardFunction::within_answers
    pub outcome_box: prefhrl_config::ModelOutcomes,
    /// `learner.model_outcome_margin`: with `answered`, the box widened by this fraction of
    /// its width on each side ([`RewardFunction::within_answers_by`]).
    ///
    /// [`RewardFunction::within_answers_by`]: prefhrl_policy::surrogate::RewardFunction::within_answers_by
    pub outcome_margin: f64,
    /// `learner.model_trend_penalty` κ: R̄ less κ posterior std of its trend away from the
    /// answered outcomes ([`RewardFunction::with_trend_penalty`]); 0: off.
    ///
    /// [`RewardFunction::with_trend_penalty`]: prefhrl_policy::surrogate::RewardFunction::with_trend_penalty
    pub trend_penalty: f64,
    /// `learner.model_dual = "newton"`: every iteration's temperature by Newton steps
    /// ([`prefhrl_reps::TemperatureSearch::Newton`]), each iteration after the first started at
    /// the previous iteration's η and ν (normalised rewards: [`RepsConfig::initial_eta`],
    /// [`RepsConfig::initial_nu`]); false: the paper update's bracketing search from η₀ and
    /// ν = 0.
    pub newton_dual: bool,
    /// `learner.model_dual = "newton_by_context"`: the REPS inner problem summed per context
    /// ([`prefhrl_reps::reps_update_grouped`]: each real context one group of draws, each real
    /// sample its own group).
    pub grouped_dual: bool,
    /// `learner.model_reward = "table"`: R̄ interpolated on a grid
    /// ([`prefhrl_policy::tabulated::TabulatedReward`], one per option and update); false, or a
    /// reward function it cannot tabulate: the exact kernel sum at every draw.
    pub reward_table: bool,
}

/// Why an update fell back to the paper's single step.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error("the dataset carries no surrogate (kind none: no preference fitted yet)")]
    NoSurrogate,
    #[error("option {0} has no forward model yet (fewer throws than regressors)")]
    NoForwardModel(usize),
    #[error("option {0} has no real rollout in the dataset")]
    NoContexts(usize),
    #[error("REPS on the model samples failed: {0}")]
    Reps(#[from] RepsError),
}

impl ModelSearch {
    /// π_k after the model iterations on `real` (the option's real REPS samples), and the KL
    /// of the last iteration's step. The model samples are drawn at `contexts` (the option's
    /// real contexts, all of them: where the upper level has used the option).
    pub fn improve<R: Rng + ?Sized>(
        &self,
        policy: &LinearGaussianPolicy,
        k: usize,
        real: &[Sample],
        contexts: &[f64],
        surrogate: &Surrogate,
        rng: &mut R,
        ws: &mut RepsWorkspace,
    ) -> Result<(LinearGaussianPolicy, f64), ModelError> {
        let Some(score) = OutcomeScore::of(surrogate) else { return Err(ModelError::NoSurrogate) };
        let score = match score {
            OutcomeScore::Preference(f) => OutcomeScore::Preference(match self.outcome_box {
                prefhrl_config::ModelOutcomes::Any => f,
                prefhrl_config::ModelOutcomes::Seen => f.within_support(),
                prefhrl_config::ModelOutcomes::Answered => f.within_answers_by(self.outcome_margin),
            }
            .with_trend_penalty(self.trend_penalty)),
            other => other,
        };
        let mut table = match (&score, self.reward_table) {
            (OutcomeScore::Preference(f), true) => TabulatedReward::new(f),
            _ => None,
        };
        if surrogate.forward.get(k).is_none_or(|f| !f.has_model()) {
            return Err(ModelError::NoForwardModel(k));
        }
        if contexts.is_empty() {
            return Err(ModelError::NoContexts(k));
        }
        let mut current = policy.clone();
        let mut kl = 0.0;
        let mut phi = Vec::with_capacity(MAX_FORWARD_FEATURES);
        let mut samples: Vec<Sample> = Vec::with_capacity(real.len() + self.samples);
        // The model that scores ω at each real context (a local model is refitted per
        // context, once per update: the models do not change between the iterations).
        let forward = &surrogate.forward[k];
        let mut models: Vec<Option<Option<FittedModel>>> = vec![None; contexts.len()];
        let mut reps = self.reps.clone();
        reps.secant_in_band |= self.warm_eta_factor.is_some();
        if self.newton_dual {
            reps.temperature_search = prefhrl_reps::TemperatureSearch::Newton;
        }
        // The real samples first, then the model samples' slots, reused across the iterations
        // (no allocation per draw): `used` slots hold this iteration's samples.
        samples.extend_from_slice(real);
        let dw = current.omega_dim();
        let mut z = vec![0.0; dw];
        // ψ(s) of every real context and of every sample, evaluated once per update (the
        // iterations keep the policy's features): `context_psi` row i is ψ(contexts[i]);
        // `design` holds the rows of `samples`, the real ones first, for the REPS update.
        let features = current.features().clone();
        let f = features.n_features();
        let mut context_psi = vec![0.0; contexts.len() * f];
        for (row, &s) in context_psi.chunks_exact_mut(f).zip(contexts) {
            features.eval_into(&[s], row);
        }
        let mut design = vec![0.0; (real.len() + self.samples) * f];
        for (row, sample) in design.chunks_exact_mut(f).zip(real) {
            if sample.context.len() == features.context_dim() {
                features.eval_into(&sample.context, row);
            }
        }
        // The samples' groups of equal ψ for the grouped dual: draw j at context i in group i,
        // real sample j in its own group contexts.len() + j.
        let mut groups: Vec<u32> = if self.grouped_dual { (0..real.len()).map(|j| (contexts.len() + j) as u32).collect() } else { Vec::new() };
        for _ in 0..self.iterations {
            let mut used = real.len();
            groups.truncate(real.len());
            for _ in 0..self.samples {
                let i = rng.random_range(0..contexts.len());
                let s = contexts[i];
                if used == samples.len() {
                    samples.push(Sample { context: vec![0.0], omega: vec![0.0; dw], reward: 0.0 });
                }
                let slot = &mut samples[used];
                slot.context[0] = s;
                let psi = &context_psi[i * f..(i + 1) * f];
                if current.sample_with_features(psi, rng, &mut z, &mut slot.omega).is_err() {
                    continue;
                }
                let Some(model) = models[i].get_or_insert_with(|| model_at(forward, s, &self.params)) else { continue };
                let scored = match table.as_mut() {
                    Some(t) => ball_outcome_with(model, &self.params, k, &slot.omega, s, &mut phi).map(|o| t.eval(&o)).filter(|r| r.is_finite()),
                    None => ball_score_with(model, &score, &self.params, k, &slot.omega, s, &mut phi),
                };
                if let Some(r) = scored {
                    slot.reward = r;
                    design[used * f..(used + 1) * f].copy_from_slice(psi);
                    used += 1;
                    if self.grouped_dual {
                        groups.push(i as u32);
                    }
                }
            }
            let report = if self.grouped_dual {
                reps_update_grouped(&current, &samples[..used], &design[..used * f], &groups, &reps, ws)?
            } else {
                reps_update_with_features(&current, &samples[..used], &design[..used * f], &reps, ws)?
            };
            if let Some(factor) = self.warm_eta_factor {
                reps.initial_eta = Some(report.eta_normalized);
                reps.initial_eta_factor = factor;
            }
            if self.newton_dual {
                reps.initial_eta = Some(report.eta_normalized);
                reps.initial_nu = Some(report.nu_normalized);
            }
            kl = report.kl;
            current = report.policy;
        }
        Ok((current, kl))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use prefhrl_ball::{BallOption, throw};
    use prefhrl_config::Config;
    use prefhrl_policy::surrogate::{ThrowWindow, ball_model_input, fill_surrogate};
    use rand::{RngExt, SeedableRng};

    /// Mean noise-free true reward of `n` throws of `policy` at each of `contexts`.
    fn expected_reward(policy: &LinearGaussianPolicy, contexts: &[f64], p: &BallParams, rng: &mut rand_chacha::ChaCha8Rng) -> f64 {
        let (mut acc, mut n) = (0.0, 0);
        for &s in contexts {
            for _ in 0..200 {
                let w = policy.sample(&[s], rng).unwrap();
                let w6: [f64; 6] = std::array::from_fn(|j| w[j]);
                acc += throw(p, BallOption::Left, &w6, s).map(|t| t.true_reward).unwrap_or(-10.0);
                n += 1;
            }
        }
        acc / n as f64
    }

    /// With the true-reward surrogate and a forward model fitted to throws of the initial
    /// policy, the model iterations raise the left option's expected true reward at the
    /// contexts they sample, and the last step stays within its KL bound ε.
    #[test]
    fn model_iterations_improve_the_policy_and_respect_the_kl_bound() {
        let config = Config::default();
        let p = config.ball_params();
        let policy = prefhrl_policy::initial_policies(&config).unwrap().remove(0);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let contexts = [3.0, 3.5, 4.0, 4.5, 5.0];
        let mut window = ThrowWindow::new(200);
        for i in 0..200 {
            let s = contexts[i % contexts.len()];
            let w = policy.sample(&[s], &mut rng).unwrap();
            let w6: [f64; 6] = std::array::from_fn(|j| w[j]);
            let t = throw(&p, BallOption::Left, &w6, s).unwrap();
            let c = prefhrl_ball::ContextFreeOutcome::of_throw(&t);
            window.push(s, ball_model_input(&p, 0, &w).unwrap(), [c.p_hit[0], c.p_hit[1], c.v0]);
        }
        let mut d = Dataset::boxed_zeroed();
        let table = RewardTable::boxed_zeroed();
        fill_surrogate(&mut d.surrogate, &table, true, &[window.clone(), window], None);
        let reps = RepsConfig { epsilon: 1.0, ridge: 1e-2, min_variance: vec![1e-4], max_entropy_decrease: Some(0.2), ..RepsConfig::default() };
        let search = ModelSearch { iterations: 5, samples: 500, reps, params: p.clone(), warm_eta_factor: None, outcome_box: prefhrl_config::ModelOutcomes::Any, outcome_margin: 0.0, trend_penalty: 0.0, newton_dual: false, grouped_dual: false, reward_table: false };
        let mut ws = RepsWorkspace::new();
        let (improved, kl) = search.improve(&policy, 0, &[], &contexts, &d.surrogate, &mut rng, &mut ws).unwrap();
        assert!(kl <= 1.0 + 1e-3, "the last step's KL {kl} exceeds ε = 1");
        let before = expected_reward(&policy, &contexts, &p, &mut rng);
        let after = expected_reward(&improved, &contexts, &p, &mut rng);
        assert!(after > before + 0.5, "expected true reward {before:.3} -> {after:.3}");
    }

    /// With a preference-model R̄ (an SE part on 150 support outcomes and a linear trend), the
    /// fast settings — the Newton temperature search warm-started across the iterations and the
    /// tabulated R̄ — give the same model iterations as the exact kernel sums and the bracketing
    /// search, from the same random stream (bounds in the test's comments).
    #[test]
    fn the_fast_dual_and_the_tabulated_reward_give_the_same_iterations() {
        let config = Config::default();
        let p = config.ball_params();
        let policy = prefhrl_policy::initial_policies(&config).unwrap().remove(0);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(6);
        let contexts = [3.0, 3.5, 4.0, 4.5, 5.0];
        let mut window = ThrowWindow::new(200);
        let mut d = Dataset::boxed_zeroed();
        let s = &mut d.surrogate;
        (s.outcome_len, s.n_support, s.sigma_f) = (2, 150, 1.0);
        s.lengthscales[..2].copy_from_slice(&[1.5, 3.0]);
        s.linear_slopes[..2].copy_from_slice(&[-0.8, -0.05]);
        for i in 0..200 {
            let sc = contexts[i % contexts.len()];
            let w = policy.sample(&[sc], &mut rng).unwrap();
            let w6: [f64; 6] = std::array::from_fn(|j| w[j]);
            let t = throw(&p, BallOption::Left, &w6, sc).unwrap();
            let c = prefhrl_ball::ContextFreeOutcome::of_throw(&t);
            window.push(sc, ball_model_input(&p, 0, &w).unwrap(), [c.p_hit[0], c.p_hit[1], c.v0]);
            if i < 150 {
                let o = c.outcome_at(&p, sc).unwrap();
                s.support[i][..2].copy_from_slice(&o);
                s.weights[i] = 0.3 * (rng.random::<f64>() - 0.5);
            }
        }
        let table = RewardTable::boxed_zeroed();
        let (support, weights, slopes) = (d.surrogate.support, d.surrogate.weights, d.surrogate.linear_slopes);
        fill_surrogate(&mut d.surrogate, &table, false, &[window.clone(), window], None);
        let s = &mut d.surrogate;
        (s.kind, s.outcome_len, s.n_support, s.sigma_f) = (SurrogateKind::PreferenceMean as u32, 2, 150, 1.0);
        s.lengthscales[..2].copy_from_slice(&[1.5, 3.0]);
        (s.support, s.weights, s.linear_slopes) = (support, weights, slopes);
        let reps = RepsConfig { epsilon: 2.0, ridge: 1e-2, min_variance: vec![1e-4], max_entropy_decrease: Some(0.2), ..RepsConfig::default() };
        let exact = ModelSearch { iterations: 1, samples: 500, reps, params: p.clone(), warm_eta_factor: None, outcome_box: prefhrl_config::ModelOutcomes::Any, outcome_margin: 0.0, trend_penalty: 0.0, newton_dual: false, grouped_dual: false, reward_table: false };
        let spread = policy.std_devs();
        // (the largest |Δ mean| at the contexts in initial stds, the largest |std ratio − 1|).
        let differ = |a: &ModelSearch, b: &ModelSearch| {
            let run = |search: &ModelSearch| {
                let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(17);
                search.improve(&policy, 0, &[], &contexts, &d.surrogate, &mut r, &mut RepsWorkspace::new()).unwrap().0
            };
            let (x, y) = (run(a), run(b));
            let dm = contexts.iter().flat_map(|&sc| x.mean(&[sc]).unwrap().into_iter().zip(y.mean(&[sc]).unwrap()).zip(spread.clone()).map(|((u, v), sd)| (u - v).abs() / sd).collect::<Vec<_>>()).fold(0.0, f64::max);
            let ds = x.std_devs().iter().zip(y.std_devs()).map(|(u, v)| (u / v - 1.0).abs()).fold(0.0, f64::max);
            (dm, ds, x)
        };
        let fast = |iterations| ModelSearch { iterations, newton_dual: true, reward_table: true, ..exact.clone() };
        // One iteration: the same step to 1e-3 of a std.
        let (dm, ds, one) = differ(&exact, &fast(1));
        assert!(dm < 1e-3 && ds < 1e-3, "one iteration: mean {dm:.2e} stds, std {ds:.2e}");
        let moved = policy.mean(&[4.0]).unwrap().iter().zip(one.mean(&[4.0]).unwrap()).zip(&spread).map(|((x, y), sd)| (x - y).abs() / sd).fold(0.0, f64::max);
        assert!(moved > 0.1, "the iteration moves the policy ({moved} initial stds)");
        // Five: the table alone still to 1e-3; with the Newton search the draws of later iterations
        // follow the slightly different policies (the differences grow ≈ 4× per iteration), to
        // 10 % of a std.
        let five = ModelSearch { iterations: 5, ..exact.clone() };
        let (dm, ds, _) = differ(&five, &ModelSearch { reward_table: true, ..five.clone() });
        assert!(dm < 1e-3 && ds < 1e-3, "five iterations, table: mean {dm:.2e} stds, std {ds:.2e}");
        let (dm, ds, _) = differ(&five, &fast(5));
        assert!(dm < 0.1 && ds < 0.1, "five iterations, both: mean {dm:.2e} stds, std {ds:.2e}");
    }

    #[test]
    fn without_a_surrogate_the_iterations_refuse() {
        let config = Config::default();
        let policy = prefhrl_policy::initial_policies(&config).unwrap().remove(0);
        let search = ModelSearch { iterations: 2, samples: 10, reps: RepsConfig::default(), params: config.ball_params(), warm_eta_factor: None, outcome_box: prefhrl_config::ModelOutcomes::Any, outcome_margin: 0.0, trend_penalty: 0.0, newton_dual: false, grouped_dual: false, reward_table: false };
        let d = Dataset::boxed_zeroed();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let r = search.improve(&policy, 0, &[], &[3.0], &d.surrogate, &mut rng, &mut RepsWorkspace::new());
        assert!(matches!(r, Err(ModelError::NoSurrogate)), "{r:?}");
    }
}
