//! `supervisor report`: the learning curves of groups of runs, overlaid, rendered to SVG by the
//! project itself (plotters' SVG backend: no system fonts or libraries needed).
//!
//! A [`Group`] is a labelled set of run directories (a method: "paper", "ours", "K = 1", …,
//! each run one seed). Each run directory's `episodes.csv` (written by the [`crate::Recorder`])
//! is read; every figure draws one curve per group, the mean over its runs with a ±1 std band,
//! and the legend beside the plot, over learning rollouts:
//! - `reward.svg`: true reward (moving average over `window` rollouts),
//! - `ceiling_fraction.svg`: fraction of the reward ceiling (ball throwing),
//! - `correct_option.svg`: correct-option rate (moving average; grasping: correct grasp type),
//! - `success.svg`: success rate δ_lift (moving average; grasping, whose episodes.csv has a
//!   `success` column; the ceiling plot is left out there, grasping has no ceiling),
//! - `queries.svg`: cumulative number of queries,
//! - `reward_vs_queries.svg`: the reward's moving average against the queries asked so far
//!   (feedback efficiency: which group gets how far with how many answers).
//!
//! It refuses runs of different tasks in one report, warns about unfinished runs (no
//! summary.json, or fewer learning rollouts than it announces), and returns (the supervisor
//! prints) one table per group in the blocks of summary.json: the mean over learning rollouts
//! (m − b, m] at m = b, 2b, … (b = 50, or the run's length if shorter) and the queries asked
//! up to m — the same numbers as each run's summary.json checkpoints, averaged over runs.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context as _};
use plotters::prelude::*;

/// One run's learning-phase series, one entry per learning rollout.
#[derive(Debug, Clone, Default)]
pub struct RunSeries {
    pub dir: PathBuf,
    /// The run's task as summary.json names it, else as episodes.csv shows it (a `success`
    /// column: grasping).
    pub task: String,
    /// Learning rollouts the run announces (summary.json); `None` without a summary.json.
    pub announced_rollouts: Option<usize>,
    pub reward: Vec<f64>,
    pub ceiling_fraction: Vec<f64>,
    pub correct: Vec<f64>,
    /// Success δ_lift per rollout (grasping; empty for ball throwing).
    pub success: Vec<f64>,
    /// Queries asked up to and including this rollout (initial episodes included).
    pub queries: Vec<f64>,
}

/// Reads the learning-phase series of a run directory.
pub fn read_run(dir: &Path) -> anyhow::Result<RunSeries> {
    let path = dir.join("episodes.csv");
    let text = std::fs::read_to_string(&path).with_context(|| format!("cannot read {}", path.display()))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().with_context(|| format!("{}: empty file", path.display()))?.split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).with_context(|| format!("{}: no column `{name}`", path.display()));
    let (phase, reward, fraction, correct, queried) = (col("phase")?, col("true_reward")?, col("ceiling_fraction")?, col("correct_option")?, col("queried")?);
    let success = header.iter().position(|h| *h == "success");
    let mut s = RunSeries { dir: dir.to_path_buf(), ..Default::default() };
    let mut queries = 0.0;
    for (i, line) in lines.enumerate() {
        let f: Vec<&str> = line.split(',').collect();
        let get = |c: usize| -> anyhow::Result<f64> {
            let v = f.get(c).with_context(|| format!("{}:{}: too few columns", path.display(), i + 2))?;
            v.parse::<f64>().with_context(|| format!("{}:{}: column `{}`: not a number: {v:?}", path.display(), i + 2, header[c]))
        };
        queries += get(queried)?;
        if f.get(phase) != Some(&"learning") {
            continue;
        }
        s.reward.push(get(reward)?);
        s.ceiling_fraction.push(get(fraction)?);
        s.correct.push(get(correct)?);
        if let Some(c) = success {
            s.success.push(get(c)?);
        }
        s.queries.push(queries);
    }
    if s.reward.is_empty() {
        bail!("{}: no learning rollouts recorded", path.display());
    }
    let summary = std::fs::read_to_string(dir.join("summary.json")).ok().and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok());
    s.task = summary
        .as_ref()
        .and_then(|v| v["task"].as_str().map(String::from))
        .unwrap_or_else(|| if success.is_some() { "Grasp".into() } else { "BallThrow".into() });
    s.announced_rollouts = summary.as_ref().and_then(|v| v["rollouts"].as_u64()).map(|r| r as usize);
    Ok(s)
}

