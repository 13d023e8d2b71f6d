//! `ceiling`: writes the reward-ceiling table as CSV.
//!
//! `cargo run -p prefhrl-ball --bin ceiling -- [--contexts N] [--out FILE]`
//!
//! Columns: context, ceiling_left, ceiling_right, correct_option (0 = left, 1 = right),
//! speed_left/right (m/s), release_{left,right}_{x,z} (m), velocity_{left,right}_{x,z} (m/s).
//! Without `--out` the CSV goes to stdout; a summary (timing, switch points) goes to stderr.

use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::process::ExitCode;
use std::time::Instant;

use prefhrl_ball::{BallOption, BallParams, CeilingTable};

const USAGE: &str = "usage: ceiling [--contexts N] [--out FILE]   (N >= 2, default 200)";

fn main() -> ExitCode {
    let mut n = 200usize;
    let mut out: Option<String> = None;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--contexts" | "-n" => match args.next().and_then(|v| v.parse().ok()) {
                Some(v) => n = v,
                None => {
                    eprintln!("--contexts needs an integer\n{USAGE}");
                    return ExitCode::from(2);
                }
            },
            "--out" | "-o" => match args.next() {
                Some(v) => out = Some(v),
                None => {
                    eprintln!("--out needs a file name\n{USAGE}");
                    return ExitCode::from(2);
                }
            },
            "--help" | "-h" => {
                println!("{USAGE}");
                return ExitCode::SUCCESS;
            }
            other => {
                eprintln!("unknown argument {other:?}\n{USAGE}");
                return ExitCode::from(2);
            }
        }
    }
    let params = BallParams::default();
    let t0 = Instant::now();
    let table = match CeilingTable::compute(&params, n) {
        Ok(t) => t,
        Err(e) => {
            eprintln!("ceiling: {e}");
            return ExitCode::FAILURE;
        }
    };
    let elapsed = t0.elapsed();
    let written = match &out {
        Some(path) => File::create(path).and_then(|f| {
            let mut w = BufWriter::new(f);
            table.write_csv(&mut w)?;
            w.flush()
        }),
        None => {
            let stdout = io::stdout();
            let mut lock = stdout.lock();
            table.write_csv(&mut lock).and_then(|_| lock.flush())
        }
    };
    if let Err(e) = written {
        eprintln!("ceiling: writing CSV: {e}");
        return ExitCode::FAILURE;
    }
    let all = || {
        BallOption::ALL
            .into_iter()
            .flat_map(|o| table.solutions(o).iter())
    };
    let blocked = all().filter(|s| s.min_speed_arc_blocked).count();
    let worst = all()
        .map(|s| (s.omega_reward - s.ceiling).abs())
        .fold(0.0, f64::max);
    eprintln!(
        "ceiling: {n} contexts in {:.3} s; correct option switches at {:?}; \
         {blocked} of {} minimum-speed arcs blocked by hills; max |R(ω*) − ceiling| = {worst:.2e}",
        elapsed.as_secs_f64(),
        table.switch_points(),
        2 * n
    );
    ExitCode::SUCCESS
}
