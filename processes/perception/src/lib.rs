//! The perception process's state machine: S(s̃), the local contexts of an episode.
//!
//! One machine per task: [`ball::BallPerception`] (ball throwing: s = s̃, d_ICP = 0) and
//! [`grasp::GraspPerception`] (grasping: ICP matching of random partial clouds against the
//! contact-part database); [`PerceptionMachine`] is the one the run's `run.task` names.

pub mod ball;
pub mod grasp;

pub use ball::BallPerception;
pub use grasp::{GraspPerception, PerceptionSettings};

use prefhrl_config::{Config, Task};
use prefhrl_protocol::*;

/// The perception state machine of a run: the task's machine.
pub enum PerceptionMachine {
    Ball(BallPerception),
    Grasp(Box<GraspPerception>),
}

impl PerceptionMachine {
    pub fn new(config: &Config, run_id: u64) -> anyhow::Result<Self> {
        Ok(match config.run.task {
            Task::BallThrow => PerceptionMachine::Ball(BallPerception::new(config, run_id)?),
            Task::Grasp => PerceptionMachine::Grasp(Box::new(GraspPerception::new(config, run_id)?)),
        })
    }
}

impl StateMachine for PerceptionMachine {
    fn process(&self) -> ProcessId {
        ProcessId::Perception
    }

    fn subscriptions(&self) -> &'static [Topic] {
        match self {
            PerceptionMachine::Ball(m) => m.subscriptions(),
            PerceptionMachine::Grasp(m) => m.subscriptions(),
        }
    }

    fn handle<O: Outbox>(&mut self, input: Input<'_>, out: &mut O) {
        match self {
            PerceptionMachine::Ball(m) => m.handle(input, out),
            PerceptionMachine::Grasp(m) => m.handle(input, out),
        }
    }

    fn last_episode(&self) -> u64 {
        match self {
            PerceptionMachine::Ball(m) => m.last_episode(),
            PerceptionMachine::Grasp(m) => m.last_episode(),
        }
    }
}
