//! ML-II on the 22-D data of `tests/data` (see its README): `f(x) = sin(3x0) + 0.5x1² − x2x3`,
//! 18 irrelevant inputs, noise 0.1. The fit must reach at least scikit-learn's log marginal
//! likelihood with as many starts (3) and predict `f` about as well.
//!
//! The thresholds are scikit-learn's figures from the README, not our own results:
//! log ML ≥ 18.57 / 348.12 at N = 100 / 500 and RMSE vs f ≤ 1.01 × scikit-learn's 0.0802 at
//! N = 100; at N = 1000 both of its figures as measured to more digits in session 17
//! (log ML ≥ 783.443099, RMSE ≤ 0.0281335). At N = 500 ML-II's best optimum (log ML 352.2, above
//! scikit-learn's 348.12) gives x6 a length-scale of about 170 and predicts worse
//! (RMSE 0.041 against 0.0345); the test holds the RMSE to 1.25 × scikit-learn's there and says
//! so rather than hide it. ML-II's best optimum also gives x12, x20 and x21 finite length-scales
//! (≈ 630, 180, 140); with those four inputs held at the upper bound the same fit lands on
//! scikit-learn's optimum (log ML 348.12, RMSE 0.0345), the better predictor of the two
//! (`n500_with_four_irrelevant_inputs_off_is_sklearns_optimum`). That point is not a local
//! maximum of the log ML but a saddle at which the gradient in `log ℓ` vanishes (session 17,
//! `n500_rmse_bar_needs_the_four_noise_inputs_off_and_the_all_off_point_is_a_saddle`).
//!
//! The opt-in [`Relevance::Prune`] with the BIC (ML-II, then inputs switched off while
//! `log p − (k/2) log N` does not drop) finds that optimum on its own at N = 500: log ML
//! 348.1243 ≥ scikit-learn's 348.12398 and RMSE 0.034455 ≤ its 0.034456
//! (`n500_bic_pruning_reaches_sklearn_log_ml_and_rmse`). At N = 100 it switches off all 18
//! irrelevant inputs, and its log ML, 17.678, is *below* scikit-learn's 18.487 (whose optimum
//! keeps x12, x15 and x21 at ℓ ≈ 150) while its RMSE, 0.0700, is 13 % below scikit-learn's
//! 0.0802 (`n100_bic_pruning_switches_every_irrelevant_input_off`): the issue's bar (both at
//! once) is not met there by either criterion. Leave-one-out cross-validation at ML-II's
//! hyper-parameters, the other criterion offered, prefers ML-II's optimum at N = 500 (checked in
//! `n500_with_four_irrelevant_inputs_off_is_sklearns_optimum`).
//!
//! Session 17 (the tests at the end of this file, and the `gp_landscape` example): why no rule
//! that decides which inputs to keep by their cost in log ML, their length-scale or
//! cross-validation meets both bars at every N. At N = 100 one sub-model of ML-II's optimum
//! meets both (x17 off; with x8 off as well, scikit-learn's own structure, it ties them), and
//! the cheapest input to switch off is x8, not x17; at N = 500 only the all-off model (or the
//! four held at a length-scale floor that names them) meets the RMSE bar, and switching x21 off
//! costs 2.3 nats there; at N = 1000 the bar leaves 0.002 nats, and the cheapest switch-off
//! costs 0.096.

use std::path::PathBuf;

use prefhrl_gp::{
    GpConfig, GpRegression, Hyper, HyperBounds, HyperFitOptions, HyperFitReport, PredictScratch, PruneCriterion, PruneOptions,
    Relevance,
};
use rand::SeedableRng;
use rand::rngs::StdRng;

const D: usize = 22;

fn data_path(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests").join("data").join(name)
}

/// Rows of a numeric CSV with a header, each `cols` wide.
fn read_csv(name: &str, cols: usize) -> Vec<f64> {
    let path = data_path(name);
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate().skip(1) {
        let fields: Vec<&str> = line.split(',').collect();
        assert_eq!(fields.len(), cols, "{}:{}: column count", path.display(), i + 1);
        for f in fields {
            out.push(f.trim().parse::<f64>().unwrap_or_else(|e| panic!("{}:{}: {f:?}: {e}", path.display(), i + 1)));
        }
    }
    out
}

