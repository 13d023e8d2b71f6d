//! The terminal side of the human oracle: [`TerminalOracle`] wraps the pure [`HumanOracle`]
//! state machine with a terminal. Lines typed by the person arrive on a channel (a reader thread
//! owns stdin); prompts are written to the terminal. The runtime calls `on_tick` when idle, which
//! is where typed answers are turned into [`Preference`] messages.

use std::io::Write;
use std::sync::mpsc::{Receiver, TryRecvError};

use prefhrl_protocol::*;

use crate::human::{parse_answer, render_query, Answer, HumanOracle};

pub struct TerminalOracle<W: Write> {
    inner: HumanOracle,
    lines: Receiver<String>,
    term: W,
    /// The query id whose prompt is on the screen.
    prompted: Option<u64>,
    waiting_note: bool,
    quit: bool,
    answered: u64,
}

impl<W: Write> TerminalOracle<W> {
    pub fn new(inner: HumanOracle, lines: Receiver<String>, term: W) -> Self {
        TerminalOracle { inner, lines, term, prompted: None, waiting_note: false, quit: false, answered: 0 }
    }

    /// Queries answered in this session.
    pub fn answered(&self) -> u64 {
        self.answered
    }

    fn prompt(&mut self) {
        let current = self.inner.current().map(|q| (q.query_id, render_query(self.inner.task(), q, self.inner.waiting())));
        match current {
            Some((id, text)) if self.prompted != Some(id) => {
                let _ = self.term.write_all(text.as_bytes());
                let _ = self.term.flush();
                self.prompted = Some(id);
                self.waiting_note = false;
            }
            None if !self.waiting_note => {
                let _ = writeln!(self.term, "\nNo query waiting; rollouts go on. (q to quit)");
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
        loop {
            match self.lines.try_recv() {
                Ok(line) => match parse_answer(&line) {
                    Some(Answer::Quit) => {
                        let _ = writeln!(self.term, "Detaching; unanswered queries stay queued in the run.");
                        self.quit = true;
                        return;
                    }
                    Some(a) => {
                        if self.inner.answer(a, out) {
                            self.answered += 1;
                            self.prompted = None;
                        }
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
        self.answered
    }
}
