//! The run recorder: what a user reads in `runs/<run-id>/` afterwards.
//!
//! It sees every message of a run (the supervisor feeds it from the journal, the in-process
//! runner from its queue) and writes
//! - `episodes.csv`: one row per episode: `episode, phase, option, context, omega_0..,
//!   executed_0.., outcome_0.., estimated_reward, predicted_mean, predicted_std, true_reward,
//!   ceiling, ceiling_fraction, correct_option, queried`;
//! - `queries.csv`: one row per query: `query_id, episode, first, second,
//!   expected_information_gain, winner, loser, skipped`;
//! - `summary.json`: the figures of the paper's plots (mean true reward and fraction of ceiling
//!   over windows of learning rollouts, correct-option rate, query counts).
//!
//! Ball throwing: the ceiling (the best noise-free reward at the episode's context, docs/TASKS.md) and
//! the correct option come from [`prefhrl_ball::CeilingTable`].
//!
//! Grasping: there is no ceiling (NaN); `correct_option` is 1 when the chosen grasp type is the
//! object's own type (GroundTruth `detail[3]`), and episodes.csv ends with `success` (δ_lift,
//! `detail[2]`), `gamma_grasp`, `gamma_lift` and `object` (the scene's object id), then the split
//! of the winning upper-level score (Eq. 18, score = E[CGP-UCB] + γ·d_ICP; [`ScoreSplit`]):
//! `score`, `gp_term` = E_ω[µ_R] + √β·E_ω[σ_R] (its mean part is `predicted_mean`, its σ part
//! `gp_term − predicted_mean`), `icp_term` = γ·d_ICP of the chosen candidate, `icp_option` (the
//! type whose candidate has the highest d_ICP: the ICP prior's own pick), `icp_margin` =
//! γ·(max d_ICP − d_ICP chosen) ≥ 0 (what the GP term had to make up for the choice) and
//! `icp_term_correct` (γ·d_ICP of the object's own type's best candidate); summary.json adds the success rate per window
//! (`success_rate` in each checkpoint, `final_success_rate`, and `initial_success_rate` of the
//! demonstrations).

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Context as _;
use prefhrl_ball::{BallOption, CeilingTable};
use prefhrl_config::{Config, Task};
use prefhrl_protocol::*;
use serde::Serialize;

/// Contexts in the ceiling table (interpolated linearly in between).
const CEILING_CONTEXTS: usize = 161;

#[derive(Debug, Clone, Default)]
struct EpisodeRow {
    option: Option<u32>,
    context: Vec<f64>,
    omega: Vec<f64>,
    predicted_mean: f64,
    predicted_std: f64,
    executed: Vec<f64>,
    outcome: Vec<f64>,
    true_reward: Option<f64>,
    estimated_reward: Option<f64>,
    queried: bool,
    /// GroundTruth detail (grasp: γ_grasp, γ_lift, success, object type).
    detail: Option<[f64; 4]>,
    /// Grasp: the object id of the scene's global context.
    object: Option<f64>,
    /// Candidates(e): (option, d_ICP) of every candidate.
    candidates: Vec<(u32, f64)>,
    /// Action(e): the chosen candidate's index and the winning score.
    chosen: Option<(u32, f64)>,
}

/// The split of the winning upper-level score of one grasp episode (module docs), from its
/// Candidates and Action: score = `gp_term` + `icp_term`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScoreSplit {
    pub score: f64,
    /// E_ω[µ_R] + √β·E_ω[σ_R] (the GP-UCB term).
    pub gp_term: f64,
    /// γ·d_ICP of the chosen candidate.
    pub icp_term: f64,
    /// The option of the candidate with the highest d_ICP (the first on ties).
    pub icp_option: u32,
    /// γ·(max d_ICP − d_ICP of the chosen candidate) ≥ 0.
    pub icp_margin: f64,
    /// γ·max d_ICP over the candidates of option `correct` (NaN: none).
    pub icp_term_correct: f64,
}

