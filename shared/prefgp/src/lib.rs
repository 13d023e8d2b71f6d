//! GP preference learning (Chu & Ghahramani 2005) with a Laplace approximation and the
//! expected-KL query criterion, as used for the outcome reward model of Pinsler et al.
//! (ICRA 2018), Sec. III-A.2 (Eqs. 6–9).
//!
//! * Outcomes `O = {o_1..o_N} ⊂ R^D`, preferences `D_≻ = {v_j ≻ u_j}` over their indices.
//! * Latent utility `R_o ~ GP(0, k_SE)` (ARD SE, Eq. 2); likelihood
//!   `p(v ≻ u | f) = Φ((f(v) − f(u)) / (√2 σ_h))`.
//! * [`PreferenceGp::fit`]: MAP `r_MAP` over all outcomes by Newton's method in comparison space
//!   (`B = I + Λ^½ A K Aᵀ Λ^½`, GPML Alg. 3.1) with Armijo step control and warm starts;
//!   posterior `N(r_MAP, (K⁻¹ + Γ_MAP)⁻¹)`, `Γ_MAP = AᵀΛA`.  `K` is never inverted or
//!   factorised, so duplicate outcomes need no jitter.
//! * Predictions (Eqs. 7–9): [`PreferenceGp::predict`], [`PreferenceGp::predict_pair`],
//!   [`PreferenceGp::preference_probability`].
//! * Hyper-parameters by the Laplace evidence with an analytic gradient:
//!   [`PreferenceGp::fit_hyperparameters`] (only `σ_f/σ_h` is identifiable; see [`ScaleMode`]).
//! * The paper's query criterion: [`PreferenceGp::expected_information_gain`]; the same mutual
//!   information from the pair's predictive distribution alone (closed form, `O(M²)`):
//!   [`PreferenceGp::answer_information`].
//! * The SE kernel (`prefhrl_gp::SeArd`) and the bounded L-BFGS (`prefhrl_gp::minimize`) are
//!   the regression GP's; this crate adds the comparison-space matrices and the Laplace steps.
//!
//! ```
//! use prefhrl_prefgp::{PreferenceGp, PreferenceHyper};
//! let mut gp = PreferenceGp::new(1, PreferenceHyper::isotropic(1, 1.0, 1.0, 0.5))?;
//! let a = gp.add_outcome(&[0.0])?;
//! let b = gp.add_outcome(&[1.0])?;
//! gp.add_preference(b, a)?;
//! gp.fit()?;
//! assert!(gp.mean_at_outcomes()[b] > gp.mean_at_outcomes()[a]);
//! assert!(gp.preference_probability(&[1.0], &[0.0])? > 0.5);
//! let eig = gp.expected_information_gain(a, b)?;
//! assert!(eig >= 0.0);
//! # Ok::<(), prefhrl_prefgp::PrefGpError>(())
//! ```
//!
//! # CSV formats of the example `prefgp_fit`
//!
//! `cargo run -p prefhrl-prefgp --example prefgp_fit -- OUTCOMES.csv PREFERENCES.csv QUERY.csv`
//!
//! * `OUTCOMES.csv`: a header line `o_0,o_1,…,o_{D−1}` then one outcome per line (`D` finite
//!   numbers, comma-separated).  Row `i` (0-based, header excluded) is outcome `i`.
//! * `PREFERENCES.csv`: header `winner,loser`, then one preference per line: two 0-based row
//!   indices into `OUTCOMES.csv`, the first preferred to the second.
//! * `QUERY.csv`: the same layout as `OUTCOMES.csv` (header + `D` columns).
//!
//! Blank lines are skipped; any other malformed line stops with an error naming the file, line
//! and field, and a non-zero exit status.  The program fits the hyper-parameters, prints them
//! (lines starting with `#`), then CSV `o_0,…,o_{D−1},mean,std` for every query row.

mod answer_information;
mod error;
mod evidence;
mod kernel;
mod kl;
mod laplace;
mod linalg;
mod model;
pub mod normal;

pub use answer_information::{answer_information_of, binary_entropy};
pub use error::PrefGpError;
pub use evidence::{GammaPrior, HyperOptions, HyperReport, ScaleMode};
pub use laplace::NewtonOptions;
pub use model::{FitReport, PreferenceGp, PreferenceHyper};
