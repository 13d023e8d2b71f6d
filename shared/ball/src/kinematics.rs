//! Planar 3-link arm: forward kinematics, Jacobian, inverse kinematics.
//!
//! Joint angles q = (q1, q2, q3) (rad) give absolute link angles from the +x axis
//! `θ1 = q1, θ2 = q1 + q2, θ3 = q1 + q2 + q3`. With link lengths l_i (m) and
//! `e(θ) = (cos θ, sin θ)`, the end effector is
//!
//! `p(q) = p_base + Σ_i l_i e(θ_i)`                                             (m)
//!
//! and its velocity is `ṗ = J(q) q̇` (m/s) with the 2×3 Jacobian whose column j is
//!
//! `J_{·j} = Σ_{i ≥ j} l_i e⊥(θ_i)`,  `e⊥(θ) = (−sin θ, cos θ)`.
//!
//! **Singularity.** At full extension (q2 = q3 = 0, |p − p_base| = l1 + l2 + l3) every
//! column is perpendicular to the arm, so J has rank 1 and only velocities perpendicular to
//! the arm can be produced; likewise whenever all links are collinear. Anywhere else J has
//! rank 2 and every velocity direction is reachable (q̇ = J⁺ ṗ, possibly large near the
//! singular set).

use crate::error::{BallError, finite};
use crate::params::{BallOption, BallParams};

/// Absolute link angles `(θ1, θ2, θ3) = (q1, q1 + q2, q1 + q2 + q3)` (rad).
pub fn link_angles(q: &[f64; 3]) -> [f64; 3] {
    [q[0], q[0] + q[1], q[0] + q[1] + q[2]]
}

/// End-effector position `p_base + Σ l_i (cos θ_i, sin θ_i)` (m).
pub fn forward_kinematics(params: &BallParams, option: BallOption, q: &[f64; 3]) -> [f64; 2] {
    let b = params.base(option);
    let th = link_angles(q);
    let l = params.link_lengths;
    let mut p = b;
    for i in 0..3 {
        p[0] += l[i] * th[i].cos();
        p[1] += l[i] * th[i].sin();
    }
    p
}

/// The 2×3 Jacobian `∂p/∂q` (m/rad), row-major: `J[row][joint]`.
pub fn jacobian(params: &BallParams, q: &[f64; 3]) -> [[f64; 3]; 2] {
    let th = link_angles(q);
    let l = params.link_lengths;
    let mut j = [[0.0; 3]; 2];
    // Column 3, then accumulate towards column 1 (J_{·j} = l_j e⊥(θ_j) + J_{·j+1}).
    let (mut sx, mut sz) = (0.0, 0.0);
    for i in (0..3).rev() {
        sx -= l[i] * th[i].sin();
        sz += l[i] * th[i].cos();
        j[0][i] = sx;
        j[1][i] = sz;
    }
    j
}

/// End-effector velocity `J(q) q̇` (m/s).
pub fn end_effector_velocity(params: &BallParams, q: &[f64; 3], qd: &[f64; 3]) -> [f64; 2] {
    let j = jacobian(params, q);
    [
        j[0][0] * qd[0] + j[0][1] * qd[1] + j[0][2] * qd[2],
        j[1][0] * qd[0] + j[1][1] * qd[1] + j[1][2] * qd[2],
    ]
}

