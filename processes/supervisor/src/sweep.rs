//! `supervisor sweep CONFIG… --seeds 1-8 [--jobs N] [--processes] --out DIR`: every config ×
//! seed as one run, `--jobs` at a time, and the table a results section needs.
//!
//! Run (config c, seed s) goes to `DIR/<c's file stem>/<s>/`. A run is done when its folder
//! holds a `summary.json` (the recorder writes it last) and a `sweep_config.toml` equal to the
//! config file as it is now (the sweep copies the file there when it starts the run); a sweep
//! run again skips the done runs and redoes the others from scratch (an interrupted run's folder
//! is emptied first), so an interrupted sweep finishes where it stopped and an edited config is
//! run again. By default each run is the in-process runner
//! (`inproc`, beside this binary: the same episodes as the processes, checked by the tests);
//! `--processes` runs `supervisor start` instead. Each run's wall time goes to its
//! `wall_seconds` file.
//!
//! The table (`DIR/table.md`, `DIR/table.csv`, printed) has one row per config: the mean ± std
//! over its seeds of the figures of each run's summary.json — the true reward at learning
//! rollouts 100 / 200 / 250 / 500 (each the mean over the 50 rollouts ending there, summary.json's
//! blocks), the reward over rollouts 400–500 (the blocks ending at 450 and 500), the fraction
//! of the reward ceiling (ball) or the success rate (grasp) and the correct-option rate of the
//! last block, the queries asked in the run, and the wall time of one run.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::Instant;

use anyhow::{Context as _, anyhow, bail};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use serde_json::Value;

/// What to sweep.
#[derive(Debug, Clone)]
pub struct SweepOptions {
    pub configs: Vec<PathBuf>,
    pub seeds: Vec<u64>,
    pub jobs: usize,
    /// Run through the processes (`supervisor start`) instead of the in-process runner.
    pub processes: bool,
    pub out: PathBuf,
    pub progress_bar: bool,
}

/// Seeds from `1-8`, `1,3,5` or `2-4,9`.
pub fn parse_seeds(text: &str) -> anyhow::Result<Vec<u64>> {
    let mut seeds = Vec::new();
    for part in text.split(',').map(str::trim).filter(|p| !p.is_empty()) {
        let num = |s: &str| s.trim().parse::<u64>().map_err(|_| anyhow!("--seeds {text:?}: {s:?} is not a seed (a non-negative integer)"));
        match part.split_once('-') {
            Some((a, b)) => {
                let (a, b) = (num(a)?, num(b)?);
                if a > b {
                    bail!("--seeds {text:?}: the range {part} runs backwards");
                }
                seeds.extend(a..=b);
            }
            None => seeds.push(num(part)?),
        }
    }
    if seeds.is_empty() {
        bail!("--seeds {text:?}: no seed");
    }
    seeds.sort_unstable();
    seeds.dedup();
    Ok(seeds)
}

/// One run of the sweep.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SweepRun {
    pub config: PathBuf,
    /// The config's name in the table and the folder: its file stem.
    pub name: String,
    pub seed: u64,
    pub dir: PathBuf,
}

impl SweepRun {
    /// Finished, and with the config as it is now (module docs).
    pub fn done(&self) -> bool {
        let same_config = match (std::fs::read(&self.config), std::fs::read(self.dir.join("sweep_config.toml"))) {
            (Ok(now), Ok(then)) => now == then,
            _ => false,
        };
        same_config && self.dir.join("summary.json").is_file()
    }
}

/// The runs of a sweep, config-major, and an error if two configs share a file stem.
pub fn plan(opts: &SweepOptions) -> anyhow::Result<Vec<SweepRun>> {
    let mut names: Vec<String> = Vec::new();
    let mut runs = Vec::new();
    for c in &opts.configs {
        let name = c.file_stem().map(|s| s.to_string_lossy().into_owned()).with_context(|| format!("{}: not a file name", c.display()))?;
        if names.contains(&name) {
            bail!("two configs named {name:?}: their runs would share {}/{name}", opts.out.display());
        }
        names.push(name.clone());
        for &seed in &opts.seeds {
            runs.push(SweepRun { config: c.clone(), name: name.clone(), seed, dir: opts.out.join(&name).join(seed.to_string()) });
        }
    }
    Ok(runs)
}

