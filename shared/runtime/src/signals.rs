//! SIGINT / SIGTERM as a flag.
//!
//! iceoryx2 installs its own SIGINT/SIGTERM handlers the first time its `SignalHandler`
//! singleton is touched (it is, lazily, when shared memory is created). We force that first,
//! then install ours on top, so ours stays in place for the life of the process; the loops poll
//! [`termination_requested`] after every wake-up (a signal also interrupts the WaitSet's epoll
//! wait, so the reaction is immediate).

use std::sync::atomic::{AtomicBool, AtomicI32, Ordering};
use std::sync::Once;

static REQUESTED: AtomicBool = AtomicBool::new(false);
static LAST: AtomicI32 = AtomicI32::new(0);
static INSTALL: Once = Once::new();

extern "C" fn on_signal(sig: libc::c_int) {
    LAST.store(sig, Ordering::SeqCst);
    REQUESTED.store(true, Ordering::SeqCst);
}

/// Installs the SIGINT/SIGTERM handlers (idempotent).
pub fn install() {
    INSTALL.call_once(|| {
        // Ours first, so that a signal while the node below is stuck in iceoryx2 is seen (the
        // watchdog then ends the process), then again after iceoryx2 registered its own.
        set_handlers();
        // Touch iceoryx2's signal singleton so that it registers its handlers now, not later
        // over ours.
        // The node's creation and destruction clean up dead nodes: under the watchdog.
        crate::deadline::guard("creating the signal-handling node", || {
            if let Ok(node) = iceoryx2::prelude::NodeBuilder::new()
                .config(&crate::ipc::iox_config())
                .signal_handling_mode(iceoryx2::prelude::SignalHandlingMode::HandleTerminationRequests)
                .create::<iceoryx2::prelude::ipc::Service>()
            {
                let _ = node.wait(std::time::Duration::ZERO);
            }
        });
        set_handlers();
    });
}

fn set_handlers() {
    for sig in [libc::SIGINT, libc::SIGTERM] {
        // SAFETY: a plain sigaction with an async-signal-safe handler (atomics only).
        unsafe {
            let mut sa: libc::sigaction = std::mem::zeroed();
            sa.sa_sigaction = on_signal as *const () as usize;
            libc::sigemptyset(&mut sa.sa_mask);
            sa.sa_flags = 0; // no SA_RESTART: interrupt the epoll wait
            libc::sigaction(sig, &sa, std::ptr::null_mut());
        }
    }
}

/// True once SIGINT or SIGTERM has arrived.
pub fn termination_requested() -> bool {
    REQUESTED.load(Ordering::SeqCst)
}

/// The last signal received (0: none).
pub fn last_signal() -> i32 {
    LAST.load(Ordering::SeqCst)
}

/// Marks a termination request from inside the process (tests, the `stop` command path).
pub fn request_termination() {
    REQUESTED.store(true, Ordering::SeqCst);
}

/// Makes this process receive SIGKILL when its parent dies (Linux `PR_SET_PDEATHSIG`), and exits
/// at once if the parent `expected_parent` is already gone.
pub fn die_with_parent(expected_parent: Option<u32>) {
    // SAFETY: prctl with PR_SET_PDEATHSIG takes a signal number; no pointers.
    unsafe {
        libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL as libc::c_ulong, 0, 0, 0);
    }
    if let Some(p) = expected_parent {
        // SAFETY: getppid has no preconditions.
        let ppid = unsafe { libc::getppid() } as u32;
        if ppid != p {
            eprintln!("parent {p} is gone (parent is now {ppid}); exiting");
            std::process::exit(1);
        }
    }
}

/// True if a process with this pid exists (signal 0).
pub fn pid_alive(pid: u32) -> bool {
    if pid == 0 {
        return false;
    }
    // SAFETY: kill with signal 0 only checks for existence and permission.
    let r = unsafe { libc::kill(pid as libc::pid_t, 0) };
    r == 0 || std::io::Error::last_os_error().raw_os_error() == Some(libc::EPERM)
}
