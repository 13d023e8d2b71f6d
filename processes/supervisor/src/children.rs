//! The process table: spawning, heartbeats, death and hang detection, restarts with backoff,
//! signalling whole process groups.
//!
//! A process is hung when its heartbeats stop (the whole process is stuck or stopped) or when
//! they go on but report its main thread inside one handling for longer than
//! `supervisor.heartbeat_timeout_ms` (`Heartbeat::busy_ms`: it holds work and handles nothing);
//! either way it is killed and restarted.

use anyhow::{Context, anyhow};
use prefhrl_config::Config;
use prefhrl_protocol::{Heartbeat, ProcessId};
use prefhrl_runtime::ipc::Ipc;
use prefhrl_runtime::{ProcessInfo, RunInfo, SUPERVISOR_PID_ENV};
use std::os::unix::process::CommandExt;
use crate::restart::RestartBudget;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

struct Kid {
    id: ProcessId,
    bin: PathBuf,
    child: Option<Child>,
    pid: u32,
    restarts: RestartBudget,
    spawned_at: Instant,
    last_heartbeat: Option<Instant>,
    /// The last heartbeat's `busy_ms` and `handled`: how long the main thread has been inside
    /// one handling, and whether it got anything done.
    busy_ms: u32,
    handled: u64,
    restart_at: Option<Instant>,
}

pub struct Children {
    kids: Vec<Kid>,
    run_dir: PathBuf,
    timeout: Duration,
    backoff: Duration,
    window: Duration,
}

pub enum Health {
    Ok,
    /// A process died, was restarted or is hung (run.json should be rewritten).
    Changed,
    /// A process has used up its restarts (the cause, naming it and the budget).
    OutOfRestarts(String),
}

impl Children {
    pub fn new(config: &Config, run_dir: &Path, bin_dir: &Path, which: &[ProcessId]) -> anyhow::Result<Children> {
        let mut kids = Vec::new();
        for &id in which {
            let bin = bin_dir.join(id.name());
            if !bin.is_file() {
                return Err(anyhow!(
                    "process binary {} not found next to the supervisor; build them with `cargo build --release --workspace --bins`",
                    bin.display()
                ));
            }
            let restarts = RestartBudget::new(config.supervisor.max_restarts, Duration::from_millis(config.supervisor.restart_window_ms));
            kids.push(Kid {
                id,
                bin,
                child: None,
                pid: 0,
                restarts,
                spawned_at: Instant::now(),
                last_heartbeat: None,
                busy_ms: 0,
                handled: 0,
                restart_at: None,
            });
        }
        Ok(Children {
            kids,
            run_dir: run_dir.to_path_buf(),
            timeout: Duration::from_millis(config.supervisor.heartbeat_timeout_ms),
            backoff: Duration::from_millis(config.supervisor.restart_backoff_ms),
            window: Duration::from_millis(config.supervisor.restart_window_ms),
        })
    }

