//! `supervisor inspect` on a real short run: the per-stage counts equal the episodes run, the
//! hop latencies are positive and finite, and the Chrome traces (per process and merged) parse.

use prefhrl_tests::*;

/// The rows of one section of the inspect output (the lines after `title` up to a blank line),
/// split on whitespace, header row skipped.
fn section<'a>(text: &'a str, title: &str) -> Vec<Vec<&'a str>> {
    text.lines()
        .skip_while(|l| !l.starts_with(title))
        .skip(2)
        .take_while(|l| !l.trim().is_empty())
        .map(|l| l.split_whitespace().collect())
        .collect()
}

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

    let out = supervisor(&["inspect", run_dir.to_str().unwrap()]);
    assert!(out.status.success(), "inspect failed: {}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8_lossy(&out.stdout).to_string();

    // Stages: one rollout, one Action selection, one reward-model update per episode.
    let stages = section(&text, "stages");
    let count = |process: &str, stage: &str| -> u64 {
        let r = stages
            .iter()
            .find(|r| r[0] == process && r[1..r.len() - 4].join(" ") == stage)
            .unwrap_or_else(|| panic!("no stage {process} {stage} in\n{text}"));
        r[r.len() - 4].parse().unwrap()
    };
    assert_eq!(count("physics", "rollout"), total, "{text}");
    assert_eq!(count("physics", "handle action"), total, "{text}");
    assert_eq!(count("gating", "select_action"), total, "{text}");
    assert_eq!(count("gating", "reward_models_update"), total, "{text}");
    assert_eq!(count("orm", "orm_outcome"), total, "{text}");
    assert_eq!(count("perception", "handle scene"), total, "{text}");
    assert_eq!(count("learner", "handle dataset"), total, "{text}");

    // Hops: positive and finite, one per message.
    let hops = section(&text, "IPC hops");
    assert!(hops.len() >= 10, "{text}");
    for r in &hops {
        let n = r.len();
        let count: u64 = r[n - 4].parse().unwrap();
        assert!(count > 0, "{r:?}");
        for v in &r[n - 3..] {
            let x: f64 = v.parse().unwrap_or_else(|_| panic!("{r:?}"));
            assert!(x.is_finite() && x > 0.0, "hop latency not positive and finite: {r:?}\n{text}");
        }
    }
    let action = hops.iter().find(|r| r[0] == "action" && r[1] == "gating" && r[3] == "physics").expect("action hop");
    assert_eq!(action[action.len() - 4], total.to_string(), "{text}");

    assert!(text.contains("critical path of the median episode"), "{text}");
    assert!(text.contains("physics idle waiting for an Action"), "{text}");
}
