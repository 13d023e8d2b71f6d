//! One contextual REPS update on samples read from CSV.
//!
//! ```text
//! cargo run -p prefhrl-reps --example reps_update -- SAMPLES.csv QUERY.csv \
//!     [--eps 0.5] [--features M] [--bandwidth B] [--ridge 1e-6] [--seed 0]
//! ```
//!
//! * `SAMPLES.csv`: a header line naming the columns, then one sample per line. Columns
//!   `s_0 … s_{Ds−1}` are the context, `w_0 … w_{Dω−1}` the policy parameters ω, and `reward` the
//!   reward; they may appear in any order. D_s and D_ω are the numbers of `s_*` and `w_*` columns
//!   (their indices must be exactly 0..D−1). Other column names are an error.
//! * `QUERY.csv`: a header `s_0 … s_{Ds−1}`, then one context per line.
//!
//! The policy features are M = min(`--features`, N) (default 10) squared-exponential centres drawn
//! from the sample contexts (seed `--seed`), bandwidth b_d = `--bandwidth` for every dimension or,
//! by default, the standard deviation of context dimension d (1 if it is constant). The initial
//! policy is the plain (uniform-weight) ML fit to the samples; one REPS update with ε = `--eps`
//! follows. Printed: η, KL, effective sample size, entropies, W and Σ_ω of the new policy, then a
//! CSV block `s_*, mean_*, std_*` of the new policy at each query context.
//!
//! Errors name the file, line and field, and the exit code is non-zero.

use std::fmt;
use std::process::ExitCode;

use prefhrl_reps::{
    ContextFeatures, FeatureMap, LinearGaussianPolicy, RepsConfig, RepsError, Sample, fit_weighted_ml, reps_update,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

#[derive(Debug)]
enum CliError {
    Usage(String),
    Io { file: String, source: std::io::Error },
    Parse { file: String, line: usize, field: String, msg: String },
    Reps(RepsError),
}

impl fmt::Display for CliError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            CliError::Usage(m) => write!(
                f,
                "{m}\nusage: reps_update SAMPLES.csv QUERY.csv [--eps E] [--features M] [--bandwidth B] [--ridge R] [--seed S]"
            ),
            CliError::Io { file, source } => write!(f, "{file}: {source}"),
            CliError::Parse { file, line, field, msg } => write!(f, "{file}:{line}: field `{field}`: {msg}"),
            CliError::Reps(e) => write!(f, "REPS: {e}"),
        }
    }
}

impl From<RepsError> for CliError {
    fn from(e: RepsError) -> Self {
        CliError::Reps(e)
    }
}

struct Options {
    samples: String,
    query: String,
    eps: f64,
    features: usize,
    bandwidth: Option<f64>,
    ridge: f64,
    seed: u64,
}

fn parse_args() -> Result<Options, CliError> {
    let mut pos = Vec::new();
    let mut o = Options { samples: String::new(), query: String::new(), eps: 0.5, features: 10, bandwidth: None, ridge: 1e-6, seed: 0 };
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let mut val = |name: &str| args.next().ok_or_else(|| CliError::Usage(format!("{name} needs a value")));
        let num = |name: &str, v: String| -> Result<f64, CliError> {
            v.parse::<f64>().map_err(|_| CliError::Usage(format!("{name}: `{v}` is not a number")))
        };
        match a.as_str() {
            "--eps" => o.eps = num("--eps", val("--eps")?)?,
            "--bandwidth" => o.bandwidth = Some(num("--bandwidth", val("--bandwidth")?)?),
            "--ridge" => o.ridge = num("--ridge", val("--ridge")?)?,
            "--features" => {
                let v = val("--features")?;
                o.features = v.parse().map_err(|_| CliError::Usage(format!("--features: `{v}` is not a count")))?
            }
            "--seed" => {
                let v = val("--seed")?;
                o.seed = v.parse().map_err(|_| CliError::Usage(format!("--seed: `{v}` is not an integer")))?
            }
            s if s.starts_with("--") => return Err(CliError::Usage(format!("unknown flag {s}"))),
            _ => pos.push(a),
        }
    }
    if pos.len() != 2 {
        return Err(CliError::Usage(format!("expected 2 files, got {}", pos.len())));
    }
    o.query = pos.pop().unwrap_or_default();
    o.samples = pos.pop().unwrap_or_default();
    Ok(o)
}

