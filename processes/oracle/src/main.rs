//! The `oracle` process: answers preference queries.
//!
//! * `oracle synthetic --run DIR [--token T]`: true reward + N(0, σ²) noise ([`prefhrl_oracle::OracleMachine`]);
//!   the supervisor starts it when `oracle.mode = "synthetic"`, or a user attaches it to a run
//!   with `oracle.mode = "attach"`.
//! * `oracle human --run DIR --token T`: a person answers in this terminal: both rollouts of each query
//!   drawn as text, the outcome numbers and which way each is better; a, b, s (skip), q (quit).
//! * `oracle web --run DIR --token T [--port P]`: the same on a local web page (127.0.0.1 only, a URL
//!   with the run's token printed on start; keys A / B / S or the buttons).
//!
//! A person's oracle attaches to a run whose config says `oracle.mode = "attach"`, presenting
//! the run's token (`--token T` or PREFHRL_ORACLE_TOKEN; `supervisor start` prints it): without
//! it, or with a wrong one, it is refused with a message (exit 2), and the run counts the
//! attempt. It asks only
//! the queries the journal holds no answer for, and several sessions may follow each other
//! (one at a time). It ends with a plain line saying why it stopped.

use clap::{Parser, Subcommand};
use prefhrl_config::{Config, OracleMode};
use prefhrl_oracle::attach::{oracle_history, pid_alive};
use prefhrl_oracle::human::{HumanOracle, SessionTally};
use prefhrl_oracle::present::Drawer;
use prefhrl_protocol::ProcessId;
use prefhrl_runtime::{RunArgs, RunInfo};
use std::path::Path;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

/// println! that does not panic when stdout is gone (a closed pipe): the oracle goes on.
macro_rules! say {
    ($($t:tt)*) => {{
        use std::io::Write as _;
        let mut out = std::io::stdout().lock();
        let _ = writeln!(out, $($t)*);
        let _ = out.flush();
    }};
}

#[derive(Debug, Parser)]
#[command(name = "oracle", about = "Answers the preference queries of a prefhrl run")]
struct Cli {
    #[command(subcommand)]
    mode: Mode,
}

#[derive(Debug, Subcommand)]
enum Mode {
    /// Answer with the true reward plus Gaussian noise (the paper's simulated human).
    Synthetic(RunArgs),
    /// Ask a person in this terminal.
    Human(RunArgs),
    /// Ask a person on a local web page (printed URL, 127.0.0.1 only).
    Web {
        #[command(flatten)]
        run: RunArgs,
        /// TCP port on 127.0.0.1 (0: a free one).
        #[arg(long, default_value_t = 0)]
        port: u16,
    },
}

/// Checks that a person may attach to the run in `args.run_dir` (attach mode, the run's token,
/// no other oracle attached) and reads what the earlier sessions answered. Returns the token
/// too (the web page's). Err: a message for the person (exit 2).
fn prepare(args: &RunArgs) -> Result<(Config, HumanOracle, String), String> {
    let dir = args.run_dir.as_path();
    let config = Config::load(&dir.join("config.toml")).map_err(|e| format!("oracle: {e}"))?;
    if config.oracle.mode != OracleMode::Attach {
        return Err(format!(
            "oracle: the run in {} has oracle.mode = \"synthetic\": its own oracle answers; a person can answer runs started with oracle.mode = \"attach\"",
            dir.display()
        ));
    }
    let presented = args.presented_token();
    let secret = prefhrl_runtime::mac::RunSecret::load(dir).ok();
    let token = match prefhrl_runtime::machine::check_attach_token(dir, presented.as_deref(), secret) {
        Ok(k) => k.to_hex(),
        Err(m) => {
            let key = presented.and_then(|t| prefhrl_runtime::mac::RunSecret::from_hex(&t, "").ok());
            prefhrl_runtime::machine::announce_refused_oracle(dir, key);
            return Err(m);
        }
    };
    let history = oracle_history(&dir.join("journal.bin")).map_err(|e| format!("oracle: reading {}: {e:#}", dir.join("journal.bin").display()))?;
    if let Some(pid) = history.last_pid.filter(|&p| p != std::process::id() && pid_alive(p)) {
        return Err(format!("oracle: another oracle (pid {pid}) is attached to this run; quit it first (one oracle at a time)"));
    }
    if history.gaps > 0 {
        eprintln!("oracle: the journal lacks {} of the earlier answers' records; they are re-sent and refused by the outcome model", history.gaps);
    }
    let human = HumanOracle::resuming(&config, history.answers).map_err(|e| format!("oracle: {e:#}"))?;
    Ok((config, human, token))
}