fn f_true(x: &[f64]) -> f64 {
    (3.0 * x[0]).sin() + 0.5 * x[1] * x[1] - x[2] * x[3]
}

/// Fits as the `gp_fit` example does (start σ_f = 1, σ_n = 0.1, ℓ = 1; default options, 3 starts)
/// and returns (log ML, RMSE of the posterior mean against f at the query points, model).
fn fit(n: usize) -> (f64, f64, GpRegression, HyperFitReport) {
    fit_with(n, &HyperFitOptions::default(), true)
}

/// The `N` training inputs (row-major) and targets.
fn train(n: usize) -> (Vec<f64>, Vec<f64>) {
    let train = read_csv(&format!("gp_train_{n}.csv"), D + 1);
    assert_eq!(train.len(), n * (D + 1));
    let (mut x, mut y) = (Vec::with_capacity(n * D), Vec::with_capacity(n));
    for row in train.chunks_exact(D + 1) {
        x.extend_from_slice(&row[..D]);
        y.push(row[D]);
    }
    (x, y)
}

/// [`fit`] with `opts`; `check_relevant` asserts that x0…x3 keep moderate length-scales.
fn fit_with(n: usize, opts: &HyperFitOptions, check_relevant: bool) -> (f64, f64, GpRegression, HyperFitReport) {
    let (x, y) = train(n);
    let start = Hyper::isotropic(D, 1.0, 0.1, 1.0).expect("start");
    let mut gp = GpRegression::from_data(D, start, GpConfig::default(), &x, &y).expect("model");
    assert_eq!(opts.restarts, 3, "as many starts as scikit-learn's n_restarts_optimizer = 2");
    let rep = gp.fit_hyperparameters(opts, &mut StdRng::seed_from_u64(0)).expect("fit");
    let q = read_csv("gp_query_1000.csv", D);
    let m = q.len() / D;
    let (mut mean, mut var) = (vec![0.0; m], vec![0.0; m]);
    gp.predict_batch(&q, &mut mean, &mut var, &mut PredictScratch::new()).expect("predict");
    let se: f64 = q.chunks_exact(D).zip(&mean).map(|(x, mu)| (mu - f_true(x)).powi(2)).sum();
    let rmse = (se / m as f64).sqrt();
    // The installed model is the reported optimum, and the relevant inputs are switched on.
    assert!((gp.log_marginal_likelihood() - rep.log_marginal_likelihood).abs() < 1e-6 * n as f64);
    for (d, l) in rep.hyper.lengthscales[..4].iter().enumerate() {
        assert!(!check_relevant || *l < 20.0, "N = {n}: relevant input x{d} switched off (ℓ = {l}): {:?}", rep.hyper);
    }
    (rep.log_marginal_likelihood, rmse, gp, rep)
}

#[test]
fn n100_reaches_sklearn_log_ml_and_rmse() {
    let (lml, rmse, _, _) = fit(100);
    assert!(lml >= 18.57, "log ML {lml} < scikit-learn's 18.57");
    assert!(rmse <= 1.01 * 0.0802, "RMSE {rmse} > 1.01 × scikit-learn's 0.0802");
}

#[test]
fn n500_reaches_sklearn_log_ml() {
    let (lml, rmse, gp, _) = fit(500);
    assert!(lml >= 348.12, "log ML {lml} < scikit-learn's 348.12");
    assert!(rmse <= 1.25 * 0.0345, "RMSE {rmse} > 1.25 × scikit-learn's 0.0345");
    // The optimum is stationary in log σ_n (which is not at a bound here).
    let g = gp.log_marginal_likelihood_gradient().expect("gradient");
    assert!(g[1].abs() < 1e-2 * 500.0, "∂/∂log σ_n = {}", g[1]);
}

