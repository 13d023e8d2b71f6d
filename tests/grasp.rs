//! Grasping end to end: a short run of configs/grasp.toml completes in-process (one row per
//! episode, the contact-part database grows on successful grasps only) and through the real
//! supervisor and processes (the same episodes as in-process).

use prefhrl_config::Config;
use prefhrl_protocol::*;
use prefhrl_tests::*;
use std::path::PathBuf;

fn grasp_toml() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../configs/grasp.toml")
}

fn rows(dir: &std::path::Path) -> (Vec<String>, Vec<Vec<String>>) {
    let csv = std::fs::read_to_string(dir.join("episodes.csv")).expect("episodes.csv");
    let mut lines = csv.lines();
    let header = lines.next().expect("header").split(',').map(String::from).collect();
    (header, lines.map(|l| l.split(',').map(String::from).collect()).collect())
}

/// 36 demonstrations + 12 learning rollouts in one process. A second perception machine fed
/// the run's Scene and Outcome messages checks the database: it grows by at most one part per
/// lifted outcome and never on a failed one.
#[test]
fn grasp_in_process_run_completes_and_the_db_grows_on_success_only() {
    let mut config = Config::load(&grasp_toml()).expect("configs/grasp.toml");
    config.run.rollouts = 12;
    let dir = temp_dir("grasp-inproc");
    let mut recorder = prefhrl_inproc::Recorder::new(&dir, &config).unwrap();
    let mut pipeline = prefhrl_inproc::InProcess::new(&config, 1).unwrap();
    let mut shadow = prefhrl_perception::GraspPerception::new(&config, 1).unwrap();
    let mut shadow_out = SentLog::default();
    let (mut lifted, mut failed, mut grew_on_failure, mut grew) = (0, 0, 0, 0);
    pipeline
        .run(|m| {
            recorder.record(m);
            match m {
                Input::Scene(s) => {
                    shadow.handle(Input::Scene(s), &mut shadow_out);
                    shadow_out.0.clear();
                }
                Input::Outcome(o) => {
                    let before = shadow.db().len();
                    shadow.handle(Input::Outcome(o), &mut shadow_out);
                    let delta = shadow.db().len() - before;
                    assert!(delta <= 1, "one outcome added {delta} parts");
                    grew += delta;
                    if o.lifted == 1 {
                        lifted += 1;
                    } else {
                        failed += 1;
                        grew_on_failure += delta;
                    }
                }
                _ => {}
            }
        })
        .expect("in-process grasp run");
    let summary = recorder.finish().unwrap();
    assert_eq!(summary.episodes, 48);
    assert_eq!(summary.rollouts, 12);
    assert_eq!(grew_on_failure, 0, "the database grew on a failed grasp");
    assert!(grew > 0 && grew <= lifted, "{grew} parts from {lifted} successful grasps");
    assert_eq!(lifted + failed, 48);
    assert_eq!(summary.initial_success_rate, Some(1.0), "every demonstration lifts");
    let (header, rows) = rows(&dir);
    assert_eq!(rows.len(), 48);
    let col = |n: &str| header.iter().position(|h| h == n).unwrap_or_else(|| panic!("no column {n}"));
    for (i, r) in rows.iter().enumerate() {
        assert_eq!(r[col("episode")], i.to_string());
        assert!(["0", "1"].contains(&r[col("success")].as_str()), "row {i}: success {}", r[col("success")]);
        assert!(["0", "1"].contains(&r[col("correct_option")].as_str()));
        assert!(r[col("true_reward")].parse::<f64>().unwrap().is_finite());
        if i < 36 {
            // Demonstrations: round-robin over the grasp types, always the object's own type.
            assert_eq!(r[col("option")], (i % 3).to_string());
            assert_eq!(r[col("correct_option")], "1");
        }
    }
    assert_eq!(lifted as usize, rows.iter().filter(|r| r[col("success")] == "1").count());
}

/// A short grasp run through `supervisor start`: it completes, every episode is journalled once,
/// and the run directory holds the same episodes as the in-process runner.
#[test]
fn grasp_run_through_the_supervisor_completes() {
    grasp_run_through_the_supervisor("grasp-e2e", 1);
}

/// The same with two episodes in flight (the perception matches Scene(e + 1) while the robot
/// executes e): still the in-process runner's episodes, whatever the timing.
#[test]
fn grasp_run_with_episodes_in_flight_equals_the_in_process_run() {
    grasp_run_through_the_supervisor("grasp-e2e-in-flight", 2);
}

