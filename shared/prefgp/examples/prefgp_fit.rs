//! Fit a preference GP from CSV files and print predictions.
//!
//! `cargo run -p prefhrl-prefgp --example prefgp_fit -- [--fast] [--botorch-prior] [--restarts K] OUTCOMES.csv PREFERENCES.csv QUERY.csv`
//!
//! `--fast`: [`HyperOptions::fast`] instead of [`HyperOptions::default`]; `--botorch-prior`:
//! BoTorch PairwiseGP's length-scale prior ([`GammaPrior::BOTORCH_LENGTHSCALE`], MAP-II);
//! `--restarts K`: `K` random starts after the first (default 1, i.e. 2 starts).
//!
//! Formats are documented in the crate docs (`prefhrl_prefgp`): outcomes and queries have a
//! header and `D` numeric columns; preferences have the header `winner,loser` and 0-based row
//! indices into the outcomes.  Output: `#`-prefixed hyper-parameter lines and the wall-clock
//! seconds of the fit ([`HyperOptions::default`], from `σ_f = σ_h = ℓ_d = 1`; CSV parsing
//! excluded; and its CPU seconds, on Linux), then CSV `o_0,…,o_{D−1},mean,std` (mean and std with 10 significant digits).

use std::fmt;
use std::path::Path;
use std::process::ExitCode;
use std::time::Instant;

use prefhrl_prefgp::{GammaPrior, HyperOptions, PrefGpError, PreferenceGp, PreferenceHyper};

#[derive(Debug)]
enum AppError {
    Usage,
    Io { file: String, source: std::io::Error },
    Parse { file: String, line: usize, field: usize, msg: String },
    Model { file: String, line: usize, source: PrefGpError },
    Fit(PrefGpError),
}

impl fmt::Display for AppError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            AppError::Usage => write!(f, "usage: prefgp_fit [--fast] [--botorch-prior] [--restarts K] OUTCOMES.csv PREFERENCES.csv QUERY.csv"),
            AppError::Io { file, source } => write!(f, "{file}: {source}"),
            AppError::Parse { file, line, field, msg } => write!(f, "{file}:{line}: field {field}: {msg}"),
            AppError::Model { file, line, source } => write!(f, "{file}:{line}: {source}"),
            AppError::Fit(e) => write!(f, "fit failed: {e}"),
        }
    }
}

/// Rows of a CSV file after the header: `(1-based line number, fields)`.
fn read_rows(path: &str) -> Result<(Vec<String>, Vec<(usize, Vec<String>)>), AppError> {
    let text = std::fs::read_to_string(Path::new(path)).map_err(|source| AppError::Io { file: path.into(), source })?;
    let mut lines = text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty());
    let Some((_, header)) = lines.next() else {
        return Err(AppError::Parse { file: path.into(), line: 1, field: 1, msg: "empty file (a header is required)".into() });
    };
    let header: Vec<String> = header.split(',').map(|s| s.trim().to_string()).collect();
    let rows = lines.map(|(i, l)| (i + 1, l.split(',').map(|s| s.trim().to_string()).collect())).collect();
    Ok((header, rows))
}

fn read_points(path: &str, dim: Option<usize>) -> Result<Vec<(usize, Vec<f64>)>, AppError> {
    let (header, rows) = read_rows(path)?;
    let d = dim.unwrap_or(header.len());
    if header.len() != d {
        return Err(AppError::Parse {
            file: path.into(),
            line: 1,
            field: header.len(),
            msg: format!("header has {} columns, expected {d}", header.len()),
        });
    }
    if header.iter().any(|h| h.parse::<f64>().is_ok()) {
        return Err(AppError::Parse { file: path.into(), line: 1, field: 1, msg: "first line must be a header (o_0,…)".into() });
    }
    let mut out = Vec::new();
    for (line, fields) in rows {
        if fields.len() != d {
            return Err(AppError::Parse { file: path.into(), line, field: fields.len(), msg: format!("{} fields, expected {d}", fields.len()) });
        }
        let mut p = Vec::with_capacity(d);
        for (j, s) in fields.iter().enumerate() {
            match s.parse::<f64>() {
                Ok(v) if v.is_finite() => p.push(v),
                _ => return Err(AppError::Parse { file: path.into(), line, field: j + 1, msg: format!("not a finite number: {s:?}") }),
            }
        }
        out.push((line, p));
    }
    Ok(out)
}

