//! The `perception` process: [`prefhrl_perception::PerceptionMachine`] wired to iceoryx2 by the runtime.
//! Usage: `perception --run runs/<run-id>` (the supervisor starts it).

fn main() -> std::process::ExitCode {
    prefhrl_runtime::main_for(prefhrl_protocol::ProcessId::Perception, prefhrl_perception::PerceptionMachine::new)
}
