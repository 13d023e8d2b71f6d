//! Context features ψ(s) of the lower-level policies (paper Sec. III-B.2, after Eq. 15).
//!
//! The paper defines the m-th context feature with a squared-exponential kernel on M random
//! context samples s_m, ψ_m(s) = k_SE(s, s_m). We prepend a constant bias feature so that the
//! policy mean Wᵀψ(s) can represent a context-independent offset:
//!
//! ψ(s) = (1, k_SE(s, s_1), …, k_SE(s, s_M)),
//! k_SE(s, s_m) = exp(−½ Σ_d (s_d − s_{m,d})² / b_d²).
//!
//! [`FeatureMap`] abstracts over feature maps so that the policy and the REPS update also work
//! with [`LinearFeatures`] ψ(s) = (1, s) (used for tests on problems whose optimum is linear).
//! Every feature map puts the bias at index 0; the REPS value features and the ridge penalty rely
//! on that.

use rand::{Rng, RngExt};

use crate::error::{RepsError, Result, check_finite, check_len};

/// Largest context dimension the pipeline's messages carry (the grasp location R¹², plus the
/// perceived object height with `grasp.context_height`).
pub const MAX_CONTEXT_DIM: usize = 13;
/// Largest number M of squared-exponential centres (the message holds 32 features incl. bias).
pub const MAX_CENTRES: usize = 31;
/// Largest number of features including the bias.
pub const MAX_FEATURES: usize = MAX_CENTRES + 1;

/// A map from contexts s ∈ R^{D_s} to features ψ(s) ∈ R^F with ψ_0(s) = 1 (the bias).
pub trait FeatureMap {
    /// Context dimension D_s.
    fn context_dim(&self) -> usize;
    /// Number of features F, bias included.
    fn n_features(&self) -> usize;
    /// Writes ψ(s) into `out`.
    ///
    /// Callers guarantee `s.len() == self.context_dim()` and `out.len() == self.n_features()`;
    /// implementations may panic otherwise (the public entry points of this crate check lengths
    /// and return [`RepsError::DimensionMismatch`] first).
    fn eval_into(&self, s: &[f64], out: &mut [f64]);

    /// ψ(s) as a new vector, with a length check.
    fn eval(&self, s: &[f64]) -> Result<Vec<f64>> {
        check_len("context", self.context_dim(), s.len())?;
        let mut out = vec![0.0; self.n_features()];
        self.eval_into(s, &mut out);
        Ok(out)
    }
}

/// Squared-exponential context features with a bias, ψ(s) = (1, k_SE(s, s_1), …, k_SE(s, s_M)).
///
/// One bandwidth b_d per context dimension, shared by all centres (the layout of the pipeline's
/// `PolicyParams` message).
#[derive(Debug, Clone, PartialEq)]
pub struct ContextFeatures {
    dim: usize,
    /// Centres s_m, row-major M × D_s.
    centres: Vec<f64>,
    bandwidth: Vec<f64>,
    /// ½ / b_d², cached.
    half_inv_bw2: Vec<f64>,
}

impl ContextFeatures {
    /// Builds the features from centres (row-major M × D_s, row m−1 is s_m) and bandwidths b_d.
    ///
    /// Errors if D_s = 0 or > [`MAX_CONTEXT_DIM`], M > [`MAX_CENTRES`], the centre buffer is not a
    /// multiple of D_s, a bandwidth is not finite and positive, or a centre is not finite.
    pub fn new(context_dim: usize, centres: Vec<f64>, bandwidth: Vec<f64>) -> Result<Self> {
        if context_dim == 0 {
            return Err(RepsError::InvalidParameter {
                what: "context_dim",
                reason: "must be at least 1".into(),
            });
        }
        if context_dim > MAX_CONTEXT_DIM {
            return Err(RepsError::TooLarge {
                what: "context dimension",
                limit: MAX_CONTEXT_DIM,
                got: context_dim,
            });
        }
        if !centres.len().is_multiple_of(context_dim) {
            return Err(RepsError::InvalidParameter {
                what: "centres",
                reason: format!(
                    "length {} is not a multiple of the context dimension {context_dim}",
                    centres.len()
                ),
            });
        }
        let m = centres.len() / context_dim;
        if m > MAX_CENTRES {
            return Err(RepsError::TooLarge { what: "number of centres M", limit: MAX_CENTRES, got: m });
        }
        check_len("bandwidth", context_dim, bandwidth.len())?;
        check_finite("centres", &centres)?;
        check_finite("bandwidth", &bandwidth)?;
        if let Some(i) = bandwidth.iter().position(|&b| b <= 0.0) {
            return Err(RepsError::InvalidParameter {
                what: "bandwidth",
                reason: format!("b_{i} = {} must be positive", bandwidth[i]),
            });
        }
        let half_inv_bw2 = bandwidth.iter().map(|b| 0.5 / (b * b)).collect();
        Ok(Self { dim: context_dim, centres, bandwidth, half_inv_bw2 })
    }

