//! Stable standard-normal CDF terms for the probit preference likelihood.
//!
//! The likelihood of one preference `v ≻ u` (paper Sec. III-A.2, after Chu & Ghahramani 2005) is
//! `Φ(z)` with `z = (f(v) − f(u)) / (√2 σ_h)`.  Newton's method and the evidence gradient need
//! `ln Φ(z)` and its first three derivatives in `z`:
//!
//! * `d₁ = φ(z)/Φ(z) = r(z)` (the inverse Mills ratio),
//! * `d₂ = −r (z + r)`,
//! * `d₃ = r (z + r)(z + 2r) − r`.
//!
//! For very negative `z` both `φ` and `Φ` underflow (`Φ(−40) ≈ 4·10⁻³⁵⁰`), so the naive ratio is
//! `0/0`.  We use the Mills ratio `m(x) = (1 − Φ(x))/φ(x)` for `x = −z ≥ 2.5`, evaluated by
//! Laplace's continued fraction `m(x) = 1/(x + 1/(x + 2/(x + 3/(x + …))))` (relative error
//! ≤ 2·10⁻¹⁵ with 70 terms at `x = 2.5`, fewer for larger `x`).  Then
//! `ln Φ(z) = −z²/2 − ln√(2π) + ln m(x)` and `r = 1/m(x)`; the partial denominators of the
//! fraction also give `z + r` and `(z + r) r − 1` without cancellation (see [`probit_terms`]).
//! In the central region the error function comes from the all-positive series
//! `erf(y) = (2/√π) e^{−y²} Σₙ 2ⁿ y^{2n+1} / (2n+1)!!`, and for large positive `z`
//! `ln Φ = ln1p(−φ(z) m(z))`.

/// `1/√(2π)`.
const INV_SQRT_2PI: f64 = 0.398_942_280_401_432_7;
/// `ln √(2π)`.
const LN_SQRT_2PI: f64 = 0.918_938_533_204_672_8;
/// `2/√π`.
const TWO_OVER_SQRT_PI: f64 = std::f64::consts::FRAC_2_SQRT_PI;

/// `ln Φ(z)` and its first three derivatives with respect to `z`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ProbitTerms {
    /// `ln Φ(z)`.
    pub log_cdf: f64,
    /// `d/dz ln Φ(z) = φ(z)/Φ(z)` (always > 0).
    pub d1: f64,
    /// `d²/dz² ln Φ(z) = −r(z + r)` (always in `(−1, 0)`).
    pub d2: f64,
    /// `d³/dz³ ln Φ(z)`.
    pub d3: f64,
}

/// Standard normal density `φ(z)`.
#[inline]
pub fn normal_pdf(z: f64) -> f64 {
    INV_SQRT_2PI * (-0.5 * z * z).exp()
}

/// `erf(y)` for `|y| ≲ 4` by the all-positive series (no cancellation inside the sum).
fn erf_series(y: f64) -> f64 {
    let a = y.abs();
    let a2 = a * a;
    let mut term = a;
    let mut sum = a;
    let mut n = 0.0_f64;
    while n < 400.0 {
        n += 1.0;
        term *= 2.0 * a2 / (2.0 * n + 1.0);
        sum += term;
        if term <= 1e-17 * sum {
            break;
        }
    }
    let v = TWO_OVER_SQRT_PI * (-a2).exp() * sum;
    if y < 0.0 { -v } else { v }
}

/// Backward evaluation of Laplace's continued fraction for the Mills ratio at `x ≥ 2.5`.
///
/// Returns `(t₀, t₁, t₂)` with `t_{k−1} = x + k / t_k`; then `m(x) = 1/t₀`.
fn mills_denominators(x: f64) -> (f64, f64, f64) {
    let n: usize = if x < 4.0 { 72 } else if x < 8.0 { 40 } else { 24 };
    let mut t = x;
    let mut t1 = x;
    let mut t2 = x;
    for k in (1..=n).rev() {
        t2 = t1;
        t1 = t;
        t = x + k as f64 / t;
    }
    (t, t1, t2)
}

/// `ln Φ(z)` alone (stable for all finite `z`).
pub fn log_normal_cdf(z: f64) -> f64 {
    probit_terms(z).log_cdf
}

/// Standard normal CDF `Φ(z)` (accurate in relative terms in the lower tail until underflow).
pub fn normal_cdf(z: f64) -> f64 {
    probit_terms(z).log_cdf.exp()
}

