//! The linear-Gaussian lower-level policy π_l(ω|s) = N(ω | Wᵀψ(s), Σ_ω) (paper, after Eq. 16).
//!
//! W is F × D_ω (F features incl. the bias, row j for feature ψ_j), stored row-major; Σ_ω is
//! D_ω × D_ω row-major. The lower Cholesky factor L of Σ_ω is cached: sampling is
//! ω = Wᵀψ(s) + L z with z ~ N(0, I), and the log-density uses it for the Mahalanobis term and
//! log det Σ_ω = 2 Σ log L_ii.

use rand::Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::error::{RepsError, Result, check_finite, check_len};
use crate::features::FeatureMap;
use crate::linalg::{cholesky_in_place, forward_solve, log_det_from_chol};

/// Largest parameter dimension D_ω the pipeline's messages carry.
pub const MAX_OMEGA_DIM: usize = 10;

const LN_2PI: f64 = 1.837_877_066_409_345_5;

/// π(ω|s) = N(ω | Wᵀψ(s), Σ_ω) with features ψ given by a [`FeatureMap`].
#[derive(Debug, Clone, PartialEq)]
pub struct LinearGaussianPolicy<F = crate::features::ContextFeatures> {
    features: F,
    omega_dim: usize,
    /// W, row-major F × D_ω.
    weights: Vec<f64>,
    /// Σ_ω, row-major D_ω × D_ω, exactly symmetric.
    covariance: Vec<f64>,
    /// Lower Cholesky factor of Σ_ω, row-major.
    chol: Vec<f64>,
}

impl<F: FeatureMap> LinearGaussianPolicy<F> {
    /// A context-independent policy: bias row of W = `mean`, zero weights on all other features,
    /// Σ_ω = diag(std²).
    pub fn context_independent(features: F, mean: &[f64], std: &[f64]) -> Result<Self> {
        let d = mean.len();
        check_len("initial std devs", d, std.len())?;
        check_finite("initial mean", mean)?;
        check_finite("initial std devs", std)?;
        if let Some(i) = std.iter().position(|&s| s <= 0.0) {
            return Err(RepsError::InvalidParameter {
                what: "initial std devs",
                reason: format!("std[{i}] = {} must be positive", std[i]),
            });
        }
        let f = features.n_features();
        let mut w = vec![0.0; f * d];
        w[..d].copy_from_slice(mean);
        let mut cov = vec![0.0; d * d];
        for i in 0..d {
            cov[i * d + i] = std[i] * std[i];
        }
        Self::from_parts(features, w, cov)
    }

    /// Builds a policy from W (row-major F × D_ω) and Σ_ω (row-major D_ω × D_ω).
    ///
    /// D_ω is inferred as `weights.len() / F`. Σ_ω must be symmetric (relative tolerance 1e-9; it
    /// is then symmetrised exactly) and positive definite.
    pub fn from_parts(features: F, weights: Vec<f64>, covariance: Vec<f64>) -> Result<Self> {
        let f = features.n_features();
        if f == 0 || weights.is_empty() || !weights.len().is_multiple_of(f) {
            return Err(RepsError::InvalidParameter {
                what: "weights",
                reason: format!("length {} is not a positive multiple of F = {f}", weights.len()),
            });
        }
        let d = weights.len() / f;
        if d > MAX_OMEGA_DIM {
            return Err(RepsError::TooLarge { what: "omega dimension", limit: MAX_OMEGA_DIM, got: d });
        }
        check_len("covariance", d * d, covariance.len())?;
        check_finite("weights", &weights)?;
        check_finite("covariance", &covariance)?;
        let mut cov = covariance;
        let scale = cov.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        for i in 0..d {
            for j in 0..i {
                let (a, b) = (cov[i * d + j], cov[j * d + i]);
                if (a - b).abs() > 1e-9 * scale {
                    return Err(RepsError::NotPositiveDefinite { what: "covariance (asymmetric)" });
                }
                let m = 0.5 * (a + b);
                cov[i * d + j] = m;
                cov[j * d + i] = m;
            }
        }
        let mut chol = cov.clone();
        if !cholesky_in_place(&mut chol, d) {
            return Err(RepsError::NotPositiveDefinite { what: "covariance" });
        }
        Ok(Self { features, omega_dim: d, weights, covariance: cov, chol })
    }

    /// The feature map ψ.
    pub fn features(&self) -> &F {
        &self.features
    }

    /// Number of features F (bias included).
    pub fn n_features(&self) -> usize {
        self.features.n_features()
    }

    /// Context dimension D_s.
    pub fn context_dim(&self) -> usize {
        self.features.context_dim()
    }

    /// Parameter dimension D_ω.
    pub fn omega_dim(&self) -> usize {
        self.omega_dim
    }

    /// W, row-major F × D_ω (row j multiplies feature ψ_j).
    pub fn weights(&self) -> &[f64] {
        &self.weights
    }

    /// Σ_ω, row-major D_ω × D_ω.
    pub fn covariance(&self) -> &[f64] {
        &self.covariance
    }

    /// Lower Cholesky factor L of Σ_ω = L Lᵀ, row-major (strict upper triangle zero).
    pub fn cholesky(&self) -> &[f64] {
        &self.chol
    }

