//! The outer problem: the temperature η with KL(p_η‖q) = ε.
//!
//! g is jointly convex in (η, ν), so the profile g*(η) = min_ν g(η, ν) is convex in η and
//! (envelope theorem) dg*/dη = ε − KL(p_η‖q): KL(η) is non-increasing. The root KL(η) = ε is
//! found in t = log η: h(t) = ln KL(e^t) − ln ε, starting at η₀ = 1/√(2ε) (normalised rewards;
//! or `initial_eta`), bracketing by steps doubling from ln 2 (or ln `initial_eta_factor`),
//! then Illinois regula falsi. The returned η is always the bracket end with KL ≤ ε, so
//! **KL ≤ ε holds exactly** for the weights used, and the bound is active to
//! ε (1 − `kl_tolerance`) ≤ KL ≤ ε unless it cannot be: KL ≤ log N for any p, and the
//! feature constraint can bound it further (the η → 0 limit is a vertex of the feasible
//! polytope). Then η stops near `eta_bounds.0` (or where the inner problem stops converging)
//! and KL < ε.

use crate::error::{RepsError, Result};

use super::config::RepsConfig;
use super::dual::Eval;
use super::dual::feature_mean;
use super::inner::{accumulate_hessian, solve_inner};
use crate::linalg::{chol_solve_multi, cholesky_in_place};
use super::workspace::RepsWorkspace;

/// Solution of the outer search.
pub(super) struct Temperature {
    /// η in normalised-reward units.
    pub(super) eta_n: f64,
    /// The dual evaluation at η (its weights are in `ws.best_p`, its u in `ws.best_nu`).
    pub(super) best: Eval,
    /// Outer (η) evaluations.
    pub(super) outer: usize,
    /// Inner Newton iterations over all evaluations.
    pub(super) inner: usize,
}

/// Finds η (module docs) for normalised rewards `ws.r` that are not all equal, with `kw`
/// whitened value features in `ws.phi`. Leaves ν and p of the returned η in `ws.nu`/`ws.p`
/// and in `ws.best_nu`/`ws.best_p`.
pub(super) fn solve_temperature(cfg: &RepsConfig, kw: usize, ws: &mut RepsWorkspace) -> Result<Temperature> {
    let eps = cfg.epsilon;
    let tol_inner = cfg.inner_tolerance;
    let (t_min, t_max) = (cfg.eta_bounds.0.ln(), cfg.eta_bounds.1.ln());
    let mut outer = 0usize;
    let mut inner_total = 0usize;
    let mut bracketed = false;
    // h(t) = ln KL(e^t) − ln ε, non-increasing in t.
    let ln_eps = eps.ln();
    // With `secant_in_band` the secant aims at the middle of the accepted band,
    // KL = ε(1 − tol/2), instead of its end KL = ε (where Illinois converges from one side).
    let ln_target = if cfg.secant_in_band { ln_eps + (1.0 - 0.5 * cfg.kl_tolerance).ln() } else { ln_eps };
    let h_of = |kl: f64| kl.max(1e-300).ln() - ln_target;
    let eval_at = |t: f64, ws: &mut RepsWorkspace, outer: &mut usize, inner: &mut usize| {
        *outer += 1;
        let (ev, it) = solve_inner(t.exp(), kw, tol_inner, cfg.max_inner_iterations, ws);
        *inner += it;
        ev
    };
    let save = |ws: &mut RepsWorkspace| {
        ws.best_nu.copy_from_slice(&ws.nu);
        ws.best_p.copy_from_slice(&ws.p);
    };
    // The next bracketing step: doubled; with `secant_in_band` 1.5× the distance to the root the
    // secant through the last two points predicts (h decreasing in t), at most doubled.
    let next_step = |step: f64, dt: f64, h_prev: f64, h_new: f64| {
        let doubled = 2.0 * step;
        let slope = (h_prev - h_new).abs() / dt;
        if cfg.secant_in_band && slope > 0.0 && slope.is_finite() {
            (1.5 * h_new.abs() / slope).clamp(1e-6, doubled)
        } else {
            doubled
        }
    };
    let t0 = cfg.initial_eta.unwrap_or(1.0 / (2.0 * eps).sqrt()).ln().clamp(t_min, t_max);
    let ev0 = eval_at(t0, ws, &mut outer, &mut inner_total);
    // Bracket [tl, th]: KL(tl) > ε ≥ KL(th).
    let (mut tl, mut hl, mut th, mut hh, mut best_ev);
    let mut step = cfg.initial_eta_factor.ln();
    if ev0.kl > eps {
        tl = t0;
        hl = h_of(ev0.kl);
        loop {
            let t = (tl + step).min(t_max);
            let ev = eval_at(t, ws, &mut outer, &mut inner_total);
            if ev.kl <= eps {
                th = t;
                hh = h_of(ev.kl);
                best_ev = ev;
                save(ws);
                break;
            }
            if t >= t_max {
                return Err(RepsError::InvalidParameter {
                    what: "eta_bounds",
                    reason: format!("KL = {} > ε at the upper η bound", ev.kl),
                });
            }
            let h = h_of(ev.kl);
            step = next_step(step, t - tl, hl, h);
            tl = t;
            hl = h;
        }
        bracketed = true;
    } else {
        th = t0;
        hh = h_of(ev0.kl);
        best_ev = ev0;
        save(ws);
        tl = t0;
        hl = hh;
        loop {
            if best_ev.kl >= eps * (1.0 - cfg.kl_tolerance) || th <= t_min {
                break;
            }
            let t = (th - step).max(t_min);
            let ev = eval_at(t, ws, &mut outer, &mut inner_total);
            if ev.kl > eps {
                tl = t;
                hl = h_of(ev.kl);
                bracketed = true;
                break;
            }
            let h = h_of(ev.kl);
            step = next_step(step, th - t, hh, h);
            th = t;
            hh = h;
            best_ev = ev;
            save(ws);
        }
        if best_ev.kl >= eps * (1.0 - cfg.kl_tolerance) {
            bracketed = true;
        }
    }
    if bracketed {
        // Illinois regula falsi on h(t) in [tl, th].
        #[derive(PartialEq)]
        enum Side {
            None,
            Lo,
            Hi,
        }
        let mut last = Side::None;
        while best_ev.kl < eps * (1.0 - cfg.kl_tolerance)
            && outer < cfg.max_outer_iterations
            && th - tl > 1e-14 * th.abs().max(1.0)
        {
            let mut t = (tl * hh - th * hl) / (hh - hl);
            let margin = 1e-3 * (th - tl);
            if !(t > tl + margin && t < th - margin) {
                t = 0.5 * (tl + th);
            }
            let ev = eval_at(t, ws, &mut outer, &mut inner_total);
            let h = h_of(ev.kl);
            if ev.kl > eps {
                tl = t;
                hl = h;
                if last == Side::Lo {
                    hh *= 0.5;
                }
                last = Side::Lo;
            } else {
                th = t;
                hh = h;
                best_ev = ev;
                save(ws);
                if last == Side::Hi {
                    hl *= 0.5;
                }
                last = Side::Hi;
            }
        }
    }
    // Restore the state of th.
    ws.nu.copy_from_slice(&ws.best_nu);
    ws.p.copy_from_slice(&ws.best_p);
    Ok(Temperature { eta_n: th.exp(), best: best_ev, outer, inner: inner_total })
}

