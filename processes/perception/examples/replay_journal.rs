//! Replays a grasp run's perception offline: the journal's Scene and Outcome records are fed,
//! in episode order, to a fresh [`GraspPerception`] built from the run's `config.toml`, and every
//! published Candidates is captured and timed.
//!
//! ```text
//! cargo run --release -p prefhrl-perception --example replay_journal -- RUN_DIR [--csv OUT.csv] [--costs COSTS.csv] [--set key=value ...] [--episodes N]
//! cargo run --release -p prefhrl-perception --example replay_journal -- --compare A.csv B.csv
//! ```
//!
//! * Replay: prints, per bracket of episodes (0–35 demonstrations, 36–99, 100–199, 200+), the
//!   median, mean and largest wall time of one `Scene(e)` → `Candidates(e)` step (cloud to object
//!   frame, voxel grid, normals, [`prefhrl_icp::SceneMatcher::candidates`]; ms), its mean CPU
//!   time (all threads of the process; with one thread it is the wall time less any time the
//!   process waited for a core, so it is the steadier figure on a busy machine) and the
//!   contact-part database size, and how many episodes' candidates equal the journal's own
//!   (bit for bit; they do when the matching code and settings are those of the run). `--set
//!   grasp.icp_threads=2` overrides a configuration value (TOML syntax for the value) before
//!   validation; `--episodes N` stops after N episodes; `--costs COSTS.csv` writes one row per
//!   matched scene: `episode, db_parts, wall_ms, cpu_ms` (the database size it was matched
//!   against).
//! * The CSV holds one row per candidate: `episode, index, option, d_icp, fallback, s0 … s11`,
//!   every float in Rust's shortest round-trip form, so two CSVs are identical iff the
//!   candidates are. `fallback` is 1 for a geometric fallback (its d_icp is exactly
//!   −fallback_error / d_scale, which no ICP candidate reaches: an ICP candidate's truncated
//!   error is below the correspondence limit).
//! * Compare: per bracket, the share of episodes whose best grasp type (the type of the
//!   highest d_icp, the ICP prior) agrees, the mean |Δ| of each type's best d_icp over the
//!   episodes where both have that type (units of d_scale, i.e. mm by default), the largest
//!   such |Δ|, the mean signed Δ (B − A) of the overall best d_icp (negative: B's best match is
//!   worse), how many of the disagreeing episodes are near-ties (A's two best types within 0.1
//!   d_scale), and the share of episodes whose candidate sets are identical.
//!
//! The database grows from the journal's outcomes (and the scenes' clouds) only, never from
//! the candidates, and the partial clouds' seeds are drawn from the machine's RNG in the same
//! order whatever the matching settings, so two replays with different settings see the same
//! database and the same partial clouds in every episode.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};
use prefhrl_config::Config;
use prefhrl_perception::GraspPerception;
use prefhrl_protocol::*;
use prefhrl_runtime::Journal;

/// Episode brackets: demonstrations, then the early, middle and late database.
const BRACKETS: [(u64, u64, &str); 4] =
    [(0, 36, "0-35"), (36, 100, "36-99"), (100, 200, "100-199"), (200, u64::MAX, "200+")];

fn bracket_of(e: u64) -> usize {
    BRACKETS.iter().position(|&(lo, hi, _)| e >= lo && e < hi).unwrap_or(BRACKETS.len() - 1)
}

/// One CSV row.
#[derive(Clone, Debug, PartialEq)]
struct Row {
    episode: u64,
    index: usize,
    option: u32,
    d_icp: f64,
    fallback: bool,
    s: [f64; 12],
}

fn rows_of(c: &Candidates, fallback_prior: f64) -> Vec<Row> {
    let n = (c.n as usize).min(MAX_CANDIDATES);
    c.items[..n]
        .iter()
        .enumerate()
        .map(|(i, it)| {
            let mut s = [0.0; 12];
            s.copy_from_slice(&it.context[..12]);
            Row { episode: c.header.episode, index: i, option: it.option, d_icp: it.d_icp, fallback: it.d_icp == fallback_prior, s }
        })
        .collect()
}

/// CPU time of the whole process (every thread), s.
fn cpu_seconds() -> f64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_gettime writes one timespec into the valid pointer given.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_PROCESS_CPUTIME_ID, &mut ts) };
    if rc != 0 {
        return f64::NAN;
    }
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((sorted.len() - 1) as f64 * q).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

