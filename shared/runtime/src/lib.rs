//! The one place that opens iceoryx2 nodes and services, waits, sends heartbeats, installs
//! tracing, and reads and writes the run's journal.
//!
//! * [`deadline`]: the watchdog every iceoryx2 open and cleanup runs under (no call can spin
//!   forever on a half-created file), and the removal of such files.
//! * [`ipc`]: nodes, services with settings that never drop, in-place publishing, the
//!   [`ipc::Inbox`] (WaitSet with timeouts, validation, de-duplication).
//! * [`journal`]: the append-only journal and its reader.
//! * [`mac`]: the run's secret and the MAC every message carries.
//! * [`machine`]: [`run_machine`] (a `StateMachine` as a process, with replay) and
//!   [`main_for`], the whole `main` of a process binary.
//! * [`signals`]: SIGINT/SIGTERM as a flag, parent-death signal.
//! * [`trace`]: tracing to stderr and to `runs/<id>/trace/<process>.jsonl`.

pub mod deadline;
pub mod ipc;
pub mod journal;
pub mod mac;
pub mod machine;
pub mod signals;
pub mod trace;

pub use ipc::{Event, Flow, Inbox, Ipc, Pub, Stamp, now_ns, publishes, qos, validator};
pub use journal::{Damage, DamageKind, Journal, JournalError, JournalWriter, Record};
pub use machine::{
    HeartbeatThread, PipelineOutbox, ProcessContext, ProcessInfo, RunArgs, RunInfo, SUPERVISOR_PID_ENV, main_for,
    replay, run_machine, run_process,
};