impl ScoreSplit {
    /// The split for the candidates `(option, d_ICP)`, the chosen index and its score, with γ =
    /// `gamma`; `correct` is the object's own type. None if `chosen` is out of range.
    pub fn of(candidates: &[(u32, f64)], chosen: usize, score: f64, gamma: f64, correct: Option<u32>) -> Option<ScoreSplit> {
        let &(_, d) = candidates.get(chosen)?;
        let (icp_option, best) = candidates.iter().fold((candidates[chosen].0, f64::NEG_INFINITY), |b, &(k, d)| if d > b.1 { (k, d) } else { b });
        let icp_term_correct = correct
            .and_then(|c| candidates.iter().filter(|(k, _)| *k == c).map(|&(_, d)| d).reduce(f64::max))
            .map_or(f64::NAN, |d| gamma * d);
        Some(ScoreSplit { score, gp_term: score - gamma * d, icp_term: gamma * d, icp_option, icp_margin: gamma * (best - d), icp_term_correct })
    }
}

#[derive(Debug, Clone, Default)]
struct QueryRow {
    episode: u64,
    first: u64,
    second: u64,
    gain: f64,
    answer: Option<(u64, u64, bool)>,
}

/// Mean of a window of learning rollouts ending at `rollout`.
#[derive(Debug, Clone, Serialize)]
pub struct Checkpoint {
    /// Learning rollouts done (initial episodes excluded).
    pub rollout: u64,
    /// Mean true reward of the learning rollouts in (rollout − window, rollout].
    pub mean_reward: f64,
    pub mean_ceiling_fraction: f64,
    pub correct_option_rate: f64,
    /// Grasping: fraction of successful grasps (δ_lift) in the window.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub success_rate: Option<f64>,
    /// Queries asked up to this rollout (initial episodes included).
    pub queries: u64,
}

/// summary.json.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    pub task: String,
    pub seed: u64,
    pub episodes: u64,
    pub initial_episodes: u64,
    pub rollouts: u64,
    pub window: u64,
    /// Mean true reward of the last `window` learning rollouts.
    pub final_mean_reward: f64,
    pub final_ceiling_fraction: f64,
    pub final_correct_option_rate: f64,
    /// Grasping: success rate of the last `window` learning rollouts.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub final_success_rate: Option<f64>,
    /// Grasping: success rate of the demonstrations (initial episodes).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub initial_success_rate: Option<f64>,
    pub queries: u64,
    pub preferences: u64,
    pub checkpoints: Vec<Checkpoint>,
}

pub struct Recorder {
    dir: PathBuf,
    config: Config,
    ceiling: Option<CeilingTable>,
    episodes: BTreeMap<u64, EpisodeRow>,
    queries: BTreeMap<u64, QueryRow>,
    /// Answers that arrived before their query (the Preference and Query services are read
    /// independently, so an answer can overtake its query): (winner, loser, skipped).
    early_answers: BTreeMap<u64, (u64, u64, bool)>,
    preferences: u64,
}

impl Recorder {
    pub fn new(dir: &Path, config: &Config) -> anyhow::Result<Recorder> {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create run directory {}", dir.display()))?;
        let ceiling = match config.run.task {
            Task::BallThrow => Some(CeilingTable::compute(&config.ball_params(), CEILING_CONTEXTS)?),
            Task::Grasp => None,
        };
        Ok(Recorder { dir: dir.to_path_buf(), config: config.clone(), ceiling, episodes: BTreeMap::new(), queries: BTreeMap::new(), early_answers: BTreeMap::new(), preferences: 0 })
    }

