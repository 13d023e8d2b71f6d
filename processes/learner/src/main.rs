//! The `learner` process: [`prefhrl_learner::LearnerMachine`] wired to iceoryx2 by the runtime.
//! Usage: `learner --run runs/<run-id>` (the supervisor starts it).

fn main() -> std::process::ExitCode {
    prefhrl_runtime::main_for(prefhrl_protocol::ProcessId::Learner, prefhrl_learner::LearnerMachine::new)
}
