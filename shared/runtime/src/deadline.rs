//! Deadlines for the iceoryx2 calls that can spin forever, and the stale files that make them.
//!
//! iceoryx2 0.10.0 retries opening a shared-memory file of size 0 without any timeout (the
//! `MappingSizeIsZero` path of its dynamic storage's open; as root even a write-only file opens).
//! A creator killed between creating such a file and sizing it leaves one behind, and every
//! later node creation (it cleans up dead nodes), service open (it cleans up the service's dead
//! nodes), port creation and cleanup of dead nodes that touches it spins — SIGTERM included,
//! since the spin never returns to our code.
//!
//! [`guard`] runs such a call under a watchdog thread:
//! * while the call lasts longer than [`SUSPECT_AFTER`], the watchdog removes the stale files of
//!   this process's prefix ([`remove_half_created_files`]: 0 bytes, no live process holds them
//!   open, older than [`HALF_CREATED_MIN_AGE`]), each named in a WARN; the spinning call then
//!   finds the file gone and goes on;
//! * past the deadline ([`DEADLINE_ENV`], default [`DEFAULT_DEADLINE`]), or
//!   [`STUCK_AFTER_SIGNAL`] after SIGINT/SIGTERM arrived while the call is stuck, it gives up: the message names the call and
//!   every file that may block it (and who holds it open), the process's give-up hook runs (the
//!   supervisor records the run as failed with that cause), and the process exits with status 1.
//!   The call cannot be interrupted, so giving up on it means ending the process.
//!
//! Receiving and connecting to new ports (a subscriber's drain, `update_connections`, done
//! before every publish) open connection files too; they run on the hot path, so
//! [`guard_hot`] marks them in a per-thread slot (two atomic stores) that the same watchdog
//! reads. Sending is not guarded: a publisher legitimately waits for room in a slow
//! subscriber's buffer (RetryUntilDelivered), which the supervisor's hang detection handles.

use std::cell::Cell;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Mutex, Once};
use std::time::{Duration, Instant};

/// Environment variable: the deadline of one guarded iceoryx2 call, in milliseconds.
pub const DEADLINE_ENV: &str = "PREFHRL_IPC_DEADLINE_MS";
/// The deadline when [`DEADLINE_ENV`] is not set. A service open that is not stuck takes
/// milliseconds; iceoryx2's own retries (a service in creation, another process cleaning up a
/// dead node) are bounded by its `creation_timeout` of 1 s per try.
pub const DEFAULT_DEADLINE: Duration = Duration::from_secs(30);
/// After SIGINT/SIGTERM, a guarded call stuck this long ends the process (the signal cannot
/// reach the spinning call).
pub const STUCK_AFTER_SIGNAL: Duration = Duration::from_secs(3);
/// A guarded call running this long makes the watchdog look for stale files.
pub const SUSPECT_AFTER: Duration = Duration::from_millis(1000);
/// How old an empty file must be before it can count as abandoned (a live creator sizes its
/// file within microseconds of creating it).
pub const HALF_CREATED_MIN_AGE: Duration = Duration::from_secs(2);
/// The folder iceoryx2 keeps its shared-memory files in.
pub const SHM_DIR: &str = "/dev/shm";

/// The deadline of one guarded call.
pub fn deadline() -> Duration {
    std::env::var(DEADLINE_ENV)
        .ok()
        .and_then(|v| v.trim().parse::<u64>().ok())
        .filter(|&ms| ms > 0)
        .map(Duration::from_millis)
        .unwrap_or(DEFAULT_DEADLINE)
}

struct Watch {
    id: u64,
    what: String,
    since: Instant,
}

struct Watches {
    list: Vec<Watch>,
    next_id: u64,
}

static WATCHES: Mutex<Watches> = Mutex::new(Watches { list: Vec::new(), next_id: 0 });
static WATCHDOG: Once = Once::new();
type Hook = Box<dyn Fn(&str) + Send + Sync>;
static GIVE_UP: Mutex<Option<Hook>> = Mutex::new(None);

/// Sets what runs just before the process exits on a missed deadline (given the message). The
/// default prints it on stderr.
pub fn on_give_up(hook: impl Fn(&str) + Send + Sync + 'static) {
    *GIVE_UP.lock().unwrap_or_else(|p| p.into_inner()) = Some(Box::new(hook));
}

/// Runs `f` (an iceoryx2 call that may spin) under the watchdog: stale files are removed while
/// it lasts, and the process exits with a message naming `what` and the blocking files if it
/// outlasts the deadline.
pub fn guard<R>(what: impl Into<String>, f: impl FnOnce() -> R) -> R {
    WATCHDOG.call_once(|| {
        let _ = std::thread::Builder::new().name("ipc-watchdog".into()).spawn(watchdog);
    });
    let id = {
        let mut w = WATCHES.lock().unwrap_or_else(|p| p.into_inner());
        w.next_id += 1;
        let id = w.next_id;
        w.list.push(Watch { id, what: what.into(), since: Instant::now() });
        id
    };
    struct Done(u64);
    impl Drop for Done {
        fn drop(&mut self) {
            WATCHES.lock().unwrap_or_else(|p| p.into_inner()).list.retain(|w| w.id != self.0);
        }
    }
    let _done = Done(id);
    f()
}

