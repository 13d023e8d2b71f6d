//! Contextual GP-UCB acquisition for the upper-level policy (paper Sec. III-B.1, Eqs. 10–12).
//!
//! ```text
//! CGP-UCB(s, ω) = µ_R(s, ω) + √β σ_R(s, ω)                                   (Eq. 10)
//! π_u: (s*, k*) = argmax_{s,k} E_{ω∼π_l^k}[CGP-UCB(s, ω)]                      (Eq. 11)
//!               ≈ argmax_{s,k} (1/M) Σ_j CGP-UCB(s, ω_j),  ω_j ∼ π_l^k(ω|s)    (Eq. 12)
//! ```
//!
//! This module evaluates the Monte-Carlo expectation of Eq. 12 for one context/option (the GP
//! input is `x = concat(s, ω)`), and provides the exploration schedule `β_t`.

use crate::gp::{GpRegression, PredictScratch};
use crate::GpError;

/// `CGP-UCB = mean + √β · std` (Eq. 10).
#[inline]
pub fn cgp_ucb(mean: f64, std: f64, beta: f64) -> f64 {
    mean + beta.max(0.0).sqrt() * std
}

/// Sample averages for one context: `mean = (1/M)Σ µ_R(s, ω_j)`, `std = (1/M)Σ σ_R(s, ω_j)`,
/// `score = (1/M) Σ CGP-UCB(s, ω_j) = mean + √β·std` (Eq. 12).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExpectedUcb {
    /// Average posterior mean.
    pub mean: f64,
    /// Average posterior standard deviation (latent).
    pub std: f64,
    /// Eq. 12.
    pub score: f64,
}

/// Buffers for [`expected_ucb`]; reused across calls (no allocation once grown).
#[derive(Debug, Clone, Default)]
pub struct UcbScratch {
    /// Scratch of the batched GP prediction.
    pub predict: PredictScratch,
    inputs: Vec<f64>,
    means: Vec<f64>,
    variances: Vec<f64>,
}

impl UcbScratch {
    /// Empty scratch.
    pub fn new() -> Self {
        Self::default()
    }
}

/// Eq. 12 for context `s` and `M` parameter samples `ω_j` (row-major `M × (D − |s|)`).
pub fn expected_ucb(
    gp: &GpRegression,
    context: &[f64],
    omegas_row_major: &[f64],
    beta: f64,
    scratch: &mut UcbScratch,
) -> Result<ExpectedUcb, GpError> {
    let d = gp.dim();
    let ds = context.len();
    if ds >= d {
        return Err(GpError::DimensionMismatch { what: "context (must be shorter than dim)", expected: d - 1, got: ds });
    }
    let dw = d - ds;
    if omegas_row_major.is_empty() {
        return Err(GpError::EmptyInput { what: "omegas" });
    }
    if omegas_row_major.len() % dw != 0 {
        return Err(GpError::DimensionMismatch {
            what: "omegas_row_major (multiple of dim − |s|)",
            expected: (omegas_row_major.len() / dw) * dw,
            got: omegas_row_major.len(),
        });
    }
    if !(beta >= 0.0 && beta.is_finite()) {
        return Err(GpError::InvalidOption { name: "beta", reason: format!("{beta} is not a finite non-negative number") });
    }
    let m = omegas_row_major.len() / dw;
    scratch.inputs.clear();
    for w in omegas_row_major.chunks_exact(dw) {
        scratch.inputs.extend_from_slice(context);
        scratch.inputs.extend_from_slice(w);
    }
    scratch.means.resize(m, 0.0);
    scratch.variances.resize(m, 0.0);
    gp.predict_batch(&scratch.inputs, &mut scratch.means, &mut scratch.variances, &mut scratch.predict)?;
    let mean = scratch.means.iter().sum::<f64>() / m as f64;
    let std = scratch.variances.iter().map(|v| v.sqrt()).sum::<f64>() / m as f64;
    Ok(ExpectedUcb { mean, std, score: cgp_ucb(mean, std, beta) })
}

