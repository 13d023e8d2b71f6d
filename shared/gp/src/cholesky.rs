//! Cholesky factorisation `A + εI = L Lᵀ` of the regularised Gram matrix `K + σ_n² I`.
//!
//! Responsibilities:
//! * the dense O(N³) factorisation (faer's blocked `cholesky_in_place`) with **jitter
//!   escalation**: first `ε = 0`, then `ε = initial · mean(diag A)`, growing `× growth` while
//!   `ε ≤ max · mean(diag A)`; if every attempt fails, [`GpError::NotPositiveDefinite`] carries
//!   the largest jitter tried;
//! * the O(N²) **rank extension** that appends one row/column to an existing factor:
//!   ```text
//!   [A   a]   [L   0] [Lᵀ  l]
//!   [aᵀ  c] = [lᵀ  δ] [0   δ],   l = L⁻¹ a,   δ = sqrt(c + ε − lᵀl)
//!   ```
//!   which is exactly the last row a full refactor would compute;
//! * triangular solves with `L` and `Lᵀ`, `log det`, and the inverse `A⁻¹` (for the marginal
//!   likelihood gradient).
//!
//! A pivot `L_ii²` is accepted only if it is larger than `min_pivot · mean(diag A)`; smaller
//! (or non-finite) pivots count as failure, so a numerically singular matrix escalates the jitter
//! rather than producing a factor with huge entries.

use faer::dyn_stack::{MemBuffer, MemStack, StackReq};
use faer::linalg::cholesky::llt;
use faer::{Accum, ColMut, Mat, MatMut, MatRef, Par};

use crate::GpError;

/// How much diagonal jitter may be added to obtain a factorisation; all values are relative to
/// the mean diagonal of the matrix.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JitterPolicy {
    /// First non-zero jitter tried (relative). Default `1e-10`.
    pub initial: f64,
    /// Growth factor between attempts. Default `10`.
    pub growth: f64,
    /// Largest jitter tried (relative). Default `1e-2`.
    pub max: f64,
    /// Smallest accepted squared pivot (relative). Default `1e-13`.
    pub min_pivot: f64,
}

impl Default for JitterPolicy {
    fn default() -> Self {
        Self { initial: 1e-10, growth: 10.0, max: 1e-2, min_pivot: 1e-13 }
    }
}

/// Lower Cholesky factor `L` with `L Lᵀ = A + jitter·I`, growable by one row/column at a time.
#[derive(Debug, Clone)]
pub struct CholeskyFactor {
    l: Mat<f64>,
    /// Reserved rows/columns of `l` (grown geometrically by [`CholeskyFactor::extend`]).
    cap: usize,
    /// Absolute jitter added to the diagonal.
    jitter: f64,
    /// Scale used for the pivot threshold: mean diagonal of the last full factorisation.
    scale: f64,
    policy: JitterPolicy,
    work: Vec<f64>,
}

impl CholeskyFactor {
    /// The factor of a 0 × 0 matrix.
    pub fn empty(policy: JitterPolicy) -> Self {
        Self { l: Mat::zeros(0, 0), cap: 0, jitter: 0.0, scale: 0.0, policy, work: Vec::new() }
    }

    /// Factorises the symmetric matrix `a` (only its lower triangle is read), escalating the
    /// jitter as described in the module docs.
    pub fn factor(a: MatRef<'_, f64>, policy: JitterPolicy) -> Result<Self, GpError> {
        Self::factor_with_min_jitter(a, policy, 0.0)
    }

    /// Like [`CholeskyFactor::factor`] but never uses less than `min_jitter` (absolute); used
    /// when a previous factorisation of a similar matrix already needed jitter.
    pub fn factor_with_min_jitter(
        a: MatRef<'_, f64>,
        policy: JitterPolicy,
        min_jitter: f64,
    ) -> Result<Self, GpError> {
        Self::factor_into(a, &[], policy, min_jitter, None, &mut None)
    }

