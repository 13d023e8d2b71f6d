//! Caller-owned scratch of the REPS update ([`RepsWorkspace`]): every per-sample buffer of the
//! dual, its Newton solver, the whitening and the weighted ML fit, grown on first use and
//! reused by later updates (no allocation per Newton or line-search step).

/// Scratch buffers of [`super::reps_update_with`]; reuse one across updates to avoid allocations.
#[derive(Debug, Default, Clone)]
pub struct RepsWorkspace {
    pub(super) psi: Vec<f64>,
    pub(super) omega: Vec<f64>,
    pub(super) r: Vec<f64>,
    /// Centred value features φ̃, N × K.
    pub(super) phi_c: Vec<f64>,
    /// Whitened value features z, N × kw.
    pub(super) phi: Vec<f64>,
    /// The same, column-major (kw × N).
    pub(super) phi_t: Vec<f64>,
    /// Whitening map T, K × kw.
    pub(super) transform: Vec<f64>,
    /// The eigenvalues λ_j of the kept whitening directions (length kw).
    pub(super) kept_eigenvalues: Vec<f64>,
    /// The Newton temperature search's scratch: Cov_p[z] (kw × kw) and its Cholesky factor,
    /// Cov_p[z, x] and the regression coefficients β (length kw).
    pub(super) slope_cov: Vec<f64>,
    pub(super) slope_chol: Vec<f64>,
    pub(super) slope_c: Vec<f64>,
    pub(super) a: Vec<f64>,
    pub(super) p: Vec<f64>,
    pub(super) p_trial: Vec<f64>,
    pub(super) nu: Vec<f64>,
    pub(super) nu_trial: Vec<f64>,
    pub(super) dir: Vec<f64>,
    pub(super) grad: Vec<f64>,
    pub(super) step: Vec<f64>,
    pub(super) hess: Vec<f64>,
    pub(super) best_nu: Vec<f64>,
    pub(super) best_p: Vec<f64>,
    pub(super) ml: MlScratch,
    /// The samples' groups of equal value features ([`super::reps_update_grouped`]): group of
    /// sample i (empty: no grouping), the number of groups M, and per group its first sample.
    pub(super) groups: Vec<u32>,
    pub(super) n_groups: usize,
    pub(super) group_first: Vec<usize>,
    /// Per group: ρ_c(η) = η ln Σ_{i∈c} exp(r_i/η) (length M), the whitened features z_c
    /// (M × kw) and column-major (kw × M), and per-group sums of p (length M).
    pub(super) g_rho: Vec<f64>,
    pub(super) g_phi: Vec<f64>,
    pub(super) g_phi_t: Vec<f64>,
    pub(super) g_p: Vec<f64>,
    pub(super) g_w: Vec<f64>,
    pub(super) g_max: Vec<f64>,
}

#[derive(Debug, Default, Clone)]
pub(super) struct MlScratch {
    pub(super) gram: Vec<f64>,
    pub(super) gram_l: Vec<f64>,
    pub(super) gram2: Vec<f64>,
    pub(super) x: Vec<f64>,
    pub(super) y: Vec<f64>,
    pub(super) w: Vec<f64>,
    pub(super) res: Vec<f64>,
}

impl RepsWorkspace {
    /// An empty workspace (buffers grow on first use).
    pub fn new() -> Self {
        Self::default()
    }
}