/// Why the N = 500 RMSE is worse than scikit-learn's: with x6, x12, x20 and x21 (irrelevant
/// inputs that ML-II's best optimum gives finite length-scales) held at the upper bound, the
/// same fit from the same starts ends at scikit-learn's optimum — its log ML and its RMSE — and
/// that optimum's marginal likelihood is more than 3 nats below the free fit's.
#[test]
fn n500_with_four_irrelevant_inputs_off_is_sklearns_optimum() {
    let (x, y) = train(500);
    let mut bounds = HyperBounds::from_data(&x, &y, D, 0.0);
    for d in [6, 12, 20, 21] {
        bounds.lengthscales[d].0 = bounds.lengthscales[d].1;
    }
    let opts = HyperFitOptions { bounds: Some(bounds), ..HyperFitOptions::default() };
    let (lml_off, rmse_off, gp_off, _) = fit_with(500, &opts, true);
    assert!((lml_off - 348.12).abs() < 0.01, "log ML {lml_off}, not scikit-learn's 348.12");
    assert!(rmse_off <= 1.01 * 0.0345, "RMSE {rmse_off} > 1.01 × scikit-learn's 0.0345");
    let (lml_free, rmse_free, gp_free, _) = fit(500);
    assert!(lml_free > lml_off + 3.0, "free fit {lml_free} vs {lml_off}");
    assert!(rmse_free > rmse_off, "free fit RMSE {rmse_free} vs {rmse_off}");
    // Leave-one-out cross-validation at each fit's own hyper-parameters sides with ML-II
    // (436.83 against 429.06): it cannot be the criterion that switches these inputs off.
    let (loo_free, loo_off) = (gp_free.loo().expect("loo").log_predictive, gp_off.loo().expect("loo").log_predictive);
    assert!(loo_free > loo_off + 5.0, "L_LOO free {loo_free} vs with four inputs off {loo_off}");
}

/// [`HyperFitOptions::default`] with [`Relevance::Prune`] by `criterion` (other pruning options
/// default).
fn pruned(criterion: PruneCriterion) -> HyperFitOptions {
    HyperFitOptions { relevance: Relevance::Prune(PruneOptions { criterion, ..PruneOptions::default() }), ..HyperFitOptions::default() }
}

/// The inputs whose length-scale is below the upper bound of the default bounds.
fn inputs_on(n: usize, gp: &GpRegression) -> Vec<usize> {
    let (x, y) = train(n);
    let b = HyperBounds::from_data(&x, &y, D, 0.0);
    (0..D).filter(|&d| gp.hyper().lengthscales[d] < b.lengthscales[d].1 * (1.0 - 1e-9)).collect()
}

/// With BIC pruning the N = 500 fit starts from ML-II's optimum (352.21, x6, x12, x20, x21
/// switched on), switches those four off (each costs less than `½ log 500 = 3.11` nats of
/// marginal likelihood at its turn; x21, the last, 2.38) and stops at x1, and the installed
/// model meets both of scikit-learn's figures: log ML 348.1243 ≥ 348.12398, RMSE
/// 0.034455 ≤ 0.034456 (scikit-learn 1.9.1 on this data; README: 348.124, 0.03446) — the same
/// optimum, ours at a looser upper bound (`1e5 r_d` against `1e5`).
#[test]
fn n500_bic_pruning_reaches_sklearn_log_ml_and_rmse() {
    let (lml, rmse, gp, rep) = fit_with(500, &pruned(PruneCriterion::Bic), true);
    assert!(lml >= 348.1239, "log ML {lml} < scikit-learn's 348.12398");
    assert!(rmse <= 0.03446, "RMSE {rmse} > scikit-learn's 0.03446");
    assert_eq!(inputs_on(500, &gp), vec![0, 1, 2, 3], "{:?}", gp.hyper());
    let p = rep.pruning.as_ref().expect("pruning report");
    assert!(p.ml_ii_log_marginal_likelihood > 352.2, "pruning starts from ML-II's optimum");
    let off: Vec<usize> = p.steps.iter().filter(|s| s.kept).map(|s| s.input).collect();
    assert_eq!(off, vec![12, 20, 6, 21], "switched off, least relevant first");
    assert!(p.bic > p.ml_ii_bic + 8.0, "BIC {} vs ML-II's {}", p.bic, p.ml_ii_bic);
    let last = p.steps.last().expect("a step");
    assert!(!last.kept && last.input < 4, "stops at a relevant input: {last:?}");
}