/// Trailing moving average over `window` points.
pub fn moving_average(xs: &[f64], window: usize) -> Vec<f64> {
    let w = window.max(1);
    let mut out = Vec::with_capacity(xs.len());
    let mut sum = 0.0;
    for i in 0..xs.len() {
        sum += xs[i];
        if i >= w {
            sum -= xs[i - w];
        }
        out.push(sum / (i + 1).min(w) as f64);
    }
    out
}

/// Mean and standard deviation across runs, pointwise, over the common length.
pub fn mean_std(series: &[Vec<f64>]) -> (Vec<f64>, Vec<f64>) {
    let n = series.iter().map(|s| s.len()).min().unwrap_or(0);
    let k = series.len().max(1) as f64;
    let mut mean = vec![0.0; n];
    let mut std = vec![0.0; n];
    for i in 0..n {
        let m = series.iter().map(|s| s[i]).sum::<f64>() / k;
        let v = series.iter().map(|s| (s[i] - m).powi(2)).sum::<f64>() / k;
        mean[i] = m;
        std[i] = v.sqrt();
    }
    (mean, std)
}

/// A labelled set of runs: one curve in every figure, one table.
#[derive(Debug, Clone)]
pub struct Group {
    pub label: String,
    pub runs: Vec<PathBuf>,
}

impl Group {
    /// The groups a list of directories names: a directory with an `episodes.csv` is a run and
    /// the runs given directly form one group (labelled by their common parent folder); a
    /// directory without one is a group of the runs below it (labelled by its name).
    pub fn from_dirs(dirs: &[PathBuf]) -> anyhow::Result<Vec<Group>> {
        let is_run = |d: &Path| d.join("episodes.csv").is_file();
        let name = |d: &Path| d.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| d.display().to_string());
        let mut groups = Vec::new();
        let direct: Vec<PathBuf> = dirs.iter().filter(|d| is_run(d)).cloned().collect();
        if !direct.is_empty() {
            let parent = direct[0].parent().map(Path::to_path_buf).unwrap_or_default();
            let label = if direct.iter().all(|d| d.parent() == Some(parent.as_path())) { name(&parent) } else { "runs".into() };
            groups.push(Group { label, runs: direct });
        }
        for d in dirs.iter().filter(|d| !is_run(d)) {
            let mut runs = Vec::new();
            let mut stack = vec![d.clone()];
            while let Some(p) = stack.pop() {
                let entries = std::fs::read_dir(&p).with_context(|| format!("{}: neither a run (no episodes.csv) nor a folder of runs", p.display()))?;
                let mut subdirs: Vec<PathBuf> = entries.filter_map(|e| e.ok().map(|e| e.path())).filter(|p| p.is_dir()).collect();
                subdirs.sort();
                for s in subdirs {
                    if is_run(&s) { runs.push(s) } else { stack.push(s) }
                }
            }
            runs.sort();
            if runs.is_empty() {
                bail!("{}: no run below it (no episodes.csv)", d.display());
            }
            groups.push(Group { label: name(d), runs });
        }
        Ok(groups)
    }
}

/// Colours of the groups' curves, in order (then repeating).
const PALETTE: [RGBColor; 6] = [RGBColor(31, 119, 180), RGBColor(214, 39, 40), RGBColor(44, 160, 44), RGBColor(148, 103, 189), RGBColor(255, 127, 14), RGBColor(23, 190, 207)];

/// One curve of a figure: x, the group's mean and std at x, its label.
struct Curve {
    label: String,
    x: Vec<f64>,
    mean: Vec<f64>,
    std: Vec<f64>,
}