/// Release point and velocity `(p, ṗ)` (m, m/s) of ω = (q1, q2, q3, q̇1, q̇2, q̇3).
pub fn release_state(
    params: &BallParams,
    option: BallOption,
    omega: &[f64; 6],
) -> ([f64; 2], [f64; 2]) {
    // forward_kinematics and end_effector_velocity in one pass, each link angle's sine and
    // cosine taken once (the same values and the same sums in the same order as the two
    // functions': bit-identical, tested).
    let q = [omega[0], omega[1], omega[2]];
    let qd = [omega[3], omega[4], omega[5]];
    let th = link_angles(&q);
    let l = params.link_lengths;
    let sc = th.map(f64::sin_cos);
    let mut p = params.base(option);
    for i in 0..3 {
        p[0] += l[i] * sc[i].1;
        p[1] += l[i] * sc[i].0;
    }
    let mut j = [[0.0; 3]; 2];
    let (mut sx, mut sz) = (0.0, 0.0);
    for i in (0..3).rev() {
        sx -= l[i] * sc[i].0;
        sz += l[i] * sc[i].1;
        j[0][i] = sx;
        j[1][i] = sz;
    }
    let v = [
        j[0][0] * qd[0] + j[0][1] * qd[1] + j[0][2] * qd[2],
        j[1][0] * qd[0] + j[1][1] * qd[1] + j[1][2] * qd[2],
    ];
    (p, v)
}

/// How inverse kinematics resolves the arm's one degree of redundancy.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum Redundancy {
    /// The "arc" posture: joints 2 and 3 bend by the same angle, q2 = q3 = −β with β ≥ 0
    /// chosen so that |p − p_base| = r. For equal links r = l (1 + 2 cos β). The arm is
    /// singular only at β = 0 (full extension).
    #[default]
    Symmetric,
    /// The last link points along the given absolute angle θ3 (rad); the first two links
    /// reach the wrist `p − l3 e(θ3)` with the elbow bent counter-clockwise (`q2 ≥ 0`) if
    /// `elbow_up`, clockwise otherwise.
    EndLinkAngle {
        /// Absolute angle of link 3 (rad).
        theta3: f64,
        /// Elbow branch.
        elbow_up: bool,
    },
}

/// Inverse kinematics: joint angles placing the end effector at `p` (m) with redundancy
/// resolved by `redundancy`, and minimum-norm joint velocities `q̇ = Jᵀ (J Jᵀ)⁻¹ ṗ` producing
/// the end-effector velocity `v` (m/s). Returns ω = (q, q̇).
///
/// Errors: non-finite input, `p` out of reach, a singular Jacobian (det(J Jᵀ) below
/// 1e-14 · (Σ l)⁴, e.g. at full extension), or a failed round trip (residual > 1e-9 m).
pub fn inverse_kinematics(
    params: &BallParams,
    option: BallOption,
    p: [f64; 2],
    v: [f64; 2],
    redundancy: Redundancy,
) -> Result<[f64; 6], BallError> {
    for (what, x) in [("p.x", p[0]), ("p.z", p[1]), ("v.x", v[0]), ("v.z", v[1])] {
        finite(what, x)?;
    }
    let b = params.base(option);
    let [l1, l2, l3] = params.link_lengths;
    let d = [p[0] - b[0], p[1] - b[1]];
    let r = d[0].hypot(d[1]);
    let q = match redundancy {
        Redundancy::Symmetric => symmetric_ik(l1, l2, l3, d, r)?,
        Redundancy::EndLinkAngle { theta3, elbow_up } => {
            finite("theta3", theta3)?;
            let w = [d[0] - l3 * theta3.cos(), d[1] - l3 * theta3.sin()];
            let rw = w[0].hypot(w[1]);
            let (lo, hi) = ((l1 - l2).abs(), l1 + l2);
            if rw > hi || rw < lo {
                return Err(BallError::Unreachable {
                    distance: rw,
                    min: lo,
                    max: hi,
                });
            }
            let c2 = ((rw * rw - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)).clamp(-1.0, 1.0);
            let q2 = if elbow_up { c2.acos() } else { -c2.acos() };
            let q1 = w[1].atan2(w[0]) - (l2 * q2.sin()).atan2(l1 + l2 * q2.cos());
            [q1, q2, theta3 - q1 - q2]
        }
    };
    let fk = forward_kinematics(params, option, &q);
    let residual = (fk[0] - p[0]).hypot(fk[1] - p[1]);
    if !(residual <= 1e-9) {
        return Err(BallError::IkFailed { residual });
    }
    let j = jacobian(params, &q);
    // A = J Jᵀ (2×2, symmetric).
    let a00: f64 = (0..3).map(|k| j[0][k] * j[0][k]).sum();
    let a01: f64 = (0..3).map(|k| j[0][k] * j[1][k]).sum();
    let a11: f64 = (0..3).map(|k| j[1][k] * j[1][k]).sum();
    let det = a00 * a11 - a01 * a01;
    let scale = (l1 + l2 + l3).powi(4);
    if !(det > 1e-14 * scale) {
        return Err(BallError::SingularJacobian { q, det });
    }
    // y = A⁻¹ v, q̇ = Jᵀ y.
    let y = [
        (a11 * v[0] - a01 * v[1]) / det,
        (a00 * v[1] - a01 * v[0]) / det,
    ];
    let qd = [
        j[0][0] * y[0] + j[1][0] * y[1],
        j[0][1] * y[0] + j[1][1] * y[1],
        j[0][2] * y[0] + j[1][2] * y[1],
    ];
    Ok([q[0], q[1], q[2], qd[0], qd[1], qd[2]])
}