    pub fn record(&mut self, input: Input<'_>) {
        let e = input.header().episode;
        match input {
            Input::Scene(s) if s.global_context_len >= 1 && self.config.run.task == Task::Grasp => {
                self.episodes.entry(e).or_default().object = Some(s.global_context[0]);
            }
            Input::Candidates(c) if self.config.run.task == Task::Grasp => {
                let n = (c.n as usize).min(c.items.len());
                self.episodes.entry(e).or_default().candidates = c.items[..n].iter().map(|i| (i.option, i.d_icp)).collect();
            }
            Input::Action(a) => {
                let row = self.episodes.entry(e).or_default();
                row.chosen = Some((a.candidate, a.score));
                row.option = Some(a.option);
                row.context = a.context[..a.context_len as usize].to_vec();
                row.omega = a.omega[..a.omega_len as usize].to_vec();
                row.predicted_mean = a.predicted_mean;
                row.predicted_std = a.predicted_std;
            }
            Input::Outcome(o) => {
                let row = self.episodes.entry(e).or_default();
                row.outcome = o.outcome[..o.outcome_len as usize].to_vec();
            }
            Input::GroundTruth(g) => {
                let row = self.episodes.entry(e).or_default();
                row.true_reward = Some(g.true_reward);
                row.executed = g.executed_omega[..g.omega_len as usize].to_vec();
                row.detail = Some(g.detail);
            }
            Input::RewardTable(t) => {
                let row = self.episodes.entry(e).or_default();
                if (e as usize) < t.n as usize {
                    row.estimated_reward = Some(t.mean[e as usize]);
                }
                row.queried = t.queried == 1;
            }
            Input::Query(q) => {
                let row = QueryRow { episode: e, first: q.first, second: q.second, gain: q.expected_information_gain, answer: None };
                self.queries.entry(q.query_id).or_insert(row);
                if let Some(answer) = self.early_answers.remove(&q.query_id) {
                    self.answer(q.query_id, answer);
                }
            }
            Input::Preference(p) => {
                let answer = (p.winner, p.loser, p.skipped == 1);
                if self.queries.contains_key(&p.query_id) {
                    self.answer(p.query_id, answer);
                } else {
                    self.early_answers.entry(p.query_id).or_insert(answer);
                }
            }
            _ => {}
        }
    }

    /// Records the first answer to query `id`.
    fn answer(&mut self, id: u64, answer: (u64, u64, bool)) {
        if let Some(q) = self.queries.get_mut(&id)
            && q.answer.is_none()
        {
            q.answer = Some(answer);
            if !answer.2 {
                self.preferences += 1;
            }
        }
    }

    fn ceiling_of(&self, row: &EpisodeRow) -> Option<(f64, bool)> {
        if self.config.run.task == Task::Grasp {
            let detail = row.detail?;
            return Some((f64::NAN, row.option? as f64 == detail[3]));
        }
        let table = self.ceiling.as_ref()?;
        let s = *row.context.first()?;
        let option = row.option?;
        let correct = if self.config.ball.options == 1 { true } else { table.correct_option(s).index() as u32 == option };
        let best = if self.config.ball.options == 1 { table.ceiling(s, BallOption::Left) } else { table.best_ceiling(s) };
        Some((best, correct))
    }

