//! Reward ceiling: the best noise-free reward per context and option, and the correct option.
//!
//! For context s and base k, the ceiling is the supremum over ω of the noise-free reward.
//! Hitting the goal exactly (Δp = 0) with the least release speed v gives
//!
//! `ceiling(s, k) = c2 − c1 · v_min²`,
//!
//! where v_min is minimised over release points p in the arm's reach (any point within
//! l1 + l2 + l3 = 3 m of the base; the arm reaches it, e.g. with the
//! [`Redundancy::Symmetric`] posture), above the landscape, and over launch directions whose
//! trajectory the hills do not block before the goal (the throw's first crossing must be
//! the goal itself, checked with the crate's own [`crate::flight::fly`]).
//!
//! **Velocity directions.** J(q) has rank 2 except when all three links are collinear
//! (e.g. full extension, |p − p_base| = 3), where only velocities perpendicular to the arm are
//! possible. The unblocked optimum lies on the reach boundary and needs a velocity along the
//! *radial* direction (the bisector of "up" and "towards the goal"), which is exactly the
//! singular one. So the supremum over the closed disk is not attained; the search therefore
//! restricts release points to `|p − p_base| ≤ 3 − reach_margin` (default margin 1e-6 m),
//! where J is regular (with large but finite q̇ ~ |ṗ| / √margin). The reward lost to the
//! margin is about `2 c1 g · margin ≈ 2e-7`.
//!
//! **Search, per release point p.** With `Δx = |x_goal − x_p|`, `Δz = z_goal − z_p`, a launch
//! angle α ∈ (atan2(Δz, Δx), π/2) needs speed `v² = g Δx² / (2 cos²α (Δx tan α − Δz))`; its
//! minimum is at the bisector angle with `v² = g (Δz + √(Δx² + Δz²))`. If that arc is blocked,
//! the angles above (higher arcs) and below (flatter arcs) are scanned outward
//! (`arc_samples` per side); v² grows monotonically away from the bisector, so the first
//! unblocked angle on each side is that side's best, refined by bisection to the blocking
//! boundary (then kept 1e-9 rad-fraction on the unblocked side). **Over release points:** a
//! polar grid of the disk (`radial_levels × angular_levels`) plus the analytic best boundary
//! point, evaluated in increasing order of the lower bound `g (Δz + √(Δx² + Δz²))` until the
//! bound exceeds the best found (exact pruning), then a pattern search in (r, φ) from the
//! best `starts` candidates down to 1e-12 steps.
//!
//! **Limits.** An unblocked window of launch angles narrower than the scan step, or an
//! isolated better basin between grid points, could be missed; the defaults are dense
//! relative to the landscape's features. Throws that miss the goal (Δp > 0) are not
//! considered: with c1 = 0.01 a speed reduction of dv gains ≈ 2 c1 v dv ≈ 0.2 dv while it
//! moves the landing point by ≈ 2 dv, so missing never pays on this landscape (the tests
//! check this by random local search around the optimum).

use std::io::{self, Write};

use serde::{Deserialize, Serialize};

use crate::error::{BallError, finite};
use crate::flight::fly;
use crate::kinematics::{Redundancy, inverse_kinematics};
use crate::params::{BallOption, BallParams};
use crate::throw::throw;

/// Resolution of the ceiling search.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CeilingSettings {
    /// Radii of the polar grid of release points.
    pub radial_levels: usize,
    /// Angles of the polar grid of release points.
    pub angular_levels: usize,
    /// Launch angles scanned per side when the minimum-speed arc is blocked.
    pub arc_samples: usize,
    /// Release points are restricted to `|p − p_base| ≤ reach − reach_margin` (m).
    pub reach_margin: f64,
    /// Number of grid candidates refined by pattern search.
    pub starts: usize,
    /// A throw "hits the goal" if its landing point is within this distance (m).
    pub hit_tolerance: f64,
}

impl Default for CeilingSettings {
    fn default() -> Self {
        Self {
            radial_levels: 6,
            angular_levels: 72,
            arc_samples: 64,
            reach_margin: 1e-6,
            starts: 3,
            hit_tolerance: 1e-7,
        }
    }
}

