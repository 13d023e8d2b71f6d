//! What an oracle attaching to a running run reads from its journal before it starts: the
//! answers earlier oracle sessions gave (so it asks only what is unanswered and numbers its own
//! answers after them, see [`crate::human`]) and whether another oracle is attached right now
//! (two oracles would share the sender id and their answers' sequence numbers).

use std::path::Path;

use prefhrl_protocol::{Input, Preference, ProcessId, Topic};
use prefhrl_runtime::Journal;

/// The journal's view of the run's oracle.
#[derive(Debug, Default)]
pub struct OracleHistory {
    /// The Preference messages the oracle process id sent, by sequence number.
    pub answers: Vec<Preference>,
    /// The pid in the last oracle heartbeat, if any.
    pub last_pid: Option<u32>,
    /// Sequence numbers missing among the answers (a record lost with a crash).
    pub gaps: u64,
}

/// Reads the oracle's history from `journal` (a missing journal is an empty history).
pub fn oracle_history(journal: &Path) -> anyhow::Result<OracleHistory> {
    let mut h = OracleHistory::default();
    if !journal.exists() {
        return Ok(h);
    }
    let j = Journal::open(journal)?;
    let me = ProcessId::Oracle as u32;
    for r in j.records() {
        if r.sender != me {
            continue;
        }
        match (r.topic, r.input()) {
            (Topic::Preference, Some(Input::Preference(p))) => h.answers.push(*p),
            (Topic::Heartbeat, Some(Input::Heartbeat(b))) => h.last_pid = Some(b.pid),
            _ => {}
        }
    }
    h.answers.sort_by_key(|p| p.header.sequence);
    h.answers.dedup_by_key(|p| p.header.sequence);
    h.gaps = h.answers.last().map_or(0, |p| p.header.sequence + 1 - h.answers.len() as u64);
    Ok(h)
}

/// Whether process `pid` exists.
pub fn pid_alive(pid: u32) -> bool {
    pid != 0 && Path::new(&format!("/proc/{pid}")).exists()
}