/// The symmetric posture: links at relative angles (β, 0, −β) around a common frame.
fn symmetric_ik(l1: f64, l2: f64, l3: f64, d: [f64; 2], r: f64) -> Result<[f64; 3], BallError> {
    // w(β) = l1 e(β) + l2 e(0) + l3 e(−β); |w| decreases from l1+l2+l3 at β = 0.
    let w = |beta: f64| [l2 + (l1 + l3) * beta.cos(), (l1 - l3) * beta.sin()];
    let norm = |v: [f64; 2]| v[0].hypot(v[1]);
    let rmax = l1 + l2 + l3;
    // Find the first minimum of |w| on [0, π] by a coarse scan (|w| is unimodal there for
    // the default equal links; the scan makes this robust for others).
    let n = 256;
    let mut beta_lim = std::f64::consts::PI;
    let mut prev = norm(w(0.0));
    for k in 1..=n {
        let bk = std::f64::consts::PI * k as f64 / n as f64;
        let cur = norm(w(bk));
        if cur > prev {
            beta_lim = std::f64::consts::PI * (k - 1) as f64 / n as f64;
            break;
        }
        prev = cur;
    }
    let rmin = norm(w(beta_lim));
    if r > rmax || r < rmin {
        return Err(BallError::Unreachable {
            distance: r,
            min: rmin,
            max: rmax,
        });
    }
    let (mut lo, mut hi) = (0.0_f64, beta_lim);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if norm(w(mid)) > r {
            lo = mid;
        } else {
            hi = mid;
        }
        if hi - lo < 1e-16 {
            break;
        }
    }
    let beta = 0.5 * (lo + hi);
    let wv = w(beta);
    let phi = d[1].atan2(d[0]);
    // Rotate the posture so that w points along d: frame angle = φ − ∠w.
    let frame = phi - wv[1].atan2(wv[0]);
    Ok([frame + beta, -beta, -beta])
}

#[cfg(test)]
mod release_tests {
    use super::*;

    /// The one-pass release state equals forward_kinematics and end_effector_velocity bit for
    /// bit, on both bases and over joint angles of several turns.
    #[test]
    fn release_state_is_the_two_functions_bit_for_bit() {
        let params = BallParams::default();
        let mut state = 0x9e3779b97f4a7c15u64;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        for option in [BallOption::Left, BallOption::Right] {
            for _ in 0..20_000 {
                let w: [f64; 6] = std::array::from_fn(|_| 20.0 * next());
                let q = [w[0], w[1], w[2]];
                let qd = [w[3], w[4], w[5]];
                let (p, v) = release_state(&params, option, &w);
                let (p0, v0) = (forward_kinematics(&params, option, &q), end_effector_velocity(&params, &q, &qd));
                for (a, b) in p.iter().chain(&v).zip(p0.iter().chain(&v0)) {
                    assert_eq!(a.to_bits(), b.to_bits(), "ω {w:?}");
                }
            }
        }
    }
}
