//! The `orm` process: [`prefhrl_orm::OrmMachine`] wired to iceoryx2 by the runtime.
//! Usage: `orm --run runs/<run-id>` (the supervisor starts it).

fn main() -> std::process::ExitCode {
    prefhrl_runtime::main_for(prefhrl_protocol::ProcessId::Orm, prefhrl_orm::OrmMachine::new)
}