/// The optimal throw of one (context, option).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CeilingSolution {
    /// Context s (m).
    pub context: f64,
    /// The option (arm base).
    pub option: BallOption,
    /// The ceiling `c2 − c1 v_min²`.
    pub ceiling: f64,
    /// v_min (m/s).
    pub speed: f64,
    /// Optimal release point (m).
    pub release: [f64; 2],
    /// Optimal release velocity (m/s).
    pub release_velocity: [f64; 2],
    /// An ω achieving it (symmetric IK posture, minimum-norm q̇).
    pub omega: [f64; 6],
    /// Noise-free reward of `omega` through [`crate::throw`] (≈ `ceiling`).
    pub omega_reward: f64,
    /// Whether the minimum-speed arc from the optimal release point was blocked by the hills
    /// (so a higher or flatter arc was used).
    pub min_speed_arc_blocked: bool,
}

/// Ballistic arc from `p` through `goal` at angle parameter `u ∈ (0, 1)` (0.5 = the
/// minimum-speed bisector angle): returns `(v², velocity)`.
fn arc(g: f64, p: [f64; 2], goal: [f64; 2], u: f64) -> Option<(f64, [f64; 2])> {
    let dx = goal[0] - p[0];
    let x = dx.abs();
    let dz = goal[1] - p[1];
    if x < 1e-9 {
        return None;
    }
    let a_low = dz.atan2(x);
    let alpha = a_low + u * (std::f64::consts::FRAC_PI_2 - a_low);
    let c = alpha.cos();
    let denom = 2.0 * c * c * (x * alpha.tan() - dz);
    if !(denom > 0.0) {
        return None;
    }
    let v2 = g * x * x / denom;
    let v = v2.sqrt();
    Some((v2, [dx.signum() * v * alpha.cos(), v * alpha.sin()]))
}

/// Lower bound (exact if unblocked) `g (Δz + √(Δx² + Δz²))` on v² from `p`.
fn min_speed_sq(g: f64, p: [f64; 2], goal: [f64; 2]) -> f64 {
    let dx = goal[0] - p[0];
    let dz = goal[1] - p[1];
    g * (dz + dx.hypot(dz))
}

#[derive(Clone, Copy)]
struct PointBest {
    v2: f64,
    vel: [f64; 2],
    blocked: bool,
}

struct Search<'a> {
    params: &'a BallParams,
    settings: CeilingSettings,
    base: [f64; 2],
    goal: [f64; 2],
    r_max: f64,
}

