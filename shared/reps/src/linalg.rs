//! Small dense linear algebra on row-major slices (n ≤ 32), allocation-free.
//!
//! The matrices of this crate are tiny (at most 32 × 32), so hand-written Cholesky and triangular
//! solves on caller-provided buffers beat a general library call; faer is used only for the
//! symmetric eigendecomposition of the covariance floor ([`floor_covariance`]).

use crate::error::{RepsError, Result};

/// In-place lower Cholesky factorisation A = L Lᵀ of a symmetric n × n matrix (row-major; only
/// the lower triangle is read). On success the lower triangle holds L and the strict upper
/// triangle is zeroed. Returns `false` if a pivot is not positive and finite.
pub(crate) fn cholesky_in_place(a: &mut [f64], n: usize) -> bool {
    for j in 0..n {
        let mut d = a[j * n + j];
        for k in 0..j {
            d -= a[j * n + k] * a[j * n + k];
        }
        if !(d > 0.0 && d.is_finite()) {
            return false;
        }
        let ljj = d.sqrt();
        a[j * n + j] = ljj;
        let inv = 1.0 / ljj;
        for i in j + 1..n {
            let mut s = a[i * n + j];
            for k in 0..j {
                s -= a[i * n + k] * a[j * n + k];
            }
            a[i * n + j] = s * inv;
        }
        for k in j + 1..n {
            a[j * n + k] = 0.0;
        }
    }
    true
}

/// Solves L y = b in place (L lower, row-major n × n).
pub(crate) fn forward_solve(l: &[f64], n: usize, b: &mut [f64]) {
    for i in 0..n {
        let mut s = b[i];
        for k in 0..i {
            s -= l[i * n + k] * b[k];
        }
        b[i] = s / l[i * n + i];
    }
}

/// Solves (L Lᵀ) X = B in place for B row-major n × m (m right-hand sides).
pub(crate) fn chol_solve_multi(l: &[f64], n: usize, b: &mut [f64], m: usize) {
    // Forward: L Y = B.
    for i in 0..n {
        for k in 0..i {
            let lik = l[i * n + k];
            if lik != 0.0 {
                let (head, tail) = b.split_at_mut(i * m);
                let bk = &head[k * m..k * m + m];
                for (x, &y) in tail[..m].iter_mut().zip(bk) {
                    *x -= lik * y;
                }
            }
        }
        let inv = 1.0 / l[i * n + i];
        for x in &mut b[i * m..i * m + m] {
            *x *= inv;
        }
    }
    // Backward: Lᵀ X = Y.
    for i in (0..n).rev() {
        for k in i + 1..n {
            let lki = l[k * n + i];
            if lki != 0.0 {
                let (head, tail) = b.split_at_mut(k * m);
                let bk = &tail[..m];
                for (x, &y) in head[i * m..i * m + m].iter_mut().zip(bk) {
                    *x -= lki * y;
                }
            }
        }
        let inv = 1.0 / l[i * n + i];
        for x in &mut b[i * m..i * m + m] {
            *x *= inv;
        }
    }
}

/// log det(L Lᵀ) = 2 Σ log L_ii.
pub(crate) fn log_det_from_chol(l: &[f64], n: usize) -> f64 {
    (0..n).map(|i| l[i * n + i].ln()).sum::<f64>() * 2.0
}

/// Copies the lower triangle of a row-major n × n matrix into the upper one.
pub(crate) fn symmetrize_from_lower(a: &mut [f64], n: usize) {
    for i in 0..n {
        for j in i + 1..n {
            a[i * n + j] = a[j * n + i];
        }
    }
}

/// Raises Σ so that Σ ⪰ F = L_F L_Fᵀ in the Loewner order, changing Σ as little as possible in the
/// metric of F: with M = L_F⁻¹ Σ L_F⁻ᵀ = U Λ Uᵀ, every eigenvalue λ_k < 1 is replaced by 1 and
/// Σ ← L_F U max(Λ, I) Uᵀ L_Fᵀ. Directions where Σ already exceeds the floor are untouched.
///
/// `sigma` is row-major n × n (symmetric), `floor_chol` the lower Cholesky factor of F.
/// Returns whether any eigenvalue was raised.
pub(crate) fn floor_covariance(sigma: &mut [f64], floor_chol: &[f64], n: usize) -> Result<bool> {
    clamp_covariance(sigma, floor_chol, n, Bound::Floor)
}

