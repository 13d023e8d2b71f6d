//! The landscape of fits on the 22-D data of `tests/data` (issue 18): which local optima of
//! ML-II many starts find, what every sub-model of ML-II's "noise-fitted" inputs gives, and
//! what a length-scale prior (MAP-II) gives — each with its log marginal likelihood and its
//! RMSE against the noise-free `f` at the query points (the figures the issue compares with
//! scikit-learn's).
//!
//! ```text
//! cargo run --release -p prefhrl-gp --example gp_landscape -- N MODE [ARGS]
//! ```
//!
//! * `starts K`: `K` starts of the default fit (start 0 from `σ_f = 1, σ_n = 0.1, ℓ = 1`,
//!   start 1 the smooth start, the others random in the start box, `StdRng` seed 0); one line
//!   per start, then the distinct optima (by the set of inputs with `ℓ_d < u_d` and log ML to
//!   1e-3).
//! * `subsets`: the inputs other than x0…x3 that ML-II's default optimum keeps finite; for every
//!   subset of them pinned at the upper bound, the default fit (3 starts) with those pins.
//! * `cv K [MAXOFF]`: `subsets`, each with K-fold cross-validation with refits (fold `j` holds
//!   out `i ≡ j (mod K)`; the rest refitted by ML-II, 1 start from the candidate, same pins;
//!   score `Σ log N(y_i; μ_i, s_i² + σ_n²)` over the held-out points).
//! * `cvends K`: that CV for ML-II's model and for the model with all of them pinned off.
//! * `cvprune K`: the backward elimination of `Relevance::Prune` (largest `ℓ_d / r_d` first,
//!   one ML-II run from the current point with the input pinned) scored by that CV; stop at the
//!   first rejection.
//! * `floor L…`: ML-II's finite inputs other than x0…x3 held at `ℓ_d ≥ L r_d`, refitted.
//! * `prior KIND λ…`: MAP-II from ML-II's optimum with `log p(θ) = −λ Σ_d r_d ρ_d` (`KIND = l1`,
//!   an exponential prior on `r_d/ℓ_d`), `−λ σ_f Σ_d r_d ρ_d` (`l1f`, on each input's RMS slope
//!   `σ_f/ℓ_d` times its range) or `−½ λ Σ_d (r_d ρ_d)²` (`l2`, half-normal), then the log ML of
//!   that point (without the prior) and its RMSE; and the same structure (inputs at the lower
//!   bound of `ρ`) refitted by ML-II.
//! * `logfit`: the default fit with `LengthscaleParam::Log`, every start printed.
//! * `sklearn-path`: one start as scikit-learn's first (`σ_f² = σ_n² = ℓ = 1`, bounds 1e-5…1e5,
//!   `log` variables) with our optimiser.
//!
//! This is an exploration tool, not a fitting rule: nothing here is used by the crate.

use std::collections::BTreeMap;
use std::path::PathBuf;

use prefhrl_gp::{
    GpConfig, GpRegression, Hyper, HyperBounds, HyperFitOptions, LbfgsOptions, LengthscaleParam, PredictScratch, minimize,
};
use rand::SeedableRng;

const D: usize = 22;

/// A distinct optimum: the inputs with `ℓ_d < u_d` and the log ML in units of 1e-3.
type OptimumKey = (Vec<usize>, i64);
/// The starts that reached it, its log ML, RMSE and description.
type Optimum = (Vec<usize>, f64, f64, String);

fn read_csv(path: &PathBuf, cols: usize) -> Result<Vec<f64>, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate().skip(1) {
        let fields: Vec<&str> = line.split(',').collect();
        if fields.len() != cols {
            return Err(format!("{}:{}: {} columns, expected {cols}", path.display(), i + 1, fields.len()));
        }
        for f in fields {
            out.push(f.trim().parse::<f64>().map_err(|e| format!("{}:{}: {f:?}: {e}", path.display(), i + 1))?);
        }
    }
    Ok(out)
}

fn f_true(x: &[f64]) -> f64 {
    (3.0 * x[0]).sin() + 0.5 * x[1] * x[1] - x[2] * x[3]
}

struct Setup {
    x: Vec<f64>,
    y: Vec<f64>,
    q: Vec<f64>,
    bounds: HyperBounds,
}

