//! Same seed, same run: a multi-process run through the real supervisor and processes gives
//! exactly the episodes of the in-process runner (the same state machines, no IPC).

use prefhrl_tests::*;

#[test]
fn multi_process_run_equals_in_process_run() {
    let dir = temp_dir("determinism");
    let cfg = small_config(&dir, 60, "");
    let run_dir = dir.join("run");
    let mut sup = start_supervisor(&cfg, &run_dir, &["--seed", "11"]);
    let status = wait_exit(&mut sup, "supervisor");
    assert!(status.success(), "supervisor failed: {status}\n{}", supervisor_stderr(&run_dir));

    let mut config = prefhrl_config::Config::load(&cfg).expect("config");
    config.run.seed = 11;
    let inproc_dir = dir.join("inproc");
    prefhrl_pipeline::run_in_process(&config, 1, &inproc_dir).expect("in-process run");

    let multi = std::fs::read_to_string(run_dir.join("episodes.csv")).expect("episodes.csv of the run");
    let single = std::fs::read_to_string(inproc_dir.join("episodes.csv")).expect("episodes.csv in-process");
    assert_eq!(multi.lines().count() as u64, config.total_episodes() + 1);
    for (i, (a, b)) in multi.lines().zip(single.lines()).enumerate() {
        assert_eq!(a, b, "episodes.csv differs at line {}", i + 1);
    }
    assert_eq!(
        std::fs::read_to_string(run_dir.join("queries.csv")).unwrap(),
        std::fs::read_to_string(inproc_dir.join("queries.csv")).unwrap()
    );
}