/// Sets `key` (dotted, e.g. `grasp.icp_threads`) to `value` (TOML syntax; a bare word is a
/// string) in `table`.
fn set_value(table: &mut toml::Table, key: &str, value: &str) -> anyhow::Result<()> {
    let parsed: toml::Value = match format!("v = {value}").parse::<toml::Table>() {
        Ok(mut t) => t.remove("v").context("no value")?,
        Err(_) => toml::Value::String(value.to_string()),
    };
    let mut parts: Vec<&str> = key.split('.').collect();
    let last = parts.pop().filter(|s| !s.is_empty()).with_context(|| format!("--set {key}: empty key"))?;
    let mut t = table;
    for p in parts {
        t = t
            .entry(p.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()))
            .as_table_mut()
            .with_context(|| format!("--set {key}: `{p}` is not a table"))?;
    }
    t.insert(last.to_string(), parsed);
    Ok(())
}

fn load_config(run_dir: &Path, sets: &[String]) -> anyhow::Result<Config> {
    let path = run_dir.join("config.toml");
    let text = std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let mut table: toml::Table = text.parse().with_context(|| format!("parsing {}", path.display()))?;
    for s in sets {
        let (k, v) = s.split_once('=').with_context(|| format!("--set {s}: expected key=value"))?;
        set_value(&mut table, k.trim(), v.trim())?;
    }
    let text = toml::to_string(&table)?;
    Ok(Config::from_toml(&text, &path.display().to_string())?)
}

fn write_csv(path: &Path, rows: &[Row]) -> anyhow::Result<()> {
    let mut out = String::from("episode,index,option,d_icp,fallback");
    for i in 0..12 {
        let _ = write!(out, ",s{i}");
    }
    out.push('\n');
    for r in rows {
        let _ = write!(out, "{},{},{},{},{}", r.episode, r.index, r.option, r.d_icp, r.fallback as u8);
        for v in &r.s {
            let _ = write!(out, ",{v}");
        }
        out.push('\n');
    }
    std::fs::write(path, out).with_context(|| format!("writing {}", path.display()))
}

fn read_csv(path: &Path) -> anyhow::Result<BTreeMap<u64, Vec<Row>>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut by_episode: BTreeMap<u64, Vec<Row>> = BTreeMap::new();
    for (ln, line) in text.lines().enumerate().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        if f.len() != 17 {
            bail!("{}:{}: expected 17 fields, got {}", path.display(), ln + 1, f.len());
        }
        let num = |i: usize| -> anyhow::Result<f64> {
            f[i].parse::<f64>().with_context(|| format!("{}:{}: field {}", path.display(), ln + 1, i + 1))
        };
        let mut s = [0.0; 12];
        for (i, v) in s.iter_mut().enumerate() {
            *v = num(5 + i)?;
        }
        let row = Row {
            episode: f[0].parse().with_context(|| format!("{}:{}: episode", path.display(), ln + 1))?,
            index: f[1].parse().with_context(|| format!("{}:{}: index", path.display(), ln + 1))?,
            option: f[2].parse().with_context(|| format!("{}:{}: option", path.display(), ln + 1))?,
            d_icp: num(3)?,
            fallback: f[4] == "1",
            s,
        };
        by_episode.entry(row.episode).or_default().push(row);
    }
    Ok(by_episode)
}

/// Best d_icp per grasp type (NEG_INFINITY: none).
fn best_per_type(rows: &[Row]) -> [f64; 3] {
    let mut best = [f64::NEG_INFINITY; 3];
    for r in rows {
        if let Some(b) = best.get_mut(r.option as usize) {
            *b = b.max(r.d_icp);
        }
    }
    best
}

fn best_type(best: &[f64; 3]) -> usize {
    (0..3).max_by(|&a, &b| best[a].total_cmp(&best[b])).unwrap_or(0)
}

