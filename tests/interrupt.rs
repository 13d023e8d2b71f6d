//! Ctrl-C (SIGINT) to the supervisor leaves no process and no iceoryx2 file of the run behind.
//! (One test per binary: it compares the iceoryx2 files before and after.)

use prefhrl_tests::*;

#[test]
fn ctrl_c_leaves_no_process_and_no_iceoryx2_file() {
    let files_before = iceoryx2_files();
    let dir = temp_dir("ctrlc");
    let cfg = small_config(&dir, 1500, "");
    let run_dir = dir.join("run");
    let mut sup = start_supervisor(&cfg, &run_dir, &[]);
    let info = wait_run_info(&run_dir);
    wait_until("a few outcomes", || outcomes_so_far(&run_dir) >= 5);
    assert!(sup.try_wait().unwrap().is_none(), "the run ended before the interrupt");
    signal(sup.id(), libc::SIGINT);
    let status = wait_exit(&mut sup, "interrupted supervisor");
    assert_eq!(status.code(), Some(1), "an interrupted run exits 1\n{}", supervisor_stderr(&run_dir));
    for (name, p) in &info.processes {
        assert!(!alive(p.pid), "{name} ({}) outlived the supervisor", p.pid);
    }
    assert_eq!(run_info(&run_dir).unwrap().state, "stopped");
    let (nodes, services) = leftovers(info.run_id);
    assert!(nodes.is_empty(), "nodes left: {nodes:?}");
    assert!(services.is_empty(), "services left: {services:?}");
    let files_after = iceoryx2_files();
    let new: Vec<_> = files_after.iter().filter(|f| !files_before.contains(f)).collect();
    assert!(new.is_empty(), "iceoryx2 files left behind: {new:?}");
}
