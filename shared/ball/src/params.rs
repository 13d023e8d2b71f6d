//! Task constants (docs/TASKS.md, section "Ball throwing") and the landscape.
//!
//! Every default here is the value fixed by docs/TASKS.md; a user may change them (they are plain
//! public fields, serialisable with serde), and [`BallParams::validate`] checks a changed set.

use serde::{Deserialize, Serialize};

use crate::error::BallError;

/// One term `a · sin(f · x + φ)` of the landscape height.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SineTerm {
    /// Amplitude a (m).
    pub amplitude: f64,
    /// Spatial frequency f (rad/m).
    pub frequency: f64,
    /// Phase φ (rad).
    pub phase: f64,
}

/// The landscape: height `h(x) = Σ_i a_i sin(f_i x + φ_i)` over `x ∈ [x_min, x_max]`.
///
/// Default (docs/TASKS.md): `h(x) = 0.6 sin(0.9 x) + 0.3 sin(2.1 x + 1.0)` on `[−8, 20]` m.
/// An empty term list is the flat ground `h ≡ 0`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Landscape {
    /// The sine terms.
    pub terms: Vec<SineTerm>,
    /// Left end of the landscape (m).
    pub x_min: f64,
    /// Right end of the landscape (m).
    pub x_max: f64,
}

impl Default for Landscape {
    fn default() -> Self {
        Self {
            terms: vec![
                SineTerm {
                    amplitude: 0.6,
                    frequency: 0.9,
                    phase: 0.0,
                },
                SineTerm {
                    amplitude: 0.3,
                    frequency: 2.1,
                    phase: 1.0,
                },
            ],
            x_min: -8.0,
            x_max: 20.0,
        }
    }
}

impl Landscape {
    /// Flat ground `h ≡ 0` on `[x_min, x_max]` (m): the textbook case used by hand-checked tests.
    pub fn flat(x_min: f64, x_max: f64) -> Self {
        Self {
            terms: Vec::new(),
            x_min,
            x_max,
        }
    }

    /// Height `h(x)` (m) at `x` (m). Evaluated by the formula also outside `[x_min, x_max]`.
    pub fn height(&self, x: f64) -> f64 {
        self.terms
            .iter()
            .map(|t| t.amplitude * (t.frequency * x + t.phase).sin())
            .sum()
    }

    /// Slope `h'(x) = Σ a f cos(f x + φ)` (dimensionless).
    pub fn slope(&self, x: f64) -> f64 {
        self.terms
            .iter()
            .map(|t| t.amplitude * t.frequency * (t.frequency * x + t.phase).cos())
            .sum()
    }

    /// Curvature term `h''(x) = −Σ a f² sin(f x + φ)` (1/m).
    pub fn second_derivative(&self, x: f64) -> f64 {
        self.terms
            .iter()
            .map(|t| -t.amplitude * t.frequency * t.frequency * (t.frequency * x + t.phase).sin())
            .sum()
    }

    /// Upper bound `Σ |a f|` on `|h'|` (default 1.17).
    pub fn slope_bound(&self) -> f64 {
        self.terms
            .iter()
            .map(|t| (t.amplitude * t.frequency).abs())
            .sum()
    }

    /// Upper bound `Σ |a| f²` on `|h''|` (1/m; default 1.809).
    pub fn second_derivative_bound(&self) -> f64 {
        self.terms
            .iter()
            .map(|t| t.amplitude.abs() * t.frequency * t.frequency)
            .sum()
    }

    /// Upper bound `Σ |a|` on `|h|` (m; default 0.9).
    pub fn height_bound(&self) -> f64 {
        self.terms.iter().map(|t| t.amplitude.abs()).sum()
    }

    /// Whether `x` lies in `[x_min, x_max]`.
    pub fn contains(&self, x: f64) -> bool {
        x >= self.x_min && x <= self.x_max
    }
}

/// The two options (arm bases) of the ball-throwing task.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum BallOption {
    /// Option 0: the arm base at (−4, 0).
    Left = 0,
    /// Option 1: the arm base at (16, 0).
    Right = 1,
}

impl BallOption {
    /// Both options, in index order.
    pub const ALL: [BallOption; 2] = [BallOption::Left, BallOption::Right];

    /// The option index (0 = left, 1 = right), as in the reference data.
    pub fn index(self) -> usize {
        self as usize
    }

    /// The option with index `k`.
    pub fn from_index(k: usize) -> Result<Self, BallError> {
        match k {
            0 => Ok(BallOption::Left),
            1 => Ok(BallOption::Right),
            other => Err(BallError::InvalidOption(other)),
        }
    }
}

impl TryFrom<usize> for BallOption {
    type Error = BallError;
    fn try_from(k: usize) -> Result<Self, BallError> {
        Self::from_index(k)
    }
}