impl Search<'_> {
    fn point(&self, r: f64, phi: f64) -> [f64; 2] {
        [self.base[0] + r * phi.cos(), self.base[1] + r * phi.sin()]
    }

    fn hits(&self, p: [f64; 2], vel: [f64; 2]) -> bool {
        let fl = fly(self.params, p, vel);
        (fl.hit[0] - self.goal[0]).hypot(fl.hit[1] - self.goal[1]) <= self.settings.hit_tolerance
    }

    /// Least-speed unblocked arc from `p` to the goal.
    fn best_from(&self, p: [f64; 2]) -> Option<PointBest> {
        let g = self.params.gravity;
        if p[1] <= self.params.landscape.height(p[0]) {
            return None;
        }
        let (v2, vel) = arc(g, p, self.goal, 0.5)?;
        if self.hits(p, vel) {
            return Some(PointBest {
                v2,
                vel,
                blocked: false,
            });
        }
        let n = self.settings.arc_samples.max(1);
        let mut best: Option<PointBest> = None;
        for side in [1.0, -1.0] {
            let mut prev_u = 0.5;
            for k in 1..=n {
                let u = 0.5 + side * 0.5 * k as f64 / (n + 1) as f64;
                let Some((v2, vel)) = arc(g, p, self.goal, u) else {
                    break;
                };
                if best.is_some_and(|b| v2 >= b.v2) {
                    break;
                }
                if self.hits(p, vel) {
                    // Bisect the blocking boundary between prev_u (blocked) and u.
                    let (mut blocked_u, mut free_u) = (prev_u, u);
                    while (free_u - blocked_u).abs() > 1e-9 {
                        let mid = 0.5 * (blocked_u + free_u);
                        match arc(g, p, self.goal, mid) {
                            Some((_, vm)) if self.hits(p, vm) => free_u = mid,
                            _ => blocked_u = mid,
                        }
                    }
                    if let Some((v2, vel)) = arc(g, p, self.goal, free_u)
                        && best.is_none_or(|b| v2 < b.v2)
                    {
                        best = Some(PointBest {
                            v2,
                            vel,
                            blocked: true,
                        });
                    }
                    break;
                }
                prev_u = u;
            }
        }
        best
    }

    fn eval(&self, r: f64, phi: f64) -> Option<PointBest> {
        self.best_from(self.point(r, phi))
    }

    /// Pattern search in (r, φ) from a start with known value.
    fn refine(&self, mut r: f64, mut phi: f64, mut best: PointBest) -> (f64, f64, PointBest) {
        let mut dr = self.r_max / self.settings.radial_levels.max(1) as f64;
        let mut dphi = std::f64::consts::TAU / self.settings.angular_levels.max(1) as f64;
        let r_min = 1e-3 * self.r_max;
        let mut evals = 0usize;
        while (dr > 1e-12 || dphi > 1e-12) && evals < 4000 {
            let mut improved = false;
            for (tr, tp) in [
                (r + dr, phi),
                (r - dr, phi),
                (r, phi + dphi),
                (r, phi - dphi),
            ] {
                let tr = tr.clamp(r_min, self.r_max);
                if tr == r && tp == phi {
                    continue;
                }
                evals += 1;
                if let Some(c) = self.eval(tr, tp)
                    && c.v2 < best.v2
                {
                    (r, phi, best) = (tr, tp, c);
                    improved = true;
                    break;
                }
            }
            if !improved {
                dr *= 0.5;
                dphi *= 0.5;
            }
        }
        (r, phi, best)
    }

    /// Analytic best boundary point for the unblocked problem: golden-section search of
    /// the lower bound over φ at r = r_max, bracketed by a coarse scan.
    fn boundary_candidate(&self) -> f64 {
        let g = self.params.gravity;
        let f = |phi: f64| min_speed_sq(g, self.point(self.r_max, phi), self.goal);
        let n = 360;
        let step = std::f64::consts::TAU / n as f64;
        let (mut kbest, mut vbest) = (0usize, f64::INFINITY);
        for k in 0..n {
            let v = f(k as f64 * step);
            if v < vbest {
                (kbest, vbest) = (k, v);
            }
        }
        let (mut a, mut b) = ((kbest as f64 - 1.0) * step, (kbest as f64 + 1.0) * step);
        let gr = 0.5 * (5f64.sqrt() - 1.0);
        for _ in 0..100 {
            let c = b - gr * (b - a);
            let d = a + gr * (b - a);
            if f(c) < f(d) {
                b = d;
            } else {
                a = c;
            }
        }
        0.5 * (a + b)
    }
}

/// Ceiling of one (context, option) with the given search settings.
pub fn solve_ceiling(
    params: &BallParams,
    option: BallOption,
    s: f64,
    settings: &CeilingSettings,
) -> Result<CeilingSolution, BallError> {
    finite("context", s)?;
    params.validate()?;
    let r_max = params.reach() - settings.reach_margin;
    if !(r_max > 0.0 && settings.reach_margin >= 0.0) {
        return Err(BallError::InvalidParameter {
            name: "reach_margin",
            reason: "must be >= 0 and below the reach".into(),
        });
    }
    let search = Search {
        params,
        settings: *settings,
        base: params.base(option),
        goal: params.goal(s),
        r_max,
    };
    let g = params.gravity;
    // Candidates (lower bound, r, φ).
    let nr = settings.radial_levels.max(1);
    let nphi = settings.angular_levels.max(1);
    let mut cands: Vec<(f64, f64, f64)> = Vec::with_capacity(nr * nphi + 1);
    let phi_b = search.boundary_candidate();
    cands.push((
        min_speed_sq(g, search.point(r_max, phi_b), search.goal),
        r_max,
        phi_b,
    ));
    for i in 1..=nr {
        let r = r_max * i as f64 / nr as f64;
        for j in 0..nphi {
            let phi = std::f64::consts::TAU * j as f64 / nphi as f64;
            cands.push((min_speed_sq(g, search.point(r, phi), search.goal), r, phi));
        }
    }
    cands.sort_by(|a, b| a.0.total_cmp(&b.0));
    // Evaluate in bound order; keep the best `starts` evaluated candidates.
    let mut evaluated: Vec<(f64, f64, PointBest)> = Vec::new();
    let starts = settings.starts.max(1);
    for &(lb, r, phi) in &cands {
        let worst_kept = if evaluated.len() >= starts {
            evaluated
                .iter()
                .map(|e| e.2.v2)
                .fold(f64::NEG_INFINITY, f64::max)
        } else {
            f64::INFINITY
        };
        if lb >= worst_kept {
            break;
        }
        if let Some(pb) = search.eval(r, phi) {
            evaluated.push((r, phi, pb));
            evaluated.sort_by(|a, b| a.2.v2.total_cmp(&b.2.v2));
            evaluated.truncate(starts);
        }
    }
    let mut best: Option<(f64, f64, PointBest)> = None;
    for (r, phi, pb) in evaluated {
        let refined = search.refine(r, phi, pb);
        if best.is_none_or(|b| refined.2.v2 < b.2.v2) {
            best = Some(refined);
        }
    }
    let Some((r, phi, pb)) = best else {
        return Err(BallError::NoFeasibleThrow {
            context: s,
            option: option.index(),
        });
    };
    let release = search.point(r, phi);
    let omega = inverse_kinematics(params, option, release, pb.vel, Redundancy::Symmetric)?;
    let omega_reward = throw(params, option, &omega, s)?.true_reward;
    Ok(CeilingSolution {
        context: s,
        option,
        ceiling: params.c2 - params.c1 * pb.v2,
        speed: pb.v2.sqrt(),
        release,
        release_velocity: pb.vel,
        omega,
        omega_reward,
        min_speed_arc_blocked: pb.blocked,
    })
}