fn run(args: &[String]) -> Result<(), AppError> {
    let mut opts = HyperOptions::default();
    let mut files = Vec::new();
    let mut it = args.iter();
    while let Some(a) = it.next() {
        match a.as_str() {
            "--fast" => {
                opts = HyperOptions { restarts: opts.restarts, lengthscale_prior: opts.lengthscale_prior, ..HyperOptions::fast() }
            }
            "--botorch-prior" => opts.lengthscale_prior = Some(GammaPrior::BOTORCH_LENGTHSCALE),
            "--restarts" => opts.restarts = it.next().and_then(|k| k.parse().ok()).ok_or(AppError::Usage)?,
            _ => files.push(a.clone()),
        }
    }
    let [outcomes_path, prefs_path, query_path] = files.as_slice() else {
        return Err(AppError::Usage);
    };
    let outcomes = read_points(outcomes_path, None)?;
    let dim = outcomes.first().map_or(0, |(_, p)| p.len());
    if dim == 0 {
        return Err(AppError::Parse { file: outcomes_path.clone(), line: 2, field: 1, msg: "no outcomes".into() });
    }
    let mut gp = PreferenceGp::new(dim, PreferenceHyper::isotropic(dim, 1.0, 1.0, 1.0)).map_err(AppError::Fit)?;
    for (line, p) in &outcomes {
        gp.add_outcome(p).map_err(|source| AppError::Model { file: outcomes_path.clone(), line: *line, source })?;
    }
    let (header, rows) = read_rows(prefs_path)?;
    if header != ["winner", "loser"] {
        return Err(AppError::Parse { file: prefs_path.clone(), line: 1, field: 1, msg: format!("header must be `winner,loser`, got {:?}", header.join(",")) });
    }
    for (line, fields) in rows {
        if fields.len() != 2 {
            return Err(AppError::Parse { file: prefs_path.clone(), line, field: fields.len(), msg: format!("{} fields, expected 2", fields.len()) });
        }
        let mut idx = [0usize; 2];
        for (j, s) in fields.iter().enumerate() {
            idx[j] = s.parse::<usize>().map_err(|_| AppError::Parse {
                file: prefs_path.clone(),
                line,
                field: j + 1,
                msg: format!("not a 0-based row index: {s:?}"),
            })?;
        }
        gp.add_preference(idx[0], idx[1]).map_err(|source| AppError::Model { file: prefs_path.clone(), line, source })?;
    }
    let queries = read_points(query_path, Some(dim))?;
    let t_fit = Instant::now();
    let cpu_fit = thread_cpu_seconds();
    let report = gp.fit_hyperparameters(&opts).map_err(AppError::Fit)?;
    let fit_seconds = t_fit.elapsed().as_secs_f64();
    let fit_cpu = thread_cpu_seconds().zip(cpu_fit).map(|(b, a)| b - a);
    let h = &report.hyper;
    println!("# outcomes {} preferences {} dim {dim}", gp.num_outcomes(), gp.num_preferences());
    println!("# sigma_f {:.6} sigma_h {:.6} (held)", h.sigma_f, h.sigma_h);
    println!("# lengthscales {}", h.lengthscales.iter().map(|l| format!("{l:.6}")).collect::<Vec<_>>().join(" "));
    println!(
        "# log_evidence {:.6} evaluations {} starts {} newton_iterations {} (final MAP {})",
        report.log_evidence, report.evaluations, report.starts, report.newton_iterations, report.fit.newton_iterations
    );
    println!("# options {}", if opts.search_newton_tolerance.is_some() { "fast" } else { "default" });
    if let Some(p) = opts.lengthscale_prior {
        // Only with the prior, so that the default output stays what it was.
        println!("# lengthscale prior Gamma({}, {}): log_prior {:.6} (without its constant)", p.concentration, p.rate, report.log_prior);
    }
    println!("# fit seconds {fit_seconds:.6}");
    if let Some(cpu) = fit_cpu {
        println!("# fit cpu seconds {cpu:.6}");
    }
    let cols: Vec<String> = (0..dim).map(|d| format!("o_{d}")).collect();
    println!("{},mean,std", cols.join(","));
    for (line, q) in &queries {
        let (m, v) = gp.predict(q).map_err(|source| AppError::Model { file: query_path.clone(), line: *line, source })?;
        let xs: Vec<String> = q.iter().map(|x| format!("{x}")).collect();
        println!("{},{m:.9e},{:.9e}", xs.join(","), v.sqrt());
    }
    Ok(())
}

/// CPU time of this thread (Linux: the first field of `/proc/thread-self/schedstat`, in ns);
/// `None` where that file does not exist.
fn thread_cpu_seconds() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    Some(s.split_whitespace().next()?.parse::<u64>().ok()? as f64 * 1e-9)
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
