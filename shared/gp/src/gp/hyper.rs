//! Hyper-parameters `θ = {σ_f, σ_n, ℓ_1..ℓ_D}` of the SE kernel (Eq. 2) and the noise model,
//! with the log map `θ ↦ (log σ_f, log σ_n, log ℓ_1, …, log ℓ_D)` used by the gradient of
//! [`super::GpRegression::lml_at`].

use crate::GpError;

/// Hyper-parameters `θ = {σ_f, σ_n, ℓ}` of Eq. 2 and the noise model.
#[derive(Debug, Clone, PartialEq)]
pub struct Hyper {
    /// Signal deviation `σ_f`.
    pub sigma_f: f64,
    /// Noise deviation `σ_n`.
    pub sigma_n: f64,
    /// Length-scales `ℓ_1..ℓ_D`.
    pub lengthscales: Vec<f64>,
}

impl Hyper {
    /// Validated constructor (all values positive and finite, at least one length-scale).
    pub fn new(sigma_f: f64, sigma_n: f64, lengthscales: Vec<f64>) -> Result<Self, GpError> {
        let h = Self { sigma_f, sigma_n, lengthscales };
        h.validate()?;
        Ok(h)
    }

    /// The same length-scale `ℓ` in every one of `dim` dimensions.
    pub fn isotropic(dim: usize, sigma_f: f64, sigma_n: f64, l: f64) -> Result<Self, GpError> {
        Self::new(sigma_f, sigma_n, vec![l; dim])
    }

    /// Input dimension `D`.
    pub fn dim(&self) -> usize {
        self.lengthscales.len()
    }

    /// Checks that every value is positive and finite.
    pub fn validate(&self) -> Result<(), GpError> {
        let bad = |name: String, value: f64| GpError::InvalidHyper { name, value };
        if !(self.sigma_f.is_finite() && self.sigma_f > 0.0) {
            return Err(bad("sigma_f".into(), self.sigma_f));
        }
        if !(self.sigma_n.is_finite() && self.sigma_n > 0.0) {
            return Err(bad("sigma_n".into(), self.sigma_n));
        }
        if self.lengthscales.is_empty() {
            return Err(GpError::EmptyInput { what: "lengthscales" });
        }
        for (d, &l) in self.lengthscales.iter().enumerate() {
            if !(l.is_finite() && l > 0.0) {
                return Err(bad(format!("lengthscale[{d}]"), l));
            }
        }
        Ok(())
    }

    /// `θ = (log σ_f, log σ_n, log ℓ_1, …, log ℓ_D)`.
    pub fn to_log(&self) -> Vec<f64> {
        let mut t = Vec::with_capacity(self.dim() + 2);
        t.push(self.sigma_f.ln());
        t.push(self.sigma_n.ln());
        t.extend(self.lengthscales.iter().map(|l| l.ln()));
        t
    }

    /// Inverse of [`Hyper::to_log`].
    pub fn from_log(theta: &[f64]) -> Result<Self, GpError> {
        if theta.len() < 3 {
            return Err(GpError::DimensionMismatch { what: "theta", expected: 3, got: theta.len() });
        }
        Self::new(theta[0].exp(), theta[1].exp(), theta[2..].iter().map(|t| t.exp()).collect())
    }
}
