//! A SIGKILLed supervisor takes its children with it (PR_SET_PDEATHSIG), and the next start
//! removes the stale iceoryx2 resources of the dead run.

use prefhrl_tests::*;

#[test]
fn killed_supervisor_takes_children_and_next_start_cleans_up() {
    let dir = temp_dir("sigkill");
    let cfg = small_config(&dir, 1500, "");
    let first = dir.join("first");
    let mut sup = start_supervisor(&cfg, &first, &[]);
    let info = wait_run_info(&first);
    wait_until("a few outcomes", || outcomes_so_far(&first) >= 5);
    // run.json is rewritten when a child is restarted: take the pids current at the kill.
    let info = run_info(&first).unwrap_or(info);
    signal(sup.id(), libc::SIGKILL);
    let _ = sup.wait();
    for (name, p) in &info.processes {
        wait_until(&format!("{name} ({}) to die with its supervisor", p.pid), || !alive(p.pid));
    }
    // The killed run's nodes are dead, not cleaned. (A node turns dead when the kernel releases
    // its owner's liveness lock, which can trail the pid's exit by a moment on a loaded machine.)
    wait_until("every node of the killed run to be dead", || {
        let (nodes, _) = leftovers(info.run_id);
        !nodes.is_empty() && nodes.iter().all(|(_, alive)| !alive)
    });
    let (nodes, _) = leftovers(info.run_id);
    assert!(!nodes.is_empty() && nodes.iter().all(|(_, alive)| !alive), "expected dead nodes: {nodes:?}");

    // The next start cleans them up.
    let second = dir.join("second");
    let small = small_config(&dir, 5, "");
    let mut sup2 = start_supervisor(&small, &second, &[]);
    let status = wait_exit(&mut sup2, "second supervisor");
    assert!(status.success(), "{}", supervisor_stderr(&second));
    let (nodes, services) = leftovers(info.run_id);
    assert!(nodes.is_empty(), "dead nodes of the killed run remain: {nodes:?}");
    assert!(services.is_empty(), "services of the killed run remain: {services:?}");
}
