//! A small bound-constrained L-BFGS minimiser (projected L-BFGS with an Armijo backtracking
//! line search), shared with the preference-GP crate.
//!
//! Problem: `min f(x)` subject to `lower ≤ x ≤ upper` (bounds may be infinite).
//!
//! Each iteration:
//! 1. the *projected gradient* `P(x − ∇f) − x` is tested against `pgtol` (∞-norm);
//! 2. variables at a bound whose gradient pushes outward form the active set and are frozen;
//! 3. the search direction `d = −H ∇f` over the free variables comes from the usual L-BFGS
//!    two-loop recursion with `H₀ = (sᵀy / yᵀy) I`; components that would leave the box from a
//!    bound are zeroed, and if `d` is not a descent direction the memory is dropped and the
//!    projected steepest-descent direction is used instead;
//! 4. the first trial step is 1 (for steepest descent `1/‖d‖_∞`, at most 1), shortened so that
//!    `α ‖d‖_∞ ≤ max_step`; the step `x(α) = P(x + α d)` is accepted when
//!    `f(x(α)) ≤ f(x) + c₁ ∇f(x)ᵀ (x(α) − x)` (Armijo), backtracking `α` with a safeguarded
//!    quadratic interpolation (`α ← clamp(α_q, 0.1α, 0.5α)`); non-finite trial values count as
//!    failures, so an objective may return `+∞`/NaN outside its domain;
//! 5. the pair `(s, y)` is stored if `sᵀy > 1e-10 ‖s‖‖y‖` (curvature condition).
//!
//! Termination: projected-gradient tolerance, relative function change `ftol`, iteration or
//! evaluation budget, or a failed line search (the best point so far is always returned).

use std::collections::VecDeque;

/// Options of [`minimize`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LbfgsOptions {
    /// Number of stored correction pairs `m`. Default 10.
    pub memory: usize,
    /// Maximum number of iterations. Default 500.
    pub max_iter: usize,
    /// Maximum number of objective evaluations (including the first). Default 2000.
    pub max_evals: usize,
    /// Stop when `‖P(x − ∇f) − x‖_∞ ≤ pgtol`. Default `1e-6`.
    pub pgtol: f64,
    /// Stop when `f_k − f_{k+1} ≤ ftol · max(|f_k|, |f_{k+1}|, 1)`. Default `1e-12`.
    pub ftol: f64,
    /// Armijo constant `c₁`. Default `1e-4`.
    pub c1: f64,
    /// Maximum backtracking steps per line search. Default 40.
    pub max_line_search: usize,
    /// Largest trial step `‖x(α) − x‖_∞` of one iteration. Default `∞`.
    pub max_step: f64,
}

impl Default for LbfgsOptions {
    fn default() -> Self {
        Self {
            memory: 10,
            max_iter: 500,
            max_evals: 2000,
            pgtol: 1e-6,
            ftol: 1e-12,
            c1: 1e-4,
            max_line_search: 40,
            max_step: f64::INFINITY,
        }
    }
}

/// Why [`minimize`] stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Termination {
    /// Projected gradient below `pgtol`.
    ProjectedGradient,
    /// Relative decrease below `ftol`.
    FunctionChange,
    /// `max_iter` reached.
    MaxIterations,
    /// `max_evals` reached.
    MaxEvaluations,
    /// No acceptable step along the steepest-descent direction.
    LineSearchFailed,
}

/// Result of [`minimize`].
#[derive(Debug, Clone, PartialEq)]
pub struct LbfgsReport {
    /// Best point found (inside the bounds).
    pub x: Vec<f64>,
    /// `f(x)`.
    pub f: f64,
    /// Gradient at `x`.
    pub grad: Vec<f64>,
    /// `‖P(x − ∇f) − x‖_∞` at `x`.
    pub projected_grad_norm: f64,
    /// Iterations performed.
    pub iterations: usize,
    /// Objective evaluations performed.
    pub evaluations: usize,
    /// Stopping reason.
    pub termination: Termination,
}

/// Errors of [`minimize`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum OptimizeError {
    /// `x0`, `lower` and `upper` must have the same length.
    #[error("dimension mismatch: {what} has length {got}, expected {expected}")]
    DimensionMismatch {
        /// Which argument.
        what: &'static str,
        /// Required length.
        expected: usize,
        /// Given length.
        got: usize,
    },
    /// `lower[i] > upper[i]` or a bound is NaN.
    #[error("invalid bounds at index {index}: [{lower}, {upper}]")]
    InvalidBounds {
        /// Index of the bad pair.
        index: usize,
        /// Lower bound.
        lower: f64,
        /// Upper bound.
        upper: f64,
    },
    /// The objective or its gradient is not finite at the (projected) start.
    #[error("objective is not finite at the start point (f = {f})")]
    NonFiniteStart {
        /// Value returned at the start.
        f: f64,
    },
    /// Option out of range.
    #[error("invalid option: {0}")]
    InvalidOptions(&'static str),
}

