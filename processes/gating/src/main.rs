//! The `gating` process: [`prefhrl_gating::GatingMachine`] wired to iceoryx2 by the runtime.
//! Usage: `gating --run runs/<run-id>` (the supervisor starts it).

fn main() -> std::process::ExitCode {
    prefhrl_runtime::main_for(prefhrl_protocol::ProcessId::Gating, prefhrl_gating::GatingMachine::new)
}
