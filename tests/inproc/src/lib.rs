//! The pipeline's state machines wired together in one process, without IPC: the reference the
//! multi-process run is tested against. This crate is the top of the crate graph, the one crate
//! that depends on every process crate (docs/ARCHITECTURE.md, "Crate map"); the run directory's
//! files come from [`prefhrl_record::Recorder`], as in the supervisor.
//!
//! [`InProcess`] drives the same state machines the processes run, delivering every message to
//! every machine that subscribes to its topic through a FIFO queue. Since every machine is
//! deterministic and insensitive to the arrival order of its inputs across topics, a run here
//! gives the same episodes as the multi-process pipeline with the same seed (tests/ checks this).

use std::any::Any;
use std::collections::{HashMap, VecDeque};

use prefhrl_config::Config;
use prefhrl_gating::GatingMachine;
use prefhrl_learner::LearnerMachine;
use prefhrl_oracle::OracleMachine;
use prefhrl_orm::OrmMachine;
use prefhrl_perception::PerceptionMachine;
use prefhrl_physics::PhysicsMachine;
use prefhrl_protocol::*;

pub use prefhrl_record::{Recorder, Summary};

/// A message owned on the heap (the in-process counterpart of a loaned shared-memory sample).
pub struct OwnedMessage {
    topic: Topic,
    payload: Box<dyn Any + Send>,
}

impl OwnedMessage {
    pub fn new<T: Message>(msg: Box<T>) -> Self {
        OwnedMessage { topic: T::TOPIC, payload: msg }
    }

    pub fn topic(&self) -> Topic {
        self.topic
    }

    /// Borrows the message as a state-machine input.
    pub fn as_input(&self) -> Input<'_> {
        macro_rules! view {
            ($($t:ident),*) => {
                match self.topic {
                    $(Topic::$t => match self.payload.downcast_ref::<$t>() {
                        Some(m) => Input::$t(m),
                        None => unreachable!("OwnedMessage::new pairs the topic with its type"),
                    },)*
                }
            };
        }
        for_each_topic!(view)
    }
}

/// The in-process [`Outbox`]: fills the header as the runtime does (send time 0: no clock) and
/// queues the message.
pub struct QueueOutbox<'q> {
    pub run_id: u64,
    pub sender: ProcessId,
    pub sequences: &'q mut HashMap<ProcessId, Sequencer>,
    pub queue: &'q mut VecDeque<OwnedMessage>,
}

impl Outbox for QueueOutbox<'_> {
    fn publish<T: Message>(&mut self, episode: u64, fill: impl FnOnce(&mut T)) {
        let mut msg = T::boxed_zeroed();
        let sequence = self.sequences.entry(self.sender).or_default().next(T::TOPIC);
        fill(&mut msg);
        *msg.header_mut() = Stamp { sender: self.sender, episode, sequence }.header(self.run_id, T::TOPIC, 0);
        self.queue.push_back(OwnedMessage::new(msg));
    }
}

/// Every state machine of the pipeline in one process.
pub struct InProcess {
    run_id: u64,
    total: u64,
    physics: PhysicsMachine,
    perception: PerceptionMachine,
    gating: GatingMachine,
    orm: OrmMachine,
    learner: LearnerMachine,
    oracle: OracleMachine,
    sequences: HashMap<ProcessId, Sequencer>,
    queue: VecDeque<OwnedMessage>,
}

impl InProcess {
    pub fn new(config: &Config, run_id: u64) -> anyhow::Result<Self> {
        Ok(InProcess {
            run_id,
            total: config.total_episodes(),
            physics: PhysicsMachine::new(config, run_id)?,
            perception: PerceptionMachine::new(config, run_id)?,
            gating: GatingMachine::new(config, run_id)?,
            orm: OrmMachine::new(config, run_id)?,
            learner: LearnerMachine::new(config, run_id)?,
            oracle: OracleMachine::new(config, run_id)?,
            sequences: HashMap::new(),
            queue: VecDeque::new(),
        })
    }

    /// Runs the whole budget; `observe` sees every message in delivery order (the recorder's
    /// view). Returns the number of messages delivered.
    pub fn run(&mut self, mut observe: impl FnMut(Input<'_>)) -> anyhow::Result<u64> {
        let total = self.total;
        let start = {
            let mut out = QueueOutbox { run_id: self.run_id, sender: ProcessId::Supervisor, sequences: &mut self.sequences, queue: &mut self.queue };
            out.publish::<RunControl>(0, |c| {
                c.command = Command::Start as u32;
                c.value = total;
            });
            self.queue.len()
        };
        debug_assert_eq!(start, 1);
        let mut delivered = 0;
        while let Some(msg) = self.queue.pop_front() {
            let input = msg.as_input();
            observe(input);
            delivered += 1;
            let topic = msg.topic();
            macro_rules! deliver {
                ($($m:ident),*) => {$(
                    if self.$m.subscriptions().contains(&topic) {
                        let sender = self.$m.process();
                        let mut out = QueueOutbox { run_id: self.run_id, sender, sequences: &mut self.sequences, queue: &mut self.queue };
                        self.$m.handle(input, &mut out);
                    }
                )*};
            }
            deliver!(physics, perception, gating, orm, learner, oracle);
        }
        anyhow::ensure!(
            self.learner.finished() && self.gating.finished(),
            "in-process run stalled: learner incorporated {} and gating integrated {} of {} episodes",
            self.learner.last_episode(),
            self.gating.last_episode(),
            total
        );
        Ok(delivered)
    }
}

/// Runs a whole configuration in one process and writes the run directory's files into
/// `run_dir` (episodes.csv, queries.csv, summary.json).
pub fn run_in_process(config: &Config, run_id: u64, run_dir: &std::path::Path) -> anyhow::Result<Summary> {
    let mut recorder = Recorder::new(run_dir, config)?;
    let mut pipeline = InProcess::new(config, run_id)?;
    pipeline.run(|m| recorder.record(m))?;
    recorder.finish()
}