#[inline]
fn project(x: &mut [f64], lower: &[f64], upper: &[f64]) {
    for ((xi, &l), &u) in x.iter_mut().zip(lower).zip(upper) {
        *xi = xi.clamp(l, u);
    }
}

fn projected_grad_norm(x: &[f64], g: &[f64], lower: &[f64], upper: &[f64]) -> f64 {
    let mut m: f64 = 0.0;
    for i in 0..x.len() {
        let p = (x[i] - g[i]).clamp(lower[i], upper[i]) - x[i];
        m = m.max(p.abs());
    }
    m
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Minimises `f` over the box `[lower, upper]` starting from `x0` (projected into the box).
///
/// `f(x, grad)` returns `f(x)` and writes `∇f(x)` into `grad`. It may return a non-finite value
/// to reject a point (the line search then backtracks).
pub fn minimize(
    mut f: impl FnMut(&[f64], &mut [f64]) -> f64,
    x0: &[f64],
    lower: &[f64],
    upper: &[f64],
    opts: &LbfgsOptions,
) -> Result<LbfgsReport, OptimizeError> {
    let n = x0.len();
    if lower.len() != n {
        return Err(OptimizeError::DimensionMismatch { what: "lower", expected: n, got: lower.len() });
    }
    if upper.len() != n {
        return Err(OptimizeError::DimensionMismatch { what: "upper", expected: n, got: upper.len() });
    }
    for i in 0..n {
        if !(lower[i] <= upper[i]) {
            return Err(OptimizeError::InvalidBounds { index: i, lower: lower[i], upper: upper[i] });
        }
    }
    if opts.memory == 0 {
        return Err(OptimizeError::InvalidOptions("memory must be at least 1"));
    }
    if !(opts.c1 > 0.0 && opts.c1 < 1.0) {
        return Err(OptimizeError::InvalidOptions("c1 must lie in (0, 1)"));
    }
    if x0.iter().any(|v| v.is_nan()) {
        return Err(OptimizeError::NonFiniteStart { f: f64::NAN });
    }

    let mut x = x0.to_vec();
    project(&mut x, lower, upper);
    let mut g = vec![0.0; n];
    let mut fx = f(&x, &mut g);
    let mut evals = 1usize;
    if !fx.is_finite() || g.iter().any(|v| !v.is_finite()) {
        return Err(OptimizeError::NonFiniteStart { f: fx });
    }

    let mut s_hist: VecDeque<Vec<f64>> = VecDeque::with_capacity(opts.memory);
    let mut y_hist: VecDeque<Vec<f64>> = VecDeque::with_capacity(opts.memory);
    let mut rho_hist: VecDeque<f64> = VecDeque::with_capacity(opts.memory);
    let mut d = vec![0.0; n];
    let mut alpha_buf = vec![0.0; opts.memory];
    let mut x_new = vec![0.0; n];
    let mut g_new = vec![0.0; n];
    let mut free = vec![true; n];
    let mut iter = 0usize;

    let termination = loop {
        let pg = projected_grad_norm(&x, &g, lower, upper);
        if pg <= opts.pgtol {
            break Termination::ProjectedGradient;
        }
        if iter >= opts.max_iter {
            break Termination::MaxIterations;
        }
        if evals >= opts.max_evals {
            break Termination::MaxEvaluations;
        }
        for i in 0..n {
            free[i] = !((x[i] <= lower[i] && g[i] > 0.0) || (x[i] >= upper[i] && g[i] < 0.0));
        }

        let mut accepted = false;
        let mut f_new = fx;
        // First attempt with the quasi-Newton direction; on failure retry once with steepest
        // descent after dropping the memory.
        for attempt in 0..2 {
            let use_memory = attempt == 0 && !s_hist.is_empty();
            if attempt == 1 {
                s_hist.clear();
                y_hist.clear();
                rho_hist.clear();
            }
            // d = −H q, q = masked gradient.
            for i in 0..n {
                d[i] = if free[i] { g[i] } else { 0.0 };
            }
            if use_memory {
                let k = s_hist.len();
                for j in (0..k).rev() {
                    let a = rho_hist[j] * dot(&s_hist[j], &d);
                    alpha_buf[j] = a;
                    for i in 0..n {
                        d[i] -= a * y_hist[j][i];
                    }
                }
                let (s, y) = (&s_hist[k - 1], &y_hist[k - 1]);
                let gamma = dot(s, y) / dot(y, y);
                for v in d.iter_mut() {
                    *v *= gamma;
                }
                for j in 0..k {
                    let b = rho_hist[j] * dot(&y_hist[j], &d);
                    for i in 0..n {
                        d[i] += (alpha_buf[j] - b) * s_hist[j][i];
                    }
                }
            }
            for i in 0..n {
                d[i] = -d[i];
                if !free[i]
                    || (x[i] <= lower[i] && d[i] < 0.0)
                    || (x[i] >= upper[i] && d[i] > 0.0)
                {
                    d[i] = 0.0;
                }
            }
            let gd = dot(&g, &d);
            if !(gd < 0.0) {
                if use_memory {
                    continue;
                }
                break;
            }
            let mut step = if use_memory {
                1.0
            } else {
                let dn = d.iter().fold(0.0f64, |m, v| m.max(v.abs()));
                if dn > 0.0 { (1.0 / dn).min(1.0) } else { 1.0 }
            };
            let dn = d.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            if step * dn > opts.max_step {
                step = opts.max_step / dn;
            }
            for _ in 0..opts.max_line_search {
                if evals >= opts.max_evals {
                    break;
                }
                for i in 0..n {
                    x_new[i] = x[i] + step * d[i];
                }
                project(&mut x_new, lower, upper);
                let dx_g: f64 = (0..n).map(|i| (x_new[i] - x[i]) * g[i]).sum();
                if !(dx_g < 0.0) {
                    // Step too small to change x in floating point.
                    break;
                }
                f_new = f(&x_new, &mut g_new);
                evals += 1;
                if f_new.is_finite()
                    && g_new.iter().all(|v| v.is_finite())
                    && f_new <= fx + opts.c1 * dx_g
                {
                    accepted = true;
                    break;
                }
                // Safeguarded quadratic interpolation along the (unprojected) ray.
                let next = if f_new.is_finite() {
                    let denom = 2.0 * (f_new - fx - step * gd);
                    if denom > 0.0 { -gd * step * step / denom } else { 0.5 * step }
                } else {
                    0.1 * step
                };
                step = next.clamp(0.1 * step, 0.5 * step);
            }
            if accepted || !use_memory {
                break;
            }
        }
        if !accepted {
            break if evals >= opts.max_evals {
                Termination::MaxEvaluations
            } else {
                Termination::LineSearchFailed
            };
        }
        iter += 1;

        // Curvature pair.
        let s: Vec<f64> = (0..n).map(|i| x_new[i] - x[i]).collect();
        let y: Vec<f64> = (0..n).map(|i| g_new[i] - g[i]).collect();
        let sy = dot(&s, &y);
        if sy > 1e-10 * dot(&s, &s).sqrt() * dot(&y, &y).sqrt() && sy > 0.0 {
            if s_hist.len() == opts.memory {
                s_hist.pop_front();
                y_hist.pop_front();
                rho_hist.pop_front();
            }
            s_hist.push_back(s);
            y_hist.push_back(y);
            rho_hist.push_back(1.0 / sy);
        }
        let f_old = fx;
        std::mem::swap(&mut x, &mut x_new);
        std::mem::swap(&mut g, &mut g_new);
        fx = f_new;
        if f_old - fx <= opts.ftol * f_old.abs().max(fx.abs()).max(1.0) {
            break Termination::FunctionChange;
        }
    };

    let pg = projected_grad_norm(&x, &g, lower, upper);
    Ok(LbfgsReport {
        x,
        f: fx,
        grad: g,
        projected_grad_norm: pg,
        iterations: iter,
        evaluations: evals,
        termination,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rosenbrock(x: &[f64], g: &mut [f64]) -> f64 {
        let n = x.len();
        let mut f = 0.0;
        g.iter_mut().for_each(|v| *v = 0.0);
        for i in 0..n - 1 {
            let a = x[i + 1] - x[i] * x[i];
            let b = 1.0 - x[i];
            f += 100.0 * a * a + b * b;
            g[i] += -400.0 * x[i] * a - 2.0 * b;
            g[i + 1] += 200.0 * a;
        }
        f
    }

    #[test]
    fn rosenbrock_2d_unbounded() {
        let inf = f64::INFINITY;
        let r = minimize(rosenbrock, &[-1.2, 1.0], &[-inf, -inf], &[inf, inf], &LbfgsOptions {
            ftol: 0.0,
            pgtol: 1e-8,
            ..Default::default()
        })
        .unwrap();
        assert!((r.x[0] - 1.0).abs() < 1e-5 && (r.x[1] - 1.0).abs() < 1e-5, "{r:?}");
        assert!(r.f < 1e-10, "{r:?}");
        assert_eq!(r.termination, Termination::ProjectedGradient);
    }

    #[test]
    fn rosenbrock_10d_bounded_inactive() {
        let n = 10;
        let x0: Vec<f64> = (0..n).map(|i| if i % 2 == 0 { -1.2 } else { 1.0 }).collect();
        let r = minimize(rosenbrock, &x0, &vec![-5.0; n], &vec![5.0; n], &LbfgsOptions {
            ftol: 0.0,
            pgtol: 1e-8,
            max_iter: 2000,
            max_evals: 10000,
            ..Default::default()
        })
        .unwrap();
        for v in &r.x {
            assert!((v - 1.0).abs() < 1e-4, "{r:?}");
        }
    }

    #[test]
    fn rosenbrock_with_active_bound() {
        // Constrained optimum of 2-D Rosenbrock with x₀ ≤ 0.5: on the bound x₀ = 0.5, x₁ = 0.25.
        let r = minimize(rosenbrock, &[-1.2, 1.0], &[-2.0, -2.0], &[0.5, 2.0], &LbfgsOptions {
            ftol: 0.0,
            pgtol: 1e-9,
            ..Default::default()
        })
        .unwrap();
        assert!((r.x[0] - 0.5).abs() < 1e-12, "{r:?}");
        assert!((r.x[1] - 0.25).abs() < 1e-6, "{r:?}");
    }

    #[test]
    fn bounded_quadratic_optimum_on_bounds() {
        // f = Σ w_i (x_i − c_i)² + coupling; unconstrained optimum c outside the box in dims 0, 2.
        let c = [3.0, 0.2, -4.0, 0.5];
        let w = [1.0, 10.0, 0.5, 2.0];
        let f = |x: &[f64], g: &mut [f64]| {
            let mut v = 0.0;
            for i in 0..4 {
                v += w[i] * (x[i] - c[i]).powi(2);
                g[i] = 2.0 * w[i] * (x[i] - c[i]);
            }
            // weak coupling between 1 and 3
            v += 0.1 * x[1] * x[3];
            g[1] += 0.1 * x[3];
            g[3] += 0.1 * x[1];
            v
        };
        let lower = [-1.0, -1.0, -1.0, -1.0];
        let upper = [1.0, 1.0, 1.0, 1.0];
        let r = minimize(f, &[0.0; 4], &lower, &upper, &LbfgsOptions { pgtol: 1e-10, ftol: 0.0, ..Default::default() })
            .unwrap();
        assert_eq!(r.x[0], 1.0);
        assert_eq!(r.x[2], -1.0);
        // Interior 2×2 system: 20(x1 − .2) + .1 x3 = 0, 4(x3 − .5) + .1 x1 = 0.
        let det = 20.0 * 4.0 - 0.01;
        let x1 = (20.0 * 0.2 * 4.0 - 0.1 * 4.0 * 0.5) / det;
        let x3 = (20.0 * 4.0 * 0.5 - 0.1 * 20.0 * 0.2) / det;
        assert!((r.x[1] - x1).abs() < 1e-8 && (r.x[3] - x3).abs() < 1e-8, "{r:?} {x1} {x3}");
        assert_eq!(r.termination, Termination::ProjectedGradient);
    }

    #[test]
    fn start_outside_box_is_projected_and_infinite_region_rejected() {
        // f = (x − 2)² for x < 3, +∞ beyond: start projected to the upper bound 10 → non-finite.
        let f = |x: &[f64], g: &mut [f64]| {
            g[0] = 2.0 * (x[0] - 2.0);
            if x[0] < 3.0 { (x[0] - 2.0).powi(2) } else { f64::INFINITY }
        };
        assert!(matches!(
            minimize(f, &[50.0], &[0.0], &[10.0], &LbfgsOptions::default()),
            Err(OptimizeError::NonFiniteStart { .. })
        ));
        let r = minimize(f, &[-5.0], &[0.0], &[10.0], &LbfgsOptions::default()).unwrap();
        assert!((r.x[0] - 2.0).abs() < 1e-6, "{r:?}");
    }

    #[test]
    fn rejects_bad_input() {
        let f = |_: &[f64], _: &mut [f64]| 0.0;
        assert!(matches!(
            minimize(f, &[0.0], &[1.0], &[0.0], &LbfgsOptions::default()),
            Err(OptimizeError::InvalidBounds { .. })
        ));
        assert!(matches!(
            minimize(f, &[0.0, 1.0], &[1.0], &[0.0], &LbfgsOptions::default()),
            Err(OptimizeError::DimensionMismatch { .. })
        ));
    }
}
