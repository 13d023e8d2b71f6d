//! The ballistic forward model of the context-free outcome (`gating.forward_model =
//! "ballistic"`, not the paper; ball_throw only).
//!
//! The quadratic forward model ([`crate::surrogate::ThrowWindow`]) knows the robot's body and
//! nothing of the ball: a least-squares map from the release state to the hit point, whose
//! error over the latest 80 throws is 0.1–0.2 m in p_hit,x — as large as the miss distances
//! the learner has left to remove. This model knows what a robot throwing a ball knows, the
//! arm's kinematics and free flight under gravity g, and learns the one thing it does not
//! know, **the ground**, from where the balls it has seen came down:
//!
//! * release state x(ω) = (p, ṗ) from the arm's forward kinematics (as the quadratic model);
//! * flight `p(t) = p + ṗ t − (0, g t²/2)`, t ≥ 0;
//! * the ground ĥ(x): the piecewise-linear interpolation through the observed hit points
//!   p_hit (every landing is a point on the landscape), constant beyond the outermost ones;
//! * p̂_hit = the first crossing of ĥ after release (a release point at or below ĥ is its
//!   own hit point), v̂0 = ‖ṗ‖ (exact, from the kinematics).
//!
//! The crossing is exact for the piecewise-linear ĥ: on a segment with slope m the clearance
//! `f(t) = z(t) − ĥ(x(t)) = −½ g t² + (ṗ_z − m ṗ_x) t + c` is a downward parabola in t, so its
//! first zero after a time where it is positive is its larger root. The model error is the
//! interpolation error of ĥ (≤ max|h''| d²/8 between hit points d apart) times the flight's
//! sensitivity to the ground height, plus what the true flight does that free flight does not.
//! It never sees a reward, the goal or the landscape's formula.
//!
//! [`LandscapeSamples`] (gating) keeps the hit points, one per bin of [`LANDSCAPE_BIN`] m,
//! shared by all options (one ground); they travel to the learner in the
//! [`ForwardModel::throws`] of each option's model, sorted by x.

use std::collections::BTreeMap;

use prefhrl_protocol::{ForwardModel, MAX_FORWARD_THROWS};

/// Width (m) of the bins [`LandscapeSamples`] keeps one hit point of.
pub const LANDSCAPE_BIN: f64 = 0.1;

/// [`ForwardModel::kind`] of the quadratic least-squares model.
pub const KIND_QUADRATIC: u32 = ForwardModel::KIND_QUADRATIC;
/// [`ForwardModel::kind`] of the ballistic model over the observed ground.
pub const KIND_BALLISTIC: u32 = ForwardModel::KIND_BALLISTIC;

/// The observed ground: the latest hit point in each [`LANDSCAPE_BIN`]-wide bin of x, at most
/// [`MAX_FORWARD_THROWS`] bins (the bin updated longest ago goes first).
#[derive(Debug, Clone, Default)]
pub struct LandscapeSamples {
    /// Bin index → (hit point, the push count when it was last set).
    bins: BTreeMap<i64, ([f64; 2], u64)>,
    pushes: u64,
}

impl LandscapeSamples {
    pub fn new() -> Self {
        Self::default()
    }

    /// Records the landing `hit` (m) of a ball released at `release` (m), if it is a point of
    /// the ground: not when the ball was released at or below the ground (then p_hit is the
    /// release point) nor when it left the landscape's range `(x_min, x_max)` (then p_hit is its
    /// last point in the air). Returns whether it was recorded.
    pub fn push_landing(&mut self, hit: [f64; 2], release: [f64; 2], x_range: (f64, f64)) -> bool {
        let released_below = (hit[0] - release[0]).abs() < 1e-12 && (hit[1] - release[1]).abs() < 1e-12;
        let on_ground = !released_below && hit[0] > x_range.0 && hit[0] < x_range.1;
        if on_ground {
            self.push(hit);
        }
        on_ground
    }

    /// Records a ground point `hit` (m). Non-finite points are ignored.
    pub fn push(&mut self, hit: [f64; 2]) {
        if !(hit[0].is_finite() && hit[1].is_finite()) {
            return;
        }
        self.pushes += 1;
        let bin = (hit[0] / LANDSCAPE_BIN).floor() as i64;
        self.bins.insert(bin, (hit, self.pushes));
        if self.bins.len() > MAX_FORWARD_THROWS {
            if let Some((&oldest, _)) = self.bins.iter().min_by_key(|(_, (_, t))| *t) {
                self.bins.remove(&oldest);
            }
        }
    }

