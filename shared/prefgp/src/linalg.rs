//! Dense helpers around faer for the `M × M` matrix `B = I + Λ^½ C Λ^½`.
//!
//! `B` has all eigenvalues ≥ 1 in exact arithmetic (GPML Alg. 3.1), so its Cholesky factor is
//! well conditioned however singular `K` (duplicate outcomes) or `C` (more preferences than
//! outcomes, repeated pairs) may be.  If rounding still breaks the factorisation (only with
//! astronomically large `σ_f/σ_h`), a diagonal jitter is escalated: `10⁻¹²·max diag` up to
//! `10⁻⁴·max diag`; the jitter used is reported.

use faer::dyn_stack::{MemBuffer, MemStack, StackReq};
use faer::linalg::cholesky::llt::factor::{LltRegularization, cholesky_in_place, cholesky_in_place_scratch};
use faer::{MatMut, MatRef, Par};

use crate::PrefGpError;

/// Reusable scratch memory for factorisations and inverses.
#[derive(Default)]
pub(crate) struct Scratch {
    mem: Option<MemBuffer>,
    mem_req: Option<StackReq>,
}

impl Scratch {
    fn stack(&mut self, req: StackReq) -> &mut MemStack {
        let need_new = match (&self.mem, self.mem_req) {
            (Some(_), Some(have)) => have.size_bytes() < req.size_bytes() || have.align_bytes() < req.align_bytes(),
            _ => true,
        };
        if need_new {
            self.mem = Some(MemBuffer::new(req));
            self.mem_req = Some(req);
        }
        match &mut self.mem {
            Some(m) => MemStack::new(m),
            None => unreachable!("buffer allocated above"),
        }
    }
}

/// Writes `B = I + diag(w) C diag(w) + jitter·I` into `b` (column-major, full) and factors it in
/// place (lower triangle holds `L`).  Returns the jitter used.
pub(crate) fn factor_b(
    c: &[f64],
    w: &[f64],
    m: usize,
    b: &mut Vec<f64>,
    scratch: &mut Scratch,
) -> Result<f64, PrefGpError> {
    // Only the lower triangle is written, factored and read afterwards (`solve_l`, `solve_b`,
    // `inverse_b`, `log_det` and faer's factorisation touch nothing above the diagonal), so the
    // buffer is not cleared between the Newton iterations that reuse it.
    b.resize(m * m, 0.0);
    if m == 0 {
        return Ok(0.0);
    }
    let mut max_diag: f64 = 1.0;
    for k in 0..m {
        max_diag = max_diag.max(1.0 + w[k] * w[k] * c[k * m + k]);
    }
    let req = cholesky_in_place_scratch::<f64>(m, Par::Seq, Default::default());
    let mut jitter = 0.0;
    for attempt in 0..6 {
        for j in 0..m {
            let cj = &c[j * m..(j + 1) * m];
            let bj = &mut b[j * m..(j + 1) * m];
            let wj = w[j];
            for i in j..m {
                bj[i] = w[i] * cj[i] * wj;
            }
            bj[j] += 1.0 + jitter;
        }
        if (0..m).any(|j| b[j * m + j..(j + 1) * m].iter().any(|v| !v.is_finite())) {
            return Err(PrefGpError::NonFinite("B = I + Λ^½ C Λ^½"));
        }
        let mat = MatMut::from_column_major_slice_mut(b.as_mut_slice(), m, m);
        let stack = scratch.stack(req);
        match cholesky_in_place(mat, LltRegularization::default(), Par::Seq, stack, Default::default()) {
            Ok(_) => return Ok(jitter),
            Err(_) => {
                jitter = max_diag * 10f64.powi(-12 + 2 * attempt);
            }
        }
    }
    Err(PrefGpError::Factorization { size: m, jitter })
}

/// `ln det B = 2 Σ ln L_kk`.
pub(crate) fn log_det(l: &[f64], m: usize) -> f64 {
    (0..m).map(|k| l[k * m + k].ln()).sum::<f64>() * 2.0
}

/// Solves `L x = rhs` in place.
pub(crate) fn solve_l(l: &[f64], m: usize, rhs: &mut [f64]) {
    if m == 0 {
        return;
    }
    let lm = MatRef::from_column_major_slice(l, m, m);
    let r = MatMut::from_column_major_slice_mut(rhs, m, 1);
    faer::linalg::triangular_solve::solve_lower_triangular_in_place(lm, r, Par::Seq);
}

/// Solves `B x = L Lᵀ x = rhs` in place.
pub(crate) fn solve_b(l: &[f64], m: usize, rhs: &mut [f64]) {
    if m == 0 {
        return;
    }
    let lm = MatRef::from_column_major_slice(l, m, m);
    let mut r = MatMut::from_column_major_slice_mut(rhs, m, 1);
    faer::linalg::triangular_solve::solve_lower_triangular_in_place(lm, r.as_mut(), Par::Seq);
    faer::linalg::triangular_solve::solve_upper_triangular_in_place(lm.transpose(), r, Par::Seq);
}

/// Full symmetric `B⁻¹ = L⁻ᵀ L⁻¹` (column-major) into `out`.
pub(crate) fn inverse_b(l: &[f64], m: usize, out: &mut Vec<f64>, scratch: &mut Scratch) {
    out.clear();
    out.resize(m * m, 0.0);
    if m == 0 {
        return;
    }
    let lm = MatRef::from_column_major_slice(l, m, m);
    let req = faer::linalg::cholesky::llt::inverse::inverse_scratch::<f64>(m, Par::Seq);
    let stack = scratch.stack(req);
    {
        let o = MatMut::from_column_major_slice_mut(out.as_mut_slice(), m, m);
        faer::linalg::cholesky::llt::inverse::inverse(o, lm, Par::Seq, stack);
    }
    // faer writes the lower triangle only.
    for j in 0..m {
        for i in (j + 1)..m {
            out[i * m + j] = out[j * m + i];
        }
    }
}

/// `diag(B⁻¹)`: squared column norms of `L⁻¹` (one triangular inversion, `m³/3` flops).
pub(crate) fn inverse_b_diag(l: &[f64], m: usize, linv: &mut Vec<f64>, out: &mut Vec<f64>) {
    out.clear();
    out.resize(m, 0.0);
    linv.clear();
    linv.resize(m * m, 0.0);
    if m == 0 {
        return;
    }
    let lm = MatRef::from_column_major_slice(l, m, m);
    {
        let d = MatMut::from_column_major_slice_mut(linv.as_mut_slice(), m, m);
        faer::linalg::triangular_inverse::invert_lower_triangular(d, lm, Par::Seq);
    }
    // (B⁻¹)_kk = Σ_i (L⁻¹)_{ik}², only i ≥ k is non-zero (column k of a lower-triangular matrix).
    for (k, o) in out.iter_mut().enumerate() {
        let col = &linv[k * m + k..(k + 1) * m];
        *o = col.iter().map(|v| v * v).sum();
    }
}

/// `y = C x` for a symmetric column-major `C`.
pub(crate) fn symv(c: &[f64], m: usize, x: &[f64], y: &mut [f64]) {
    y.iter_mut().for_each(|v| *v = 0.0);
    for (j, &xj) in x.iter().enumerate().take(m) {
        if xj == 0.0 {
            continue;
        }
        let cj = &c[j * m..(j + 1) * m];
        for (yi, ci) in y.iter_mut().zip(cj) {
            *yi += ci * xj;
        }
    }
}