fn compare(a_path: &Path, b_path: &Path) -> anyhow::Result<()> {
    let a = read_csv(a_path)?;
    let b = read_csv(b_path)?;
    println!("compare {} (A) with {} (B)", a_path.display(), b_path.display());
    println!(
        "{:>8} {:>5} {:>10} {:>10} {:>9} {:>24} {:>24} {:>12}",
        "episodes", "n", "best-type", "near-ties", "identical", "mean |Δ best| per type", "max |Δ best| per type", "mean Δ best"
    );
    #[derive(Default, Clone)]
    struct Acc {
        n: usize,
        agree: usize,
        identical: usize,
        dsum: [f64; 3],
        dn: [usize; 3],
        dmax: [f64; 3],
        /// Σ (B − A) of the overall best d_icp (the prior: negative = B's best match is worse).
        dbest: f64,
        /// Episodes whose best type differs while A's top two types are within 0.1 d_scale.
        near_ties: usize,
    }
    let mut acc = vec![Acc::default(); BRACKETS.len() + 1];
    let mut missing = 0;
    for (e, ra) in &a {
        let Some(rb) = b.get(e) else {
            missing += 1;
            continue;
        };
        let (ba, bb) = (best_per_type(ra), best_per_type(rb));
        for slot in [bracket_of(*e), BRACKETS.len()] {
            let x = &mut acc[slot];
            x.n += 1;
            x.agree += (best_type(&ba) == best_type(&bb)) as usize;
            x.identical += (ra == rb) as usize;
            let (ka, kb) = (best_type(&ba), best_type(&bb));
            x.dbest += bb[kb] - ba[ka];
            let mut sorted = ba;
            sorted.sort_by(|p, q| q.total_cmp(p));
            x.near_ties += (ka != kb && sorted[0] - sorted[1] < 0.1) as usize;
            for k in 0..3 {
                if ba[k].is_finite() && bb[k].is_finite() {
                    let d = (ba[k] - bb[k]).abs();
                    x.dsum[k] += d;
                    x.dn[k] += 1;
                    x.dmax[k] = x.dmax[k].max(d);
                }
            }
        }
    }
    missing += b.keys().filter(|e| !a.contains_key(e)).count();
    for (i, x) in acc.iter().enumerate() {
        let name = BRACKETS.get(i).map_or("all", |b| b.2);
        if x.n == 0 {
            continue;
        }
        let mean: Vec<String> =
            (0..3).map(|k| if x.dn[k] > 0 { format!("{:.3}", x.dsum[k] / x.dn[k] as f64) } else { "-".into() }).collect();
        let max: Vec<String> = (0..3).map(|k| format!("{:.3}", x.dmax[k])).collect();
        println!(
            "{:>8} {:>5} {:>9.1}% {:>10} {:>8.1}% {:>24} {:>24} {:>12.3}",
            name,
            x.n,
            100.0 * x.agree as f64 / x.n as f64,
            x.near_ties,
            100.0 * x.identical as f64 / x.n as f64,
            mean.join(" "),
            max.join(" "),
            x.dbest / x.n as f64
        );
    }
    if missing > 0 {
        println!("{missing} episodes are in only one of the files");
    }
    Ok(())
}