/// A hot-path iceoryx2 call ([`guard_hot`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum Hot {
    /// Draining a subscriber (receiving connects to new publishers).
    Receive = 1,
    /// Connecting a port to new counterparts (`update_connections`).
    Connect = 2,
}

impl Hot {
    fn what(code: u64) -> &'static str {
        match code {
            1 => "receiving (connecting to a new publisher)",
            _ => "connecting to new ports",
        }
    }
}

const HOT_SLOTS: usize = 32;
/// Per thread: (start in ms since the epoch << 8) | kind, 0 while outside a hot call.
static HOT: [AtomicU64; HOT_SLOTS] = [const { AtomicU64::new(0) }; HOT_SLOTS];
static HOT_CLAIMED: AtomicUsize = AtomicUsize::new(0);

thread_local! {
    static HOT_SLOT: Cell<Option<usize>> = const { Cell::new(None) };
}

fn hot_slot() -> Option<usize> {
    HOT_SLOT.with(|s| {
        if s.get().is_none() {
            let i = HOT_CLAIMED.fetch_add(1, Ordering::Relaxed);
            s.set((i < HOT_SLOTS).then_some(i));
        }
        s.get()
    })
}

fn now_ms() -> u64 {
    crate::ipc::now_ns() / 1_000_000
}

/// [`guard`] for calls on the hot path: no allocation, no lock (threads beyond the first 32
/// that use it go unguarded).
pub fn guard_hot<R>(kind: Hot, f: impl FnOnce() -> R) -> R {
    WATCHDOG.call_once(|| {
        let _ = std::thread::Builder::new().name("ipc-watchdog".into()).spawn(watchdog);
    });
    let Some(slot) = hot_slot() else { return f() };
    HOT[slot].store((now_ms() << 8) | kind as u64, Ordering::Relaxed);
    let r = f();
    HOT[slot].store(0, Ordering::Relaxed);
    r
}

fn watchdog() {
    let limit = deadline();
    let mut last_sweep: Option<Instant> = None;
    let mut signalled_at: Option<Instant> = None;
    loop {
        std::thread::sleep(Duration::from_millis(100));
        // The oldest guarded call still running.
        let mut oldest = {
            let w = WATCHES.lock().unwrap_or_else(|p| p.into_inner());
            w.list.iter().min_by_key(|w| w.since).map(|w| (w.what.clone(), w.since.elapsed()))
        };
        let now = now_ms();
        for slot in &HOT {
            let v = slot.load(Ordering::Relaxed);
            if v == 0 {
                continue;
            }
            let elapsed = Duration::from_millis(now.saturating_sub(v >> 8));
            if oldest.as_ref().is_none_or(|(_, e)| elapsed > *e) {
                oldest = Some((Hot::what(v & 0xff).to_string(), elapsed));
            }
        }
        let Some((what, elapsed)) = oldest else {
            signalled_at = None;
            continue;
        };
        if elapsed >= SUSPECT_AFTER && last_sweep.is_none_or(|t| t.elapsed() >= Duration::from_millis(500)) {
            last_sweep = Some(Instant::now());
            for f in remove_half_created_files(HALF_CREATED_MIN_AGE) {
                eprintln!(
                    "warning: removed a half-created iceoryx2 file {} (0 bytes, no live process holds it open): its creator died while making it; {what} was stuck on it",
                    f.display()
                );
            }
        }
        let signalled = crate::signals::termination_requested();
        if signalled && signalled_at.is_none() {
            signalled_at = Some(Instant::now());
        }
        let stop_wait = signalled_at.is_some_and(|t| t.elapsed() >= STUCK_AFTER_SIGNAL) && elapsed >= STUCK_AFTER_SIGNAL;
        if elapsed >= limit || stop_wait {
            let why = if elapsed >= limit {
                format!("iceoryx2 did not finish {what} within {:.1} s", limit.as_secs_f64())
            } else {
                format!("termination requested while iceoryx2 was stuck {what} for {:.1} s", elapsed.as_secs_f64())
            };
            give_up(&format!("{why}: {}", describe_blockers()));
        }
    }
}

fn give_up(message: &str) -> ! {
    tracing::error!("{message}");
    crate::trace::write_pending();
    let hook = GIVE_UP.lock().unwrap_or_else(|p| p.into_inner());
    match hook.as_ref() {
        Some(h) => h(message),
        None => eprintln!("error: {message}"),
    }
    std::process::exit(1)
}

/// What may block a stuck call: every empty file of this process's prefix, with who holds it.
pub fn describe_blockers() -> String {
    let prefix = crate::ipc::iox_config().global.prefix.to_string();
    let files = empty_files(&prefix);
    if files.is_empty() {
        return format!("no empty iceoryx2 file of prefix `{prefix}` is in {SHM_DIR} (see iceoryx2's warnings in the log)");
    }
    let parts: Vec<String> = files
        .iter()
        .map(|f| {
            let holders = holders(f);
            if holders.is_empty() {
                format!("{} (0 bytes, no live process holds it open: remove it)", f.display())
            } else {
                let who: Vec<String> = holders.iter().map(|(pid, comm)| format!("pid {pid} ({comm})")).collect();
                format!("{} (0 bytes, held open by {}: end that process or remove the file, then retry)", f.display(), who.join(", "))
            }
        })
        .collect();
    format!("stuck on {}", parts.join("; "))
}

