//! A full short run completes; two runs side by side do not cross.

use prefhrl_tests::*;

#[test]
fn full_short_run_completes() {
    let dir = temp_dir("full");
    let cfg = small_config(&dir, 10, "");
    let run_dir = dir.join("run");
    let mut sup = start_supervisor(&cfg, &run_dir, &[]);
    let status = wait_exit(&mut sup, "supervisor");
    assert!(status.success(), "supervisor failed: {status}\n{}", supervisor_stderr(&run_dir));
    let info = run_info(&run_dir).unwrap();
    assert_eq!(info.state, "completed");
    assert_eq!(info.total_episodes, 16);
    assert_complete_journal(&run_dir, 16);
    for f in ["config.toml", "run.json", "journal.bin", "episodes.csv", "queries.csv", "summary.json", "trace/gating.jsonl"] {
        assert!(run_dir.join(f).exists(), "{f} missing from the run directory");
    }
    let stdout = std::fs::read_to_string(dir.join("run.stdout")).unwrap();
    assert!(stdout.contains(&run_dir.canonicalize().unwrap().display().to_string()), "run directory not printed: {stdout}");
    // Nothing of the run is left in iceoryx2, and no process.
    let (nodes, services) = leftovers(info.run_id);
    assert!(nodes.is_empty() && services.is_empty(), "leftovers: {nodes:?} {services:?}");
    for p in info.processes.values() {
        assert!(!alive(p.pid), "process {} outlived the run", p.pid);
    }
    // `status` reads it back.
    let out = supervisor(&["status", run_dir.to_str().unwrap()]);
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("16/16"), "{text}");
}

#[test]
fn two_runs_side_by_side_do_not_cross() {
    let dir = temp_dir("side");
    let cfg = small_config(&dir, 30, "");
    let a = dir.join("a");
    let b = dir.join("b");
    let mut sa = start_supervisor(&cfg, &a, &["--seed", "1"]);
    let mut sb = start_supervisor(&cfg, &b, &["--seed", "2"]);
    let ra = wait_exit(&mut sa, "supervisor a");
    let rb = wait_exit(&mut sb, "supervisor b");
    assert!(ra.success(), "{}", supervisor_stderr(&a));
    assert!(rb.success(), "{}", supervisor_stderr(&b));
    let ia = run_info(&a).unwrap();
    let ib = run_info(&b).unwrap();
    assert_ne!(ia.run_id, ib.run_id);
    assert_eq!(ia.seed, 1);
    assert_eq!(ib.seed, 2);
    // Each journal holds only its own run id (checked inside), every episode once.
    assert_complete_journal(&a, 36);
    assert_complete_journal(&b, 36);
}
