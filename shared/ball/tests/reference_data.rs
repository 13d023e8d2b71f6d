//! Reproduces every row of `tests/data/ball_throws.csv`: 200 noise-free throws computed by an
//! independent implementation of the ball-throwing rules of docs/TASKS.md (not this crate's
//! code), shipped with the crate so that the test reads nothing outside the repository.

use std::path::PathBuf;

use prefhrl_ball::{BallOption, BallParams, Landing, throw};

fn csv_path() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests").join("data").join("ball_throws.csv")
}

struct Row {
    option: usize,
    context: f64,
    omega: [f64; 6],
    release: [f64; 2],
    release_v: [f64; 2],
    hit: [f64; 2],
    outcome: [f64; 2],
    reward: f64,
}

fn load() -> Vec<Row> {
    let path = csv_path();
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| {
        panic!(
            "cannot read reference data {}: {e}",
            path.display()
        )
    });
    let mut lines = text.lines();
    let header: Vec<&str> = lines
        .next()
        .expect("empty CSV")
        .split(',')
        .map(str::trim)
        .collect();
    let col = |name: &str| {
        header
            .iter()
            .position(|h| *h == name)
            .unwrap_or_else(|| panic!("no column {name}"))
    };
    let names = [
        "option",
        "context",
        "q1",
        "q2",
        "q3",
        "qd1",
        "qd2",
        "qd3",
        "release_x",
        "release_z",
        "release_vx",
        "release_vz",
        "hit_x",
        "hit_z",
        "outcome_dp",
        "outcome_v0",
        "true_reward",
    ];
    let idx: Vec<usize> = names.iter().map(|n| col(n)).collect();
    lines
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            let f: Vec<f64> = l
                .split(',')
                .map(|x| x.trim().parse::<f64>().expect("bad number"))
                .collect();
            let v = |k: usize| f[idx[k]];
            Row {
                option: v(0) as usize,
                context: v(1),
                omega: [v(2), v(3), v(4), v(5), v(6), v(7)],
                release: [v(8), v(9)],
                release_v: [v(10), v(11)],
                hit: [v(12), v(13)],
                outcome: [v(14), v(15)],
                reward: v(16),
            }
        })
        .collect()
}

#[test]
fn reproduces_every_reference_throw() {
    let params = BallParams::default();
    let rows = load();
    assert_eq!(rows.len(), 200, "expected 200 reference throws");
    let (mut max_rel, mut max_hit, mut max_out, mut max_rew) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    let mut failures = Vec::new();
    for (i, r) in rows.iter().enumerate() {
        let option = BallOption::from_index(r.option).expect("option 0 or 1");
        let t = throw(&params, option, &r.omega, r.context).expect("finite row");
        let e_rel = (t.release[0] - r.release[0])
            .abs()
            .max((t.release[1] - r.release[1]).abs())
            .max((t.release_velocity[0] - r.release_v[0]).abs())
            .max((t.release_velocity[1] - r.release_v[1]).abs());
        let e_hit = (t.hit[0] - r.hit[0]).hypot(t.hit[1] - r.hit[1]);
        let e_out = (t.outcome[0] - r.outcome[0])
            .abs()
            .max((t.outcome[1] - r.outcome[1]).abs());
        let e_rew = (t.true_reward - r.reward).abs();
        max_rel = max_rel.max(e_rel);
        max_hit = max_hit.max(e_hit);
        max_out = max_out.max(e_out);
        max_rew = max_rew.max(e_rew);
        if e_rel > 1e-6 || e_hit > 1e-4 || e_out > 1e-4 || e_rew > 1e-4 {
            failures.push(format!(
                "row {i}: option {} s {} ours hit {:?} ({:?}) ref hit {:?}; errors rel {e_rel:.2e} hit {e_hit:.2e} out {e_out:.2e} reward {e_rew:.2e}",
                r.option, r.context, t.hit, t.landing, r.hit
            ));
        }
        assert_eq!(
            t.landing,
            Landing::Ground,
            "row {i}: reference rows all land on the ground"
        );
    }
    println!(
        "reference data: {} rows; max |Δ release state| {max_rel:.3e}, max |Δ hit| {max_hit:.3e} m, \
         max |Δ outcome| {max_out:.3e}, max |Δ reward| {max_rew:.3e}",
        rows.len()
    );
    assert!(
        failures.is_empty(),
        "{} rows disagree:\n{}",
        failures.len(),
        failures.join("\n")
    );
}