/// The profile's slope at the inner solution of the last evaluation (`ws.p`, `ws.a` holding
/// x_i = (a_i − max a)/η, the whitened features `ws.phi`, N × kw):
///
/// dKL*/dt = −Var_p^res(x),  Var_p^res(x) = Var_p[x] − cᵀ Cov_p[z]⁻¹ c,  c = Cov_p[z, x],
///
/// (t = ln η; the envelope of g*(η) = min_u g(η, u): d²g*/dη² = g_ηη − g_ηu g_uu⁻¹ g_uη with
/// g_ηη = Var_p[a]/η³, g_ηu = Cov_p[a, z]/η², g_uu = Cov_p[z]/η). Leaves β = Cov_p[z]⁻¹ c in
/// `ws.slope_c` (du*/dt = −η β, the inner solution's first-order motion) and returns
/// (Var^res, whether β is valid). `None` when the variance is not positive and finite.
fn profile_slope(kw: usize, ws: &mut RepsWorkspace) -> Option<(f64, bool)> {
    let n = ws.p.len();
    let (p, x) = (&ws.p[..n], &ws.a[..n]);
    let mean: f64 = p.iter().zip(x).map(|(p, x)| p * x).sum();
    let var: f64 = p.iter().zip(x).map(|(p, x)| p * (x - mean) * (x - mean)).sum();
    if !(var > 0.0 && var.is_finite()) {
        return None;
    }
    if kw == 0 {
        return Some((var, false));
    }
    ws.slope_c.clear();
    ws.slope_c.resize(kw, 0.0);
    ws.slope_cov.resize(kw * kw, 0.0);
    ws.grad.resize(kw, 0.0);
    if ws.n_groups > 0 {
        // Grouped (reps_update_grouped): the same sums over the groups, with
        // P_c = Σ_{i∈c} p_i and W_c = Σ_{i∈c} p_i (x_i − mean).
        ws.g_p.fill(0.0);
        ws.g_w.fill(0.0);
        for ((&g, &pi), &xi) in ws.groups.iter().zip(p).zip(x) {
            ws.g_p[g as usize] += pi;
            ws.g_w[g as usize] += pi * (xi - mean);
        }
        for (row, &w) in ws.g_phi.chunks_exact(kw).zip(&ws.g_w) {
            for (c, z) in ws.slope_c.iter_mut().zip(row) {
                *c += w * z;
            }
        }
        accumulate_hessian(&mut ws.slope_cov[..kw * kw], &ws.g_phi, &ws.g_p, kw);
        feature_mean(&ws.g_p, &ws.g_phi, kw, &mut ws.grad);
    } else {
        for ((row, &pi), &xi) in ws.phi.chunks_exact(kw).zip(p).zip(x) {
            let w = pi * (xi - mean);
            for (c, z) in ws.slope_c.iter_mut().zip(row) {
                *c += w * z;
            }
        }
        accumulate_hessian(&mut ws.slope_cov[..kw * kw], &ws.phi, &ws.p, kw);
        feature_mean(&ws.p, &ws.phi, kw, &mut ws.grad);
    }
    let mut tr = 0.0;
    for j in 0..kw {
        for l in 0..=j {
            ws.slope_cov[j * kw + l] -= ws.grad[j] * ws.grad[l];
        }
        tr += ws.slope_cov[j * kw + j];
    }
    ws.slope_chol.clear();
    ws.slope_chol.extend_from_slice(&ws.slope_cov[..kw * kw]);
    let jitter = 1e-12 * (tr / kw as f64).max(1e-300);
    for j in 0..kw {
        ws.slope_chol[j * kw + j] += jitter;
    }
    if !cholesky_in_place(&mut ws.slope_chol, kw) {
        return Some((var, false));
    }
    // β = Cov⁻¹ c (in place of c, after cᵀβ is taken).
    ws.dir.clear();
    ws.dir.extend_from_slice(&ws.slope_c);
    chol_solve_multi(&ws.slope_chol, kw, &mut ws.dir, 1);
    let explained: f64 = ws.dir.iter().zip(&ws.slope_c).map(|(b, c)| b * c).sum();
    ws.slope_c.copy_from_slice(&ws.dir);
    let res = var - explained;
    // The residual variance vanishes where p sits on a vertex of the feature constraint (the
    // η → 0 limit): no slope there.
    (res > 1e-12 * var && res.is_finite()).then_some((res, true))
}