/// The empty files of `prefix` in [`SHM_DIR`].
fn empty_files(prefix: &str) -> Vec<PathBuf> {
    let Ok(entries) = std::fs::read_dir(SHM_DIR) else { return Vec::new() };
    let mut v: Vec<PathBuf> = entries
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with(prefix))
        .filter(|e| e.metadata().is_ok_and(|m| m.is_file() && m.len() == 0))
        .map(|e| e.path())
        .collect();
    v.sort();
    v
}

/// The live processes other than this one that have `path` open: (pid, command name). Read
/// from /proc/*/fd twice 50 ms apart; only a process seen both times counts (a process that
/// retries opening the file holds it for microseconds at a time).
pub fn holders(path: &Path) -> Vec<(u32, String)> {
    let first = scan_holders(path);
    if first.is_empty() {
        return first;
    }
    std::thread::sleep(Duration::from_millis(50));
    let second = scan_holders(path);
    first.into_iter().filter(|h| second.contains(h)).collect()
}

fn scan_holders(path: &Path) -> Vec<(u32, String)> {
    let me = std::process::id();
    let mut out = Vec::new();
    let Ok(procs) = std::fs::read_dir("/proc") else { return out };
    for p in procs.flatten() {
        let Some(pid) = p.file_name().to_str().and_then(|s| s.parse::<u32>().ok()) else { continue };
        if pid == me {
            continue;
        }
        let Ok(fds) = std::fs::read_dir(p.path().join("fd")) else { continue };
        if fds.flatten().any(|fd| std::fs::read_link(fd.path()).is_ok_and(|t| t == path)) {
            let comm = std::fs::read_to_string(p.path().join("comm")).map(|c| c.trim().to_string()).unwrap_or_default();
            out.push((pid, comm));
        }
    }
    out
}

/// Removes the files a creator killed mid-creation left behind: iceoryx2 creates a
/// shared-memory file, sizes it, then makes it readable, holding it open throughout; a file of
/// ours (the configured prefix) that is still empty `min_age` after it was made and that no
/// live process holds open never will be sized, and opening it makes iceoryx2 retry forever.
/// (It is stat'ed again after the scan of /proc: a file sized meanwhile stays.) Returns the
/// files removed; each is also logged. Called before every cleanup of dead nodes and by the
/// watchdog while a guarded call is stuck.
pub fn remove_half_created_files(min_age: Duration) -> Vec<PathBuf> {
    let prefix = crate::ipc::iox_config().global.prefix.to_string();
    let mut removed = Vec::new();
    for path in empty_files(&prefix) {
        let Ok(meta) = std::fs::metadata(&path) else { continue };
        let old_enough = meta.modified().ok().and_then(|t| t.elapsed().ok()).is_some_and(|age| age >= min_age);
        if !old_enough || !holders(&path).is_empty() {
            continue;
        }
        if !std::fs::metadata(&path).is_ok_and(|m| m.len() == 0) {
            continue;
        }
        match std::fs::remove_file(&path) {
            Ok(()) => {
                tracing::warn!(file = %path.display(), "removed a half-created iceoryx2 file (0 bytes, no live process holds it open): its creator died while making it");
                removed.push(path);
            }
            Err(e) => tracing::error!(file = %path.display(), "cannot remove a half-created iceoryx2 file: {e}"),
        }
    }
    removed
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_quick_call_passes_through_and_leaves_no_watch() {
        assert_eq!(guard("adding", || 2 + 2), 4);
        assert!(WATCHES.lock().unwrap().list.iter().all(|w| w.what != "adding"));
        assert_eq!(guard_hot(Hot::Receive, || 3), 3);
        let slot = hot_slot().unwrap();
        assert_eq!(HOT[slot].load(Ordering::Relaxed), 0, "the slot is cleared after the call");
    }

    #[test]
    fn a_file_held_open_has_this_holder() {
        // A child holding a file open is seen; this process is not counted.
        let dir = std::env::temp_dir().join(format!("prefhrl-deadline-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let f = dir.join("held");
        std::fs::write(&f, b"").unwrap();
        let _mine = std::fs::File::open(&f).unwrap();
        assert!(holders(&f).is_empty(), "this process's own descriptors do not count");
        let mut child = std::process::Command::new("sleep").arg("5").stdin(std::fs::File::open(&f).unwrap()).spawn().unwrap();
        std::thread::sleep(Duration::from_millis(100));
        let h = holders(&f);
        let _ = child.kill();
        let _ = child.wait();
        assert_eq!(h.len(), 1, "{h:?}");
        assert_eq!(h[0].0, child.id());
        assert_eq!(h[0].1, "sleep");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