    /// Writes episodes.csv, queries.csv and summary.json; returns the summary.
    pub fn finish(&self) -> anyhow::Result<Summary> {
        let n_init = self.config.initial_episodes();
        let mut csv = String::from("episode,phase,option,context");
        let (w, o) = {
            let d = self.config.dims();
            (d.omega as usize, d.outcome as usize)
        };
        for i in 0..w {
            let _ = write!(csv, ",omega_{i}");
        }
        for i in 0..w {
            let _ = write!(csv, ",executed_{i}");
        }
        for i in 0..o {
            let _ = write!(csv, ",outcome_{i}");
        }
        let grasp = self.config.run.task == Task::Grasp;
        csv.push_str(",estimated_reward,predicted_mean,predicted_std,true_reward,ceiling,ceiling_fraction,correct_option,queried");
        csv.push_str(if grasp { ",success,gamma_grasp,gamma_lift,object,score,gp_term,icp_term,icp_option,icp_margin,icp_term_correct\n" } else { "\n" });
        let mut learning: Vec<(f64, f64, bool, f64)> = Vec::new(); // (reward, fraction, correct, success)
        let mut initial_success: Vec<f64> = Vec::new();
        let mut queries_before: Vec<u64> = Vec::new();
        let mut queries_so_far = 0;
        for (&e, row) in &self.episodes {
            let (ceiling, correct) = self.ceiling_of(row).unwrap_or((f64::NAN, false));
            let reward = row.true_reward.unwrap_or(f64::NAN);
            let fraction = reward / ceiling;
            let phase = if e < n_init { "initial" } else { "learning" };
            let _ = write!(csv, "{e},{phase},{},{}", row.option.map(|k| k.to_string()).unwrap_or_default(), join(&row.context, ";"));
            for v in pad(&row.omega, w).iter().chain(pad(&row.executed, w).iter()).chain(pad(&row.outcome, o).iter()) {
                let _ = write!(csv, ",{v}");
            }
            let success = row.detail.map_or(f64::NAN, |d| d[2]);
            let _ = write!(
                csv,
                ",{},{},{},{},{},{},{},{}",
                row.estimated_reward.unwrap_or(f64::NAN),
                row.predicted_mean,
                row.predicted_std,
                reward,
                ceiling,
                fraction,
                correct as u8,
                row.queried as u8
            );
            if grasp {
                let (gg, gl) = row.detail.map_or((f64::NAN, f64::NAN), |d| (d[0], d[1]));
                let _ = write!(csv, ",{success},{gg},{gl},{}", row.object.unwrap_or(f64::NAN));
                let correct = row.detail.map(|d| d[3] as u32);
                let split = row.chosen.and_then(|(i, score)| ScoreSplit::of(&row.candidates, i as usize, score, self.config.gating.icp_gamma, correct));
                match split {
                    Some(p) => {
                        let _ = write!(csv, ",{},{},{},{},{},{}", p.score, p.gp_term, p.icp_term, p.icp_option, p.icp_margin, p.icp_term_correct);
                    }
                    None => csv.push_str(",NaN,NaN,NaN,,NaN,NaN"),
                }
            }
            csv.push('\n');
            queries_so_far += row.queried as u64;
            if e >= n_init {
                learning.push((reward, fraction, correct, success));
                queries_before.push(queries_so_far);
            } else {
                initial_success.push(success);
            }
        }
        write_file(&self.dir.join("episodes.csv"), &csv)?;

        let mut q = String::from("query_id,episode,first,second,expected_information_gain,winner,loser,skipped\n");
        for (id, row) in &self.queries {
            let (winner, loser, skipped) = match row.answer {
                Some((w, l, s)) => (w.to_string(), l.to_string(), (s as u8).to_string()),
                None => (String::new(), String::new(), String::new()),
            };
            let _ = writeln!(q, "{id},{},{},{},{},{winner},{loser},{skipped}", row.episode, row.first, row.second, row.gain);
        }
        write_file(&self.dir.join("queries.csv"), &q)?;

        let window = 50u64.min(learning.len().max(1) as u64);
        let stats = |rows: &[(f64, f64, bool, f64)]| {
            let n = rows.len().max(1) as f64;
            (
                rows.iter().map(|r| r.0).sum::<f64>() / n,
                rows.iter().map(|r| r.1).sum::<f64>() / n,
                rows.iter().filter(|r| r.2).count() as f64 / n,
            )
        };
        let success_rate = |xs: &mut dyn Iterator<Item = f64>| -> Option<f64> {
            if !grasp {
                return None;
            }
            let (n, s) = xs.fold((0usize, 0.0), |(n, s), x| (n + 1, s + x));
            Some(s / n.max(1) as f64)
        };
        let mut checkpoints = Vec::new();
        let mut r = window;
        while r <= learning.len() as u64 {
            let (m, f, c) = stats(&learning[(r - window) as usize..r as usize]);
            let rows = &learning[(r - window) as usize..r as usize];
            let success_rate = success_rate(&mut rows.iter().map(|x| x.3));
            checkpoints.push(Checkpoint { rollout: r, mean_reward: m, mean_ceiling_fraction: f, correct_option_rate: c, success_rate, queries: queries_before[r as usize - 1] });
            r += window;
        }
        let tail = &learning[learning.len().saturating_sub(100)..];
        let (m, f, c) = stats(tail);
        let summary = Summary {
            task: format!("{:?}", self.config.run.task),
            seed: self.config.run.seed,
            episodes: self.episodes.len() as u64,
            initial_episodes: n_init,
            rollouts: learning.len() as u64,
            window,
            final_mean_reward: m,
            final_ceiling_fraction: f,
            final_correct_option_rate: c,
            final_success_rate: success_rate(&mut tail.iter().map(|x| x.3)),
            initial_success_rate: success_rate(&mut initial_success.iter().copied()),
            queries: self.queries.len() as u64,
            preferences: self.preferences,
            checkpoints,
        };
        write_file(&self.dir.join("summary.json"), &serde_json::to_string_pretty(&summary)?)?;
        Ok(summary)
    }
}