/// The context where the ceilings of the two options are equal, by bisection of
/// `ceiling_left − ceiling_right` on `[lo, hi]` to 1e-9 m; `None` without a sign change.
pub fn ceiling_switch_point(
    params: &BallParams,
    settings: &CeilingSettings,
    lo: f64,
    hi: f64,
) -> Result<Option<f64>, BallError> {
    let diff = |s: f64| -> Result<f64, BallError> {
        Ok(
            solve_ceiling(params, BallOption::Left, s, settings)?.ceiling
                - solve_ceiling(params, BallOption::Right, s, settings)?.ceiling,
        )
    };
    let (mut a, mut b) = (lo, hi);
    let (fa, fb) = (diff(a)?, diff(b)?);
    if fa.signum() == fb.signum() {
        return Ok(None);
    }
    while b - a > 1e-9 {
        let m = 0.5 * (a + b);
        if diff(m)?.signum() == fa.signum() {
            a = m;
        } else {
            b = m;
        }
    }
    Ok(Some(0.5 * (a + b)))
}

/// Ceilings on a uniform grid of contexts over `params.context_range`, with linear
/// interpolation between grid points (contexts outside the range are clamped to it).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CeilingTable {
    contexts: Vec<f64>,
    solutions: [Vec<CeilingSolution>; 2],
}

impl CeilingTable {
    /// Table of `n_contexts ≥ 2` contexts with the default [`CeilingSettings`].
    pub fn compute(params: &BallParams, n_contexts: usize) -> Result<Self, BallError> {
        Self::compute_with(params, n_contexts, &CeilingSettings::default())
    }

    /// Table of `n_contexts ≥ 2` contexts with explicit settings (both options are solved
    /// in parallel on two threads).
    pub fn compute_with(
        params: &BallParams,
        n_contexts: usize,
        settings: &CeilingSettings,
    ) -> Result<Self, BallError> {
        if n_contexts < 2 {
            return Err(BallError::TooFewContexts(n_contexts));
        }
        params.validate()?;
        let [lo, hi] = params.context_range;
        let contexts: Vec<f64> = (0..n_contexts)
            .map(|i| lo + (hi - lo) * i as f64 / (n_contexts - 1) as f64)
            .collect();
        let solve_all = |option: BallOption| -> Result<Vec<CeilingSolution>, BallError> {
            contexts
                .iter()
                .map(|&s| solve_ceiling(params, option, s, settings))
                .collect()
        };
        let (left, right) = std::thread::scope(|scope| {
            let h = scope.spawn(|| solve_all(BallOption::Right));
            let left = solve_all(BallOption::Left);
            let right = h.join().unwrap_or(Err(BallError::NoFeasibleThrow {
                context: f64::NAN,
                option: 1,
            }));
            (left, right)
        });
        Ok(Self {
            solutions: [left?, right?],
            contexts,
        })
    }

    /// The grid of contexts (m).
    pub fn contexts(&self) -> &[f64] {
        &self.contexts
    }

    /// The optimal throws of `option` at the grid contexts.
    pub fn solutions(&self, option: BallOption) -> &[CeilingSolution] {
        &self.solutions[option.index()]
    }