/// Column roles of a header: (kind, index) with kind 's', 'w' or 'r'.
fn parse_header(file: &str, header: &str, allow: &[char]) -> Result<(Vec<(char, usize)>, usize, usize), CliError> {
    let mut cols = Vec::new();
    let (mut ns, mut nw, mut nr) = (0, 0, 0);
    for name in header.split(',').map(str::trim) {
        let bad = |msg: &str| CliError::Parse { file: file.into(), line: 1, field: name.into(), msg: msg.into() };
        let role = if name == "reward" {
            nr += 1;
            ('r', 0)
        } else if let Some(i) = name.strip_prefix("s_") {
            ns += 1;
            ('s', i.parse().map_err(|_| bad("bad context column index"))?)
        } else if let Some(i) = name.strip_prefix("w_") {
            nw += 1;
            ('w', i.parse().map_err(|_| bad("bad parameter column index"))?)
        } else {
            return Err(bad("unknown column (expected s_<i>, w_<j> or reward)"));
        };
        if !allow.contains(&role.0) {
            return Err(bad("column not allowed in this file"));
        }
        cols.push(role);
    }
    for (kind, n) in [('s', ns), ('w', nw)] {
        let mut idx: Vec<usize> = cols.iter().filter(|c| c.0 == kind).map(|c| c.1).collect();
        idx.sort_unstable();
        if idx != (0..n).collect::<Vec<_>>() {
            return Err(CliError::Parse {
                file: file.into(),
                line: 1,
                field: format!("{kind}_*"),
                msg: format!("indices must be exactly 0..{n} without repeats, got {idx:?}"),
            });
        }
    }
    if allow.contains(&'r') && nr != 1 {
        return Err(CliError::Parse { file: file.into(), line: 1, field: "reward".into(), msg: format!("expected exactly one reward column, got {nr}") });
    }
    if ns == 0 {
        return Err(CliError::Parse { file: file.into(), line: 1, field: "s_0".into(), msg: "no context columns".into() });
    }
    if allow.contains(&'w') && nw == 0 {
        return Err(CliError::Parse { file: file.into(), line: 1, field: "w_0".into(), msg: "no parameter columns".into() });
    }
    Ok((cols, ns, nw))
}

/// Reads a CSV file into (header roles, D_s, D_ω, rows of (context, omega, reward)).
fn read_csv(file: &str, allow: &[char]) -> Result<(usize, usize, Vec<Sample>), CliError> {
    let text = std::fs::read_to_string(file).map_err(|source| CliError::Io { file: file.into(), source })?;
    let mut lines = text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty());
    let (_, header) = lines.next().ok_or_else(|| CliError::Parse { file: file.into(), line: 1, field: "header".into(), msg: "empty file".into() })?;
    let (cols, ns, nw) = parse_header(file, header, allow)?;
    let names: Vec<&str> = header.split(',').map(str::trim).collect();
    let mut rows = Vec::new();
    for (ln, line) in lines {
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        if fields.len() != cols.len() {
            return Err(CliError::Parse {
                file: file.into(),
                line: ln + 1,
                field: "*".into(),
                msg: format!("expected {} fields, got {}", cols.len(), fields.len()),
            });
        }
        let mut s = Sample { context: vec![0.0; ns], omega: vec![0.0; nw], reward: 0.0 };
        for ((&(kind, idx), v), name) in cols.iter().zip(&fields).zip(&names) {
            let x: f64 = v.parse().map_err(|_| CliError::Parse {
                file: file.into(),
                line: ln + 1,
                field: (*name).into(),
                msg: format!("`{v}` is not a number"),
            })?;
            if !x.is_finite() {
                return Err(CliError::Parse { file: file.into(), line: ln + 1, field: (*name).into(), msg: format!("`{v}` is not finite") });
            }
            match kind {
                's' => s.context[idx] = x,
                'w' => s.omega[idx] = x,
                _ => s.reward = x,
            }
        }
        rows.push(s);
    }
    Ok((ns, nw, rows))
}