fn join(xs: &[f64], sep: &str) -> String {
    xs.iter().map(|x| x.to_string()).collect::<Vec<_>>().join(sep)
}

fn pad(xs: &[f64], n: usize) -> Vec<f64> {
    let mut v = xs.to_vec();
    v.resize(n, f64::NAN);
    v
}

/// Writes `path` whole or not at all (a temporary file beside it, then a rename): a full disk
/// leaves no empty or cut-short episodes.csv behind, only the error.
fn write_file(path: &Path, text: &str) -> anyhow::Result<()> {
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let tmp = path.with_file_name(format!(".{name}.tmp"));
    let r = std::fs::write(&tmp, text).and_then(|()| std::fs::rename(&tmp, path));
    if r.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    r.with_context(|| format!("cannot write {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn query(id: u64) -> Box<Query> {
        let mut q = Query::boxed_zeroed();
        q.header.episode = id;
        q.query_id = id;
        (q.first, q.second) = (id, id - 1);
        q
    }

    fn preference(id: u64, skipped: bool) -> Box<Preference> {
        let mut p = Preference::boxed_zeroed();
        p.query_id = id;
        (p.winner, p.loser) = (id - 1, id);
        p.skipped = skipped as u32;
        p
    }

    /// An answer that overtakes its query is kept: queries.csv is the same in either order.
    #[test]
    fn an_answer_before_its_query_is_recorded() {
        let base = std::env::temp_dir().join(format!("prefhrl-recorder-{}", std::process::id()));
        let csv = |answer_first: bool| {
            let dir = base.join(if answer_first { "answer-first" } else { "query-first" });
            let mut r = Recorder::new(&dir, &Config::default()).unwrap();
            for id in 1..4 {
                let (q, p) = (query(id), preference(id, id == 2));
                if answer_first {
                    r.record(Input::Preference(&p));
                    r.record(Input::Query(&q));
                } else {
                    r.record(Input::Query(&q));
                    r.record(Input::Preference(&p));
                }
            }
            let summary = r.finish().unwrap();
            (std::fs::read_to_string(dir.join("queries.csv")).unwrap(), summary.preferences)
        };
        let (in_order, n) = csv(false);
        assert_eq!(in_order.lines().count(), 4, "{in_order}");
        assert!(in_order.lines().skip(1).all(|l| !l.ends_with(",,,")), "every query answered: {in_order}");
        assert_eq!(csv(true), (in_order, n));
        let _ = std::fs::remove_dir_all(&base);
    }

    /// The split adds back up to the score, the margin is the chosen candidate's gap to the best
    /// prior (0 when the prior's pick wins), the correct type's term is its best candidate's.
    #[test]
    fn the_score_split_adds_up_and_measures_the_gap_to_the_best_prior() {
        let cands = [(0, -2.0), (1, -1.25), (1, -3.0), (2, -4.5)];
        let p = ScoreSplit::of(&cands, 3, 7.0, 10.0, Some(1)).unwrap();
        assert_eq!((p.icp_term, p.gp_term, p.icp_option, p.icp_margin, p.icp_term_correct), (-45.0, 52.0, 1, 32.5, -12.5));
        assert_eq!(p.gp_term + p.icp_term, p.score);
        let p = ScoreSplit::of(&cands, 1, 0.5, 10.0, Some(2)).unwrap();
        assert_eq!((p.icp_option, p.icp_margin, p.icp_term_correct), (1, 0.0, -45.0));
        assert!(ScoreSplit::of(&cands, 0, 0.0, 10.0, None).unwrap().icp_term_correct.is_nan());
        assert_eq!(ScoreSplit::of(&cands, 4, 0.0, 10.0, None), None);
    }
}