    /// [`CholeskyFactor::factor_with_min_jitter`] writing the factor into `storage` (an `N × N`
    /// matrix whose strict upper triangle is zero, e.g. from [`CholeskyFactor::into_storage`];
    /// anything else is replaced by a fresh one) and taking its scratch from `mem` (grown on
    /// demand). `add_diag` (empty, or one value per row) is added to the diagonal of `a` first:
    /// the factor of `a + diag(add_diag)` without forming that matrix (the sums are the ones
    /// forming it would compute). The arithmetic is the same; only copies and allocations are
    /// saved.
    pub(crate) fn factor_into(
        a: MatRef<'_, f64>,
        add_diag: &[f64],
        policy: JitterPolicy,
        min_jitter: f64,
        storage: Option<Mat<f64>>,
        mem: &mut Option<MemBuffer>,
    ) -> Result<Self, GpError> {
        let n = a.nrows();
        assert!(a.ncols() == n, "CholeskyFactor::factor: matrix must be square");
        assert!(add_diag.is_empty() || add_diag.len() == n, "CholeskyFactor::factor_into: add_diag length");
        if n == 0 {
            return Ok(Self::empty(policy));
        }
        let diag = |i: usize| if add_diag.is_empty() { a[(i, i)] } else { a[(i, i)] + add_diag[i] };
        let mut sum = 0.0;
        for i in 0..n {
            sum += diag(i);
        }
        let scale = sum / n as f64;
        if !(scale.is_finite() && scale > 0.0) {
            return Err(GpError::NotPositiveDefinite { jitter: 0.0 });
        }
        let req = llt::factor::cholesky_in_place_scratch::<f64>(n, Par::Seq, Default::default());
        let buf = scratch(mem, req);
        let mut l = match storage {
            Some(l) if l.nrows() == n && l.ncols() == n => l,
            _ => Mat::<f64>::zeros(n, n),
        };
        let max_jitter = policy.max * scale;
        let min_piv = policy.min_pivot * scale;
        let mut jitter = min_jitter.max(0.0);
        loop {
            l.copy_from_triangular_lower(a);
            for i in 0..n {
                l[(i, i)] = diag(i) + jitter;
            }
            let stack = MemStack::new(buf);
            let ok = llt::factor::cholesky_in_place(
                l.as_mut(),
                Default::default(),
                Par::Seq,
                stack,
                Default::default(),
            )
            .is_ok()
                && (0..n).all(|i| {
                    let p = l[(i, i)];
                    p.is_finite() && p * p > min_piv
                });
            if ok {
                for j in 0..n {
                    for i in 0..j {
                        l[(i, j)] = 0.0;
                    }
                }
                return Ok(Self { l, cap: n, jitter, scale, policy, work: Vec::new() });
            }
            let next = if jitter == 0.0 { policy.initial * scale } else { jitter * policy.growth };
            // `!(next > jitter)` also stops on NaN or a growth factor ≤ 1.
            if !(next > jitter) || next > max_jitter * (1.0 + 1e-9) {
                return Err(GpError::NotPositiveDefinite { jitter });
            }
            jitter = next;
        }
    }

    /// The factor's `N × N` storage (lower triangle `L`, upper triangle zero), for reuse by
    /// [`CholeskyFactor::factor_into`].
    pub(crate) fn into_storage(self) -> Mat<f64> {
        self.l
    }

    /// Order `N` of the factor.
    pub fn len(&self) -> usize {
        self.l.nrows()
    }

    /// Whether the factor is 0 × 0.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Absolute jitter `ε` in `L Lᵀ = A + εI`.
    pub fn jitter(&self) -> f64 {
        self.jitter
    }

    /// Jitter policy used by this factor.
    pub fn policy(&self) -> JitterPolicy {
        self.policy
    }