impl Setup {
    fn model(&self) -> Result<GpRegression, String> {
        let start = Hyper::isotropic(D, 1.0, 0.1, 1.0).map_err(|e| e.to_string())?;
        GpRegression::from_data(D, start, GpConfig::default(), &self.x, &self.y).map_err(|e| e.to_string())
    }

    fn rmse(&self, h: &Hyper) -> Result<f64, String> {
        let mut gp = self.model()?;
        gp.set_hyper(h.clone()).map_err(|e| e.to_string())?;
        let m = self.q.len() / D;
        let (mut mean, mut var) = (vec![0.0; m], vec![0.0; m]);
        gp.predict_batch(&self.q, &mut mean, &mut var, &mut PredictScratch::new()).map_err(|e| e.to_string())?;
        let se: f64 = self.q.chunks_exact(D).zip(&mean).map(|(x, mu)| (mu - f_true(x)).powi(2)).sum();
        Ok((se / m as f64).sqrt())
    }

    /// [`Setup::kfold_lpd`] as a line of text.
    fn kfold(&self, k: usize, h: &Hyper, bounds: &HyperBounds) -> Result<String, String> {
        Ok(self.kfold_score(k, h, bounds)?.1)
    }

    /// [`Setup::kfold_lpd`] and its line of text.
    fn kfold_score(&self, k: usize, h: &Hyper, bounds: &HyperBounds) -> Result<(f64, String), String> {
        let (lpd, rmse_y) = self.kfold_lpd(k, h, bounds)?;
        Ok((lpd, format!("{k}-fold CV lpd {lpd:.6} rmse_y {rmse_y:.6}")))
    }

    /// K-fold cross-validation with refits: fold `j` holds out the points `i ≡ j (mod K)`; the
    /// other points' model is refitted by ML-II (1 start, from `h`, within `bounds`) and
    /// predicts the held-out `y`. Returns the summed log predictive density of the held-out
    /// targets (`N(y; μ, s² + σ_n²)`) and their RMSE.
    fn kfold_lpd(&self, k: usize, h: &Hyper, bounds: &HyperBounds) -> Result<(f64, f64), String> {
        if k < 2 || k > self.y.len() {
            return Err(format!("K = {k}: need 2 ≤ K ≤ N"));
        }
        let n = self.y.len();
        let (mut lpd, mut se) = (0.0, 0.0);
        for j in 0..k {
            let (mut xt, mut yt, mut xv, mut yv) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
            for i in 0..n {
                let row = &self.x[i * D..(i + 1) * D];
                if i % k == j {
                    xv.extend_from_slice(row);
                    yv.push(self.y[i]);
                } else {
                    xt.extend_from_slice(row);
                    yt.push(self.y[i]);
                }
            }
            let mut gp = GpRegression::from_data(D, h.clone(), GpConfig::default(), &xt, &yt).map_err(|e| e.to_string())?;
            let opts = HyperFitOptions { restarts: 1, bounds: Some(bounds.clone()), ..HyperFitOptions::default() };
            let r = gp.fit_hyperparameters(&opts, &mut rand::rngs::StdRng::seed_from_u64(0)).map_err(|e| e.to_string())?;
            let m = yv.len();
            let (mut mean, mut var) = (vec![0.0; m], vec![0.0; m]);
            gp.predict_batch(&xv, &mut mean, &mut var, &mut PredictScratch::new()).map_err(|e| e.to_string())?;
            let s2n = r.hyper.sigma_n * r.hyper.sigma_n;
            for ((y, mu), v) in yv.iter().zip(&mean).zip(&var) {
                let s2 = v + s2n;
                lpd += -0.5 * ((y - mu) * (y - mu) / s2 + s2.ln() + (2.0 * std::f64::consts::PI).ln());
                se += (y - mu) * (y - mu);
            }
        }
        Ok((lpd, (se / n as f64).sqrt()))
    }

    fn on(&self, h: &Hyper) -> Vec<usize> {
        (0..D).filter(|&d| h.lengthscales[d] < self.bounds.lengthscales[d].1 * (1.0 - 1e-9)).collect()
    }

