//! Contextual relative entropy policy search (REPS) for the linear-Gaussian lower-level policies
//! of Pinsler et al. (ICRA 2018), Sec. III-B.2, Eqs. 13–16.
//!
//! * [`features`]: context features ψ(s) = (1, k_SE(s, s_1), …, k_SE(s, s_M)) ([`ContextFeatures`])
//!   and ψ(s) = (1, s) ([`LinearFeatures`]).
//! * [`policy`]: π_l(ω|s) = N(ω | Wᵀψ(s), Σ_ω) ([`LinearGaussianPolicy`]).
//! * [`update`]: the REPS dual, its minimisation, and the weighted maximum-likelihood policy
//!   update ([`reps_update`]); see its docs for the math and every numerical choice.
//! * [`ccmaes`]: contextual CMA-ES (Abdolmaleki et al. 2017) for the same policy
//!   ([`ccmaes_update`]), a rank-based update with step-size control that does not collapse.
//!
//! Sizes follow the pipeline's fixed messages: D_s ≤ 12, M ≤ 31 (32 features with the bias),
//! D_ω ≤ 10.

// `!(x > 0.0)` is used on purpose: it is also true for NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod ccmaes;
pub mod error;
pub mod features;
mod linalg;
pub mod policy;
pub mod update;

pub use ccmaes::{BaselineFeatures, CcmaesConfig, CcmaesReport, CcmaesState, CcmaesWorkspace, ccmaes_update, ccmaes_update_with};
pub use error::{RepsError, Result};
pub use features::{ContextFeatures, FeatureMap, LinearFeatures, MAX_CENTRES, MAX_CONTEXT_DIM, MAX_FEATURES};
pub use policy::{LinearGaussianPolicy, MAX_OMEGA_DIM};
pub use update::{
    CovarianceCorrection, EntropyBoundShape, RepsConfig, RepsReport, RepsWorkspace, Sample, TemperatureSearch, ValueFeatures, fit_weighted_ml,
    kl_to_uniform, reps_dual, reps_update, reps_update_grouped, reps_update_with, reps_update_with_features,
};