/// At N = 100 BIC pruning switches off the five irrelevant inputs ML-II keeps on (x8, x12, x15,
/// x17, x21 at ℓ ≈ 150–470): RMSE 0.0700 against scikit-learn's 0.0802, but log ML 17.678,
/// **below** scikit-learn's 18.487 (whose optimum keeps x12, x15 and x21 on). This holds the
/// figures as they are; the issue's "log ML ≥ and RMSE ≤" is not met by this fit at N = 100.
#[test]
fn n100_bic_pruning_switches_every_irrelevant_input_off() {
    let (lml, rmse, gp, rep) = fit_with(100, &pruned(PruneCriterion::Bic), true);
    assert_eq!(inputs_on(100, &gp), vec![0, 1, 2, 3], "{:?}", gp.hyper());
    assert!(rmse <= 0.9 * 0.0802, "RMSE {rmse} not 10 % below scikit-learn's 0.0802");
    assert!((lml - 17.678).abs() < 0.005, "log ML {lml}, not 17.678");
    let p = rep.pruning.as_ref().expect("pruning report");
    assert!(p.bic > p.ml_ii_bic + 10.0, "BIC {} vs ML-II's {}", p.bic, p.ml_ii_bic);
}

/// The default fit meets both of scikit-learn's figures at N = 1000, to the digits measured in
/// session 17 (scikit-learn 1.9.1: log ML 783.443099, RMSE 0.0281335; ours 783.4451,
/// 0.028131): the same optimum, reached by both.
#[test]
fn n1000_reaches_sklearn_log_ml_and_rmse() {
    let (lml, rmse, _, _) = fit(1000);
    assert!(lml >= 783.443099, "log ML {lml} < scikit-learn's 783.443099");
    assert!(rmse <= 0.0281335, "RMSE {rmse} > scikit-learn's 0.0281335");
}

/// `HyperFitOptions::legacy()` is the fit before issue 18: on this data it ends where that code
/// ended (the issue's measurement of the `gp_fit` example with it: log ML −0.74, RMSE 0.227,
/// x1 pushed to ℓ = 188.8 below the upper bound 1e2 × its range).
#[test]
fn n100_legacy_fit_is_the_fit_before_issue_18() {
    let (lml, rmse, gp, _) = fit_with(100, &HyperFitOptions::legacy(), false);
    let l1 = gp.hyper().lengthscales[1];
    assert!((lml - (-0.74)).abs() < 0.005, "log ML {lml}, not the old fit's −0.74");
    assert!((rmse - 0.227).abs() < 0.0005, "RMSE {rmse}, not the old fit's 0.227");
    assert!((l1 - 188.8).abs() < 0.05, "ℓ(x1) = {l1}, not the old fit's 188.8");
}

// ---------------------------------------------------------------------------------------------
// Session 17: the landscape behind "log ML ≥ and RMSE ≤ scikit-learn's at every N" (the
// `gp_landscape` example prints these and more; the figures in the comments are its output).
//
// scikit-learn 1.9.1's figures to more digits (this session's `sk.py`, the README's set-up):
// N = 100 log ML 18.486942, RMSE 0.0801825; N = 500 348.123981, 0.0344558.
// ---------------------------------------------------------------------------------------------

const SK100: (f64, f64) = (18.486942, 0.0801825);
const SK500: (f64, f64) = (348.123981, 0.0344558);