/// Runs one run, in a fresh folder, and writes its wall time.
fn execute(run: &SweepRun, processes: bool, bin_dir: &Path) -> anyhow::Result<()> {
    if run.dir.exists() {
        std::fs::remove_dir_all(&run.dir).with_context(|| format!("clearing the unfinished run {}", run.dir.display()))?;
    }
    std::fs::create_dir_all(&run.dir).with_context(|| format!("creating {}", run.dir.display()))?;
    std::fs::copy(&run.config, run.dir.join("sweep_config.toml")).with_context(|| format!("copying {} into {}", run.config.display(), run.dir.display()))?;
    let log = std::fs::File::create(run.dir.join("sweep.log")).with_context(|| format!("creating {}/sweep.log", run.dir.display()))?;
    let mut cmd = if processes {
        let mut c = Command::new(bin_dir.join("supervisor"));
        c.arg("start").arg(&run.config).arg("--seed").arg(run.seed.to_string()).arg("--run-dir").arg(&run.dir);
        c
    } else {
        let mut c = Command::new(bin_dir.join("inproc"));
        c.arg(&run.config).arg(&run.dir).arg("--seed").arg(run.seed.to_string());
        c
    };
    let t = Instant::now();
    let status = cmd
        .stdin(Stdio::null())
        .stdout(log.try_clone()?)
        .stderr(log)
        .env("NO_COLOR", "1")
        .status()
        .with_context(|| format!("starting {:?}", cmd.get_program()))?;
    let secs = t.elapsed().as_secs_f64();
    if !status.success() {
        bail!("{} seed {} failed ({status}); see {}/sweep.log", run.name, run.seed, run.dir.display());
    }
    std::fs::write(run.dir.join("wall_seconds"), format!("{secs:.3}\n"))?;
    Ok(())
}

/// Runs every run not done yet, `jobs` at a time; stops starting new ones after the first
/// failure, and returns the failures. (A Ctrl-C ends the sweep and its runs together; the
/// interrupted runs have no summary.json and are redone next time.)
pub fn run_sweep(opts: &SweepOptions) -> anyhow::Result<Vec<String>> {
    let runs = plan(opts)?;
    let bin_dir = std::env::current_exe()?.parent().map(Path::to_path_buf).context("the supervisor's folder")?;
    let exe = if opts.processes { "supervisor" } else { "inproc" };
    if !bin_dir.join(exe).is_file() {
        bail!("{} not found beside the supervisor (build it: cargo build --release --workspace --bins)", bin_dir.join(exe).display());
    }
    let todo: Vec<SweepRun> = runs.iter().filter(|r| !r.done()).cloned().collect();
    eprintln!("sweep: {} runs, {} done, {} to run, {} at a time", runs.len(), runs.len() - todo.len(), todo.len(), opts.jobs);
    let bar = if opts.progress_bar && !todo.is_empty() {
        let b = ProgressBar::with_draw_target(Some(todo.len() as u64), ProgressDrawTarget::stderr());
        b.set_style(ProgressStyle::with_template("{elapsed_precise} [{bar:40}] {pos}/{len} runs  ETA {eta}  {msg}").unwrap_or_else(|_| ProgressStyle::default_bar()).progress_chars("=> "));
        b
    } else {
        ProgressBar::hidden()
    };
    let next = AtomicUsize::new(0);
    let failures = Mutex::new(Vec::new());
    let failed = AtomicBool::new(false);
    std::thread::scope(|scope| {
        for _ in 0..opts.jobs.max(1).min(todo.len().max(1)) {
            scope.spawn(|| {
                loop {
                    if failed.load(Ordering::Relaxed) {
                        return;
                    }
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(run) = todo.get(i) else { return };
                    bar.set_message(format!("{} seed {}", run.name, run.seed));
                    if let Err(e) = execute(run, opts.processes, &bin_dir) {
                        failed.store(true, Ordering::Relaxed);
                        if let Ok(mut f) = failures.lock() {
                            f.push(format!("{e:#}"));
                        }
                    }
                    bar.inc(1);
                }
            });
        }
    });
    bar.finish_and_clear();
    Ok(failures.into_inner().unwrap_or_default())
}

