//! The surrogate of model-based improvement (`learner.model_iterations`, not the paper): the
//! forward model of the context-free outcome, and the score of an ω at a context through it.
//! Gating fits the models and sends them in every update's Dataset; the learner scores the ω it
//! draws with [`ball_score`]; gating's upper level can score options with it
//! (`gating.option_mean = "model"`).
//!
//! Per option k a least-squares model c(ω) ≈ Bᵀ φ(x(ω)) of the context-free outcome
//! c = (p_hit,x, p_hit,z, v0) of a throw (docs/TASKS.md), fitted to the option's latest
//! `gating.forward_model_window` throws. Its input x(ω) = (p, ṗ) ∈ R⁴ is the arm's release
//! state from the arm's own forward kinematics ([`prefhrl_ball::release_state`]) of the ω the
//! joint encoders measured ([`Outcome::measured_omega`]); φ(x) = (1, x, x_i x_j (i ≤ j)) has
//! 15 entries ([`ForwardModel::regressors`]). The model knows the robot's body, not the ball's
//! flight, the landscape or the goal; it never sees a reward.
//!
//! The [`Surrogate`] bundles, for the learner, these models and R̄ as a function of the outcome:
//! the preference model's weights of the [`RewardTable`] (or, for the true-reward reference,
//! the task's true reward R(o)).

use std::collections::VecDeque;

use faer::linalg::solvers::Solve;
use prefhrl_ball::{BallOption, BallParams, ContextFreeOutcome, release_state, true_reward};
use prefhrl_protocol::*;

/// Outputs of the ball's context-free outcome: p_hit,x, p_hit,z, v0.
pub const BALL_CONTEXT_FREE_LEN: usize = 3;

/// The forward model's input x(ω): the release state (p_x, p_z, ṗ_x, ṗ_z) of option k's arm.
pub fn ball_model_input(params: &BallParams, option: u32, omega: &[f64]) -> Option<[f64; 4]> {
    let option = BallOption::from_index(option as usize).ok()?;
    let w: [f64; 6] = omega.get(..6)?.try_into().ok()?;
    let (p, v) = release_state(params, option, &w);
    let x = [p[0], p[1], v[0], v[1]];
    x.iter().all(|v| v.is_finite()).then_some(x)
}

/// The latest throws of one option: (x(ω_measured), context-free outcome).
#[derive(Debug, Clone, Default)]
pub struct ThrowWindow {
    capacity: usize,
    throws: VecDeque<([f64; 4], [f64; BALL_CONTEXT_FREE_LEN])>,
}

impl ThrowWindow {
    pub fn new(capacity: usize) -> Self {
        ThrowWindow { capacity, throws: VecDeque::with_capacity(capacity + 1) }
    }

    pub fn push(&mut self, x: [f64; 4], c: [f64; BALL_CONTEXT_FREE_LEN]) {
        self.throws.push_back((x, c));
        while self.throws.len() > self.capacity {
            self.throws.pop_front();
        }
    }

    pub fn len(&self) -> usize {
        self.throws.len()
    }

    pub fn is_empty(&self) -> bool {
        self.throws.is_empty()
    }

    /// Ridge least squares B = (ΦᵀΦ + λI)⁻¹ Φᵀ C with λ = 1e-6 · tr(ΦᵀΦ)/F; `n_features` 0
    /// (no model) with fewer throws than regressors or a singular system.
    pub fn fit(&self) -> ForwardModel {
        let mut model = ForwardModel { n_features: 0, output_len: BALL_CONTEXT_FREE_LEN as u32, coefficients: [[0.0; MAX_CONTEXT_FREE_DIM]; MAX_FORWARD_FEATURES] };
        let mut phi = Vec::with_capacity(MAX_FORWARD_FEATURES);
        ForwardModel::regressors(&[0.0; 4], &mut phi);
        let f = phi.len();
        if self.throws.len() < f || f > MAX_FORWARD_FEATURES {
            return model;
        }
        let mut g = faer::Mat::<f64>::zeros(f, f);
        let mut b = faer::Mat::<f64>::zeros(f, BALL_CONTEXT_FREE_LEN);
        for (x, c) in &self.throws {
            ForwardModel::regressors(x, &mut phi);
            for i in 0..f {
                for j in 0..f {
                    g[(i, j)] += phi[i] * phi[j];
                }
                for (t, ct) in c.iter().enumerate() {
                    b[(i, t)] += phi[i] * ct;
                }
            }
        }
        let ridge = 1e-6 * (0..f).map(|i| g[(i, i)]).sum::<f64>() / f as f64;
        for i in 0..f {
            g[(i, i)] += ridge;
        }
        let Ok(llt) = g.llt(faer::Side::Lower) else { return model };
        let coef = llt.solve(&b);
        if (0..f).any(|i| (0..BALL_CONTEXT_FREE_LEN).any(|t| !coef[(i, t)].is_finite())) {
            return model;
        }
        for i in 0..f {
            for t in 0..BALL_CONTEXT_FREE_LEN {
                model.coefficients[i][t] = coef[(i, t)];
            }
        }
        model.n_features = f as u32;
        model
    }
}

