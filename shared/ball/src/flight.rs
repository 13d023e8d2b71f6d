//! Ballistic flight over the landscape and the first crossing of the ground.
//!
//! The ball leaves `p0 = (x0, z0)` with velocity `(vx, vz)` (m, m/s) and follows
//!
//! `x(t) = x0 + vx t`,  `z(t) = z0 + vz t − g t² / 2`.
//!
//! It lands at the first `t > 0` with `z(t) ≤ h(x(t))`, i.e. the first root of the
//! clearance `f(t) = z(t) − h(x(t))`. Rules (docs/TASKS.md):
//!
//! * a release point at or below the landscape (`f(0) ≤ 0`) is its own landing point;
//! * a ball that leaves `[x_min, x_max]` or is still flying after `max_flight_time` lands at
//!   its **last point**: the trajectory point at `T = min(t_exit, max_flight_time)`, where
//!   `t_exit` is the time x(t) reaches the range boundary (so a ball leaving the range lands
//!   at `(x_min or x_max, z(t_exit))`, in the air). A release point outside the range is its
//!   own landing point. (The 200 reference throws never exercise these two rules: every
//!   reference landing lies on the landscape, inside the range, before 10 s.)
//!
//! **Root finding that cannot skip a crossing.** With `M = g + max|h''| vx²`, Taylor's bound
//! gives `f(t + τ) ≥ f(t) + f'(t) τ − M τ² / 2`, so the ball is certainly above ground for
//! `τ < τ* = (f' + √(f'² + 2 M f)) / M`; the search steps by τ* (it never steps over a root,
//! however thin a hill is, and needs only ~√(2f/M) per step far from the ground). Once
//! `f' < 0` and `f < f'²/(2M)`, `f` is strictly decreasing on `[t, t + 2f/|f'|]` and negative
//! at its end, so that interval holds exactly one root — the first — which safeguarded
//! Newton/bisection finds to 1e-13 s (≈ 1e-12 m). A trajectory that only touches the ground
//! tangentially counts as landing at the touch point (the step τ* then shrinks
//! geometrically; below 1e-13 s the touch is accepted).

use serde::{Deserialize, Serialize};

use crate::params::BallParams;

/// How a flight ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Landing {
    /// Crossed the landscape (`z ≤ h(x)`) inside the range, within the time limit.
    Ground,
    /// The release point was at or below the landscape: it is its own landing point.
    ReleasedBelowGround,
    /// Left `[x_min, x_max]` (or was released outside it): lands at its last point.
    LeftRange,
    /// Still flying after `max_flight_time`: lands at its last point.
    Timeout,
}

/// Result of a flight.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Flight {
    /// Landing point p_hit (m).
    pub hit: [f64; 2],
    /// Time of flight until p_hit (s).
    pub time: f64,
    /// Which rule ended the flight.
    pub landing: Landing,
}

/// The ballistic trajectory and its clearance above the landscape.
struct Trajectory<'a> {
    params: &'a BallParams,
    p0: [f64; 2],
    v0: [f64; 2],
}

impl Trajectory<'_> {
    fn point(&self, t: f64) -> [f64; 2] {
        [
            self.p0[0] + self.v0[0] * t,
            self.p0[1] + self.v0[1] * t - 0.5 * self.params.gravity * t * t,
        ]
    }
    /// Clearance f(t) = z(t) − h(x(t)) (m).
    fn clearance(&self, t: f64) -> f64 {
        let p = self.point(t);
        p[1] - self.params.landscape.height(p[0])
    }
    /// f'(t) = vz − g t − h'(x(t)) vx (m/s).
    fn clearance_rate(&self, t: f64) -> f64 {
        let x = self.p0[0] + self.v0[0] * t;
        self.v0[1] - self.params.gravity * t - self.params.landscape.slope(x) * self.v0[0]
    }
}