/// All constants of the ball-throwing task. `Default` gives the values of docs/TASKS.md.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BallParams {
    /// Gravitational acceleration g (m/s²); default 9.81.
    pub gravity: f64,
    /// The landscape h(x) and its x-range.
    pub landscape: Landscape,
    /// A ball still flying after this long (s) lands at its last point; default 10.
    pub max_flight_time: f64,
    /// Arm base positions (x, z) in m, indexed by option: left (−4, 0), right (16, 0).
    pub bases: [[f64; 2]; 2],
    /// Link lengths (m); default 1.0 each.
    pub link_lengths: [f64; 3],
    /// Standard deviation of the per-joint execution noise added to q̇ (rad/s); default 0.05.
    pub qdot_noise_std: f64,
    /// Speed-penalty weight c1 in R = −Δp − c1 v0² + c2 (s²/m); default 0.01.
    pub c1: f64,
    /// Reward offset c2 (m, i.e. reward units); default 3.0.
    pub c2: f64,
    /// Context range: s ~ U(lo, hi) (m); default [2, 10].
    pub context_range: [f64; 2],
    /// Context range of the initial random rollouts per option (m): left [2, 6], right [6, 10].
    pub initial_context_ranges: [[f64; 2]; 2],
    /// Initial lower-level policy means ω = (q1, q2, q3, q̇1, q̇2, q̇3) per option
    /// (rad, rad/s): left (2.36, 0, 0, −2, −1, −0.5), right (π − 2.36, 0, 0, 2, 1, 0.5).
    pub initial_policy_means: [[f64; 6]; 2],
    /// Initial lower-level policy standard deviations per option: (0.2, 0.2, 0.2, 0.5, 0.5, 0.5)
    /// for both.
    pub initial_policy_stds: [[f64; 6]; 2],
}

impl Default for BallParams {
    fn default() -> Self {
        let stds = [0.2, 0.2, 0.2, 0.5, 0.5, 0.5];
        Self {
            gravity: 9.81,
            landscape: Landscape::default(),
            max_flight_time: 10.0,
            bases: [[-4.0, 0.0], [16.0, 0.0]],
            link_lengths: [1.0, 1.0, 1.0],
            qdot_noise_std: 0.05,
            c1: 0.01,
            c2: 3.0,
            context_range: [2.0, 10.0],
            initial_context_ranges: [[2.0, 6.0], [6.0, 10.0]],
            initial_policy_means: [
                [2.36, 0.0, 0.0, -2.0, -1.0, -0.5],
                [std::f64::consts::PI - 2.36, 0.0, 0.0, 2.0, 1.0, 0.5],
            ],
            initial_policy_stds: [stds, stds],
        }
    }
}

impl BallParams {
    /// The same parameters on flat ground `h ≡ 0` (same x-range).
    pub fn with_flat_landscape(mut self) -> Self {
        self.landscape.terms.clear();
        self
    }

    /// Base position (x, z) of `option` (m).
    pub fn base(&self, option: BallOption) -> [f64; 2] {
        self.bases[option.index()]
    }

    /// Total reach `l1 + l2 + l3` of the arm (m); default 3.
    pub fn reach(&self) -> f64 {
        self.link_lengths.iter().sum()
    }

    /// Goal point `p_goal = (s, h(s))` (m) of context s.
    pub fn goal(&self, s: f64) -> [f64; 2] {
        [s, self.landscape.height(s)]
    }

    /// Checks every field for finiteness and physical sense.
    pub fn validate(&self) -> Result<(), BallError> {
        let bad = |name: &'static str, reason: &str| {
            Err(BallError::InvalidParameter {
                name,
                reason: reason.to_string(),
            })
        };
        if !(self.gravity.is_finite() && self.gravity > 0.0) {
            return bad("gravity", "must be finite and > 0");
        }
        let l = &self.landscape;
        if !(l.x_min.is_finite() && l.x_max.is_finite() && l.x_min < l.x_max) {
            return bad("landscape", "x_min < x_max, both finite");
        }
        if l.terms
            .iter()
            .any(|t| !(t.amplitude.is_finite() && t.frequency.is_finite() && t.phase.is_finite()))
        {
            return bad("landscape", "sine terms must be finite");
        }
        if !(self.max_flight_time.is_finite() && self.max_flight_time > 0.0) {
            return bad("max_flight_time", "must be finite and > 0");
        }
        if self.bases.iter().flatten().any(|v| !v.is_finite()) {
            return bad("bases", "must be finite");
        }
        if self
            .link_lengths
            .iter()
            .any(|v| !(v.is_finite() && *v > 0.0))
        {
            return bad("link_lengths", "must be finite and > 0");
        }
        if !(self.qdot_noise_std.is_finite() && self.qdot_noise_std >= 0.0) {
            return bad("qdot_noise_std", "must be finite and >= 0");
        }
        if !(self.c1.is_finite() && self.c1 >= 0.0 && self.c2.is_finite()) {
            return bad("c1/c2", "c1 >= 0 and c2 finite");
        }
        let range_ok = |r: &[f64; 2]| r[0].is_finite() && r[1].is_finite() && r[0] <= r[1];
        if !range_ok(&self.context_range) || !self.initial_context_ranges.iter().all(range_ok) {
            return bad("context ranges", "need finite lo <= hi");
        }
        if self
            .initial_policy_means
            .iter()
            .flatten()
            .any(|v| !v.is_finite())
            || self
                .initial_policy_stds
                .iter()
                .flatten()
                .any(|v| !(v.is_finite() && *v >= 0.0))
        {
            return bad("initial_policy", "means finite, stds finite and >= 0");
        }
        Ok(())
    }
}
