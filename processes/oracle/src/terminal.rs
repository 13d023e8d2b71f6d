//! The terminal face of the human oracle: [`TerminalOracle`] wraps the pure [`HumanOracle`]
//! with a terminal. Lines typed by the person arrive on a channel (a reader thread owns stdin);
//! each query is written to the terminal as [`crate::present::query_text`] (both rollouts as
//! text drawings, the outcome numbers and which way each is better). The runtime calls
//! `on_tick` when idle, which is where typed answers become [`Preference`] messages. Logs stay
//! out of the prompt: the runtime prints only WARN and above in a person's terminal, and the
//! full log goes to `RUN_DIR/trace/oracle.jsonl`.

use std::io::Write;
use std::sync::mpsc::{Receiver, TryRecvError};

use prefhrl_protocol::*;

use crate::human::{Answer, HumanOracle, parse_answer};
use crate::present::{Drawer, answer_message, query_text};

pub struct TerminalOracle<W: Write> {
    inner: HumanOracle,
    drawer: Drawer,
    lines: Receiver<String>,
    term: W,
    columns: usize,
    /// The query id whose prompt is on the screen.
    prompted: Option<u64>,
    waiting_note: bool,
    quit: bool,
}

impl<W: Write> TerminalOracle<W> {
    pub fn new(inner: HumanOracle, drawer: Drawer, lines: Receiver<String>, term: W, columns: usize) -> Self {
        TerminalOracle { inner, drawer, lines, term, columns, prompted: None, waiting_note: false, quit: false }
    }

    /// Answers given in this session, and skips among them.
    pub fn session_counts(&self) -> (u64, u64) {
        self.inner.session_counts()
    }

    fn prompt(&mut self) {
        let current = self.inner.current().map(|q| q.query_id);
        if let Some(shown) = self.prompted
            && current != Some(shown)
            && self.inner.recorded(shown).is_some_and(|r| !r.here)
        {
            let _ = writeln!(self.term, "\nQuery {shown} was answered elsewhere (another oracle); moving on.");
        }
        match current {
            Some(id) if self.prompted != Some(id) => {
                let q = *self.inner.current().expect("current query");
                let text = query_text(&self.inner, &self.drawer, &q, self.columns);
                let _ = self.term.write_all(text.as_bytes());
                let _ = self.term.flush();
                self.prompted = Some(id);
                self.waiting_note = false;
            }
            None if !self.waiting_note => {
                let (done, total) = self.inner.progress();
                let _ = writeln!(self.term, "\nNo query waiting; rollouts go on (episode {done} of {total}). (q to quit)");
                let _ = self.term.flush();
                self.waiting_note = true;
                self.prompted = None;
            }
            _ => {}
        }
    }
}

impl<W: Write> StateMachine for TerminalOracle<W> {
    fn process(&self) -> ProcessId {
        ProcessId::Oracle
    }

    fn subscriptions(&self) -> &'static [Topic] {
        self.inner.subscriptions()
    }

    fn handle<O: Outbox>(&mut self, input: Input<'_>, out: &mut O) {
        self.inner.handle(input, out);
        if !self.quit {
            self.prompt();
        }
    }

    fn on_tick<O: Outbox>(&mut self, out: &mut O) {
        self.inner.on_tick(out);
        loop {
            match self.lines.try_recv() {
                Ok(line) => match parse_answer(&line) {
                    Some(Answer::Quit) => {
                        self.inner.tally().quit.store(true, std::sync::atomic::Ordering::Relaxed);
                        self.quit = true;
                        return;
                    }
                    Some(a) => {
                        let id = self.inner.current().map(|q| q.query_id);
                        let r = self.inner.answer_current(a, out);
                        if r.is_err() || id.is_none() {
                            let (m, _) = answer_message(id.unwrap_or(0), &r);
                            let _ = writeln!(self.term, "{m}");
                        }
                        self.prompted = None;
                        self.waiting_note = false;
                        self.prompt();
                    }
                    None => {
                        let _ = write!(self.term, "Please answer a, b, s (skip) or q (quit): ");
                        let _ = self.term.flush();
                    }
                },
                Err(TryRecvError::Empty) => return,
                Err(TryRecvError::Disconnected) => {
                    self.quit = true;
                    return;
                }
            }
        }
    }

    fn wants_to_stop(&self) -> bool {
        self.quit
    }

    fn last_episode(&self) -> u64 {
        self.inner.last_episode()
    }
}