/// The temperature by safeguarded Newton on h(t) = ln KL*(e^t) − ln(ε (1 − tol/2)) (the middle
/// of the accepted band), h′(t) = −Var_p^res(x)/KL ([`profile_slope`]):
///
/// t ← t − h/h′ = t + h KL / Var^res,  |Δt| ≤ 2,
///
/// inside the bracket [t_l, t_h] of the evaluations so far (KL(t_l) > ε ≥ KL(t_h)); a step
/// that would leave it is replaced by its midpoint. Each inner solve starts from
/// u + (du*/dt) Δt (when |Δt| ≤ 1). Starts at `initial_eta` (else η₀ = 1/√(2ε)) and the
/// workspace's ν. Stops as [`solve_temperature`] does: at an evaluation with
/// ε (1 − tol) ≤ KL ≤ ε, at the lower η bound with KL < ε (the bound cannot be active), when the
/// bracket has shrunk to round-off, or after `max_outer_iterations`; returns the last bracket
/// end with KL ≤ ε. An error if KL > ε at the upper η bound.
pub(super) fn solve_temperature_newton(cfg: &RepsConfig, kw: usize, ws: &mut RepsWorkspace) -> Result<Temperature> {
    let eps = cfg.epsilon;
    let band_lo = eps * (1.0 - cfg.kl_tolerance);
    let ln_target = (eps * (1.0 - 0.5 * cfg.kl_tolerance)).ln();
    let (t_min, t_max) = (cfg.eta_bounds.0.ln(), cfg.eta_bounds.1.ln());
    let (mut outer, mut inner_total) = (0usize, 0usize);
    let mut t = cfg.initial_eta.unwrap_or(1.0 / (2.0 * eps).sqrt()).ln().clamp(t_min, t_max);
    let (mut tl, mut th) = (f64::NEG_INFINITY, f64::INFINITY);
    let mut best: Option<Eval> = None;
    loop {
        outer += 1;
        let eta = t.exp();
        let (ev, it) = solve_inner(eta, kw, cfg.inner_tolerance, cfg.max_inner_iterations, ws);
        inner_total += it;
        if ev.kl <= eps {
            th = t;
            best = Some(ev);
            ws.best_nu.copy_from_slice(&ws.nu);
            ws.best_p.copy_from_slice(&ws.p);
            if ev.kl >= band_lo || t <= t_min {
                break;
            }
        } else {
            tl = t;
            if t >= t_max {
                return Err(RepsError::InvalidParameter { what: "eta_bounds", reason: format!("KL = {} > ε at the upper η bound", ev.kl) });
            }
        }
        if best.is_some() && (outer >= cfg.max_outer_iterations || th - tl <= 1e-14 * th.abs().max(1.0)) {
            break;
        }
        let h = ev.kl.max(1e-300).ln() - ln_target;
        let slope = profile_slope(kw, ws);
        let newton = slope.map(|(v, _)| h * ev.kl.max(1e-300) / v).filter(|d| d.is_finite());
        // Without a usable slope (or past the iteration budget while still above ε): a step
        // of e² in the direction h asks for.
        let mut dt = match newton {
            Some(d) if outer < cfg.max_outer_iterations => d.clamp(-2.0, 2.0),
            _ => 2.0f64.copysign(h),
        };
        let mut t_new = (t + dt).clamp(t_min, t_max);
        if !(t_new > tl && t_new < th) {
            // A step out of the bracket: its midpoint, or with one end known a unit step away
            // from it.
            t_new = match (tl.is_finite(), th.is_finite()) {
                (true, true) => 0.5 * (tl + th),
                (true, false) => (tl + 1.0).min(t_max),
                _ => (th - 1.0).max(t_min),
            };
        }
        dt = t_new - t;
        if dt == 0.0 {
            if best.is_some() {
                break;
            }
            return Err(RepsError::InvalidParameter { what: "eta_bounds", reason: format!("KL = {} > ε at the upper η bound", ev.kl) });
        }
        if let Some((_, true)) = slope
            && dt.abs() <= 1.0
        {
            // u ← u − η β Δt (first order in t).
            for (u, b) in ws.nu.iter_mut().zip(&ws.slope_c) {
                *u -= eta * b * dt;
            }
        }
        t = t_new;
    }
    let Some(best_ev) = best else {
        return Err(RepsError::InvalidParameter { what: "eta_bounds", reason: "no η with KL ≤ ε found".into() });
    };
    ws.nu.copy_from_slice(&ws.best_nu);
    ws.p.copy_from_slice(&ws.best_p);
    Ok(Temperature { eta_n: th.exp(), best: best_ev, outer, inner: inner_total })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::features::ContextFeatures;
    use crate::policy::LinearGaussianPolicy;
    use crate::update::{Sample, reps_update_with};

    /// The analytic slope of the profile, dKL*/d ln η = −Var^res, equals the central difference
    /// of KL*(η) = KL at the inner solution, and the predicted motion of the inner solution,
    /// du*/d ln η = −η β, equals the difference of the solutions.
    #[test]
    fn the_profile_slope_is_the_derivative_of_the_profile_kl() {
        let mut next = crate::update::xorshift_values(0x1234_5678_9abc_def0);
        let centres: Vec<f64> = (0..6).map(|i| i as f64 / 5.0).collect();
        let features = ContextFeatures::new(1, centres, vec![0.3]).unwrap();
        let policy = LinearGaussianPolicy::context_independent(features, &[0.0, 0.0], &[1.0, 1.0]).unwrap();
        let samples: Vec<Sample> = (0..300)
            .map(|_| {
                let s = next() + 0.5;
                let omega = vec![next(), next()];
                let reward = -(omega[0] - s).powi(2) - omega[1].powi(2) + 0.3 * s;
                Sample { context: vec![s], omega, reward }
            })
            .collect();
        let mut ws = RepsWorkspace::new();
        reps_update_with(&policy, &samples, &RepsConfig::default(), &mut ws).unwrap();
        let kw = ws.kept_eigenvalues.len();
        assert!(kw > 0);
        for eta in [0.05f64, 0.3, 1.5] {
            let (ev, _) = solve_inner(eta, kw, 1e-13, 100, &mut ws);
            let u0 = ws.nu.clone();
            let (slope, beta_ok) = profile_slope(kw, &mut ws).unwrap();
            assert!(beta_ok);
            let predicted: Vec<f64> = ws.slope_c.iter().map(|b| -eta * b).collect();
            let dt: f64 = 1e-4;
            let (hi, _) = solve_inner(eta * dt.exp(), kw, 1e-13, 100, &mut ws);
            let u_hi = ws.nu.clone();
            let (lo, _) = solve_inner(eta * (-dt).exp(), kw, 1e-13, 100, &mut ws);
            let u_lo = ws.nu.clone();
            let fd = (hi.kl - lo.kl) / (2.0 * dt);
            assert!((fd + slope).abs() < 1e-4 * slope.abs().max(ev.kl), "η {eta}: dKL/dt {fd} vs −{slope}");
            for j in 0..kw {
                let fd_u = (u_hi[j] - u_lo[j]) / (2.0 * dt);
                assert!((fd_u - predicted[j]).abs() < 1e-3 * (1.0 + predicted[j].abs()), "η {eta}: du_{j}/dt {fd_u} vs {}", predicted[j]);
            }
            ws.nu.copy_from_slice(&u0);
        }
    }
}