fn replay(run_dir: &Path, csv: Option<PathBuf>, costs: Option<PathBuf>, sets: &[String], max_episodes: Option<u64>) -> anyhow::Result<()> {
    let config = load_config(run_dir, sets)?;
    let journal_path = run_dir.join("journal.bin");
    let journal = Journal::open(&journal_path)?;
    let mut scenes: BTreeMap<u64, Box<Scene>> = BTreeMap::new();
    let mut outcomes: BTreeMap<u64, Box<Outcome>> = BTreeMap::new();
    let mut recorded: BTreeMap<u64, Box<Candidates>> = BTreeMap::new();
    for rec in journal.records() {
        match rec.input() {
            Some(Input::Scene(s)) => {
                scenes.entry(s.header.episode).or_insert_with(|| Box::new(*s));
            }
            Some(Input::Outcome(o)) => {
                outcomes.entry(o.header.episode).or_insert_with(|| Box::new(*o));
            }
            Some(Input::Candidates(c)) => {
                recorded.entry(c.header.episode).or_insert_with(|| Box::new(*c));
            }
            _ => {}
        }
    }
    let last = scenes.keys().next_back().copied().context("the journal holds no Scene")?;
    let end = max_episodes.map_or(last + 1, |n| n.min(last + 1));
    let mut p = GraspPerception::new(&config, journal.run_id())?;
    let fallback_prior = -config.grasp.fallback_error / config.grasp.d_scale;
    println!(
        "replay {} ({} scenes, {} outcomes; episodes 0..{end}; seed {}; sets {:?})",
        run_dir.display(),
        scenes.len(),
        outcomes.len(),
        config.run.seed,
        sets
    );
    let mut out = SentLog::default();
    let mut times: Vec<Vec<f64>> = vec![Vec::new(); BRACKETS.len()];
    let mut cpu: Vec<Vec<f64>> = vec![Vec::new(); BRACKETS.len()];
    let mut db_range: Vec<(usize, usize)> = vec![(usize::MAX, 0); BRACKETS.len()];
    let mut rows = Vec::new();
    let mut cost_rows = String::from("episode,db_parts,wall_ms,cpu_ms\n");
    let (mut same, mut compared) = (0usize, 0usize);
    let total = Instant::now();
    for e in 0..end {
        // Outcome(e − 1) first: with one episode in flight Scene(e) is then matched at once.
        if let Some(o) = e.checked_sub(1).and_then(|a| outcomes.get(&a)) {
            p.handle(Input::Outcome(o), &mut out);
        }
        let Some(s) = scenes.get(&e) else { bail!("the journal has no Scene of episode {e}") };
        let db = p.db().len();
        let before = out.0.len();
        let (t, cpu0) = (Instant::now(), cpu_seconds());
        p.handle(Input::Scene(s), &mut out);
        let ms = t.elapsed().as_secs_f64() * 1e3;
        let cpu_ms = (cpu_seconds() - cpu0) * 1e3;
        let b = bracket_of(e);
        db_range[b] = (db_range[b].0.min(db), db_range[b].1.max(db));
        if out.0.len() > before {
            times[b].push(ms);
            cpu[b].push(cpu_ms);
            cost_rows.push_str(&format!("{e},{db},{ms},{cpu_ms}\n"));
        }
        for c in out.take_of::<Candidates>() {
            let r = rows_of(&c, fallback_prior);
            if let Some(j) = recorded.get(&c.header.episode) {
                compared += 1;
                same += (rows_of(j, fallback_prior) == r) as usize;
            }
            rows.extend(r);
        }
    }
    println!(
        "{:>8} {:>6} {:>9} {:>9} {:>9} {:>13} {:>12}",
        "episodes", "scenes", "p50 ms", "mean ms", "max ms", "mean CPU ms", "db parts"
    );
    for (i, (t, c)) in times.iter_mut().zip(&cpu).enumerate() {
        if t.is_empty() {
            continue;
        }
        let mean = t.iter().sum::<f64>() / t.len() as f64;
        let mean_cpu = c.iter().sum::<f64>() / c.len() as f64;
        t.sort_by(f64::total_cmp);
        println!(
            "{:>8} {:>6} {:>9.1} {:>9.1} {:>9.1} {:>13.1} {:>5}..{:<5}",
            BRACKETS[i].2,
            t.len(),
            quantile(t, 0.5),
            mean,
            t[t.len() - 1],
            mean_cpu,
            db_range[i].0,
            db_range[i].1
        );
    }
    println!(
        "total {:.1} s; parts per type at the end {:?}; candidates equal to the journal's in {same}/{compared} episodes",
        total.elapsed().as_secs_f64(),
        (0..3).map(|k| p.db().len_of(k)).collect::<Vec<_>>()
    );
    if let Some(path) = costs {
        std::fs::write(&path, &cost_rows)?;
        println!("wrote {} (one row per matched scene)", path.display());
    }
    if let Some(path) = csv {
        write_csv(&path, &rows)?;
        println!("wrote {} ({} candidates)", path.display(), rows.len());
    }
    Ok(())
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let usage = "usage: replay_journal RUN_DIR [--csv OUT.csv] [--costs COSTS.csv] [--set key=value ...] [--episodes N]\n       replay_journal --compare A.csv B.csv";
    if args.first().map(String::as_str) == Some("--compare") {
        let (Some(a), Some(b)) = (args.get(1), args.get(2)) else { bail!("{usage}") };
        return compare(Path::new(a), Path::new(b));
    }
    let mut run_dir = None;
    let mut csv = None;
    let mut costs = None;
    let mut sets = Vec::new();
    let mut max_episodes = None;
    let mut it = args.into_iter();
    while let Some(a) = it.next() {
        match a.as_str() {
            "--csv" => csv = Some(PathBuf::from(it.next().context(usage)?)),
            "--costs" => costs = Some(PathBuf::from(it.next().context(usage)?)),
            "--set" => sets.push(it.next().context(usage)?),
            "--episodes" => max_episodes = Some(it.next().context(usage)?.parse().context("--episodes N")?),
            "-h" | "--help" => {
                println!("{usage}");
                return Ok(());
            }
            _ if run_dir.is_none() && !a.starts_with("--") => run_dir = Some(PathBuf::from(a)),
            _ => bail!("unexpected argument `{a}`\n{usage}"),
        }
    }
    let run_dir = run_dir.context(usage)?;
    replay(&run_dir, csv, costs, &sets, max_episodes)
}
