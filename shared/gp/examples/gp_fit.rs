//! Fits a GP (ARD SE kernel, ML-II hyper-parameters) to a training CSV and predicts at query
//! points.
//!
//! ```text
//! cargo run -p prefhrl-gp --example gp_fit -- [--relevance ml-ii|bic|loo] TRAIN.csv QUERY.csv
//! ```
//!
//! `--relevance bic` (or `loo`) fits with the opt-in [`Relevance::Prune`]: ML-II, then inputs
//! switched off one at a time while the BIC (or the leave-one-out log predictive probability)
//! does not get worse ([`PruneOptions`], otherwise default); it also prints ML-II's optimum
//! before the pruning and each tried switch. `--relevance bic-cv` is `bic` with
//! `PruneOptions::cv_folds = Some(5)`: the pruned model is kept only if 5-fold
//! cross-validation with refits does not prefer ML-II's. The default (`ml-ii`) is
//! [`HyperFitOptions::default`] alone, whose output is unchanged by the flag's existence.
//!
//! `TRAIN.csv`: header row, then rows `x_0,…,x_{D−1},y`. `QUERY.csv`: header row, then rows
//! `x_0,…,x_{D−1}` (an extra last column is ignored). Blank lines and `#` lines are skipped.
//! Output: the fitted hyper-parameters, the log marginal likelihood and the wall-clock seconds
//! of the fit (3 starts, [`HyperFitOptions::default`]) and of the batched prediction (the best
//! of 5 calls, as the comparison script times scikit-learn's `predict`; then the same for the
//! opt-in fast path, `PredictScratch::fast`, with its largest differences) as `# ` lines, then CSV
//! `x_0,…,x_{D−1},mean,std`. The start is `σ_f = 1`, `σ_n = 0.1`, `ℓ_d = 1`.

use std::fmt;
use std::process::ExitCode;
use std::time::Instant;

use prefhrl_gp::{GpConfig, GpRegression, Hyper, HyperFitOptions, PredictScratch, PruneCriterion, PruneOptions, Relevance};
use rand::SeedableRng;

#[derive(Debug)]
struct CsvError {
    file: String,
    line: usize,
    column: usize,
    message: String,
}

impl fmt::Display for CsvError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.line == 0 {
            write!(f, "{}: {}", self.file, self.message)
        } else {
            write!(f, "{}:{}:{}: {}", self.file, self.line, self.column, self.message)
        }
    }
}

struct Table {
    header: Vec<String>,
    /// Row-major values and the line number of each row.
    values: Vec<f64>,
    lines: Vec<usize>,
    ncols: usize,
}

/// Reads a numeric CSV with a header. `accept` lists the column counts allowed for data rows;
/// if `None`, rows must match the header.
fn read_csv(path: &str, accept: Option<&[usize]>) -> Result<Table, CsvError> {
    let err = |line: usize, column: usize, message: String| CsvError { file: path.to_string(), line, column, message };
    let text = std::fs::read_to_string(path).map_err(|e| err(0, 0, format!("cannot read file: {e}")))?;
    let mut header: Option<Vec<String>> = None;
    let mut values = Vec::new();
    let mut lines = Vec::new();
    let mut ncols = 0;
    for (idx, raw) in text.lines().enumerate() {
        let line_no = idx + 1;
        let line = raw.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        let Some(h) = &header else {
            header = Some(fields.iter().map(|s| s.to_string()).collect());
            continue;
        };
        let allowed: Vec<usize> = accept.map(|a| a.to_vec()).unwrap_or_else(|| vec![h.len()]);
        if !allowed.contains(&fields.len()) {
            return Err(err(
                line_no,
                fields.len().min(allowed[0]) + 1,
                format!("expected {} columns, found {}", allowed.iter().map(|c| c.to_string()).collect::<Vec<_>>().join(" or "), fields.len()),
            ));
        }
        let used = allowed[0].min(fields.len());
        if ncols == 0 {
            ncols = used;
        }
        for (c, f) in fields.iter().take(used).enumerate() {
            let v: f64 = f.parse().map_err(|_| err(line_no, c + 1, format!("not a number: {f:?}")))?;
            if !v.is_finite() {
                return Err(err(line_no, c + 1, format!("not a finite number: {f:?}")));
            }
            values.push(v);
        }
        lines.push(line_no);
    }
    let Some(header) = header else {
        return Err(err(1, 1, "empty file: expected a header row".into()));
    };
    Ok(Table { header, values, lines, ncols })
}