/// `ln Φ(z)` and its derivatives, stable for every finite `z` (see the module docs).
pub fn probit_terms(z: f64) -> ProbitTerms {
    if z.is_nan() {
        return ProbitTerms { log_cdf: f64::NAN, d1: f64::NAN, d2: f64::NAN, d3: f64::NAN };
    }
    if z <= -2.5 {
        let x = -z;
        if x > 1e150 {
            // r ≈ x, z + r ≈ 1/x; ln Φ ≈ −z²/2 (overflow guard for absurd inputs).
            return ProbitTerms { log_cdf: f64::NEG_INFINITY, d1: x, d2: -1.0, d3: 0.0 };
        }
        let (t0, t1, t2) = mills_denominators(x);
        let r = t0;
        // z + r = (t0 − x) = 1/t1 exactly by the recursion.
        let w = 1.0 / t1;
        // w r − 1 = (t0 − t1)/t1 and t0 − t1 = 1/t1 − 2/t2.
        let wr_minus_1 = (1.0 / t1 - 2.0 / t2) / t1;
        let log_cdf = -0.5 * x * x - LN_SQRT_2PI - t0.ln();
        ProbitTerms { log_cdf, d1: r, d2: -r * w, d3: r * (w * w + wr_minus_1) }
    } else if z < 5.0 {
        let cdf = 0.5 * (1.0 + erf_series(z * std::f64::consts::FRAC_1_SQRT_2));
        let r = normal_pdf(z) / cdf;
        let w = z + r;
        ProbitTerms { log_cdf: cdf.ln(), d1: r, d2: -r * w, d3: r * w * (z + 2.0 * r) - r }
    } else {
        let pdf = normal_pdf(z);
        let q = if z < 40.0 { pdf / mills_denominators(z).0 } else { 0.0 };
        let r = pdf / (1.0 - q);
        let w = z + r;
        ProbitTerms { log_cdf: (-q).ln_1p(), d1: r, d2: -r * w, d3: r * w * (z + 2.0 * r) - r }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn known_values() {
        // Φ(0) = ½, Φ(1) = 0.841344746068543, Φ(−3) = 1.3498980316301e−3, Φ(−10) = 7.61985302416e−24.
        let cases = [
            (0.0, 0.5),
            (1.0, 0.841_344_746_068_542_9),
            (-1.0, 0.158_655_253_931_457_05),
            (-3.0, 1.349_898_031_630_094_6e-3),
            (-2.4, 8.197_535_924_596_131e-3),
            (-2.6, 4.661_188_023_718_75e-3),
            (-10.0, 7.619_853_024_160_527e-24),
            (3.0, 0.998_650_101_968_369_9),
        ];
        for (z, p) in cases {
            let got = normal_cdf(z);
            assert!(((got - p) / p).abs() < 1e-13, "Φ({z}) = {got}, want {p}");
        }
        // ln Φ(−40) = −804.608442013754 (asymptotic region, Φ underflows).
        let l = log_normal_cdf(-40.0);
        assert!((l + 804.608_442_013_754).abs() < 1e-9, "{l}");
        assert!(log_normal_cdf(-1e6).is_finite());
        assert!((log_normal_cdf(9.0) + 1.128_588_405_953e-19).abs() < 1e-30);
    }

    #[test]
    fn derivatives_match_finite_differences_and_are_continuous() {
        let mut z = -30.0;
        while z < 30.0 {
            let t = probit_terms(z);
            let h = 1e-5 * (1.0 + z.abs());
            let p = probit_terms(z + h);
            let m = probit_terms(z - h);
            let fd1 = (p.log_cdf - m.log_cdf) / (2.0 * h);
            let fd2 = (p.d1 - m.d1) / (2.0 * h);
            let fd3 = (p.d2 - m.d2) / (2.0 * h);
            let tol = |a: f64| 1e-6 * (1.0 + a.abs());
            assert!((fd1 - t.d1).abs() < tol(t.d1), "d1 at {z}: {fd1} vs {}", t.d1);
            assert!((fd2 - t.d2).abs() < tol(t.d2), "d2 at {z}: {fd2} vs {}", t.d2);
            assert!((fd3 - t.d3).abs() < tol(t.d3), "d3 at {z}: {fd3} vs {}", t.d3);
            assert!(t.d1 > 0.0 && t.d2 < 0.0 && t.d2 > -1.0);
            z += 0.37;
        }
        // Asymptotics for z → −∞: r ≈ −z, d2 → −1 + 1/z², d3 ≈ −2/z³.
        let t = probit_terms(-1e4);
        assert!((t.d1 - 1e4).abs() < 1e-3);
        assert!((t.d2 + 1.0 - 1e-8).abs() < 1e-12);
        assert!((t.d3 - 2e-12).abs() < 1e-15, "{}", t.d3);
    }
}
