//! `supervisor report`: the learning curves of one or more runs, rendered to SVG by the project
//! itself (plotters' SVG backend: no system fonts or libraries needed).
//!
//! Reads each run directory's `episodes.csv` (written by the [`crate::Recorder`]) and plots, over
//! learning rollouts, with the mean over runs and a ±1 std band:
//! - `reward.svg`: true reward (moving average over `window` rollouts),
//! - `ceiling_fraction.svg`: fraction of the reward ceiling (ball throwing),
//! - `correct_option.svg`: correct-option rate (moving average; grasping: correct grasp type),
//! - `success.svg`: success rate δ_lift (moving average; grasping, whose episodes.csv has a
//!   `success` column; the ceiling plot is left out there, grasping has no ceiling),
//! - `queries.svg`: cumulative number of queries.
//!
//! It also returns (and the supervisor prints) a table of the same figures at fixed rollouts.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context as _};
use plotters::prelude::*;

/// One run's learning-phase series, one entry per learning rollout.
#[derive(Debug, Clone, Default)]
pub struct RunSeries {
    pub dir: PathBuf,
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

fn plot(path: &Path, title: &str, y_label: &str, series: &[Vec<f64>]) -> anyhow::Result<()> {
    let (mean, std) = mean_std(series);
    if mean.is_empty() {
        bail!("{title}: nothing to plot");
    }
    let finite = |v: f64| if v.is_finite() { Some(v) } else { None };
    let lo = mean.iter().zip(&std).filter_map(|(m, s)| finite(m - s)).fold(f64::INFINITY, f64::min);
    let hi = mean.iter().zip(&std).filter_map(|(m, s)| finite(m + s)).fold(f64::NEG_INFINITY, f64::max);
    let (lo, hi) = if lo.is_finite() && hi.is_finite() && hi > lo { (lo, hi) } else { (-1.0, 1.0) };
    let pad = 0.05 * (hi - lo);
    let root = SVGBackend::new(path, (800, 480)).into_drawing_area();
    let err = |e: &dyn std::fmt::Display| anyhow::anyhow!("{}: {e}", path.display());
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(1f64..mean.len() as f64, (lo - pad)..(hi + pad))
        .map_err(|e| err(&e))?;
    chart.configure_mesh().x_desc("learning rollouts").y_desc(y_label).draw().map_err(|e| err(&e))?;
    let band: Vec<(f64, f64)> = (0..mean.len())
        .map(|i| ((i + 1) as f64, mean[i] + std[i]))
        .chain((0..mean.len()).rev().map(|i| ((i + 1) as f64, mean[i] - std[i])))
        .filter(|(_, y)| y.is_finite())
        .collect();
    chart.draw_series(std::iter::once(Polygon::new(band, BLUE.mix(0.15)))).map_err(|e| err(&e))?;
    chart
        .draw_series(LineSeries::new((0..mean.len()).filter(|&i| mean[i].is_finite()).map(|i| ((i + 1) as f64, mean[i])), BLUE.stroke_width(2)))
        .map_err(|e| err(&e))?
        .label(format!("mean over {} run(s), ±1 std", series.len()))
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLUE.stroke_width(2)));
    chart.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).draw().map_err(|e| err(&e))?;
    root.present().map_err(|e| err(&e))?;
    Ok(())
}

/// Renders the plots of `runs` into `out_dir` and returns the printed table.
pub fn render(runs: &[PathBuf], out_dir: &Path, window: usize) -> anyhow::Result<String> {
    if runs.is_empty() {
        bail!("no run directories given");
    }
    let series: Vec<RunSeries> = runs.iter().map(|d| read_run(d)).collect::<anyhow::Result<_>>()?;
    std::fs::create_dir_all(out_dir).with_context(|| format!("cannot create {}", out_dir.display()))?;
    let ma = |f: fn(&RunSeries) -> &Vec<f64>| series.iter().map(|s| moving_average(f(s), window)).collect::<Vec<_>>();
    plot(&out_dir.join("reward.svg"), "True reward", &format!("reward ({window}-rollout moving average)"), &ma(|s| &s.reward))?;
    let grasp = series.iter().all(|s| !s.success.is_empty());
    if grasp {
        plot(&out_dir.join("success.svg"), "Success rate", &format!("rate ({window}-rollout moving average)"), &ma(|s| &s.success))?;
        plot(&out_dir.join("correct_option.svg"), "Correct grasp type", &format!("rate ({window}-rollout moving average)"), &ma(|s| &s.correct))?;
    } else {
        plot(&out_dir.join("ceiling_fraction.svg"), "Fraction of the reward ceiling", "reward / ceiling", &ma(|s| &s.ceiling_fraction))?;
        plot(&out_dir.join("correct_option.svg"), "Correct option", &format!("rate ({window}-rollout moving average)"), &ma(|s| &s.correct))?;
    }
    plot(&out_dir.join("queries.svg"), "Queries", "cumulative queries", &series.iter().map(|s| s.queries.clone()).collect::<Vec<_>>())?;

    let mut table = if grasp {
        String::from("| rollouts | true reward | success | correct grasp type | queries |\n|---|---|---|---|---|\n")
    } else {
        String::from("| rollouts | true reward | fraction of ceiling | correct option | queries |\n|---|---|---|---|---|\n")
    };
    let n = series.iter().map(|s| s.reward.len()).min().unwrap_or(0);
    let mut marks: Vec<usize> = [50, 100, 200, 300, 400, 500].into_iter().filter(|&m| m <= n).collect();
    if marks.last() != Some(&n) {
        marks.push(n);
    }
    let w = window.max(1);
    for m in marks {
        let at = |f: fn(&RunSeries) -> &Vec<f64>| {
            let per_run: Vec<f64> = series.iter().map(|s| {
                let xs = &f(s)[m.saturating_sub(w)..m];
                xs.iter().sum::<f64>() / xs.len().max(1) as f64
            }).collect();
            let (mu, sd) = mean_std(&per_run.iter().map(|&x| vec![x]).collect::<Vec<_>>());
            (mu[0], sd[0])
        };
        let (r, rs) = at(|s| &s.reward);
        let (f, fs) = at(|s| &s.ceiling_fraction);
        let (c, cs) = at(|s| &s.correct);
        let q: Vec<f64> = series.iter().map(|s| s.queries[m - 1]).collect();
        let (qm, qs) = mean_std(&q.iter().map(|&x| vec![x]).collect::<Vec<_>>());
        if grasp {
            let (g, gs) = at(|s| &s.success);
            let _ = writeln!(table, "| {m} | {r:.3} ± {rs:.3} | {:.1} % ± {:.1} | {:.1} % ± {:.1} | {:.1} ± {:.1} |", 100.0 * g, 100.0 * gs, 100.0 * c, 100.0 * cs, qm[0], qs[0]);
        } else {
            let _ = writeln!(table, "| {m} | {r:.3} ± {rs:.3} | {f:.3} ± {fs:.3} | {:.1} % ± {:.1} | {:.1} ± {:.1} |", 100.0 * c, 100.0 * cs, qm[0], qs[0]);
        }
    }
    Ok(table)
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