/// Exploration weight `β_t` of Eq. 10.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum BetaSchedule {
    /// `β_t = β` for all `t`.
    Constant(f64),
    /// Srinivas et al. (2010), Theorem 1 (finite decision set), as used for contextual
    /// GP-UCB by Krause & Ong (2011):
    /// `β_t = scale · 2 log(|D| t² π² / (6δ))`, with `t ≥ 1` (t = 0 is treated as 1).
    /// `domain_size` = `|D|`, the number of candidate decisions (e.g. contexts × options);
    /// `delta` ∈ (0, 1) the failure probability; `scale` the usual practical shrink factor
    /// (Srinivas et al. use 1/5 in their experiments; 1 is the theoretical value).
    Srinivas {
        /// `|D|`.
        domain_size: f64,
        /// `δ`.
        delta: f64,
        /// Multiplier on the theoretical value.
        scale: f64,
    },
}

impl BetaSchedule {
    /// `β_t` at round `t` (clamped at 0; 0 for invalid parameters).
    pub fn beta(&self, t: u64) -> f64 {
        match *self {
            BetaSchedule::Constant(b) => if b.is_finite() { b.max(0.0) } else { 0.0 },
            BetaSchedule::Srinivas { domain_size, delta, scale } => {
                if !(domain_size > 0.0 && delta > 0.0 && delta < 1.0 && scale.is_finite()) {
                    return 0.0;
                }
                let t = t.max(1) as f64;
                let v = 2.0 * (domain_size * t * t * std::f64::consts::PI.powi(2) / (6.0 * delta)).ln();
                (scale * v).max(0.0)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gp::Hyper;

    #[test]
    fn ucb_formula() {
        assert_eq!(cgp_ucb(1.0, 2.0, 4.0), 5.0);
        assert_eq!(BetaSchedule::Constant(2.5).beta(7), 2.5);
        let s = BetaSchedule::Srinivas { domain_size: 10.0, delta: 0.1, scale: 1.0 };
        let pi2 = std::f64::consts::PI.powi(2);
        assert!((s.beta(3) - 2.0 * (10.0 * 9.0 * pi2 / 0.6).ln()).abs() < 1e-12);
        assert_eq!(s.beta(0), s.beta(1));
        assert!(s.beta(100) > s.beta(10));
    }

    #[test]
    fn expected_ucb_matches_single_predictions() {
        let h = Hyper::new(1.3, 0.1, vec![0.7, 1.1, 0.9]).unwrap();
        let mut gp = GpRegression::new(3, h).unwrap();
        for i in 0..12 {
            let t = i as f64 * 0.37;
            gp.push(&[t.sin(), t.cos(), (2.0 * t).sin()], t.sin() + 0.3 * t.cos()).unwrap();
        }
        let s = [0.2];
        let omegas = [0.1, 0.5, -0.3, 0.9, 0.7, -0.2, 0.0, 0.0];
        let beta = 2.0;
        let mut scratch = UcbScratch::new();
        let e = expected_ucb(&gp, &s, &omegas, beta, &mut scratch).unwrap();
        let (mut m, mut sd, mut sc) = (0.0, 0.0, 0.0);
        for w in omegas.chunks(2) {
            let p = gp.predict(&[s[0], w[0], w[1]]);
            m += p.mean / 4.0;
            sd += p.std() / 4.0;
            sc += cgp_ucb(p.mean, p.std(), beta) / 4.0;
        }
        assert!((e.mean - m).abs() < 1e-9 && (e.std - sd).abs() < 1e-9 && (e.score - sc).abs() < 1e-9);
        assert!(expected_ucb(&gp, &[0.0, 0.0, 0.0], &omegas, beta, &mut scratch).is_err());
        assert!(expected_ucb(&gp, &s, &omegas[..3], beta, &mut scratch).is_err());
    }
}