    /// Marginal standard deviations √diag(Σ_ω).
    pub fn std_devs(&self) -> Vec<f64> {
        let d = self.omega_dim;
        (0..d).map(|i| self.covariance[i * d + i].sqrt()).collect()
    }

    /// Differential entropy H[π(·|s)] = ½ (D_ω (1 + ln 2π) + ln det Σ_ω) (context-independent).
    pub fn entropy(&self) -> f64 {
        let d = self.omega_dim as f64;
        0.5 * (d * (1.0 + LN_2PI) + log_det_from_chol(&self.chol, self.omega_dim))
    }

    /// Mean μ(s) = Wᵀψ(s) into `out` (length D_ω), with ψ(s) computed into `psi` (length F).
    pub fn mean_into(&self, s: &[f64], psi: &mut [f64], out: &mut [f64]) -> Result<()> {
        check_len("context", self.context_dim(), s.len())?;
        check_len("feature scratch", self.n_features(), psi.len())?;
        check_len("mean output", self.omega_dim, out.len())?;
        self.features.eval_into(s, psi);
        self.mean_from_features(psi, out);
        Ok(())
    }

    /// μ = Wᵀψ for given features (lengths unchecked; internal).
    #[inline]
    pub(crate) fn mean_from_features(&self, psi: &[f64], out: &mut [f64]) {
        let d = self.omega_dim;
        out.fill(0.0);
        for (row, &p) in self.weights.chunks_exact(d).zip(psi) {
            for (o, &w) in out.iter_mut().zip(row) {
                *o += p * w;
            }
        }
    }

    /// Mean μ(s) = Wᵀψ(s).
    pub fn mean(&self, s: &[f64]) -> Result<Vec<f64>> {
        let mut psi = vec![0.0; self.n_features()];
        let mut out = vec![0.0; self.omega_dim];
        self.mean_into(s, &mut psi, &mut out)?;
        Ok(out)
    }

    /// Draws ω ~ π(·|s) = Wᵀψ(s) + L z, z ~ N(0, I), into `out`; `psi` (F) and `z` (D_ω) are
    /// scratch.
    pub fn sample_into<R: Rng + ?Sized>(
        &self,
        s: &[f64],
        rng: &mut R,
        psi: &mut [f64],
        z: &mut [f64],
        out: &mut [f64],
    ) -> Result<()> {
        self.mean_into(s, psi, out)?;
        self.sample_around_mean(rng, z, out)
    }

    /// Draws ω ~ π(·|s) into `out` given ψ(s) already evaluated (`psi`, length F; e.g. cached
    /// per context by a caller drawing many ω at a few contexts): μ = Wᵀψ, then ω = μ + L z.
    /// The same draw, bit for bit, as [`sample_into`](Self::sample_into) at the s with ψ(s) =
    /// `psi` and the same random stream.
    pub fn sample_with_features<R: Rng + ?Sized>(&self, psi: &[f64], rng: &mut R, z: &mut [f64], out: &mut [f64]) -> Result<()> {
        check_len("features", self.n_features(), psi.len())?;
        check_len("mean output", self.omega_dim, out.len())?;
        self.mean_from_features(psi, out);
        self.sample_around_mean(rng, z, out)
    }

    /// `out` ← `out` + L z with z ~ N(0, I) drawn into `z` (`out` holds μ on entry).
    fn sample_around_mean<R: Rng + ?Sized>(&self, rng: &mut R, z: &mut [f64], out: &mut [f64]) -> Result<()> {
        check_len("normal scratch", self.omega_dim, z.len())?;
        let d = self.omega_dim;
        for zi in z.iter_mut() {
            *zi = StandardNormal.sample(rng);
        }
        for i in 0..d {
            let row = &self.chol[i * d..i * d + i + 1];
            out[i] += row.iter().zip(&z[..=i]).map(|(l, z)| l * z).sum::<f64>();
        }
        Ok(())
    }

    /// Draws ω ~ π(·|s).
    pub fn sample<R: Rng + ?Sized>(&self, s: &[f64], rng: &mut R) -> Result<Vec<f64>> {
        let mut psi = vec![0.0; self.n_features()];
        let mut z = vec![0.0; self.omega_dim];
        let mut out = vec![0.0; self.omega_dim];
        self.sample_into(s, rng, &mut psi, &mut z, &mut out)?;
        Ok(out)
    }

    /// log π(ω|s) = −½ [(ω−μ)ᵀ Σ_ω⁻¹ (ω−μ) + ln det Σ_ω + D_ω ln 2π].
    pub fn log_density(&self, s: &[f64], omega: &[f64]) -> Result<f64> {
        check_len("omega", self.omega_dim, omega.len())?;
        let mut r = self.mean(s)?;
        for (ri, &w) in r.iter_mut().zip(omega) {
            *ri = w - *ri;
        }
        forward_solve(&self.chol, self.omega_dim, &mut r);
        let maha: f64 = r.iter().map(|x| x * x).sum();
        let d = self.omega_dim as f64;
        Ok(-0.5 * (maha + log_det_from_chol(&self.chol, self.omega_dim) + d * LN_2PI))
    }

    /// Consumes the policy, returning (features, W, Σ_ω).
    pub fn into_parts(self) -> (F, Vec<f64>, Vec<f64>) {
        (self.features, self.weights, self.covariance)
    }
}