    pub fn len(&self) -> usize {
        self.bins.len()
    }

    pub fn is_empty(&self) -> bool {
        self.bins.is_empty()
    }

    /// The hit points sorted by x.
    pub fn points(&self) -> impl Iterator<Item = [f64; 2]> + '_ {
        self.bins.values().map(|(p, _)| *p)
    }

    /// Makes `model` a ballistic model over these points (its `throws` hold them, sorted by
    /// x; `kind` [`KIND_BALLISTIC`]; the quadratic fit's coefficients stay, unused).
    pub fn write_into(&self, model: &mut ForwardModel) {
        model.kind = KIND_BALLISTIC;
        model.local_bandwidth = 0.0;
        model.n_throws = self.len().min(MAX_FORWARD_THROWS) as u32;
        for (slot, p) in model.throws.iter_mut().zip(self.points()) {
            slot.context = 0.0;
            slot.input = [0.0; 4];
            slot.output = [0.0; prefhrl_protocol::MAX_CONTEXT_FREE_DIM];
            slot.output[0] = p[0];
            slot.output[1] = p[1];
        }
    }
}

/// Free flight under gravity over the piecewise-linear ground through `points`.
#[derive(Debug, Clone, PartialEq)]
pub struct BallisticModel {
    /// g (m/s²).
    pub gravity: f64,
    /// Ground points (x, z) (m), strictly increasing in x.
    points: Vec<[f64; 2]>,
    /// The highest ground point's z (m).
    z_max: f64,
}

impl BallisticModel {
    /// The model over ground points (sorted by x here; points with equal x keep the first);
    /// `None` without a point or with a non-positive g.
    pub fn new(gravity: f64, mut points: Vec<[f64; 2]>) -> Option<Self> {
        points.retain(|p| p[0].is_finite() && p[1].is_finite());
        points.sort_by(|a, b| a[0].total_cmp(&b[0]));
        points.dedup_by(|b, a| b[0] == a[0]);
        let z_max = points.iter().map(|p| p[1]).fold(f64::NEG_INFINITY, f64::max);
        (!points.is_empty() && gravity > 0.0 && gravity.is_finite()).then_some(Self { gravity, points, z_max })
    }

    /// The ground points of a [`KIND_BALLISTIC`] model message.
    pub fn from_message(gravity: f64, fm: &ForwardModel) -> Option<Self> {
        if fm.kind != KIND_BALLISTIC {
            return None;
        }
        let n = (fm.n_throws as usize).min(MAX_FORWARD_THROWS);
        Self::new(gravity, fm.throws[..n].iter().map(|t| [t.output[0], t.output[1]]).collect())
    }

    pub fn points(&self) -> &[[f64; 2]] {
        &self.points
    }

    /// ĥ(x): linear between neighbouring points, constant beyond the outermost ones.
    pub fn height(&self, x: f64) -> f64 {
        let p = &self.points;
        let i = p.partition_point(|q| q[0] <= x);
        if i == 0 {
            return p[0][1];
        }
        if i == p.len() {
            return p[p.len() - 1][1];
        }
        let (a, b) = (p[i - 1], p[i]);
        a[1] + (b[1] - a[1]) * (x - a[0]) / (b[0] - a[0])
    }