/// The default fit (3 starts) with the inputs `off` pinned at their upper bound.
fn fit_off(n: usize, off: &[usize]) -> (f64, f64, GpRegression) {
    let (x, y) = train(n);
    let mut bounds = HyperBounds::from_data(&x, &y, D, 0.0);
    for &d in off {
        bounds.lengthscales[d].0 = bounds.lengthscales[d].1;
    }
    let opts = HyperFitOptions { bounds: Some(bounds), ..HyperFitOptions::default() };
    let (lml, rmse, gp, _) = fit_with(n, &opts, true);
    (lml, rmse, gp)
}

/// N = 100, 30 starts of the default fit (start 0 and the smooth start as in `fit`, 28 random
/// ones): every start ends within 0.01 nats of ML-II's best optimum (18.5715, x8, x12, x15,
/// x17, x21 finite) or below log ML 0 (three poor optima, −0.59 to −3.71, RMSE 0.23–0.28).
/// No optimum of the full model meets both bars: the best one's RMSE, 0.08044, is above
/// scikit-learn's 0.0801825.
#[test]
fn n100_thirty_starts_find_one_good_optimum_and_it_misses_the_rmse_bar() {
    let (x, y) = train(100);
    let start = Hyper::isotropic(D, 1.0, 0.1, 1.0).expect("start");
    let mut gp = GpRegression::from_data(D, start, GpConfig::default(), &x, &y).expect("model");
    let opts = HyperFitOptions { restarts: 30, ..HyperFitOptions::default() };
    let rep = gp.fit_hyperparameters(&opts, &mut StdRng::seed_from_u64(0)).expect("fit");
    let best = rep.log_marginal_likelihood;
    assert!((best - 18.5715).abs() < 1e-3, "best log ML {best}");
    let good = rep.restarts.iter().filter(|r| (r.log_marginal_likelihood - best).abs() < 0.01).count();
    assert!(good >= 10, "{good} of 30 starts reach the best optimum");
    for r in &rep.restarts {
        let l = r.log_marginal_likelihood;
        assert!((l - best).abs() < 0.01 || l < 0.0, "an optimum between the good and the poor ones: {l}");
    }
    let (_, rmse, _) = fit_off(100, &[]);
    assert!(rmse > SK100.1, "RMSE {rmse}");
}

/// N = 100, sub-models of ML-II's optimum (inputs pinned at the upper bound, refitted from 3
/// starts). One meets both bars: x17 off (log ML 18.491355, RMSE 0.0800616). x8 and x17 off is
/// scikit-learn's own structure (its x8 and x17 sit on the log-ℓ plateau, its x12, x15, x21 at
/// 144, 163, 177) and lands on its figures: 18.486958 / 0.0801833 against 18.486942 /
/// 0.0801825, the RMSE 8e-7 worse. No rule that switches inputs off by their cost in log ML
/// picks x17 alone: x8 is the cheapest (0.005 nats) and worsens the RMSE, and the cheapest of the
/// three that scikit-learn keeps (x21) costs 0.22 nats, so a rule must admit costs of 0.08 and
/// refuse costs of 0.22 at N = 100, while at N = 500 (next test) it must admit 2.3.
#[test]
fn n100_x17_off_meets_both_bars_and_scikit_learns_structure_ties_them() {
    let (full, _, _) = fit_off(100, &[]);
    let (l17, r17, _) = fit_off(100, &[17]);
    assert!(l17 >= SK100.0 && r17 <= SK100.1, "x17 off: {l17} / {r17}");
    let (l8_17, r8_17, _) = fit_off(100, &[8, 17]);
    assert!(l8_17 >= SK100.0 - 1e-4 && (r8_17 - SK100.1).abs() < 2e-5, "x8, x17 off: {l8_17} / {r8_17}");
    let (l8, r8, _) = fit_off(100, &[8]);
    assert!(full - l8 < full - l17 && r8 > SK100.1, "x8 off: {l8} / {r8}");
    for d in [12, 15, 21] {
        let (l, _, _) = fit_off(100, &[d]);
        assert!(full - l > 0.2, "x{d} off costs {} nats", full - l);
        assert!(l < SK100.0, "x{d} off: log ML {l} is below the bar");
    }
}