fn print_matrix(name: &str, m: &[f64], cols: usize) {
    println!("{name}:");
    for row in m.chunks(cols) {
        let r: Vec<String> = row.iter().map(|x| format!("{x:>12.5e}")).collect();
        println!("  {}", r.join(" "));
    }
}

fn run() -> Result<(), CliError> {
    let o = parse_args()?;
    let (ds, dw, samples) = read_csv(&o.samples, &['s', 'w', 'r'])?;
    if samples.is_empty() {
        return Err(CliError::Parse { file: o.samples.clone(), line: 2, field: "*".into(), msg: "no samples".into() });
    }
    let (qds, _, queries) = read_csv(&o.query, &['s'])?;
    if qds != ds {
        return Err(CliError::Parse {
            file: o.query.clone(),
            line: 1,
            field: "s_*".into(),
            msg: format!("{qds} context columns, but the samples have {ds}"),
        });
    }
    let n = samples.len();
    let bandwidth: Vec<f64> = match o.bandwidth {
        Some(b) => vec![b; ds],
        None => (0..ds)
            .map(|d| {
                let mean = samples.iter().map(|s| s.context[d]).sum::<f64>() / n as f64;
                let var = samples.iter().map(|s| (s.context[d] - mean).powi(2)).sum::<f64>() / n as f64;
                if var > 0.0 { var.sqrt() } else { 1.0 }
            })
            .collect(),
    };
    let contexts: Vec<&[f64]> = samples.iter().map(|s| s.context.as_slice()).collect();
    let mut rng = ChaCha8Rng::seed_from_u64(o.seed);
    let m = o.features.min(n);
    let features = ContextFeatures::from_context_samples(&contexts, m, bandwidth, &mut rng)?;
    let cfg = RepsConfig { epsilon: o.eps, ridge: o.ridge, ..RepsConfig::default() };
    let initial: LinearGaussianPolicy =
        fit_weighted_ml(&features, &samples, &vec![1.0; n], &cfg, None)?;
    let rep = reps_update(&initial, &samples, &cfg)?;
    let p = &rep.policy;
    println!("samples N = {n}, D_s = {ds}, D_omega = {dw}, features F = {} (M = {m})", features.n_features());
    println!("epsilon = {}", cfg.epsilon);
    println!("eta = {:.6e} (normalised {:.6e})", rep.eta, rep.eta_normalized);
    println!("KL = {:.6e} (bound active: {})", rep.kl, rep.kl_bound_active);
    println!("effective sample size = {:.2}", rep.effective_sample_size);
    println!("entropy: {:.4} -> {:.4}", rep.previous_entropy, rep.entropy);
    println!("dual g = {:.6e}, feature residual = {:.2e}", rep.dual, rep.feature_residual);
    print_matrix("W (row j = feature j, bias first)", p.weights(), dw);
    print_matrix("Sigma_omega", p.covariance(), dw);
    println!();
    let header: Vec<String> = (0..ds)
        .map(|d| format!("s_{d}"))
        .chain((0..dw).map(|d| format!("mean_{d}")))
        .chain((0..dw).map(|d| format!("std_{d}")))
        .collect();
    println!("{}", header.join(","));
    let std = p.std_devs();
    for q in &queries {
        let mean = p.mean(&q.context)?;
        let row: Vec<String> = q
            .context
            .iter()
            .chain(&mean)
            .chain(&std)
            .map(|x| format!("{x}"))
            .collect();
        println!("{}", row.join(","));
    }
    Ok(())
}

fn main() -> ExitCode {
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