    fn spawn(run_dir: &Path, kid: &mut Kid) -> anyhow::Result<()> {
        let name = kid.id.name();
        let log = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(run_dir.join("logs").join(format!("{name}.log")))
            .context("opening child log")?;
        let mut cmd = Command::new(&kid.bin);
        if kid.id == ProcessId::Oracle {
            cmd.arg("synthetic");
        }
        cmd.arg("--run")
            .arg(run_dir)
            .env(SUPERVISOR_PID_ENV, std::process::id().to_string())
            .stdin(Stdio::null())
            .stdout(log.try_clone()?)
            .stderr(log)
            .process_group(0);
        if let Some(secret) = prefhrl_runtime::mac::secret() {
            cmd.env(prefhrl_runtime::mac::SECRET_ENV, secret.to_hex());
        }
        // SAFETY: prctl is async-signal-safe; nothing else runs between fork and exec.
        unsafe {
            cmd.pre_exec(|| {
                libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL as libc::c_ulong, 0, 0, 0);
                Ok(())
            });
        }
        let child = cmd.spawn().with_context(|| format!("spawning {}", kid.bin.display()))?;
        kid.pid = child.id();
        kid.child = Some(child);
        kid.spawned_at = Instant::now();
        kid.last_heartbeat = None;
        kid.busy_ms = 0;
        kid.handled = 0;
        kid.restart_at = None;
        tracing::info!(process = name, pid = kid.pid, restarts = kid.restarts.total(), "spawned");
        Ok(())
    }

    pub fn spawn_all(&mut self) -> anyhow::Result<()> {
        for k in &mut self.kids {
            Self::spawn(&self.run_dir, k)?;
        }
        Ok(())
    }

    /// Notes a heartbeat; true if it came from a current child.
    pub fn heartbeat(&mut self, h: &Heartbeat) -> bool {
        for k in &mut self.kids {
            if k.id as u32 == h.header.sender && k.pid == h.pid && k.child.is_some() {
                k.last_heartbeat = Some(Instant::now());
                k.busy_ms = h.busy_ms;
                k.handled = h.handled;
                return true;
            }
        }
        false
    }

    /// Every child has sent a heartbeat since it was (re)started.
    pub fn all_up(&self) -> bool {
        self.kids.iter().all(|k| k.child.is_some() && k.last_heartbeat.is_some())
    }

    /// Reaps dead children, kills hung ones, restarts when their backoff has passed.
    pub fn check(&mut self, ipc: &Ipc) -> Health {
        let mut health = Health::Ok;
        let now = Instant::now();
        let mut died = false;
        for k in &mut self.kids {
            if let Some(child) = k.child.as_mut() {
                match child.try_wait() {
                    Ok(Some(status)) => {
                        tracing::warn!(process = k.id.name(), pid = k.pid, %status, "process died");
                        k.child = None;
                        died = true;
                    }
                    Ok(None) => {
                        let silent_since = k.last_heartbeat.unwrap_or(k.spawned_at);
                        if now.duration_since(silent_since) > self.timeout {
                            tracing::warn!(process = k.id.name(), pid = k.pid, "no heartbeat within the timeout: hung; killing it");
                            kill_group(k.pid, libc::SIGKILL);
                        } else if u128::from(k.busy_ms) > self.timeout.as_millis() {
                            // Its heartbeat thread beats, but the main thread has been inside one
                            // handling (work in hand, nothing handled since) beyond the timeout.
                            tracing::warn!(
                                process = k.id.name(),
                                pid = k.pid,
                                busy_ms = k.busy_ms,
                                handled = k.handled,
                                "main thread stuck in one handling beyond the hang timeout (heartbeats go on, nothing is handled): killing it"
                            );
                            k.busy_ms = 0;
                            kill_group(k.pid, libc::SIGKILL);
                        }
                    }
                    Err(e) => tracing::warn!(process = k.id.name(), "waitpid: {e}"),
                }
            }
            if k.child.is_none() && k.restart_at.is_none() {
                if !k.restarts.allows(now) {
                    return Health::OutOfRestarts(format!(
                        "restart budget spent: {} needed a restart after {} within {} s (supervisor.max_restarts, supervisor.restart_window_ms)",
                        k.id.name(),
                        k.restarts.in_window(now),
                        self.window.as_secs_f64()
                    ));
                }
                let delay = k.restarts.delay(now, self.backoff);
                k.restart_at = Some(now + delay);
                tracing::info!(process = k.id.name(), delay_ms = delay.as_millis() as u64, "restart scheduled");
                health = Health::Changed;
            }
        }
        if died {
            // Drop the dead node's ports from every service, so publishers stop counting its
            // subscribers (and never wait on its full buffers).
            let n = ipc.cleanup_dead_nodes();
            tracing::info!(cleaned = n, "cleaned up dead iceoryx2 nodes");
        }
        for k in &mut self.kids {
            if k.child.is_none()
                && let Some(at) = k.restart_at
                && now >= at
            {
                k.restarts.record(now);
                if let Err(e) = Self::spawn(&self.run_dir, k) {
                    tracing::error!(process = k.id.name(), "restart failed: {e:#}");
                    k.restart_at = None;
                }
                health = Health::Changed;
            }
        }
        health
    }

    pub fn write_info(&self, info: &mut RunInfo, run_dir: &Path) {
        info.processes = self
            .kids
            .iter()
            .map(|k| (k.id.name().to_string(), ProcessInfo { pid: k.pid, restarts: k.restarts.total() }))
            .collect();
        if let Err(e) = info.save(run_dir) {
            tracing::warn!("run.json: {e:#}");
        }
    }

    pub fn alive(&self) -> usize {
        self.kids.iter().filter(|k| k.child.is_some()).count()
    }

    pub fn reap(&mut self) {
        for k in &mut self.kids {
            if let Some(c) = k.child.as_mut()
                && let Ok(Some(status)) = c.try_wait()
            {
                tracing::info!(process = k.id.name(), pid = k.pid, %status, "exited");
                k.child = None;
            }
        }
    }

    pub fn signal_all(&self, sig: i32) {
        for k in &self.kids {
            if k.child.is_some() {
                kill_group(k.pid, sig);
            }
        }
    }

    /// Waits for every remaining child (after SIGKILL this returns at once).
    pub fn wait_all(&mut self) {
        for k in &mut self.kids {
            if let Some(mut c) = k.child.take() {
                kill_group(k.pid, libc::SIGKILL);
                let _ = c.wait();
            }
        }
    }
}

/// Signals the process group of `pid` (each child leads its own group).
pub fn kill_group(pid: u32, sig: i32) {
    if pid == 0 {
        return;
    }
    // SAFETY: plain kill(2) on a process group we created.
    unsafe {
        libc::kill(-(pid as libc::pid_t), sig);
    }
}