/// The plain last line: why the oracle stopped, what this session did, what comes next.
fn final_line(dir: &Path, tally: &SessionTally, command: &str) {
    let (n, skipped) = (tally.answered.load(Ordering::Relaxed), tally.skipped.load(Ordering::Relaxed));
    let answers = format!("{n} answer{} in this session ({skipped} skipped)", if n == 1 { "" } else { "s" });
    if tally.quit.load(Ordering::Relaxed) {
        say!("Detached after {answers}; unanswered queries stay queued: attach again with `oracle {command} --run {} --token TOKEN`.", dir.display());
        return;
    }
    // The supervisor writes the run's final state once its processes have exited.
    let end = Instant::now() + Duration::from_secs(5);
    let mut info = RunInfo::load(dir).ok();
    while info.as_ref().is_some_and(|i| i.state == "running" && pid_alive(i.supervisor_pid)) && Instant::now() < end {
        std::thread::sleep(Duration::from_millis(100));
        info = RunInfo::load(dir).ok();
    }
    match info {
        Some(i) if i.state == "running" && pid_alive(i.supervisor_pid) => {
            say!("Oracle stopped after {answers}; the run goes on: attach again with `oracle {command} --run {} --token TOKEN`.", dir.display())
        }
        Some(i) => say!("The run is over ({}): {answers}. Its answers are in {}.", i.state, dir.join("queries.csv").display()),
        None => say!("Oracle stopped after {answers}."),
    }
}

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            let _ = e.print();
            return if e.use_stderr() { ExitCode::from(2) } else { ExitCode::SUCCESS };
        }
    };
    match cli.mode {
        Mode::Synthetic(args) => prefhrl_runtime::run_process(ProcessId::Oracle, &args, prefhrl_oracle::OracleMachine::new),
        Mode::Human(args) => {
            let (config, human, _token) = match prepare(&args) {
                Ok(x) => x,
                Err(m) => {
                    eprintln!("{m}");
                    return ExitCode::from(2);
                }
            };
            let tally = human.tally();
            let drawer = Drawer::new(&config);
            let columns = std::env::var("COLUMNS").ok().and_then(|c| c.parse().ok()).unwrap_or(100usize);
            let code = prefhrl_runtime::run_process(ProcessId::Oracle, &args, move |_, _| {
                let (tx, rx) = std::sync::mpsc::channel();
                // The terminal reader: one line per answer; the channel closes at end of input.
                std::thread::spawn(move || {
                    let stdin = std::io::stdin();
                    let mut line = String::new();
                    while matches!(stdin.read_line(&mut line), Ok(n) if n > 0) {
                        if tx.send(std::mem::take(&mut line)).is_err() {
                            break;
                        }
                    }
                });
                Ok(prefhrl_oracle::terminal::TerminalOracle::new(human, drawer, rx, std::io::stdout(), columns))
            });
            final_line(&args.run_dir, &tally, "human");
            code
        }
        Mode::Web { run, port } => {
            let (config, human, token) = match prepare(&run) {
                Ok(x) => x,
                Err(m) => {
                    eprintln!("{m}");
                    return ExitCode::from(2);
                }
            };
            let listener = match prefhrl_oracle::web::bind_loopback(port) {
                Ok(l) => l,
                Err(e) => {
                    eprintln!("oracle: cannot listen on 127.0.0.1:{port}: {e}");
                    return ExitCode::from(2);
                }
            };
            let addr = match listener.local_addr() {
                Ok(a) => a,
                Err(e) => {
                    eprintln!("oracle: {e}");
                    return ExitCode::from(1);
                }
            };
            let tally = human.tally();
            let drawer = Drawer::new(&config);
            let shared = Arc::new(prefhrl_oracle::web::Shared::default());
            let (tx, rx) = std::sync::mpsc::channel();
            // The page has a state before the URL is printed.
            let machine = prefhrl_oracle::web::WebOracle::new(human, drawer, rx, shared.clone());
            let router = prefhrl_oracle::web::router(token.clone(), shared, tx);
            if let Err(e) = prefhrl_oracle::web::serve(listener, router) {
                eprintln!("oracle: cannot start the web server: {e:#}");
                return ExitCode::from(1);
            }
            say!("Answer the queries of this run at: http://{addr}/?token={token}");
            say!("(listening on 127.0.0.1 only; the run's token keeps other local users out; Ctrl-C detaches)");
            let code = prefhrl_runtime::run_process(ProcessId::Oracle, &run, move |_, _| Ok(machine));
            final_line(&run.run_dir, &tally, "web");
            code
        }
    }
}