    fn describe(&self, h: &Hyper) -> String {
        let on: Vec<String> = self.on(h).iter().map(|&d| format!("x{d}={:.2}", h.lengthscales[d])).collect();
        format!("sf={:.4} sn={:.5} {}", h.sigma_f, h.sigma_n, on.join(" "))
    }
}

fn run(args: &[String]) -> Result<(), String> {
    let usage = "usage: gp_landscape N starts K | subsets [MAXOFF] | cv K [MAXOFF] | cvends K | cvprune K | floor L... | sklearn-path | logfit | prior l1|l2 LAMBDA...";
    let n: usize = args.first().ok_or(usage)?.parse().map_err(|e| format!("N: {e}"))?;
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests").join("data");
    let train = read_csv(&dir.join(format!("gp_train_{n}.csv")), D + 1)?;
    let q = read_csv(&dir.join("gp_query_1000.csv"), D)?;
    let (mut x, mut y) = (Vec::new(), Vec::new());
    for row in train.chunks_exact(D + 1) {
        x.extend_from_slice(&row[..D]);
        y.push(row[D]);
    }
    let bounds = HyperBounds::from_data(&x, &y, D, 0.0);
    let s = Setup { x, y, q, bounds };
    match args.get(1).map(String::as_str) {
        Some("starts") => {
            let k: usize = args.get(2).ok_or(usage)?.parse().map_err(|e| format!("K: {e}"))?;
            let mut gp = s.model()?;
            let opts = HyperFitOptions { restarts: k, ..HyperFitOptions::default() };
            let rep = gp.fit_hyperparameters(&opts, &mut rand::rngs::StdRng::seed_from_u64(0)).map_err(|e| e.to_string())?;
            let mut optima: BTreeMap<OptimumKey, Optimum> = BTreeMap::new();
            for (i, r) in rep.restarts.iter().enumerate() {
                let Some(h) = &r.hyper else {
                    println!("start {i}: failed {:?}", r.outcome);
                    continue;
                };
                let rmse = s.rmse(h)?;
                println!("start {i}: log ML {:.5} RMSE {:.5} evals {} {:?} | {}", r.log_marginal_likelihood, rmse, r.evaluations, r.outcome, s.describe(h));
                let key = (s.on(h), (r.log_marginal_likelihood * 1e3).round() as i64);
                optima.entry(key).or_insert((Vec::new(), r.log_marginal_likelihood, rmse, s.describe(h))).0.push(i);
            }
            let mut v: Vec<_> = optima.into_values().collect();
            v.sort_by(|a, b| b.1.total_cmp(&a.1));
            println!("distinct optima ({}):", v.len());
            for (starts, lml, rmse, desc) in v {
                println!("  log ML {lml:.5} RMSE {rmse:.5} starts {starts:?} | {desc}");
            }
        }
        Some(mode @ ("subsets" | "cv")) => {
            // subsets [MAXOFF]; cv K [MAXOFF]
            let (folds, max_off_arg) = if mode == "cv" {
                (Some(args.get(2).ok_or(usage)?.parse::<usize>().map_err(|e| format!("K: {e}"))?), args.get(3))
            } else {
                (None, args.get(2))
            };
            let max_off: usize = match max_off_arg {
                Some(a) => a.parse().map_err(|e| format!("MAXOFF: {e}"))?,
                None => usize::MAX,
            };
            let mut gp = s.model()?;
            let rep = gp.fit_hyperparameters(&HyperFitOptions::default(), &mut rand::rngs::StdRng::seed_from_u64(0)).map_err(|e| e.to_string())?;
            let extra: Vec<usize> = s.on(&rep.hyper).into_iter().filter(|&d| d >= 4).collect();
            println!("ML-II: log ML {:.5} RMSE {:.5} | {}", rep.log_marginal_likelihood, s.rmse(&rep.hyper)?, s.describe(&rep.hyper));
            for mask in 0..(1usize << extra.len()) {
                if (mask as u64).count_ones() as usize > max_off {
                    continue;
                }
                let off: Vec<usize> = (0..extra.len()).filter(|i| mask >> i & 1 == 1).map(|i| extra[i]).collect();
                let mut b = s.bounds.clone();
                for &d in &off {
                    b.lengthscales[d].0 = b.lengthscales[d].1;
                }
                let mut gp = s.model()?;
                let opts = HyperFitOptions { bounds: Some(b.clone()), ..HyperFitOptions::default() };
                let r = gp.fit_hyperparameters(&opts, &mut rand::rngs::StdRng::seed_from_u64(0)).map_err(|e| e.to_string())?;
                let cv = match folds {
                    Some(k) => format!(" | {}", s.kfold(k, &r.hyper, &b)?),
                    None => String::new(),
                };
                println!("off {:?}: log ML {:.6} RMSE {:.7} best start {}{cv} | {}", off, r.log_marginal_likelihood, s.rmse(&r.hyper)?, r.best_restart, s.describe(&r.hyper));
            }
        }
        Some("cvends") => {
            // cvends K: K-fold CV (with refits) of ML-II's model and of the model with every
            // input other than x0…x3 that ML-II keeps finite pinned at the upper bound.
            let k: usize = args.get(2).ok_or(usage)?.parse().map_err(|e| format!("K: {e}"))?;
            let mut gp = s.model()?;
            let rep = gp.fit_hyperparameters(&HyperFitOptions::default(), &mut rand::rngs::StdRng::seed_from_u64(0)).map_err(|e| e.to_string())?;
            println!("ML-II: log ML {:.5} RMSE {:.5} | {} | {}", rep.log_marginal_likelihood, s.rmse(&rep.hyper)?, s.kfold(k, &rep.hyper, &s.bounds)?, s.describe(&rep.hyper));
            let mut b = s.bounds.clone();
            for d in s.on(&rep.hyper).into_iter().filter(|&d| d >= 4) {
                b.lengthscales[d].0 = b.lengthscales[d].1;
            }
            let mut gp = s.model()?;
            let opts = HyperFitOptions { bounds: Some(b.clone()), ..HyperFitOptions::default() };
            let r = gp.fit_hyperparameters(&opts, &mut rand::rngs::StdRng::seed_from_u64(0)).map_err(|e| e.to_string())?;
            println!("all off: log ML {:.5} RMSE {:.5} | {} | {}", r.log_marginal_likelihood, s.rmse(&r.hyper)?, s.kfold(k, &r.hyper, &b)?, s.describe(&r.hyper));
        }
        Some("cvprune") => {
            // cvprune K: backward elimination as Relevance::Prune does it (largest ℓ_d/r_d first,
            // one ML-II run from the current point with the input pinned at its bound), scored
            // by K-fold CV with refits; stop at the first rejection.
            let k: usize = args.get(2).ok_or(usage)?.parse().map_err(|e| format!("K: {e}"))?;
            let mut gp = s.model()?;
            let rep = gp.fit_hyperparameters(&HyperFitOptions::default(), &mut rand::rngs::StdRng::seed_from_u64(0)).map_err(|e| e.to_string())?;
            let mut h = rep.hyper.clone();
            let mut b = s.bounds.clone();
            let (mut score, mut txt) = s.kfold_score(k, &h, &b)?;
            println!("ML-II: log ML {:.6} RMSE {:.7} | {txt} | {}", rep.log_marginal_likelihood, s.rmse(&h)?, s.describe(&h));
            let ranges: Vec<f64> = s.bounds.lengthscales.iter().map(|b| b.0 / 1e-2).collect();
            let mut tried = [false; D];
            loop {
                let cand = (0..D)
                    .filter(|&d| !tried[d] && s.on(&h).contains(&d))
                    .max_by(|&a, &c| (h.lengthscales[a] / ranges[a]).total_cmp(&(h.lengthscales[c] / ranges[c])));
                let Some(d) = cand else { break };
                tried[d] = true;
                let mut bt = b.clone();
                bt.lengthscales[d].0 = bt.lengthscales[d].1;
                let mut g = s.model()?;
                let mut h0 = h.clone();
                h0.lengthscales[d] = bt.lengthscales[d].1;
                g.set_hyper(h0).map_err(|e| e.to_string())?;
                let opts = HyperFitOptions { restarts: 1, bounds: Some(bt.clone()), ..HyperFitOptions::default() };
                let r = g.fit_hyperparameters(&opts, &mut rand::rngs::StdRng::seed_from_u64(0)).map_err(|e| e.to_string())?;
                let (sc, t) = s.kfold_score(k, &r.hyper, &bt)?;
                let kept = sc >= score;
                println!("try x{d} off: log ML {:.6} RMSE {:.7} | {t} | {}", r.log_marginal_likelihood, s.rmse(&r.hyper)?, if kept { "kept" } else { "rejected" });
                if !kept {
                    break;
                }
                (h, b, score, txt) = (r.hyper, bt, sc, t);
            }
            println!("final: log ML {:.6} RMSE {:.7} | {txt} | {}", s.model().and_then(|mut g| { g.set_hyper(h.clone()).map_err(|e| e.to_string())?; Ok(g.log_marginal_likelihood()) })?, s.rmse(&h)?, s.describe(&h));
        }
        Some("logfit") => {
            // The default fit (3 starts) in log ℓ variables instead of ρ = 1/ℓ.
            let mut gp = s.model()?;
            let opts = HyperFitOptions { lengthscale_param: LengthscaleParam::Log, ..HyperFitOptions::default() };
            let rep = gp.fit_hyperparameters(&opts, &mut rand::rngs::StdRng::seed_from_u64(0)).map_err(|e| e.to_string())?;
            for (i, r) in rep.restarts.iter().enumerate() {
                if let Some(h) = &r.hyper {
                    println!("start {i}: log ML {:.6} RMSE {:.7} evals {} | {}", r.log_marginal_likelihood, s.rmse(h)?, r.evaluations, s.describe(h));
                }
            }
            println!("best: log ML {:.6} RMSE {:.7}", rep.log_marginal_likelihood, s.rmse(&rep.hyper)?);
        }
        Some("sklearn-path") => {
            // One start as scikit-learn's first: σ_f² = 1, σ_n² = 1, ℓ = 1, its bounds
            // (1e-5…1e5 on σ_f², σ_n² and ℓ) and its variables (log), with our optimiser.
            let (lo, hi) = (1e-5f64, 1e5f64);
            let b = HyperBounds { sigma_f: (lo.sqrt(), hi.sqrt()), sigma_n: (lo.sqrt(), hi.sqrt()), lengthscales: vec![(lo, hi); D] };
            let mut gp = s.model()?;
            gp.set_hyper(Hyper::isotropic(D, 1.0, 1.0, 1.0).map_err(|e| e.to_string())?).map_err(|e| e.to_string())?;
            let opts = HyperFitOptions {
                restarts: 1,
                bounds: Some(b.clone()),
                lengthscale_param: LengthscaleParam::Log,
                smooth_start: false,
                ..HyperFitOptions::default()
            };
            let r = gp.fit_hyperparameters(&opts, &mut rand::rngs::StdRng::seed_from_u64(0)).map_err(|e| e.to_string())?;
            let near: Vec<String> = (0..D).filter(|&d| r.hyper.lengthscales[d] < 1e4).map(|d| format!("x{d}={:.2}", r.hyper.lengthscales[d])).collect();
            println!("sklearn-like path: log ML {:.6} RMSE {:.7} evals {} | ℓ < 1e4: {}", r.log_marginal_likelihood, s.rmse(&r.hyper)?, r.restarts[0].evaluations, near.join(" "));
        }
        Some("floor") => {
            // floor L...: ML-II's finite inputs other than x0…x3 held at ℓ_d ≥ L r_d.
            let mut gp = s.model()?;
            let rep = gp.fit_hyperparameters(&HyperFitOptions::default(), &mut rand::rngs::StdRng::seed_from_u64(0)).map_err(|e| e.to_string())?;
            let extra: Vec<usize> = s.on(&rep.hyper).into_iter().filter(|&d| d >= 4).collect();
            println!("ML-II: log ML {:.5} RMSE {:.5} | {}", rep.log_marginal_likelihood, s.rmse(&rep.hyper)?, s.describe(&rep.hyper));
            for l in &args[2..] {
                let l: f64 = l.parse().map_err(|e| format!("L: {e}"))?;
                let mut b = s.bounds.clone();
                for &d in &extra {
                    b.lengthscales[d].0 = (l * b.lengthscales[d].0 / 1e-2).min(b.lengthscales[d].1);
                }
                let mut gp = s.model()?;
                let opts = HyperFitOptions { bounds: Some(b), ..HyperFitOptions::default() };
                let r = gp.fit_hyperparameters(&opts, &mut rand::rngs::StdRng::seed_from_u64(0)).map_err(|e| e.to_string())?;
                println!("floor {l}: log ML {:.5} RMSE {:.6} | {}", r.log_marginal_likelihood, s.rmse(&r.hyper)?, s.describe(&r.hyper));
            }
        }
        Some("prior") => {
            let kind = args.get(2).ok_or(usage)?.clone();
            let mut gp = s.model()?;
            let rep = gp.fit_hyperparameters(&HyperFitOptions::default(), &mut rand::rngs::StdRng::seed_from_u64(0)).map_err(|e| e.to_string())?;
            println!("ML-II: log ML {:.5} RMSE {:.5} | {}", rep.log_marginal_likelihood, s.rmse(&rep.hyper)?, s.describe(&rep.hyper));
            let param = LengthscaleParam::Inverse;
            let ranges: Vec<f64> = s.bounds.lengthscales.iter().map(|b| b.0 / 1e-2).collect();
            let mut lo = vec![s.bounds.sigma_f.0.ln(), s.bounds.sigma_n.0.ln()];
            let mut hi = vec![s.bounds.sigma_f.1.ln(), s.bounds.sigma_n.1.ln()];
            for &(a, b) in &s.bounds.lengthscales {
                lo.push(1.0 / b);
                hi.push(1.0 / a);
            }
            let lbfgs = LbfgsOptions { pgtol: 1e-5, ftol: 1e-10, max_iter: 200, max_evals: 400, ..Default::default() };
            let nf = n as f64;
            for lam in args[3..].iter() {
                let lam: f64 = lam.parse().map_err(|e| format!("λ: {e}"))?;
                let obj = |t: &[f64], g: &mut [f64]| -> f64 {
                    let Ok(h) = param.decode(t) else { return f64::INFINITY };
                    let Ok(v) = gp.lml_at(&h, Some(g)) else { return f64::INFINITY };
                    param.chain_gradient(&h, g);
                    let mut prior = 0.0;
                    for d in 0..D {
                        let u = ranges[d] * t[d + 2];
                        if kind == "l1" {
                            prior -= lam * u;
                            g[d + 2] -= lam * ranges[d];
                        } else if kind == "l1f" {
                            // −λ σ_f r_d ρ_d: the RMS slope of f along d times its range.
                            let sf = t[0].exp();
                            prior -= lam * sf * u;
                            g[d + 2] -= lam * sf * ranges[d];
                            g[0] -= lam * sf * u;
                        } else {
                            prior -= 0.5 * lam * u * u;
                            g[d + 2] -= lam * u * ranges[d];
                        }
                    }
                    for gi in g.iter_mut() {
                        *gi *= -1.0 / nf;
                    }
                    -(v + prior) / nf
                };
                let t0 = param.encode(&rep.hyper);
                let r = minimize(obj, &t0, &lo, &hi, &lbfgs).map_err(|e| e.to_string())?;
                let h = param.decode(&r.x).map_err(|e| e.to_string())?;
                let lml = gp.lml_at(&h, None).map_err(|e| e.to_string())?;
                println!("{kind} λ={lam}: MAP log ML {lml:.5} RMSE {:.5} evals {} | {}", s.rmse(&h)?, r.evaluations, s.describe(&h));
                // The same structure refitted by ML-II (3 starts).
                let mut b = s.bounds.clone();
                for d in 0..D {
                    if !s.on(&h).contains(&d) {
                        b.lengthscales[d].0 = b.lengthscales[d].1;
                    }
                }
                let mut g2 = s.model()?;
                let opts = HyperFitOptions { bounds: Some(b), ..HyperFitOptions::default() };
                let r2 = g2.fit_hyperparameters(&opts, &mut rand::rngs::StdRng::seed_from_u64(0)).map_err(|e| e.to_string())?;
                println!("   refit ML-II on that structure: log ML {:.5} RMSE {:.5} | {}", r2.log_marginal_likelihood, s.rmse(&r2.hyper)?, s.describe(&r2.hyper));
            }
        }
        _ => return Err(usage.into()),
    }
    Ok(())
}

fn main() -> std::process::ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    match run(&args) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            std::process::ExitCode::FAILURE
        }
    }
}