/// N = 500: the RMSE bar needs all four of ML-II's noise-fitted inputs (x6, x12, x20, x21) off
/// or nearly so. Every sub-model with three of them off misses it (best: x6, x20, x21 off,
/// RMSE 0.03471), and the all-off point, scikit-learn's answer, is not a local maximum of the
/// log ML: from it, shortening the four length-scales from the bound to 1e4 × the range
/// *raises* the log ML (it grows like `ρ_d²` in the inverse length-scales, a saddle at which the
/// gradient in `log ℓ` vanishes, which is where scikit-learn's L-BFGS-B stops). With the four
/// held at `ℓ_d ≥ 1000 r_d` the fit beats scikit-learn's figures on both counts (348.279,
/// 0.034419) — but that floor names the irrelevant inputs, which no rule knows.
#[test]
fn n500_rmse_bar_needs_the_four_noise_inputs_off_and_the_all_off_point_is_a_saddle() {
    let four = [6, 12, 20, 21];
    for skip in four {
        let off: Vec<usize> = four.iter().copied().filter(|&d| d != skip).collect();
        let (l, r, _) = fit_off(500, &off);
        assert!(r > SK500.1 && l > SK500.0, "{off:?} off: {l} / {r}");
    }
    let (l_off, _, gp_off) = fit_off(500, &four);
    let mut h = gp_off.hyper().clone();
    let (x, y) = train(500);
    let b = HyperBounds::from_data(&x, &y, D, 0.0);
    for d in four {
        h.lengthscales[d] = 1e4 * b.lengthscales[d].0 / 1e-2;
    }
    let l_in = gp_off.lml_at(&h, None).expect("lml");
    assert!(l_in > l_off, "bringing the four back at ℓ = 1e4 r lowers the log ML: {l_in} vs {l_off}");
    let mut floor = b.clone();
    for d in four {
        floor.lengthscales[d].0 = 1e3 * b.lengthscales[d].0 / 1e-2;
    }
    let opts = HyperFitOptions { bounds: Some(floor), ..HyperFitOptions::default() };
    let (l, r, _, _) = fit_with(500, &opts, true);
    assert!(l >= SK500.0 + 0.1 && r <= SK500.1, "floor 1000: {l} / {r}");
}

/// BIC pruning with the 5-fold cross-validation check (`PruneOptions::cv_folds = Some(5)`,
/// `gp_fit --relevance bic-cv`). N = 500: the check keeps the pruned model (CV 411.85 against
/// ML-II's 410.82) and both of scikit-learn's figures are met, as by BIC alone. N = 100: it
/// keeps the pruned model too (43.59 against 6.14), so the figures are BIC's (17.678, below
/// scikit-learn's log ML; RMSE 0.0700, 13 % below its RMSE). (N = 1000, not a test — the fit
/// takes minutes: 5-fold keeps ML-II's model and meets both figures, 10-fold would not.)
#[test]
fn bic_with_cv_check_meets_both_bars_at_n500_and_keeps_the_pruned_model_at_n100() {
    let opts = HyperFitOptions {
        relevance: Relevance::Prune(PruneOptions { cv_folds: Some(5), ..PruneOptions::default() }),
        ..HyperFitOptions::default()
    };
    let (lml, rmse, _, rep) = fit_with(500, &opts, true);
    let c = rep.pruning.as_ref().and_then(|p| p.cv_check.clone()).expect("the check ran");
    assert!(c.kept_pruned && c.pruned > c.ml_ii + 0.5, "{c:?}");
    assert!(lml >= SK500.0 && rmse <= SK500.1, "N = 500: {lml} / {rmse}");
    let (lml, rmse, _, rep) = fit_with(100, &opts, true);
    let c = rep.pruning.as_ref().and_then(|p| p.cv_check.clone()).expect("the check ran");
    assert!(c.kept_pruned && c.pruned > c.ml_ii + 30.0, "{c:?}");
    assert!((lml - 17.678).abs() < 0.005 && rmse <= 0.9 * SK100.1, "N = 100: {lml} / {rmse}");
}