/// Draws one figure. `y_limits`: the axis never goes beyond these (rates stay in [0, 1]).
fn plot(path: &Path, title: &str, x_label: &str, y_label: &str, curves: &[Curve], y_limits: Option<(f64, f64)>) -> anyhow::Result<()> {
    let err = |e: &dyn std::fmt::Display| anyhow::anyhow!("{}: {e}", path.display());
    let finite = |v: f64| v.is_finite().then_some(v);
    let pts = || curves.iter().flat_map(|c| (0..c.mean.len()).map(move |i| (c.x[i], c.mean[i], c.std[i])));
    let lo = pts().filter_map(|(_, m, s)| finite(m - s)).fold(f64::INFINITY, f64::min);
    let hi = pts().filter_map(|(_, m, s)| finite(m + s)).fold(f64::NEG_INFINITY, f64::max);
    let (lo, hi) = if lo.is_finite() && hi.is_finite() && hi > lo { (lo, hi) } else { (lo.min(0.0) - 1.0, hi.max(0.0) + 1.0) };
    let x_max = pts().filter_map(|(x, _, _)| finite(x)).fold(1.0, f64::max);
    let x_min = pts().filter_map(|(x, _, _)| finite(x)).fold(x_max, f64::min).min(1.0);
    let pad = 0.05 * (hi - lo);
    let (lo, hi) = match y_limits {
        Some((a, b)) => ((lo - pad).max(a) + pad, (hi + pad).min(b) - pad),
        None => (lo, hi),
    };
    // The legend sits in its own column right of the plot, never over a curve, as wide as its
    // longest label needs (about 9 px a character at 16 px).
    let longest = curves.iter().map(|c| c.label.chars().count()).max().unwrap_or(0) as u32;
    let legend_width = (9 * longest + 60).max(240);
    let root = SVGBackend::new(path, (720 + legend_width, 480)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let (plot_area, legend_area) = root.split_horizontally(720);
    let mut chart = ChartBuilder::on(&plot_area)
        .caption(title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(64)
        .build_cartesian_2d(x_min..x_max.max(x_min + 1.0), (lo - pad)..(hi + pad))
        .map_err(|e| err(&e))?;
    let y_span = hi - lo;
    let y_digits = if y_span >= 20.0 { 0 } else if y_span >= 2.0 { 1 } else { 2 };
    chart
        .configure_mesh()
        .x_desc(x_label)
        .y_desc(y_label)
        .x_label_formatter(&|x| format!("{:.0}", x))
        .y_label_formatter(&|y| format!("{:.*}", y_digits, y))
        .draw()
        .map_err(|e| err(&e))?;
    for (i, c) in curves.iter().enumerate() {
        let colour = PALETTE[i % PALETTE.len()];
        let idx: Vec<usize> = (0..c.mean.len()).filter(|&j| c.x[j].is_finite() && c.mean[j].is_finite()).collect();
        let band: Vec<(f64, f64)> = idx
            .iter()
            .map(|&j| (c.x[j], c.mean[j] + c.std[j]))
            .chain(idx.iter().rev().map(|&j| (c.x[j], c.mean[j] - c.std[j])))
            .filter(|(_, y)| y.is_finite())
            .collect();
        chart.draw_series(std::iter::once(Polygon::new(band, colour.mix(0.15)))).map_err(|e| err(&e))?;
        chart.draw_series(LineSeries::new(idx.iter().map(|&j| (c.x[j], c.mean[j])), colour.stroke_width(2))).map_err(|e| err(&e))?;
    }
    let legend = legend_area.margin(60, 10, 10, 10);
    for (i, c) in curves.iter().enumerate() {
        let colour = PALETTE[i % PALETTE.len()];
        let y = 10 + 28 * i as i32;
        legend.draw(&PathElement::new(vec![(0, y), (28, y)], colour.stroke_width(3))).map_err(|e| err(&e))?;
        legend.draw(&Text::new(c.label.clone(), (36, y - 8), ("sans-serif", 16))).map_err(|e| err(&e))?;
    }
    let note_y = 10 + 28 * curves.len() as i32;
    legend.draw(&Text::new("mean ± 1 std over runs", (0, note_y), ("sans-serif", 13).into_font().color(&BLACK.mix(0.6)))).map_err(|e| err(&e))?;
    root.present().map_err(|e| err(&e))?;
    Ok(())
}

/// What a report found besides its figures.
#[derive(Debug, Clone, Default)]
pub struct Report {
    /// The tables (Markdown), one per group.
    pub table: String,
    /// Unfinished runs and the like, one line each.
    pub warnings: Vec<String>,
}

/// The mean over runs (and its std) of a per-run figure.
fn across(per_run: &[f64]) -> (f64, f64) {
    let (m, s) = mean_std(&per_run.iter().map(|&x| vec![x]).collect::<Vec<_>>());
    (m[0], s[0])
}

/// Renders the overlay figures of `groups` into `out_dir` and returns the tables (module docs).
pub fn render_groups(groups: &[Group], out_dir: &Path, window: usize) -> anyhow::Result<Report> {
    if groups.is_empty() || groups.iter().all(|g| g.runs.is_empty()) {
        bail!("no run directories given");
    }
    if window == 0 {
        bail!("--window 0: the moving average needs a window of at least 1 rollout");
    }
    let mut report = Report::default();
    let series: Vec<(String, Vec<RunSeries>)> = groups
        .iter()
        .map(|g| Ok((g.label.clone(), g.runs.iter().map(|d| read_run(d)).collect::<anyhow::Result<Vec<_>>>()?)))
        .collect::<anyhow::Result<_>>()?;
    let tasks: std::collections::BTreeMap<&str, Vec<String>> = series.iter().flat_map(|(_, rs)| rs).fold(Default::default(), |mut m, r| {
        m.entry(r.task.as_str()).or_insert_with(Vec::new).push(r.dir.display().to_string());
        m
    });
    if tasks.len() > 1 {
        let listing: Vec<String> = tasks.iter().map(|(t, dirs)| format!("{t}: {}", dirs.join(", "))).collect();
        bail!("the runs are of different tasks; report them separately:\n  {}", listing.join("\n  "));
    }
    for r in series.iter().flat_map(|(_, rs)| rs) {
        match r.announced_rollouts {
            None => report.warnings.push(format!("{}: unfinished run (no summary.json); its {} learning rollouts are included", r.dir.display(), r.reward.len())),
            Some(n) if r.reward.len() < n => {
                report.warnings.push(format!("{}: unfinished run ({} of {n} learning rollouts); included", r.dir.display(), r.reward.len()))
            }
            Some(_) => {}
        }
    }
    let grasp = series.iter().flat_map(|(_, rs)| rs).all(|s| !s.success.is_empty());
    std::fs::create_dir_all(out_dir).with_context(|| format!("cannot create {}", out_dir.display()))?;
    let curves = |f: &dyn Fn(&RunSeries) -> Vec<f64>| -> Vec<Curve> {
        series
            .iter()
            .map(|(label, rs)| {
                let (mean, std) = mean_std(&rs.iter().map(f).collect::<Vec<_>>());
                let runs = if rs.len() == 1 { "1 run".to_string() } else { format!("{} runs", rs.len()) };
                Curve { label: format!("{label} ({runs})"), x: (1..=mean.len()).map(|i| i as f64).collect(), mean, std }
            })
            .collect()
    };
    let ma = |f: fn(&RunSeries) -> &Vec<f64>| move |s: &RunSeries| moving_average(f(s), window);
    let rate = format!("rate ({window}-rollout moving average)");
    let reward_curves = curves(&ma(|s| &s.reward));
    plot(&out_dir.join("reward.svg"), "True reward", "learning rollouts", &format!("reward ({window}-rollout moving average)"), &reward_curves, None)?;
    if grasp {
        plot(&out_dir.join("success.svg"), "Success rate", "learning rollouts", &rate, &curves(&ma(|s| &s.success)), Some((0.0, 1.0)))?;
        plot(&out_dir.join("correct_option.svg"), "Correct grasp type", "learning rollouts", &rate, &curves(&ma(|s| &s.correct)), Some((0.0, 1.0)))?;
    } else {
        plot(&out_dir.join("ceiling_fraction.svg"), "Fraction of the reward ceiling", "learning rollouts", &format!("reward / ceiling ({window}-rollout moving average)"), &curves(&ma(|s| &s.ceiling_fraction)), None)?;
        plot(&out_dir.join("correct_option.svg"), "Correct option", "learning rollouts", &rate, &curves(&ma(|s| &s.correct)), Some((0.0, 1.0)))?;
    }
    let query_curves = curves(&|s| s.queries.clone());
    plot(&out_dir.join("queries.svg"), "Queries", "learning rollouts", "queries asked (cumulative)", &query_curves, Some((0.0, f64::INFINITY)))?;
    // Reward against queries: x is the group's mean query count at each rollout.
    let vs_queries: Vec<Curve> = reward_curves
        .into_iter()
        .zip(&query_curves)
        .map(|(r, q)| Curve { label: r.label, x: q.mean.clone(), mean: r.mean, std: r.std })
        .collect();
    plot(&out_dir.join("reward_vs_queries.svg"), "True reward against queries asked", "queries asked", &format!("reward ({window}-rollout moving average)"), &vs_queries, None)?;

    for (label, rs) in &series {
        let n = rs.iter().map(|s| s.reward.len()).min().unwrap_or(0);
        let block = 50.min(n.max(1));
        let _ = writeln!(
            report.table,
            "\n{label}: {} run(s); each row the mean over learning rollouts (m − {block}, m] (summary.json's blocks), mean ± std over runs\n",
            rs.len()
        );
        report.table.push_str(if grasp {
            "| m | true reward | success | correct grasp type | queries up to m |\n|---|---|---|---|---|\n"
        } else {
            "| m | true reward | fraction of ceiling | correct option | queries up to m |\n|---|---|---|---|---|\n"
        });
        let mut m = block;
        while m <= n {
            let at = |f: fn(&RunSeries) -> &Vec<f64>| {
                across(&rs.iter().map(|s| f(s)[m - block..m].iter().sum::<f64>() / block as f64).collect::<Vec<_>>())
            };
            let (r, rsd) = at(|s| &s.reward);
            let (f, fsd) = at(|s| &s.ceiling_fraction);
            let (c, csd) = at(|s| &s.correct);
            let (q, qsd) = across(&rs.iter().map(|s| s.queries[m - 1]).collect::<Vec<_>>());
            if grasp {
                let (g, gsd) = at(|s| &s.success);
                let _ = writeln!(report.table, "| {m} | {r:.3} ± {rsd:.3} | {:.1} % ± {:.1} | {:.1} % ± {:.1} | {q:.1} ± {qsd:.1} |", 100.0 * g, 100.0 * gsd, 100.0 * c, 100.0 * csd);
            } else {
                let _ = writeln!(report.table, "| {m} | {r:.3} ± {rsd:.3} | {f:.3} ± {fsd:.3} | {:.1} % ± {:.1} | {q:.1} ± {qsd:.1} |", 100.0 * c, 100.0 * csd);
            }
            m += block;
        }
    }
    Ok(report)
}

/// Renders the runs in `runs` as one group (see [`Group::from_dirs`] for folders of runs) and
/// returns the tables, warnings first.
pub fn render(runs: &[PathBuf], out_dir: &Path, window: usize) -> anyhow::Result<String> {
    let report = render_groups(&Group::from_dirs(runs)?, out_dir, window)?;
    let mut text: String = report.warnings.iter().map(|w| format!("warning: {w}\n")).collect();
    text.push_str(&report.table);
    Ok(text)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn moving_average_is_the_trailing_mean() {
        let xs = [1.0, 2.0, 3.0, 4.0];
        assert_eq!(moving_average(&xs, 2), vec![1.0, 1.5, 2.5, 3.5]);
        assert_eq!(moving_average(&xs, 10), vec![1.0, 1.5, 2.0, 2.5]);
    }

    #[test]
    fn mean_std_across_runs() {
        let (m, s) = mean_std(&[vec![1.0, 2.0], vec![3.0, 2.0, 9.0]]);
        assert_eq!(m, vec![2.0, 2.0]);
        assert_eq!(s, vec![1.0, 0.0]);
    }
}
