//! Same seed, same run: a multi-process run through the real supervisor and processes gives
//! exactly the episodes of the in-process runner (the same state machines, no IPC) — with one
//! episode in flight (Algorithm 1) and with several, where every process works ahead by a fixed
//! amount whatever the timing.

use prefhrl_tests::*;

/// Runs the small ball config (plus `extra` TOML) with `run.episodes_in_flight = in_flight`
/// through the supervisor and in-process with seed 11, and compares episodes.csv and
/// queries.csv line by line.
fn assert_multi_process_equals_in_process(name: &str, in_flight: u32, extra: &str) {
    let dir = temp_dir(name);
    let cfg = small_config(&dir, 60, extra);
    let text = std::fs::read_to_string(&cfg).unwrap().replacen("[run]\n", &format!("[run]\nepisodes_in_flight = {in_flight}\n"), 1);
    std::fs::write(&cfg, text).unwrap();
    let run_dir = dir.join("run");
    let mut sup = start_supervisor(&cfg, &run_dir, &["--seed", "11"]);
    let status = wait_exit(&mut sup, "supervisor");
    assert!(status.success(), "supervisor failed: {status}\n{}", supervisor_stderr(&run_dir));

    let mut config = prefhrl_config::Config::load(&cfg).expect("config");
    assert_eq!(config.run.episodes_in_flight, in_flight);
    config.run.seed = 11;
    let inproc_dir = dir.join("inproc");
    prefhrl_inproc::run_in_process(&config, 1, &inproc_dir).expect("in-process run");

    let multi = std::fs::read_to_string(run_dir.join("episodes.csv")).expect("episodes.csv of the run");
    let single = std::fs::read_to_string(inproc_dir.join("episodes.csv")).expect("episodes.csv in-process");
    assert_eq!(multi.lines().count() as u64, config.total_episodes() + 1);
    for (i, (a, b)) in multi.lines().zip(single.lines()).enumerate() {
        assert_eq!(a, b, "F = {in_flight}: episodes.csv differs at line {}", i + 1);
    }
    assert_eq!(
        std::fs::read_to_string(run_dir.join("queries.csv")).unwrap(),
        std::fs::read_to_string(inproc_dir.join("queries.csv")).unwrap(),
        "F = {in_flight}: queries.csv differs"
    );
}

#[test]
fn multi_process_run_equals_in_process_run() {
    assert_multi_process_equals_in_process("determinism", 1, "");
}

/// The default's model path: model iterations on the ballistic forward model (the ground from
/// the throws' landings, gating → learner in the Dataset), the model's option mean and the
/// variance ceiling, also equal through the processes.
#[test]
fn with_the_ballistic_model_multi_process_run_equals_in_process_run() {
    let extra = "\n[gating]\nforward_model = \"ballistic\"\noption_mean = \"model\"\nforward_model_window = 20\n\n[learner]\nmodel_iterations = 3\nmodel_samples = 100\nmax_std_per_dim = [0.2, 0.2, 0.2, 0.5, 0.5, 0.5]\n";
    assert_multi_process_equals_in_process("determinism-ballistic", 1, extra);
}

#[test]
fn with_episodes_in_flight_multi_process_run_equals_in_process_run() {
    assert_multi_process_equals_in_process("determinism-in-flight", 3, "");
}
