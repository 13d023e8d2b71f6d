//! The in-process runner on a short ball-throwing run: it completes, it is a function of the
//! seed, the recorder's files are consistent with the protocol, and the report renders.

use prefhrl_config::Config;

fn short_config(seed: u64) -> Config {
    let mut c = Config::default();
    c.run.seed = seed;
    c.run.rollouts = 30;
    c.ball.initial_rollouts_per_option = 5;
    c.validate().expect("valid");
    c
}

fn temp_dir(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("prefhrl-pipeline-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

#[test]
fn same_seed_same_episodes_other_seed_other_episodes() {
    let (a, b, c) = (temp_dir("a"), temp_dir("b"), temp_dir("c"));
    prefhrl_inproc::run_in_process(&short_config(7), 1, &a).expect("run a");
    prefhrl_inproc::run_in_process(&short_config(7), 1, &b).expect("run b");
    prefhrl_inproc::run_in_process(&short_config(8), 1, &c).expect("run c");
    let read = |d: &std::path::Path| std::fs::read_to_string(d.join("episodes.csv")).expect("episodes.csv");
    assert_eq!(read(&a), read(&b));
    assert_ne!(read(&a), read(&c));
}

#[test]
fn every_episode_is_recorded_once_with_a_query_per_pair() {
    let d = temp_dir("rows");
    let config = short_config(3);
    let summary = prefhrl_inproc::run_in_process(&config, 1, &d).expect("run");
    assert_eq!(summary.episodes, config.total_episodes());
    assert_eq!(summary.rollouts, config.run.rollouts);
    // λ = 0: every outcome but the first is compared with its predecessor, and the synthetic
    // oracle answers every query.
    assert_eq!(summary.queries, config.total_episodes() - 1);
    assert_eq!(summary.preferences, summary.queries);
    let csv = std::fs::read_to_string(d.join("episodes.csv")).expect("episodes.csv");
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().expect("header").split(',').collect();
    for name in ["episode", "option", "context", "omega_0", "omega_5", "executed_0", "executed_5", "outcome_0", "outcome_1", "estimated_reward", "true_reward", "ceiling_fraction", "correct_option", "queried"] {
        assert!(header.contains(&name), "episodes.csv lacks column {name}");
    }
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len() as u64, config.total_episodes());
    for (i, r) in rows.iter().enumerate() {
        assert_eq!(r[0], i.to_string(), "episodes in order, each once");
        let reward: f64 = r[header.iter().position(|h| *h == "true_reward").unwrap()].parse().unwrap();
        assert!(reward.is_finite());
        // Executed ω differs from the commanded one only in the joint velocities (noise).
        let col = |n: &str| header.iter().position(|h| *h == n).unwrap();
        let cmd: f64 = r[col("omega_0")].parse().unwrap();
        let exe: f64 = r[col("executed_0")].parse().unwrap();
        assert_eq!(cmd, exe, "joint angles are executed exactly");
    }
    // Initial episodes alternate over the options (round-robin).
    assert_eq!(rows[0][2], "0");
    assert_eq!(rows[1][2], "1");
}

#[test]
fn report_renders_svg_and_a_table() {
    let (a, b, out) = (temp_dir("ra"), temp_dir("rb"), temp_dir("rout"));
    prefhrl_inproc::run_in_process(&short_config(1), 1, &a).expect("run a");
    prefhrl_inproc::run_in_process(&short_config(2), 1, &b).expect("run b");
    let table = prefhrl_record::report::render(&[a, b], &out, 10).expect("report");
    assert!(table.contains("| 30 |"), "{table}");
    for f in ["reward.svg", "ceiling_fraction.svg", "correct_option.svg", "queries.svg"] {
        let svg = std::fs::read_to_string(out.join(f)).expect("svg written");
        assert!(svg.starts_with("<svg") && svg.contains("<polyline"), "{f} is not a line plot");
    }
}