fn run(args: &[String]) -> Result<(), String> {
    const USAGE: &str = "usage: gp_fit [--relevance ml-ii|bic|bic-cv|loo] TRAIN.csv QUERY.csv";
    let prune = |criterion| Relevance::Prune(PruneOptions { criterion, ..PruneOptions::default() });
    let (relevance, args) = match args {
        [flag, value, rest @ ..] if flag == "--relevance" => match value.as_str() {
            "ml-ii" => (Relevance::MlII, rest),
            "bic" => (prune(PruneCriterion::Bic), rest),
            "bic-cv" => (Relevance::Prune(PruneOptions { cv_folds: Some(5), ..PruneOptions::default() }), rest),
            "loo" => (prune(PruneCriterion::Loo), rest),
            other => return Err(format!("--relevance: expected ml-ii, bic, bic-cv or loo, got {other:?}; {USAGE}")),
        },
        _ => (Relevance::MlII, args),
    };
    let [train_path, query_path] = args else {
        return Err(USAGE.into());
    };
    let train = read_csv(train_path, None).map_err(|e| e.to_string())?;
    if train.header.len() < 2 {
        return Err(format!("{train_path}:1:1: header needs at least 2 columns (x_0, …, y), found {}", train.header.len()));
    }
    let d = train.header.len() - 1;
    let n = train.lines.len();
    if n == 0 {
        return Err(format!("{train_path}: no data rows"));
    }
    let mut x = Vec::with_capacity(n * d);
    let mut y = Vec::with_capacity(n);
    for row in train.values.chunks_exact(train.ncols) {
        x.extend_from_slice(&row[..d]);
        y.push(row[d]);
    }
    let query = read_csv(query_path, Some(&[d, d + 1])).map_err(|e| e.to_string())?;
    let hyper = Hyper::isotropic(d, 1.0, 0.1, 1.0).map_err(|e| e.to_string())?;
    let mut gp = GpRegression::from_data(d, hyper, GpConfig::default(), &x, &y).map_err(|e| format!("{train_path}: {e}"))?;
    let mut rng = rand::rngs::StdRng::seed_from_u64(0);
    let t_fit = Instant::now();
    let opts = HyperFitOptions { relevance, ..HyperFitOptions::default() };
    let rep = gp.fit_hyperparameters(&opts, &mut rng).map_err(|e| format!("{train_path}: fit failed: {e}"))?;
    let fit_seconds = t_fit.elapsed().as_secs_f64();
    println!("# N = {n}, D = {d}");
    let finite = |h: &Hyper| -> String {
        let upper = &rep.bounds.lengthscales;
        let on: Vec<String> = (0..d)
            .filter(|&i| h.lengthscales[i] < upper[i].1 * (1.0 - 1e-9))
            .map(|i| format!("{}={:.4}", train.header[i], h.lengthscales[i]))
            .collect();
        on.join(" ")
    };
    if let Some(p) = &rep.pruning {
        let name = match p.criterion {
            PruneCriterion::Bic => "bic",
            PruneCriterion::Loo => "loo",
        };
        println!("# relevance = {name} (ML-II, then backward elimination of inputs by {name})");
        println!("# ml-ii log marginal likelihood = {:.6}", p.ml_ii_log_marginal_likelihood);
        println!("# ml-ii bic = {:.6}", p.ml_ii_bic);
        println!("# ml-ii loo log predictive = {:.6}", p.ml_ii_loo);
        println!("# ml-ii finite lengthscales = {}", finite(&p.ml_ii_hyper));
        for s in &p.steps {
            println!(
                "# prune {} (lengthscale {:.4e}): log ML {:.6}, bic {:.6}, loo {:.6}, {} evaluations, {}",
                train.header[s.input],
                s.lengthscale,
                s.log_marginal_likelihood,
                s.bic,
                s.loo,
                s.evaluations,
                if s.kept { "kept off" } else { "rejected" }
            );
        }
        if let Some(c) = &p.cv_check {
            println!(
                "# cv check ({}-fold, refits): ml-ii {:.6}, pruned {:.6}, {}",
                c.folds,
                c.ml_ii,
                c.pruned,
                if c.kept_pruned { "pruned model kept" } else { "ml-ii model kept" }
            );
        }
        println!("# bic = {:.6}", p.bic);
        println!("# loo log predictive = {:.6}", p.loo);
    } else {
        println!("# relevance = ml-ii");
    }
    println!("# finite lengthscales = {}", finite(&rep.hyper));
    println!("# sigma_f = {:.6e}", rep.hyper.sigma_f);
    println!("# sigma_n = {:.6e}", rep.hyper.sigma_n);
    for (i, l) in rep.hyper.lengthscales.iter().enumerate() {
        println!("# lengthscale[{i}] ({}) = {l:.6e}", train.header[i]);
    }
    println!("# log marginal likelihood = {:.6}", rep.log_marginal_likelihood);
    println!("# jitter = {:e}", gp.factor().jitter());
    let evaluations: usize = rep.restarts.iter().map(|r| r.evaluations).sum();
    println!("# starts = {}, best = {}, objective evaluations = {evaluations}", rep.restarts.len(), rep.best_restart);
    println!("# fit seconds = {fit_seconds:.6}");
    let m = query.lines.len();
    let mut qx = Vec::with_capacity(m * d);
    for row in query.values.chunks_exact(query.ncols.max(1)) {
        qx.extend_from_slice(&row[..d]);
    }
    let (mut mean, mut var) = (vec![0.0; m], vec![0.0; m]);
    let mut predict_seconds = f64::INFINITY;
    for _ in 0..5 {
        let t_predict = Instant::now();
        gp.predict_batch(&qx, &mut mean, &mut var, &mut PredictScratch::new()).map_err(|e| format!("{query_path}: {e}"))?;
        predict_seconds = predict_seconds.min(t_predict.elapsed().as_secs_f64());
    }
    let std: Vec<f64> = var.iter().map(|v| v.sqrt()).collect();
    println!("# predict seconds = {predict_seconds:.6} ({m} points, mean and std, best of 5 calls)");
    // The opt-in fast path (PredictScratch::fast), timed the same way; the CSV below is the
    // default path's.
    let (mut mean_f, mut var_f) = (vec![0.0; m], vec![0.0; m]);
    let mut fast_seconds = f64::INFINITY;
    for _ in 0..5 {
        let t_predict = Instant::now();
        gp.predict_batch(&qx, &mut mean_f, &mut var_f, &mut PredictScratch::fast()).map_err(|e| format!("{query_path}: {e}"))?;
        fast_seconds = fast_seconds.min(t_predict.elapsed().as_secs_f64());
    }
    let max_diff = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0f64, f64::max);
    let std_f: Vec<f64> = var_f.iter().map(|v| v.sqrt()).collect();
    println!("# predict fast seconds = {fast_seconds:.6} ({m} points, PredictScratch::fast, best of 5 calls)");
    println!("# predict fast max abs difference = {:.3e} (mean), {:.3e} (std)", max_diff(&mean_f, &mean), max_diff(&std_f, &std));
    let names: Vec<String> = (0..d).map(|i| train.header[i].clone()).collect();
    println!("{},mean,std", names.join(","));
    for j in 0..m {
        let xs: Vec<String> = qx[j * d..(j + 1) * d].iter().map(|v| v.to_string()).collect();
        println!("{},{:.9e},{:.9e}", xs.join(","), mean[j], std[j]);
    }
    Ok(())
}

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    match run(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
