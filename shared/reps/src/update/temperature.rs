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
use super::inner::solve_inner;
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