fn grasp_run_through_the_supervisor(name: &str, in_flight: u32) {
    let dir = temp_dir(name);
    let text = std::fs::read_to_string(grasp_toml()).unwrap()
        .replace("episodes_in_flight = 1\n", &format!("episodes_in_flight = {in_flight}\n"))
        .replace("rollouts = 250", "rollouts = 6")
        .replace("demonstrations_per_type = 12", "demonstrations_per_type = 2")
        .replace("runs_dir = \"runs\"", &format!("runs_dir = \"{}\"", dir.join("runs").display()))
        + "\n[supervisor]\nprogress_bar = false\nheartbeat_interval_ms = 50\nheartbeat_timeout_ms = 60000\nstop_grace_ms = 2000\nrestart_backoff_ms = 50\n";
    let cfg = dir.join("grasp.toml");
    std::fs::write(&cfg, text).unwrap();
    let run_dir = dir.join("run");
    let mut sup = start_supervisor(&cfg, &run_dir, &[]);
    let status = wait_exit(&mut sup, "supervisor");
    assert!(status.success(), "supervisor failed: {status}\n{}", supervisor_stderr(&run_dir));
    let info = run_info(&run_dir).unwrap();
    assert_eq!(info.state, "completed");
    assert_eq!(info.total_episodes, 12);
    assert_complete_journal(&run_dir, 12);
    let config = Config::load(&cfg).unwrap();
    assert_eq!(config.run.episodes_in_flight, in_flight);
    let inproc = dir.join("inproc");
    prefhrl_inproc::run_in_process(&config, 1, &inproc).expect("in-process run");
    let (h, multi) = rows(&run_dir);
    let (_, single) = rows(&inproc);
    assert_eq!(multi.len(), 12);
    assert!(h.iter().any(|c| c == "success"));
    assert_eq!(multi, single, "multi-process and in-process grasp runs differ");
    assert_inspect_counts_and_hops(&run_dir, 12);
    let out = supervisor(&["report", run_dir.to_str().unwrap(), "--out", dir.join("plots").to_str().unwrap()]);
    assert!(out.status.success(), "report failed: {}", String::from_utf8_lossy(&out.stderr));
    for f in ["success.svg", "correct_option.svg", "reward.svg", "queries.svg"] {
        assert!(dir.join("plots").join(f).exists(), "{f} not rendered");
    }
}

/// The reference learner given the true reward (`gating.true_reward_targets`) on grasping: the
/// gating then reads GroundTruth (it never does otherwise), and every real row of the Dataset the
/// learner gets carries the true reward R(τ_i) of its episode instead of the outcome model's R̄.
#[test]
fn grasp_true_reward_reference_feeds_the_true_reward_to_the_learners() {
    let mut config = Config::load(&grasp_toml()).expect("configs/grasp.toml");
    config.run.rollouts = 3;
    config.gating.true_reward_targets = true;
    let mut pipeline = prefhrl_inproc::InProcess::new(&config, 1).unwrap();
    let mut truth: Vec<f64> = Vec::new();
    let mut estimates: Vec<f64> = Vec::new();
    let (mut datasets, mut updates, mut checked) = (0, 0, 0);
    pipeline
        .run(|m| match m {
            Input::GroundTruth(g) => {
                assert_eq!(g.header.episode as usize, truth.len());
                truth.push(g.true_reward);
            }
            Input::RewardTable(t) => estimates = t.mean[..t.n as usize].to_vec(),
            Input::Dataset(d) => {
                datasets += 1;
                let e = d.header.episode as usize;
                if d.update == 1 {
                    updates += 1;
                    let real = d.rows[..d.n as usize].iter().filter(|r| r.kind == 0).count();
                    assert_eq!(real, e + 1, "episode {e}: the update's Dataset has one real row per episode so far");
                }
                for (i, row) in d.rows[..d.n as usize].iter().enumerate().filter(|(_, r)| r.kind == 0) {
                    assert_eq!(row.reward, truth[i], "episode {e}: row {i} carries {} instead of the true reward", row.reward);
                    checked += 1;
                }
            }
            _ => {}
        })
        .expect("in-process grasp run");
    assert_eq!(datasets, truth.len(), "one Dataset per episode");
    assert!(updates >= 1 && checked >= 36, "the policy update after the demonstrations was checked ({updates} updates, {checked} rows)");
    // The outcome model still runs; its estimates are not what the learners got.
    assert!(estimates.iter().zip(&truth).any(|(r, t)| (r - t).abs() > 1e-6), "R̄ equals R: the test would not tell them apart");
}
