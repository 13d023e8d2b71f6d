//! The command line as a researcher meets it: `supervisor sweep` (its table equals the runs'
//! summaries; run again it finishes only the missing runs), `supervisor report` (refuses to mix
//! tasks, rejects a zero window, warns about unfinished runs), and a quiet `supervisor start`
//! (no INFO lines and no escape codes on a stderr that is not a terminal, the full log in
//! logs/), `--version` and `inproc --help`.

use prefhrl_tests::*;
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::SystemTime;

fn write(path: &Path, text: &str) -> PathBuf {
    std::fs::write(path, text).unwrap();
    path.to_path_buf()
}

/// A short ball config (3 initial rollouts per option, `rollouts` learning rollouts).
fn ball(dir: &Path, name: &str, rollouts: u64, extra: &str) -> PathBuf {
    write(&dir.join(format!("{name}.toml")), &format!("[run]\nrollouts = {rollouts}\n\n[ball]\ninitial_rollouts_per_option = 3\n{extra}"))
}

fn summary(dir: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap()
}

fn mtime(p: &Path) -> SystemTime {
    std::fs::metadata(p).unwrap().modified().unwrap()
}

#[test]
fn sweep_table_equals_the_run_summaries_and_a_second_sweep_runs_only_what_is_missing() {
    let dir = temp_dir("sweep");
    let a = ball(&dir, "two", 100, "");
    let b = ball(&dir, "one", 100, "options = 1\n");
    let out = dir.join("out");
    let args = ["sweep", a.to_str().unwrap(), b.to_str().unwrap(), "--seeds", "1-2", "--jobs", "2", "--out", out.to_str().unwrap()];
    let first = supervisor(&args);
    assert!(first.status.success(), "sweep failed: {}", String::from_utf8_lossy(&first.stderr));
    assert!(String::from_utf8_lossy(&first.stderr).contains("4 runs, 0 done, 4 to run"));

    // The CSV's means are the means of the runs' summary.json figures.
    let csv = std::fs::read_to_string(out.join("table.csv")).unwrap();
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap_or_else(|| panic!("no column {name}: {header:?}"));
    for line in lines {
        let f: Vec<&str> = line.split(',').collect();
        let name = f[0];
        assert_eq!(f[1], "2", "{name}: two seeds");
        let runs: Vec<Value> = (1..=2).map(|s| summary(&out.join(name).join(s.to_string()))).collect();
        let at = |v: &Value, m: u64| {
            v["checkpoints"].as_array().unwrap().iter().find(|c| c["rollout"] == m).unwrap()["mean_reward"].as_f64().unwrap()
        };
        let expected = (at(&runs[0], 100) + at(&runs[1], 100)) / 2.0;
        let got: f64 = f[col("reward @100 mean")].parse().unwrap();
        assert!((got - expected).abs() < 1e-12, "{name}: table {got}, summaries {expected}");
        let q = (runs[0]["queries"].as_f64().unwrap() + runs[1]["queries"].as_f64().unwrap()) / 2.0;
        assert_eq!(f[col("queries mean")].parse::<f64>().unwrap(), q);
    }
    assert!(std::fs::read_to_string(out.join("table.md")).unwrap().contains("| two | 2 |"));

    // An interrupted run (no summary.json) is the only one the second sweep runs.
    let kept = out.join("two/1/episodes.csv");
    let t_kept = mtime(&kept);
    std::fs::remove_file(out.join("one/2/summary.json")).unwrap();
    let second = supervisor(&args);
    assert!(second.status.success(), "second sweep failed: {}", String::from_utf8_lossy(&second.stderr));
    assert!(String::from_utf8_lossy(&second.stderr).contains("4 runs, 3 done, 1 to run"), "{}", String::from_utf8_lossy(&second.stderr));
    assert!(out.join("one/2/summary.json").is_file(), "the missing run was redone");
    assert_eq!(mtime(&kept), t_kept, "a finished run was run again");

    // An edited config is run again, the other config's runs are kept.
    ball(&dir, "one", 100, "options = 1\njoint_velocity_noise_std = 0.04\n");
    let third = supervisor(&args);
    assert!(third.status.success(), "third sweep failed: {}", String::from_utf8_lossy(&third.stderr));
    assert!(String::from_utf8_lossy(&third.stderr).contains("4 runs, 2 done, 2 to run"), "{}", String::from_utf8_lossy(&third.stderr));
    assert_eq!(mtime(&kept), t_kept, "a run of the unchanged config was run again");
}

