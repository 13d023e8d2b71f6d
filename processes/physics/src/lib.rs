//! The physics process's state machine: the robot and its environment.
//!
//! It draws each episode's global context s̃ ~ µ(s̃), executes the action the upper-level policy
//! chose (with the environment's noise), and reports the outcome o = φ(τ) to the learners and the
//! true reward R(τ) only on GroundTruth (which the learners never read).
//!
//! One machine per task: [`ball::BallPhysics`] (ball throwing, Sec. IV-A) and
//! [`grasp::GraspPhysics`] (grasping, Sec. IV-B); [`PhysicsMachine`] is the one the run's
//! `run.task` names.

pub mod ball;
pub mod grasp;

pub use ball::BallPhysics;
pub use grasp::GraspPhysics;

use prefhrl_config::{Config, Task};
use prefhrl_protocol::*;

/// The physics state machine of a run: the task's machine.
pub enum PhysicsMachine {
    Ball(Box<BallPhysics>),
    Grasp(Box<GraspPhysics>),
}

impl PhysicsMachine {
    pub fn new(config: &Config, run_id: u64) -> anyhow::Result<Self> {
        Ok(match config.run.task {
            Task::BallThrow => PhysicsMachine::Ball(Box::new(BallPhysics::new(config, run_id)?)),
            Task::Grasp => PhysicsMachine::Grasp(Box::new(GraspPhysics::new(config, run_id)?)),
        })
    }
}

impl StateMachine for PhysicsMachine {
    fn process(&self) -> ProcessId {
        ProcessId::Physics
    }

    fn subscriptions(&self) -> &'static [Topic] {
        match self {
            PhysicsMachine::Ball(m) => m.subscriptions(),
            PhysicsMachine::Grasp(m) => m.subscriptions(),
        }
    }

    fn handle<O: Outbox>(&mut self, input: Input<'_>, out: &mut O) {
        match self {
            PhysicsMachine::Ball(m) => m.handle(input, out),
            PhysicsMachine::Grasp(m) => m.handle(input, out),
        }
    }

    fn last_episode(&self) -> u64 {
        match self {
            PhysicsMachine::Ball(m) => m.last_episode(),
            PhysicsMachine::Grasp(m) => m.last_episode(),
        }
    }

    fn finished(&self) -> bool {
        match self {
            PhysicsMachine::Ball(m) => m.finished(),
            PhysicsMachine::Grasp(m) => m.finished(),
        }
    }
}