    /// Grid index and weight of the linear interpolation at s (clamped).
    fn locate(&self, s: f64) -> (usize, f64) {
        let n = self.contexts.len();
        let (lo, hi) = (self.contexts[0], self.contexts[n - 1]);
        let s = if s.is_nan() { lo } else { s.clamp(lo, hi) };
        let pos = (s - lo) / (hi - lo) * (n - 1) as f64;
        let i = (pos.floor() as usize).min(n - 2);
        (i, pos - i as f64)
    }

    /// Interpolated ceiling of `option` at context s.
    pub fn ceiling(&self, s: f64, option: BallOption) -> f64 {
        let (i, w) = self.locate(s);
        let c = &self.solutions[option.index()];
        (1.0 - w) * c[i].ceiling + w * c[i + 1].ceiling
    }

    /// The option with the higher (interpolated) ceiling at s; ties go to the left base.
    pub fn correct_option(&self, s: f64) -> BallOption {
        if self.ceiling(s, BallOption::Right) > self.ceiling(s, BallOption::Left) {
            BallOption::Right
        } else {
            BallOption::Left
        }
    }

    /// The higher of the two ceilings at s.
    pub fn best_ceiling(&self, s: f64) -> f64 {
        self.ceiling(s, BallOption::Left)
            .max(self.ceiling(s, BallOption::Right))
    }

    /// `reward / ceiling(s, option)`: the fraction of the chosen option's ceiling reached
    /// (1 = optimal for that option; negative for negative rewards).
    pub fn fraction_of_ceiling(&self, reward: f64, s: f64, option: BallOption) -> f64 {
        reward / self.ceiling(s, option)
    }

    /// `reward / best_ceiling(s)`: the fraction of the best achievable reward at s (the
    /// correct option's ceiling).
    pub fn fraction_of_best(&self, reward: f64, s: f64) -> f64 {
        reward / self.best_ceiling(s)
    }

    /// Mean of `fraction_of_best` over `(reward, context)` pairs (NaN for an empty slice).
    pub fn mean_fraction_of_best(&self, rewards_and_contexts: &[(f64, f64)]) -> f64 {
        let sum: f64 = rewards_and_contexts
            .iter()
            .map(|&(r, s)| self.fraction_of_best(r, s))
            .sum();
        sum / rewards_and_contexts.len() as f64
    }

    /// Contexts where the correct option changes, located by linear interpolation of
    /// `ceiling_left − ceiling_right` between grid points.
    pub fn switch_points(&self) -> Vec<f64> {
        let d: Vec<f64> = (0..self.contexts.len())
            .map(|i| self.solutions[0][i].ceiling - self.solutions[1][i].ceiling)
            .collect();
        let mut out = Vec::new();
        for i in 0..d.len() - 1 {
            if (d[i] > 0.0) != (d[i + 1] > 0.0) {
                let w = d[i] / (d[i] - d[i + 1]);
                out.push(self.contexts[i] + w * (self.contexts[i + 1] - self.contexts[i]));
            }
        }
        out
    }

    /// Writes the table as CSV: `context, ceiling_left, ceiling_right, correct_option` (0/1),
    /// then per option the minimum speed, release point and release velocity.
    pub fn write_csv<W: Write>(&self, mut w: W) -> io::Result<()> {
        writeln!(
            w,
            "context,ceiling_left,ceiling_right,correct_option,speed_left,speed_right,\
             release_left_x,release_left_z,release_right_x,release_right_z,\
             velocity_left_x,velocity_left_z,velocity_right_x,velocity_right_z"
        )?;
        for (i, &s) in self.contexts.iter().enumerate() {
            let (l, r) = (&self.solutions[0][i], &self.solutions[1][i]);
            let correct = if r.ceiling > l.ceiling { 1 } else { 0 };
            writeln!(
                w,
                "{s:.9},{:.9},{:.9},{correct},{:.9},{:.9},{:.9},{:.9},{:.9},{:.9},{:.9},{:.9},{:.9},{:.9}",
                l.ceiling,
                r.ceiling,
                l.speed,
                r.speed,
                l.release[0],
                l.release[1],
                r.release[0],
                r.release[1],
                l.release_velocity[0],
                l.release_velocity[1],
                r.release_velocity[0],
                r.release_velocity[1],
            )?;
        }
        Ok(())
    }
}