/// Flies a ball from `release` (m) with `velocity` (m/s) until it lands (see module docs).
///
/// Inputs are assumed finite (the public [`crate::throw`] functions check that).
pub fn fly(params: &BallParams, release: [f64; 2], velocity: [f64; 2]) -> Flight {
    let traj = Trajectory {
        params,
        p0: release,
        v0: velocity,
    };
    let land = &params.landscape;
    if !land.contains(release[0]) {
        return Flight {
            hit: release,
            time: 0.0,
            landing: Landing::LeftRange,
        };
    }
    let mut f = traj.clearance(0.0);
    if f <= 0.0 {
        return Flight {
            hit: release,
            time: 0.0,
            landing: Landing::ReleasedBelowGround,
        };
    }
    // End of the flight window: range exit or time limit.
    let vx = velocity[0];
    let t_exit = if vx > 0.0 {
        (land.x_max - release[0]) / vx
    } else if vx < 0.0 {
        (land.x_min - release[0]) / vx
    } else {
        f64::INFINITY
    };
    let (t_end, end_kind) = if t_exit < params.max_flight_time {
        (t_exit, Landing::LeftRange)
    } else {
        (params.max_flight_time, Landing::Timeout)
    };
    let last_point = |t: f64| {
        let mut p = traj.point(t);
        if end_kind == Landing::LeftRange {
            // Exactly on the boundary, free of the rounding in x0 + vx t.
            p[0] = if vx > 0.0 { land.x_max } else { land.x_min };
        }
        Flight {
            hit: p,
            time: t,
            landing: end_kind,
        }
    };
    let m = params.gravity + land.second_derivative_bound() * vx * vx;
    let mut t = 0.0_f64;
    for _ in 0..100_000 {
        let fp = traj.clearance_rate(t);
        if fp < 0.0 && f < fp * fp / (2.0 * m) {
            // Unique root in [t, t + 2f/|f'|], f strictly decreasing there.
            let b = t + 2.0 * f / (-fp);
            if b > t_end {
                if traj.clearance(t_end) > 0.0 {
                    return last_point(t_end);
                }
                let r = decreasing_root(&traj, t, t_end);
                return Flight {
                    hit: traj.point(r),
                    time: r,
                    landing: Landing::Ground,
                };
            }
            let r = decreasing_root(&traj, t, b);
            return Flight {
                hit: traj.point(r),
                time: r,
                landing: Landing::Ground,
            };
        }
        let tau = (fp + (fp * fp + 2.0 * m * f).sqrt()) / m;
        if t + tau >= t_end {
            // Above ground on all of [t, t_end).
            if traj.clearance(t_end) > 0.0 {
                return last_point(t_end);
            }
            return Flight {
                hit: traj.point(t_end),
                time: t_end,
                landing: Landing::Ground,
            };
        }
        t += tau;
        f = traj.clearance(t);
        if f <= 0.0 || tau < 1e-13 {
            // Rounding at a tangential touch, or converged onto one.
            return Flight {
                hit: traj.point(t),
                time: t,
                landing: Landing::Ground,
            };
        }
    }
    // Unreachable in practice (each step is ≥ 1e-13 s and every tangency converges
    // geometrically); accept the current point rather than loop forever.
    Flight {
        hit: traj.point(t),
        time: t,
        landing: Landing::Ground,
    }
}

/// Root of the clearance on `[a, b]` with `f(a) > 0 ≥ f(b)` and `f` decreasing:
/// Newton steps safeguarded by bisection, until the step or the bracket is below 1e-14 s.
fn decreasing_root(traj: &Trajectory<'_>, a: f64, b: f64) -> f64 {
    let (mut lo, mut hi) = (a, b);
    let mut t = 0.5 * (a + b);
    for _ in 0..200 {
        let f = traj.clearance(t);
        if f == 0.0 {
            return t;
        }
        if f > 0.0 {
            lo = t;
        } else {
            hi = t;
        }
        let fp = traj.clearance_rate(t);
        let newton = t - f / fp;
        let next = if fp < 0.0 && newton > lo && newton < hi {
            newton
        } else {
            0.5 * (lo + hi)
        };
        let converged = (next - t).abs() < 1e-14 || hi - lo < 1e-14;
        t = next;
        if converged {
            break;
        }
    }
    t
}
