//! The information an answer carries, from the pair's predictive distribution alone.
//!
//! The paper's criterion (Sec. III-A.2, [`PreferenceGp::expected_information_gain`]) is the
//! expected KL from the posterior to the posterior after the answer, `E_y KL[p(R|D ∪ y) ‖ p(R|D)]`,
//! which is the mutual information `I(y; R | D)` between the answer `y` and the latent rewards.
//! The answer depends on `R` only through the difference `g = R(r) − R(s)`, so
//!
//! `I(y; R | D) = I(y; g | D) = h(p(r ≻ s | D)) − E_g[h(Φ(g / t))]`,  `t = √2 σ_h`,
//!
//! with `h(p) = −p ln p − (1 − p) ln(1 − p)` and `g ~ N(µ, σ²)` the Laplace posterior of the
//! difference ([`PreferenceGp::predict_pair`]). The expectation has the closed-form
//! approximation of Houlsby et al. (2011, "Bayesian Active Learning for Classification and
//! Preference Learning", BALD): `h(Φ(x)) ≈ ln 2 · exp(−x² / (π ln 2))`, so with `m = µ/t`,
//! `v = σ²/t²`, `C² = π ln 2 / 2`:
//!
//! `E_g[h(Φ(g/t))] ≈ ln 2 · C / √(v + C²) · exp(−m² / (2 (v + C²)))`.
//!
//! This costs two whitened kernel columns (`O(M²)`) per pair instead of the two Laplace refits
//! (`O(M³)` each) of the expected KL, so a pool of partners can be searched for every outcome.

use crate::model::PreferenceGp;
use crate::normal::normal_cdf;
use crate::PrefGpError;

/// Binary entropy in nats, `h(p) = −p ln p − (1 − p) ln(1 − p)` (0 at p ∈ {0, 1}).
pub fn binary_entropy(p: f64) -> f64 {
    let term = |q: f64| if q > 0.0 { -q * q.ln() } else { 0.0 };
    term(p) + term(1.0 - p)
}

/// `I(y; g)` in nats for an answer `y ~ Bernoulli(Φ(g/t))` about `g ~ N(mu, var)`, with the
/// closed-form expectation of the module docs (≥ 0).
pub fn answer_information_of(mu: f64, var: f64, t: f64) -> f64 {
    let var = var.max(0.0);
    let p = normal_cdf(mu / (t * t + var).sqrt());
    let (m, v) = (mu / t, var / (t * t));
    let c2 = std::f64::consts::PI * std::f64::consts::LN_2 / 2.0;
    let expected = std::f64::consts::LN_2 * (c2 / (v + c2)).sqrt() * (-m * m / (2.0 * (v + c2))).exp();
    (binary_entropy(p) - expected).max(0.0)
}

impl PreferenceGp {
    /// The mutual information between the answer about the stored outcomes `(r, s)` and the
    /// latent rewards (the module docs): what the paper's expected information gain estimates,
    /// from the pair's predictive distribution under the last fit.
    pub fn answer_information(&self, r: usize, s: usize) -> Result<f64, PrefGpError> {
        self.answer_information_against(r, &[s]).pop().unwrap_or(Err(PrefGpError::SelfPair { index: r }))
    }

    /// [`Self::answer_information`] of `r` paired with each of `partners`, in order (each
    /// value bit-identical to the single call; r's predictive column is computed once).
    pub fn answer_information_against(&self, r: usize, partners: &[usize]) -> Vec<Result<f64, PrefGpError>> {
        self.answer_information_with_trend(r, partners, &[])
    }

    /// [`Self::answer_information_against`] with the difference's variance widened by a trend
    /// the posterior is not sure of: `var(g) + Σ_d trend_variance[d] · (o_r,d − o_s,d)²`
    /// (`trend_variance[d]` in utility² per outcome unit², one per outcome dimension; empty:
    /// none, bit-identical to [`Self::answer_information_against`]).
    pub fn answer_information_with_trend(&self, r: usize, partners: &[usize], trend_variance: &[f64]) -> Vec<Result<f64, PrefGpError>> {
        if let Err(e) = self.check_index(r) {
            return partners.iter().map(|_| Err(e.clone())).collect();
        }
        let or = &self.x[r * self.dim..(r + 1) * self.dim];
        let cr = self.predictive_column(or);
        let t = self.noise_scale();
        partners
            .iter()
            .map(|&s| {
                self.check_index(s)?;
                if r == s {
                    return Err(PrefGpError::SelfPair { index: r });
                }
                let os = &self.x[s * self.dim..(s + 1) * self.dim];
                let (mu, cov) = self.pair_from_columns(or, &cr, os, &self.predictive_column(os));
                let mut var = cov[0][0] + cov[1][1] - 2.0 * cov[0][1];
                if !trend_variance.is_empty() {
                    var += trend_variance.iter().zip(or.iter().zip(os)).map(|(w, (a, b))| w * (a - b) * (a - b)).sum::<f64>();
                }
                Ok(answer_information_of(mu[0] - mu[1], var, t))
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `E_g[h(Φ(g/t))]` by the trapezoidal rule on ±10σ (20 001 nodes).
    fn expected_entropy_by_quadrature(mu: f64, var: f64, t: f64) -> f64 {
        let sd = var.sqrt();
        let n = 20_001;
        let (lo, hi) = (mu - 10.0 * sd, mu + 10.0 * sd);
        let dx = (hi - lo) / (n - 1) as f64;
        let mut acc = 0.0;
        for i in 0..n {
            let g = lo + i as f64 * dx;
            let z = (g - mu) / sd;
            let w = if i == 0 || i == n - 1 { 0.5 } else { 1.0 };
            acc += w * binary_entropy(normal_cdf(g / t)) * (-0.5 * z * z).exp() / (sd * (2.0 * std::f64::consts::PI).sqrt());
        }
        acc * dx
    }

    /// The closed form against the mutual information by quadrature: within 0.01 nats (the
    /// approximation of h(Φ(x)) is good to about 1 % of ln 2) over a grid of means and
    /// variances, and the ordering of a confident pair against an uncertain one kept.
    #[test]
    fn the_closed_form_matches_quadrature() {
        let t = 1.0;
        for mu in [0.0, 0.3, 1.0, 2.5, -1.7] {
            for var in [0.01, 0.3, 1.0, 4.0, 25.0] {
                let p = normal_cdf(mu / (t * t + var as f64).sqrt());
                let exact = binary_entropy(p) - expected_entropy_by_quadrature(mu, var, t);
                let approx = answer_information_of(mu, var, t);
                assert!((exact - approx).abs() < 0.01, "µ {mu} σ² {var}: exact {exact}, closed form {approx}");
            }
        }
        assert!(answer_information_of(0.0, 4.0, t) > answer_information_of(3.0, 4.0, t));
        assert!(answer_information_of(0.0, 4.0, t) > answer_information_of(0.0, 0.1, t));
    }

    #[test]
    fn binary_entropy_closed_forms() {
        assert_eq!(binary_entropy(0.0), 0.0);
        assert_eq!(binary_entropy(1.0), 0.0);
        assert!((binary_entropy(0.5) - std::f64::consts::LN_2).abs() < 1e-15);
    }
}
