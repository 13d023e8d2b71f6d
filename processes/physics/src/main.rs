//! The `physics` process: [`prefhrl_physics::PhysicsMachine`] wired to iceoryx2 by the runtime.
//! Usage: `physics --run runs/<run-id>` (the supervisor starts it).

fn main() -> std::process::ExitCode {
    prefhrl_runtime::main_for(prefhrl_protocol::ProcessId::Physics, prefhrl_physics::PhysicsMachine::new)
}