/// The figures of one finished run, from its summary.json and wall_seconds.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RunFigures {
    pub task: String,
    /// (learning rollout m, mean true reward of (m − 50, m]).
    pub checkpoints: Vec<(u64, f64)>,
    /// Fraction of the ceiling (ball) or success rate (grasp) of the last block.
    pub last_fraction_or_success: f64,
    /// Correct-option rate of the last block.
    pub last_correct: f64,
    /// Correct-option rate over rollouts 400–500 (the blocks ending at 450 and 500).
    pub correct_400_500: Option<f64>,
    pub queries: f64,
    pub wall_seconds: Option<f64>,
}

impl RunFigures {
    pub fn read(dir: &Path) -> anyhow::Result<RunFigures> {
        let path = dir.join("summary.json");
        let text = std::fs::read_to_string(&path).with_context(|| format!("cannot read {}", path.display()))?;
        let v: Value = serde_json::from_str(&text).with_context(|| format!("{}: not JSON", path.display()))?;
        let num = |x: &Value, field: &str| x[field].as_f64().with_context(|| format!("{}: no number `{field}`", path.display()));
        let cps = v["checkpoints"].as_array().with_context(|| format!("{}: no `checkpoints`", path.display()))?;
        let task = v["task"].as_str().unwrap_or("").to_string();
        let grasp = task == "Grasp";
        let mut checkpoints = Vec::new();
        for c in cps {
            checkpoints.push((c["rollout"].as_u64().with_context(|| format!("{}: checkpoint without `rollout`", path.display()))?, num(c, "mean_reward")?));
        }
        let last = cps.last().with_context(|| format!("{}: no checkpoint", path.display()))?;
        let correct_at = |m: u64| cps.iter().find(|c| c["rollout"].as_u64() == Some(m)).and_then(|c| c["correct_option_rate"].as_f64());
        let correct_400_500 = match (correct_at(450), correct_at(500)) {
            (Some(a), Some(b)) => Some(0.5 * (a + b)),
            _ => None,
        };
        Ok(RunFigures {
            task,
            checkpoints,
            last_fraction_or_success: if grasp { num(last, "success_rate")? } else { num(last, "mean_ceiling_fraction")? },
            last_correct: num(last, "correct_option_rate")?,
            correct_400_500,
            queries: num(&v, "queries")?,
            wall_seconds: std::fs::read_to_string(dir.join("wall_seconds")).ok().and_then(|t| t.trim().parse().ok()),
        })
    }

    /// The mean reward of the block ending at learning rollout `m`.
    pub fn reward_at(&self, m: u64) -> Option<f64> {
        self.checkpoints.iter().find(|(r, _)| *r == m).map(|(_, x)| *x)
    }

    /// The mean reward over rollouts 400–500.
    pub fn reward_400_500(&self) -> Option<f64> {
        Some(0.5 * (self.reward_at(450)? + self.reward_at(500)?))
    }
}

/// Mean and sample standard deviation (0 for one value); `None` for no value.
pub fn mean_std(xs: &[f64]) -> Option<(f64, f64)> {
    if xs.is_empty() {
        return None;
    }
    let n = xs.len() as f64;
    let m = xs.iter().sum::<f64>() / n;
    let sd = if xs.len() > 1 { (xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0)).sqrt() } else { 0.0 };
    Some((m, sd))
}

