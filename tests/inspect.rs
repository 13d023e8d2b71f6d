//! `supervisor inspect` on a real short run: the per-stage counts equal the episodes run, the
//! hop latencies are positive and finite, and the Chrome traces (per process and merged) parse.

use prefhrl_tests::*;

#[test]
fn inspect_counts_stages_and_hops_of_a_real_run() {
    let dir = temp_dir("inspect");
    let cfg = small_config(&dir, 10, "");
    let run_dir = dir.join("run");
    let mut sup = start_supervisor(&cfg, &run_dir, &[]);
    let status = wait_exit(&mut sup, "supervisor");
    assert!(status.success(), "supervisor failed: {status}\n{}", supervisor_stderr(&run_dir));
    let total = run_info(&run_dir).unwrap().total_episodes;
    assert_eq!(total, 16);

    // The Chrome traces are valid JSON (each process's file closed at exit, the merged file).
    for p in ["physics", "perception", "gating", "orm", "learner", "oracle", "supervisor"] {
        let f = run_dir.join("trace").join(format!("{p}.json"));
        let text = std::fs::read_to_string(&f).unwrap_or_else(|e| panic!("{}: {e}", f.display()));
        let v: serde_json::Value = serde_json::from_str(&text).unwrap_or_else(|e| panic!("{} is not JSON: {e}", f.display()));
        assert!(v.as_array().is_some_and(|a| a.len() > 1), "{} holds no events", f.display());
    }
    let merged: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(run_dir.join("trace/merged.json")).unwrap()).unwrap();
    let events = merged["traceEvents"].as_array().unwrap();
    let pids: std::collections::BTreeSet<u64> = events.iter().filter_map(|e| e["pid"].as_u64()).collect();
    assert_eq!(pids.len(), 7, "one pid per process in the merged trace");

    assert_inspect_counts_and_hops(&run_dir, total);
}
