//! GP update per rollout as the data grows: what the gating does with its context-parameter GP
//! each rollout (`push` of the new sample, then `set_targets` with every re-estimated R̄), at
//! N ≈ 100 and N ≈ 1000 data points (D = 22, the sizes of docs/TARGETS.md). Both should be O(N²),
//! so N = 1000 should cost about 100× N = 100 (a refactor from scratch would be 1000×).
//!
//! `cargo run --release -p prefhrl-supervisor --example gp_update [-- REPEATS]`

use prefhrl_gp::{GpConfig, GpRegression, Hyper};
use std::time::Instant;

const D: usize = 22;
/// Timed pushes per repeat (from N − STEPS to N).
const STEPS: usize = 20;

struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> f64 {
        self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}

fn target(r: &[f64]) -> f64 {
    (3.0 * r[0]).sin() + r[1] * r[2] - 0.5 * (r[3] - 0.5).powi(2)
}

/// Median µs of one `push` + `set_targets` at N − STEPS .. N.
fn per_update_us(n: usize, repeats: usize) -> f64 {
    let mut times = Vec::new();
    for rep in 0..repeats {
        let mut rng = Lcg(n as u64 * 7919 + rep as u64);
        let n0 = n - STEPS;
        let x: Vec<f64> = (0..n * D).map(|_| rng.next()).collect();
        let mut y: Vec<f64> = x.chunks(D).map(target).collect();
        let hyper = Hyper::isotropic(D, 1.0, 0.1, 1.0).expect("hyper");
        let mut gp = GpRegression::from_data(D, hyper, GpConfig::default(), &x[..n0 * D], &y[..n0]).expect("gp");
        for i in n0..n {
            // The outcome model re-estimated every target a little.
            for v in y.iter_mut().take(i + 1) {
                *v += 1e-3 * (rng.next() - 0.5);
            }
            let t = Instant::now();
            gp.push(&x[i * D..(i + 1) * D], y[i]).expect("push");
            gp.set_targets(&y[..i + 1]).expect("set_targets");
            times.push(t.elapsed().as_secs_f64() * 1e6);
            std::hint::black_box(&gp);
        }
    }
    times.sort_by(|a, b| a.total_cmp(b));
    times[times.len() / 2]
}

fn main() {
    let repeats: usize = std::env::args().nth(1).and_then(|s| s.parse().ok()).unwrap_or(10);
    let small = per_update_us(100, repeats * 10);
    let large = per_update_us(1000, repeats);
    println!("GP update per rollout (push + set_targets, D = {D}): N = 100: {small:.1} µs   N = 1000: {large:.1} µs");
    println!("ratio N=1000 / N=100: {:.1}×   (O(N²) → 100×, O(N³) → 1000×; target ≤ 100×)", large / small);
}