/// Lowers Σ so that Σ ⪯ C = L_C L_Cᵀ in the Loewner order, the mirror of [`floor_covariance`]:
/// every eigenvalue λ_k > 1 of M = L_C⁻¹ Σ L_C⁻ᵀ is replaced by 1, directions below the ceiling
/// untouched. Returns whether any eigenvalue was lowered.
pub(crate) fn ceil_covariance(sigma: &mut [f64], ceiling_chol: &[f64], n: usize) -> Result<bool> {
    clamp_covariance(sigma, ceiling_chol, n, Bound::Ceiling)
}

#[derive(Clone, Copy, PartialEq)]
enum Bound {
    Floor,
    Ceiling,
}

fn clamp_covariance(sigma: &mut [f64], floor_chol: &[f64], n: usize, bound: Bound) -> Result<bool> {
    // M = L⁻¹ Σ L⁻ᵀ: solve column by column, then rows.
    let mut m = sigma.to_vec();
    // Left: L⁻¹ Σ (apply forward solve to each column).
    let mut col = vec![0.0; n];
    for j in 0..n {
        for i in 0..n {
            col[i] = m[i * n + j];
        }
        forward_solve(floor_chol, n, &mut col);
        for i in 0..n {
            m[i * n + j] = col[i];
        }
    }
    // Right: (L⁻¹ (L⁻¹ Σ)ᵀ)ᵀ; (L⁻¹Σ) L⁻ᵀ row i = L⁻¹ applied to row i.
    for i in 0..n {
        forward_solve(floor_chol, n, &mut m[i * n..i * n + n]);
    }
    let mat = faer::Mat::<f64>::from_fn(n, n, |i, j| 0.5 * (m[i * n + j] + m[j * n + i]));
    let evd = mat
        .self_adjoint_eigen(faer::Side::Lower)
        .map_err(|_| RepsError::Eigen { what: match bound { Bound::Floor => "covariance floor", Bound::Ceiling => "covariance ceiling" } })?;
    let u = evd.U();
    let s = evd.S().column_vector();
    let mut raised = false;
    let lam: Vec<f64> = (0..n)
        .map(|k| {
            let v = s[k];
            let outside = match bound {
                Bound::Floor => v < 1.0,
                Bound::Ceiling => v > 1.0,
            };
            if outside || !v.is_finite() {
                raised = true;
                1.0
            } else {
                v
            }
        })
        .collect();
    if !raised {
        return Ok(false);
    }
    // M' = U Λ' Uᵀ, then Σ = L M' Lᵀ.
    let mut mp = vec![0.0; n * n];
    for i in 0..n {
        for j in 0..=i {
            let mut acc = 0.0;
            for k in 0..n {
                acc += u[(i, k)] * lam[k] * u[(j, k)];
            }
            mp[i * n + j] = acc;
            mp[j * n + i] = acc;
        }
    }
    // T = L M'
    let mut t = vec![0.0; n * n];
    for i in 0..n {
        for j in 0..n {
            let mut acc = 0.0;
            for k in 0..=i {
                acc += floor_chol[i * n + k] * mp[k * n + j];
            }
            t[i * n + j] = acc;
        }
    }
    // Σ = T Lᵀ
    for i in 0..n {
        for j in 0..=i {
            let mut acc = 0.0;
            for k in 0..=j {
                acc += t[i * n + k] * floor_chol[j * n + k];
            }
            sigma[i * n + j] = acc;
            sigma[j * n + i] = acc;
        }
    }
    Ok(true)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cholesky_and_solve_roundtrip() {
        let a = [4.0, 2.0, 0.4, 2.0, 5.0, 1.0, 0.4, 1.0, 3.0];
        let mut l = a;
        assert!(cholesky_in_place(&mut l, 3));
        let mut b = [1.0, 2.0, 3.0, -1.0, 0.5, 2.0];
        let b0 = b;
        chol_solve_multi(&l, 3, &mut b, 2);
        for c in 0..2 {
            for i in 0..3 {
                let r: f64 = (0..3).map(|k| a[i * 3 + k] * b[k * 2 + c]).sum();
                assert!((r - b0[i * 2 + c]).abs() < 1e-12);
            }
        }
        assert!(!cholesky_in_place(&mut [1.0, 2.0, 2.0, 1.0], 2));
    }

    #[test]
    fn floor_raises_only_small_directions() {
        // Σ = diag(4, 0.01), floor = I·0.25 → diag(4, 0.25)
        let mut s = [4.0, 0.0, 0.0, 0.01];
        let f = [0.5, 0.0, 0.0, 0.5];
        assert!(floor_covariance(&mut s, &f, 2).unwrap());
        assert!((s[0] - 4.0).abs() < 1e-12 && (s[3] - 0.25).abs() < 1e-12 && s[1].abs() < 1e-12);
    }
}