    /// The predicted context-free outcome (p̂_hit,x, p̂_hit,z, v̂0) of a release state
    /// x = (p_x, p_z, ṗ_x, ṗ_z) (m, m/s); `None` for a non-finite state.
    pub fn predict(&self, x: &[f64; 4]) -> Option<[f64; 3]> {
        let [px, pz, vx, vz] = *x;
        if !x.iter().all(|v| v.is_finite()) {
            return None;
        }
        let v0 = vx.hypot(vz);
        if pz <= self.height(px) {
            return Some([px, pz, v0]);
        }
        let g = self.gravity;
        let p = &self.points;
        let n = p.len();
        // Root of −½ g t² + b t + c = 0 at or after t0 (the larger one), if it is ≤ t1.
        let crossing = |t0: f64, t1: f64, x_a: f64, z_a: f64, m: f64| -> Option<f64> {
            let b = vz - m * vx;
            let c = pz - z_a - m * (px - x_a);
            let disc = b * b + 2.0 * g * c;
            if disc < 0.0 {
                return None;
            }
            let t = (b + disc.sqrt()) / g;
            (t >= t0 && t <= t1).then_some(t)
        };
        let land = |t: f64| Some([px + vx * t, pz + vz * t - 0.5 * g * t * t, v0]);
        if vx == 0.0 {
            let z = self.height(px);
            return land(crossing(0.0, f64::INFINITY, px, z, 0.0)?);
        }
        let time_at = |xb: f64| (xb - px) / vx;
        // Segment j ∈ 0..=n: [p[j−1], p[j]] as (x_a, z_a, slope); j = 0 the flat ground before
        // p[0], j = n the flat ground after p[n−1].
        let segment = |j: usize| -> (f64, f64, f64) {
            if j == 0 {
                (p[0][0], p[0][1], 0.0)
            } else if j == n {
                (p[n - 1][0], p[n - 1][1], 0.0)
            } else {
                (p[j - 1][0], p[j - 1][1], (p[j][1] - p[j - 1][1]) / (p[j][0] - p[j - 1][0]))
            }
        };
        // Where the ball leaves segment j in its direction of travel.
        let exit = |j: usize| -> f64 {
            match (vx > 0.0, j) {
                (true, j) if j == n => f64::INFINITY,
                (true, j) => p[j][0],
                (false, 0) => f64::NEG_INFINITY,
                (false, j) => p[j - 1][0],
            }
        };
        // The first crossing at or after t_start, scanning segment by segment from the one
        // under x(t_start) in the direction of travel; `None` once a segment is left after
        // t_stop without one.
        let scan = |t_start: f64, t_stop: f64| -> Option<f64> {
            let xs = px + vx * t_start;
            let step: isize = if vx > 0.0 { 1 } else { -1 };
            let mut j = p.partition_point(|q| q[0] <= xs) as isize;
            let mut t0 = t_start;
            while (0..=n as isize).contains(&j) {
                let (x_a, z_a, m) = segment(j as usize);
                let t1 = time_at(exit(j as usize));
                if let Some(t) = crossing(t0, t1, x_a, z_a, m) {
                    return Some(t);
                }
                t0 = t1.max(t0);
                if t0 > t_stop {
                    return None;
                }
                j += step;
            }
            None
        };
        // While the ball is above the highest ground point (t in (t_a, t_b)) it cannot land:
        // the scan skips those segments (most of a throw's flight).
        let disc = vz * vz + 2.0 * g * (pz - self.z_max);
        if disc > 0.0 {
            let (ta, tb) = ((vz - disc.sqrt()) / g, (vz + disc.sqrt()) / g);
            if tb > 0.0 {
                if ta > 0.0 {
                    if let Some(t) = scan(0.0, ta) {
                        return land(t);
                    }
                }
                return land(scan(tb, f64::INFINITY)?);
            }
        }
        land(scan(0.0, f64::INFINITY)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use prefhrl_ball::{BallParams, fly};
    use rand::{RngExt, SeedableRng};

    /// Over flat ground at height z_g the first crossing is the closed form
    /// t = (v_z + √(v_z² + 2 g (p_z − z_g)))/g, x = p_x + v_x t.
    #[test]
    fn over_flat_ground_the_hit_is_the_closed_form() {
        let m = BallisticModel::new(9.81, vec![[-5.0, 0.3], [0.0, 0.3], [12.0, 0.3]]).unwrap();
        for (px, pz, vx, vz) in [(-3.0f64, 1.5f64, 4.0f64, 3.0f64), (1.0, 2.0, -2.5, 6.0), (10.0, 0.9, 5.0, -1.0), (0.0, 1.0, 0.0, 2.0)] {
            let t = (vz + (vz * vz + 2.0 * 9.81 * (pz - 0.3)).sqrt()) / 9.81;
            let c = m.predict(&[px, pz, vx, vz]).unwrap();
            assert!((c[0] - (px + vx * t)).abs() < 1e-12, "{c:?}");
            assert!((c[1] - 0.3).abs() < 1e-12, "{c:?}");
            assert!((c[2] - vx.hypot(vz)).abs() < 1e-15);
        }
    }

    /// A release point at or below the ground is its own hit point (the task's rule).
    #[test]
    fn a_release_below_the_ground_is_its_own_hit() {
        let m = BallisticModel::new(9.81, vec![[0.0, 1.0], [4.0, 1.0]]).unwrap();
        assert_eq!(m.predict(&[2.0, 0.5, 3.0, 3.0]).unwrap()[..2], [2.0, 0.5]);
    }

    /// Over a ground sampled every 5 cm from the task's landscape, the predicted hit is the
    /// simulator's to the interpolation error (millimetres), throws to both sides, through
    /// hills that block a throw early included.
    #[test]
    fn over_the_sampled_landscape_the_hit_is_the_simulators() {
        let params = BallParams::default();
        let land = &params.landscape;
        let points: Vec<[f64; 2]> = (0..=560).map(|i| {
            let x = land.x_min + 0.05 * i as f64;
            [x, land.height(x)]
        }).collect();
        let m = BallisticModel::new(params.gravity, points).unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        let mut worst: f64 = 0.0;
        for _ in 0..500 {
            let px = rng.random::<f64>() * 20.0 - 6.0;
            let pz = land.height(px) + 0.2 + rng.random::<f64>() * 2.0;
            let (vx, vz) = (rng.random::<f64>() * 16.0 - 8.0, rng.random::<f64>() * 10.0 - 2.0);
            let f = fly(&params, [px, pz], [vx, vz]);
            if f.landing != prefhrl_ball::Landing::Ground {
                continue;
            }
            let c = m.predict(&[px, pz, vx, vz]).unwrap();
            worst = worst.max((c[0] - f.hit[0]).hypot(c[1] - f.hit[1]));
        }
        assert!(worst < 0.01, "worst hit error {worst} m");
    }

    /// Skipping the segments the ball flies above the highest ground point changes nothing:
    /// the prediction equals the full scan's (z_max = ∞ disables the skip), bit for bit.
    #[test]
    fn skipping_the_flight_above_the_ground_is_exact() {
        let params = BallParams::default();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(8);
        let points: Vec<[f64; 2]> = (0..200).map(|_| {
            let x = rng.random::<f64>() * 28.0 - 8.0;
            [x, params.landscape.height(x)]
        }).collect();
        let m = BallisticModel::new(params.gravity, points).unwrap();
        let full = BallisticModel { z_max: f64::INFINITY, ..m.clone() };
        let mut hits = 0;
        for _ in 0..2000 {
            let x = [rng.random::<f64>() * 24.0 - 6.0, rng.random::<f64>() * 3.0 - 0.5, rng.random::<f64>() * 16.0 - 8.0, rng.random::<f64>() * 12.0 - 3.0];
            let (a, b) = (m.predict(&x), full.predict(&x));
            assert_eq!(a.map(|c| c.map(f64::to_bits)), b.map(|c| c.map(f64::to_bits)), "release {x:?}");
            hits += a.is_some() as usize;
        }
        assert_eq!(hits, 2000, "every finite release lands somewhere");
    }

    /// A release at or below the ground and a ball that left the range are no ground points.
    #[test]
    fn only_landings_on_the_ground_are_recorded() {
        let mut s = LandscapeSamples::new();
        assert!(!s.push_landing([1.0, 0.2], [1.0, 0.2], (-8.0, 20.0)), "released below the ground");
        assert!(!s.push_landing([20.0, 1.5], [16.0, 1.0], (-8.0, 20.0)), "left the range");
        assert!(s.push_landing([5.0, 0.3], [-3.0, 1.2], (-8.0, 20.0)));
        assert_eq!(s.points().collect::<Vec<_>>(), vec![[5.0, 0.3]]);
    }

    /// The samples keep one point per bin, the latest, sorted by x, and at most
    /// MAX_FORWARD_THROWS bins (the stalest bin goes first).
    #[test]
    fn the_samples_keep_the_latest_point_per_bin() {
        let mut s = LandscapeSamples::new();
        s.push([1.01, 0.5]);
        s.push([-2.0, 0.1]);
        s.push([1.05, 0.7]);
        let pts: Vec<_> = s.points().collect();
        assert_eq!(pts, vec![[-2.0, 0.1], [1.05, 0.7]]);
        for i in 0..(MAX_FORWARD_THROWS + 10) {
            s.push([100.0 + i as f64, 0.0]);
        }
        assert_eq!(s.len(), MAX_FORWARD_THROWS);
        assert!(s.points().all(|p| p[0] >= 100.0 + 10.0), "the stalest bins went first");
    }
}