/// The columns of the table: name and how a run gives it.
type Column = (&'static str, fn(&RunFigures) -> Option<f64>);

const COLUMNS: [Column; 9] = [
    ("reward @100", |f| f.reward_at(100)),
    ("reward @200", |f| f.reward_at(200)),
    ("reward @250", |f| f.reward_at(250)),
    ("reward @500", |f| f.reward_at(500)),
    ("reward 400–500", RunFigures::reward_400_500),
    ("fraction of ceiling or success (last block)", |f| Some(f.last_fraction_or_success)),
    ("correct option 400–500", |f| f.correct_400_500),
    ("queries", |f| Some(f.queries)),
    ("wall s per run", |f| f.wall_seconds),
];

/// The table of a finished sweep: (Markdown, CSV). Each cell the mean ± std over the config's
/// seeds; a cell no run of the config has (a run shorter than 500 rollouts) is "–".
pub fn table(opts: &SweepOptions) -> anyhow::Result<(String, String)> {
    let runs = plan(opts)?;
    let mut md = String::new();
    let _ = writeln!(
        md,
        "Seeds {}; mean ± std over seeds. \"@m\": mean true reward of learning rollouts (m − 50, m]; \"400–500\": rollouts 401–500 (summary.json's blocks).\n",
        opts.seeds.iter().map(u64::to_string).collect::<Vec<_>>().join(", ")
    );
    md.push_str("| config | runs |");
    let mut csv = String::from("config,runs");
    for (name, _) in COLUMNS {
        let _ = write!(md, " {name} |");
        let _ = write!(csv, ",{name} mean,{name} std");
    }
    md.push_str("\n|---|---|");
    md.push_str(&"---|".repeat(COLUMNS.len()));
    md.push('\n');
    csv.push('\n');
    let mut names: Vec<&str> = runs.iter().map(|r| r.name.as_str()).collect();
    names.dedup();
    for name in names {
        let figures: Vec<RunFigures> = runs.iter().filter(|r| r.name == name && r.done()).map(|r| RunFigures::read(&r.dir)).collect::<anyhow::Result<_>>()?;
        let _ = write!(md, "| {name} | {} |", figures.len());
        let _ = write!(csv, "{name},{}", figures.len());
        for (col, get) in COLUMNS {
            let xs: Vec<f64> = figures.iter().filter_map(get).collect();
            let pct = col.starts_with("fraction") && figures.iter().all(|f| f.task == "Grasp") || col.starts_with("correct");
            match mean_std(&xs) {
                Some((m, s)) if pct => {
                    let _ = write!(md, " {:.1} % ± {:.1} |", 100.0 * m, 100.0 * s);
                }
                Some((m, s)) if col == "queries" || col.starts_with("wall") => {
                    let _ = write!(md, " {m:.1} ± {s:.1} |");
                }
                Some((m, s)) => {
                    let _ = write!(md, " {m:.3} ± {s:.3} |");
                }
                None => md.push_str(" – |"),
            }
            match mean_std(&xs) {
                Some((m, s)) => {
                    let _ = write!(csv, ",{m},{s}");
                }
                None => csv.push_str(",,"),
            }
        }
        md.push('\n');
        csv.push('\n');
    }
    Ok((md, csv))
}

/// `supervisor sweep`: runs what is missing, then writes and returns the table.
pub fn sweep(opts: &SweepOptions) -> anyhow::Result<(String, Vec<String>)> {
    std::fs::create_dir_all(&opts.out).with_context(|| format!("creating {}", opts.out.display()))?;
    let failures = run_sweep(opts)?;
    let (md, csv) = table(opts)?;
    std::fs::write(opts.out.join("table.md"), &md).with_context(|| format!("writing {}/table.md", opts.out.display()))?;
    std::fs::write(opts.out.join("table.csv"), &csv).with_context(|| format!("writing {}/table.csv", opts.out.display()))?;
    Ok((md, failures))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seeds_parse_as_ranges_and_lists() {
        assert_eq!(parse_seeds("1-4").unwrap(), vec![1, 2, 3, 4]);
        assert_eq!(parse_seeds("9,2-3,2").unwrap(), vec![2, 3, 9]);
        assert!(parse_seeds("4-2").is_err());
        assert!(parse_seeds("x").is_err());
        assert!(parse_seeds("").is_err());
    }

    #[test]
    fn mean_and_sample_std() {
        assert_eq!(mean_std(&[1.0, 3.0]), Some((2.0, 2f64.sqrt())));
        assert_eq!(mean_std(&[5.0]), Some((5.0, 0.0)));
        assert_eq!(mean_std(&[]), None);
    }

    #[test]
    fn plan_is_config_major_and_refuses_shared_names() {
        let opts = SweepOptions {
            configs: vec!["a/x.toml".into(), "b/y.toml".into()],
            seeds: vec![1, 2],
            jobs: 1,
            processes: false,
            out: "o".into(),
            progress_bar: false,
        };
        let p = plan(&opts).unwrap();
        assert_eq!(p.iter().map(|r| (r.name.as_str(), r.seed)).collect::<Vec<_>>(), vec![("x", 1), ("x", 2), ("y", 1), ("y", 2)]);
        assert_eq!(p[3].dir, PathBuf::from("o/y/2"));
        let dup = SweepOptions { configs: vec!["a/x.toml".into(), "b/x.toml".into()], ..opts };
        assert!(plan(&dup).is_err());
    }
}