    /// The lower-triangular factor `L` (upper triangle is zero).
    pub fn l(&self) -> MatRef<'_, f64> {
        self.l.as_ref()
    }

    /// Appends one row/column in O(N²): `col = A[0..N, N]`, `diag = A[N, N]` (both without
    /// jitter; the factor's jitter is added). On a too-small pivot the factor is left unchanged
    /// and [`GpError::NotPositiveDefinite`] is returned — the caller should refactor with
    /// escalated jitter.
    pub fn extend(&mut self, col: &[f64], diag: f64) -> Result<(), GpError> {
        let n = self.len();
        if col.len() != n {
            return Err(GpError::DimensionMismatch { what: "extend column", expected: n, got: col.len() });
        }
        self.work.clear();
        self.work.extend_from_slice(col);
        // l = L⁻¹ a
        {
            let work = ColMut::from_slice_mut(&mut self.work[..]);
            faer::linalg::triangular_solve::solve_lower_triangular_in_place(
                self.l.as_ref(),
                work.as_mat_mut(),
                Par::Seq,
            );
        }
        let ll: f64 = self.work.iter().map(|v| v * v).sum();
        let pivot = diag + self.jitter - ll;
        let scale = if n == 0 { diag.abs() } else { self.scale };
        let min_piv = self.policy.min_pivot * scale;
        if !(pivot.is_finite() && pivot > min_piv && self.work.iter().all(|v| v.is_finite())) {
            return Err(GpError::NotPositiveDefinite { jitter: self.jitter });
        }
        if n == 0 {
            self.scale = diag;
        }
        if n + 1 > self.cap {
            let new_cap = (2 * self.cap).max(n + 1).max(16);
            self.l.reserve(new_cap, new_cap);
            self.cap = new_cap;
        }
        self.l.resize_with(n + 1, n + 1, |_, _| 0.0);
        for (j, &v) in self.work.iter().enumerate() {
            self.l[(n, j)] = v;
        }
        self.l[(n, n)] = pivot.sqrt();
        Ok(())
    }

    /// Solves `L x = b` in place (forward substitution).
    pub fn solve_lower_in_place(&self, b: &mut [f64]) {
        assert!(b.len() == self.len(), "solve_lower_in_place: length");
        let col = ColMut::from_slice_mut(b);
        faer::linalg::triangular_solve::solve_lower_triangular_in_place(self.l.as_ref(), col.as_mat_mut(), Par::Seq);
    }

    /// Solves `Lᵀ x = b` in place (back substitution).
    pub fn solve_upper_in_place(&self, b: &mut [f64]) {
        assert!(b.len() == self.len(), "solve_upper_in_place: length");
        let col = ColMut::from_slice_mut(b);
        faer::linalg::triangular_solve::solve_upper_triangular_in_place(
            self.l.as_ref().transpose(),
            col.as_mat_mut(),
            Par::Seq,
        );
    }

    /// Solves `(A + εI) x = b` in place.
    pub fn solve_in_place(&self, b: &mut [f64]) {
        self.solve_lower_in_place(b);
        self.solve_upper_in_place(b);
    }

    /// Solves `L X = B` in place for a matrix right-hand side (blocked, via faer).
    pub fn solve_lower_mat_in_place(&self, b: MatMut<'_, f64>) {
        assert!(b.nrows() == self.len(), "solve_lower_mat_in_place: rows");
        faer::linalg::triangular_solve::solve_lower_triangular_in_place(self.l.as_ref(), b, Par::Seq);
    }

    /// `log det(A + εI) = 2 Σ_i log L_ii`.
    pub fn log_det(&self) -> f64 {
        (0..self.len()).map(|i| self.l[(i, i)].ln()).sum::<f64>() * 2.0
    }

    /// Writes `(A + εI)⁻¹` into `out` (`N × N`); both triangles are filled.
    pub fn inverse_into(&self, out: MatMut<'_, f64>) {
        self.inverse_into_with(out, &mut None);
    }

    /// [`CholeskyFactor::inverse_into`] with its scratch from `mem` (grown on demand); `out`'s
    /// previous contents are not read.
    pub(crate) fn inverse_into_with(&self, mut out: MatMut<'_, f64>, mem: &mut Option<MemBuffer>) {
        let n = self.len();
        assert!(out.nrows() == n && out.ncols() == n, "inverse_into: shape");
        if n == 0 {
            return;
        }
        let buf = scratch(mem, llt::inverse::inverse_scratch::<f64>(n, Par::Seq));
        let stack = MemStack::new(buf);
        llt::inverse::inverse(out.as_mut(), self.l.as_ref(), Par::Seq, stack);
        for j in 0..n {
            for i in 0..j {
                out[(i, j)] = out[(j, i)];
            }
        }
    }
}

/// `mem`, replaced by a buffer of `req` if it is missing or too small.
fn scratch(mem: &mut Option<MemBuffer>, req: StackReq) -> &mut MemBuffer {
    let fits = mem.as_ref().is_some_and(|m| m.len() >= req.size_bytes() + req.align_bytes());
    if !fits {
        *mem = Some(MemBuffer::new(req));
    }
    match mem {
        Some(m) => m,
        None => unreachable!("set above"),
    }
}

/// `C = A Bᵀ` helper used by the GP (dense GEMM through faer, sequential).
pub(crate) fn matmul_abt(dst: MatMut<'_, f64>, a: MatRef<'_, f64>, b: MatRef<'_, f64>) {
    faer::linalg::matmul::matmul(dst, Accum::Replace, a, b.transpose(), 1.0, Par::Seq);
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `factor_into(a, d)` is the factor of the formed `a + diag(d)` bit for bit, with fresh or
    /// reused storage, with and without escalated jitter.
    #[test]
    fn factor_into_with_added_diagonal_is_bit_identical_to_forming_the_matrix() {
        let n = 30;
        let x: Vec<f64> = (0..n).map(|i| (i as f64 * 0.37).sin()).collect();
        // A Gram matrix with two equal points: singular without the diagonal.
        let a = Mat::<f64>::from_fn(n, n, |i, j| {
            let (xi, xj) = (if i == 1 { x[0] } else { x[i] }, if j == 1 { x[0] } else { x[j] });
            (-0.5 * (xi - xj) * (xi - xj)).exp()
        });
        let mut storage = None;
        let mut mem = None;
        for s in [0.1, 1e-9, 0.0] {
            let d: Vec<f64> = (0..n).map(|i| s * s + 1e-3 * (i % 3) as f64 * s).collect();
            let mut formed = a.clone();
            for i in 0..n {
                formed[(i, i)] += d[i];
            }
            let want = CholeskyFactor::factor(formed.as_ref(), JitterPolicy::default()).unwrap();
            let got = CholeskyFactor::factor_into(a.as_ref(), &d, JitterPolicy::default(), 0.0, storage.take(), &mut mem).unwrap();
            assert_eq!(want.jitter().to_bits(), got.jitter().to_bits(), "s = {s}: jitter");
            for j in 0..n {
                for i in 0..n {
                    assert_eq!(want.l()[(i, j)].to_bits(), got.l()[(i, j)].to_bits(), "s = {s}: L[{i},{j}]");
                }
            }
            if s == 0.0 {
                assert!(got.jitter() > 0.0, "the singular case must need jitter");
            }
            storage = Some(got.into_storage());
        }
    }
}