/// R̄ (or R, for the true-reward reference) of the outcome the forward model of option k
/// predicts for ω at context s: o = (‖p_goal(s) − p̂_hit‖, v̂0) from ĉ = Bᵀφ(x(ω)).
pub fn ball_score(surrogate: &Surrogate, params: &BallParams, k: usize, omega: &[f64], s: f64, phi: &mut Vec<f64>) -> Option<f64> {
    let x = ball_model_input(params, k as u32, omega)?;
    let mut c = [0.0; 3];
    surrogate.forward.get(k)?.predict(&x, phi, &mut c)?;
    let free = ContextFreeOutcome::new([c[0], c[1]], c[2].max(0.0)).ok()?;
    let o = free.outcome_at(params, s).ok()?;
    let r = match surrogate.kind() {
        SurrogateKind::PreferenceMean => surrogate.preference_mean(&o),
        SurrogateKind::TrueReward => true_reward(params, o),
        SurrogateKind::None => return None,
    };
    r.is_finite().then_some(r)
}

/// Whether option k can be scored: a reward model and a fitted forward model.
pub fn can_score(surrogate: &Surrogate, k: usize) -> bool {
    surrogate.kind() != SurrogateKind::None && surrogate.forward.get(k).is_some_and(|f| f.n_features > 0)
}

/// Fills `s` with R̄ of the table (kind [`SurrogateKind::PreferenceMean`]) or the true-reward
/// kind, and the forward models. A table without weights (a model without preferences yet)
/// gives kind None: the learner then takes the paper's single step.
pub fn fill_surrogate(s: &mut Surrogate, table: &RewardTable, true_reward: bool, windows: &[ThrowWindow]) {
    s.kind = SurrogateKind::None as u32;
    if true_reward {
        s.kind = SurrogateKind::TrueReward as u32;
    } else if table.outcome_len > 0 && table.n_support > 0 {
        let (d, n) = (table.outcome_len as usize, table.n_support as usize);
        s.kind = SurrogateKind::PreferenceMean as u32;
        s.outcome_len = d as u32;
        s.n_support = n as u32;
        s.sigma_f = table.kernel_sigma_f;
        s.lengthscales = table.kernel_lengthscales;
        s.offset = 0.0;
        s.support[..n].copy_from_slice(&table.support[..n]);
        s.weights[..n].copy_from_slice(&table.weights[..n]);
    }
    for (slot, w) in s.forward.iter_mut().zip(windows) {
        *slot = w.fit();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};

    /// On an exactly quadratic map the fit recovers it (to round-off) and predicts it anywhere.
    #[test]
    fn the_fit_recovers_a_quadratic_map() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let truth = |x: &[f64; 4]| [1.0 + 2.0 * x[0] - x[2] * x[3] + 0.5 * x[1] * x[1], -0.3 * x[0] * x[2] + x[3], 4.0 + x[2] * x[2]];
        let mut w = ThrowWindow::new(60);
        for _ in 0..100 {
            let x: [f64; 4] = std::array::from_fn(|_| rng.random::<f64>() * 4.0 - 2.0);
            w.push(x, truth(&x));
        }
        assert_eq!(w.len(), 60);
        let m = w.fit();
        assert_eq!(m.n_features, 15);
        let (mut phi, mut out) = (Vec::new(), [0.0; 3]);
        for _ in 0..20 {
            let x: [f64; 4] = std::array::from_fn(|_| rng.random::<f64>() * 4.0 - 2.0);
            m.predict(&x, &mut phi, &mut out).unwrap();
            for (a, b) in out.iter().zip(truth(&x)) {
                assert!((a - b).abs() < 1e-4, "{a} vs {b}");
            }
        }
    }

    #[test]
    fn too_few_throws_give_no_model() {
        let mut w = ThrowWindow::new(80);
        for i in 0..14 {
            w.push([i as f64, 0.0, 1.0, 2.0], [0.0; 3]);
        }
        assert_eq!(w.fit().n_features, 0);
    }

    /// The model input is the release state of the task's own kinematics.
    #[test]
    fn the_input_is_the_release_state() {
        let p = BallParams::default();
        let w = [2.36, 0.1, -0.2, -2.0, -1.0, -0.5];
        let (pos, vel) = release_state(&p, BallOption::Left, &w);
        assert_eq!(ball_model_input(&p, 0, &w), Some([pos[0], pos[1], vel[0], vel[1]]));
        assert_eq!(ball_model_input(&p, 7, &w), None);
    }
}
