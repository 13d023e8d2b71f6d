//! GP regression with an ARD squared-exponential kernel, ML-II hyper-parameters, incremental
//! Cholesky, and contextual GP-UCB — the context-parameter reward model of Pinsler et al.
//! (ICRA 2018), Sec. III-A.1 (Eqs. 1–5) and the upper-level acquisition of Sec. III-B.1
//! (Eqs. 10–12).
//!
//! Modules:
//! * [`kernel`] — `k(x,x') = σ_f² exp(−½ (x−x')ᵀ diag(ℓ)⁻² (x−x'))` and its gradients;
//! * [`cholesky`] — jittered Cholesky, O(N²) rank extension, triangular solves;
//! * [`gp`] — [`GpRegression`]: the model and its updates, with one file each for the
//!   hyper-parameters, prediction, the log marginal likelihood + gradient, and the ML-II fit;
//! * [`optimize`] — a bounded (projected) L-BFGS minimiser reused by the preference GP;
//! * [`ucb`] — CGP-UCB, its Monte-Carlo expectation over `ω`, and `β_t` schedules.
//!
//! # Example program and its CSV format
//!
//! `cargo run -p prefhrl-gp --example gp_fit -- TRAIN.csv QUERY.csv`
//!
//! * `TRAIN.csv`: one header row, then one row per observation with `D + 1` comma-separated
//!   numbers `x_0, …, x_{D−1}, y` (the last column is the target). `D` is taken from the
//!   header's column count minus one. Blank lines and lines starting with `#` are skipped.
//! * `QUERY.csv`: one header row, then rows of `D` numbers `x_0, …, x_{D−1}` (a `D + 1`-th
//!   column, e.g. a known `y`, is ignored).
//!
//! The program fits the hyper-parameters (3 starts), prints them, the log marginal likelihood
//! and the fit and prediction times as `# ` comment lines, then
//! writes CSV `x_0,…,x_{D−1},mean,std` for the queries to stdout. Malformed input is reported
//! as `FILE:LINE:COLUMN: message` with a non-zero exit status.
//! `--relevance bic` (before the file names) fits with the opt-in [`Relevance::Prune`]
//! instead (ML-II, then inputs switched off by the BIC; `loo` for leave-one-out
//! cross-validation as the criterion; `bic-cv` for the BIC with a 5-fold cross-validation check
//! against ML-II's model, `PruneOptions::cv_folds`) and prints each tried switch.

pub mod cholesky;
mod error;
pub mod gp;
pub mod kernel;
pub mod optimize;
pub mod ucb;

pub use cholesky::{CholeskyFactor, JitterPolicy};
pub use error::GpError;
pub use gp::{
    CvCheck, GpConfig, GpRegression, Hyper, HyperBounds, HyperFitOptions, HyperFitReport, LengthscaleParam, LooPredictive, PruneCriterion, PruneOptions,
    MeanFunction, Prediction, PredictScratch, PruneReport, PruneStep, RandomStarts, Relevance, RestartReport,
};
pub use kernel::{SeArd, exp_nonpositive, exp_nonpositive_fma};
pub use optimize::{LbfgsOptions, LbfgsReport, OptimizeError, Termination, minimize};
pub use ucb::{BetaSchedule, ExpectedUcb, UcbScratch, cgp_ucb, expected_ucb};