    /// Draws M distinct centres uniformly without replacement from given context samples
    /// (the paper's "M random context samples").
    pub fn from_context_samples<C: AsRef<[f64]>, R: Rng + ?Sized>(
        contexts: &[C],
        m: usize,
        bandwidth: Vec<f64>,
        rng: &mut R,
    ) -> Result<Self> {
        let dim = bandwidth.len();
        if m > contexts.len() {
            return Err(RepsError::TooFewContexts { requested: m, available: contexts.len() });
        }
        for c in contexts {
            check_len("context sample", dim, c.as_ref().len())?;
        }
        // Partial Fisher–Yates shuffle of the indices.
        let mut idx: Vec<usize> = (0..contexts.len()).collect();
        let mut centres = Vec::with_capacity(m * dim);
        for k in 0..m {
            let j = rng.random_range(k..idx.len());
            idx.swap(k, j);
            centres.extend_from_slice(contexts[idx[k]].as_ref());
        }
        Self::new(dim, centres, bandwidth)
    }

    /// Draws M centres uniformly from the box Π_d [lower_d, upper_d].
    pub fn from_box<R: Rng + ?Sized>(
        lower: &[f64],
        upper: &[f64],
        m: usize,
        bandwidth: Vec<f64>,
        rng: &mut R,
    ) -> Result<Self> {
        let dim = lower.len();
        check_len("box upper corner", dim, upper.len())?;
        check_finite("box lower corner", lower)?;
        check_finite("box upper corner", upper)?;
        if let Some(d) = (0..dim).find(|&d| upper[d] < lower[d]) {
            return Err(RepsError::InvalidParameter {
                what: "box",
                reason: format!("upper[{d}] = {} < lower[{d}] = {}", upper[d], lower[d]),
            });
        }
        let mut centres = Vec::with_capacity(m * dim);
        for _ in 0..m {
            for d in 0..dim {
                let u: f64 = rng.random();
                centres.push(lower[d] + u * (upper[d] - lower[d]));
            }
        }
        Self::new(dim, centres, bandwidth)
    }

    /// Number of centres M (features without the bias).
    pub fn n_centres(&self) -> usize {
        self.centres.len() / self.dim
    }

    /// Centres, row-major M × D_s.
    pub fn centres(&self) -> &[f64] {
        &self.centres
    }

    /// Centre s_m for m = 1..=M (row m−1 of [`centres`](Self::centres)); `None` out of range.
    pub fn centre(&self, m: usize) -> Option<&[f64]> {
        if m == 0 || m > self.n_centres() {
            return None;
        }
        Some(&self.centres[(m - 1) * self.dim..m * self.dim])
    }

    /// Bandwidths b_d.
    pub fn bandwidth(&self) -> &[f64] {
        &self.bandwidth
    }
}

impl FeatureMap for ContextFeatures {
    fn context_dim(&self) -> usize {
        self.dim
    }

    fn n_features(&self) -> usize {
        1 + self.n_centres()
    }

    #[inline]
    fn eval_into(&self, s: &[f64], out: &mut [f64]) {
        out[0] = 1.0;
        for (o, c) in out[1..].iter_mut().zip(self.centres.chunks_exact(self.dim)) {
            let mut q = 0.0;
            for ((&sd, &cd), &h) in s.iter().zip(c).zip(&self.half_inv_bw2) {
                let diff = sd - cd;
                q += diff * diff * h;
            }
            *o = (-q).exp();
        }
    }
}

/// Linear features with a bias, ψ(s) = (1, s_1, …, s_{D_s}).
///
/// With these a linear-Gaussian policy has an affine mean A s + b; useful for problems whose
/// optimal policy is affine (the contextual quadratic bandit in the tests).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LinearFeatures {
    dim: usize,
}

impl LinearFeatures {
    /// ψ(s) = (1, s) for contexts of dimension `context_dim` (≥ 1, ≤ [`MAX_CENTRES`]).
    pub fn new(context_dim: usize) -> Result<Self> {
        if context_dim == 0 {
            return Err(RepsError::InvalidParameter {
                what: "context_dim",
                reason: "must be at least 1".into(),
            });
        }
        if context_dim > MAX_CENTRES {
            return Err(RepsError::TooLarge {
                what: "context dimension",
                limit: MAX_CENTRES,
                got: context_dim,
            });
        }
        Ok(Self { dim: context_dim })
    }
}

impl FeatureMap for LinearFeatures {
    fn context_dim(&self) -> usize {
        self.dim
    }

    fn n_features(&self) -> usize {
        1 + self.dim
    }

    #[inline]
    fn eval_into(&self, s: &[f64], out: &mut [f64]) {
        out[0] = 1.0;
        out[1..].copy_from_slice(s);
    }
}