#[test]
fn report_refuses_mixed_tasks_and_a_zero_window_and_warns_about_unfinished_runs() {
    let dir = temp_dir("report-cli");
    let ball_cfg = ball(&dir, "ball", 4, "");
    let grasp_cfg = write(
        &dir.join("grasp.toml"),
        "[run]\ntask = \"grasp\"\nrollouts = 1\n\n[grasp]\ndemonstrations_per_type = 1\n",
    );
    let (ball_run, grasp_run) = (dir.join("ball_run"), dir.join("grasp_run"));
    let inproc = bin_dir().join("inproc");
    for (cfg, run) in [(&ball_cfg, &ball_run), (&grasp_cfg, &grasp_run)] {
        let o = Command::new(&inproc).arg(cfg).arg(run).output().unwrap();
        assert!(o.status.success(), "inproc {}: {}", cfg.display(), String::from_utf8_lossy(&o.stderr));
    }
    let mixed = supervisor(&["report", ball_run.to_str().unwrap(), grasp_run.to_str().unwrap(), "--out", dir.join("p").to_str().unwrap()]);
    assert_eq!(mixed.status.code(), Some(2), "mixed tasks must be refused");
    let err = String::from_utf8_lossy(&mixed.stderr);
    assert!(err.contains("different tasks") && err.contains("ball_run") && err.contains("grasp_run"), "{err}");

    let zero = supervisor(&["report", ball_run.to_str().unwrap(), "--window", "0"]);
    assert_eq!(zero.status.code(), Some(2), "--window 0 must be rejected");

    std::fs::remove_file(ball_run.join("summary.json")).unwrap();
    let unfinished = supervisor(&["report", ball_run.to_str().unwrap(), "--out", dir.join("p2").to_str().unwrap()]);
    assert!(unfinished.status.success());
    assert!(String::from_utf8_lossy(&unfinished.stderr).contains("unfinished run"), "{}", String::from_utf8_lossy(&unfinished.stderr));
    for f in ["reward.svg", "reward_vs_queries.svg", "ceiling_fraction.svg"] {
        assert!(dir.join("p2").join(f).is_file(), "{f} not rendered");
    }
}

#[test]
fn start_is_quiet_on_a_stderr_that_is_not_a_terminal_and_logs_everything_to_logs() {
    let dir = temp_dir("quiet");
    let cfg = small_config(&dir, 2, "");
    let run_dir = dir.join("run");
    let out = Command::new(supervisor_bin())
        .args(["start", cfg.to_str().unwrap(), "--run-dir", run_dir.to_str().unwrap()])
        .env_remove("RUST_LOG")
        .env_remove("NO_COLOR")
        .output()
        .unwrap();
    assert!(out.status.success(), "start failed: {}", String::from_utf8_lossy(&out.stderr));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!err.contains('\u{1b}'), "escape codes on a non-terminal stderr: {err:?}");
    assert!(!err.contains(" INFO "), "INFO lines on stderr by default: {err}");
    let log = std::fs::read_to_string(run_dir.join("logs/supervisor.log")).expect("logs/supervisor.log");
    assert!(log.contains(" INFO "), "the supervisor's log holds its INFO lines");
    for entry in std::fs::read_dir(run_dir.join("logs")).unwrap() {
        let p = entry.unwrap().path();
        let text = std::fs::read_to_string(&p).unwrap();
        assert!(!text.contains('\u{1b}'), "escape codes in {}", p.display());
    }
    let verbose = Command::new(supervisor_bin())
        .args(["start", cfg.to_str().unwrap(), "--run-dir", dir.join("run2").to_str().unwrap(), "-v"])
        .env_remove("RUST_LOG")
        .output()
        .unwrap();
    assert!(verbose.status.success());
    assert!(String::from_utf8_lossy(&verbose.stderr).contains(" INFO "), "-v shows INFO lines");
}

#[test]
fn version_and_help_work_for_every_binary() {
    let v = supervisor(&["--version"]);
    assert!(v.status.success() && String::from_utf8_lossy(&v.stdout).contains(env!("CARGO_PKG_VERSION")));
    let help = supervisor(&["--help"]);
    let text = String::from_utf8_lossy(&help.stdout);
    assert!(help.status.success() && text.contains("Exit codes") && text.contains("RUST_LOG"), "{text}");
    let status_help = supervisor(&["status", "--help"]);
    assert!(String::from_utf8_lossy(&status_help.stdout).contains("The run directory"), "positionals are described");
    let inproc = Command::new(bin_dir().join("inproc")).arg("--help").output().unwrap();
    assert!(inproc.status.success(), "inproc --help: {}", String::from_utf8_lossy(&inproc.stderr));
    assert!(String::from_utf8_lossy(&inproc.stdout).contains("OUT_DIR"));
}
