//! Prediction (paper Eqs. 4, 5): with `α = K_y⁻¹ (y − m)` and `K_y = L Lᵀ`,
//!
//! ```text
//! µ_R(x_*)  = m + k_*ᵀ α
//! σ_R²(x_*) = k_** − ‖L⁻¹ k_*‖²     (latent: no σ_n²)
//! ```
//!
//! one point at a time ([`GpRegression::predict`]) or in blocks with one GEMM and one blocked
//! triangular solve per block ([`GpRegression::predict_batch`]).
//!
//! **Fast path** (opt-in, [`PredictScratch::fast`]): the kernel values by
//! [`exp_nonpositive_fma`] with the `r²` and mean sums as fused multiply-adds (≈ half the
//! element-wise pass's operations; the values differ from the default's in the last bits),
//! the variance sums down each contiguous column, and the triangular solve below.
//!
//! **Solve by inverted diagonal blocks** (in the fast path). With `L`
//! partitioned into `b × b` diagonal blocks `L_ii` (`b = SOLVE_BLOCK = 32`), `V = L⁻¹ K_*ᵀ` is
//!
//! ```text
//! V_i = L_ii⁻¹ (K_i − Σ_{j<i} L_ij V_j)
//! ```
//!
//! evaluated block row by block row (left-looking): one GEMM `T_i = K_i − L_{i,<i} V_{<i}` with
//! all rows of `V` already solved, then `V_i = L_ii⁻¹ T_i`, a dense `b × b` product with the
//! block's inverse (formed once per call, `N b²/3` flops), instead of faer's halving recursion
//! down to `4 × 4` blocks of small GEMMs. Every flop then runs in a GEMM kernel; `N b m` flops
//! of the products with `L_ii⁻¹` are extra (a dense product with a triangular matrix).
//! (Measured at N = 500 over 256 columns: this order 3.98–4.05 ms, the same blocks in faer's
//! halving order 4.18–4.36 ms, faer's solve 4.36 ms; 48 as the block size alike, 64–128
//! slower.) `K_*ᵀ` and `V` live in two buffers, so no block
//! is copied. The rounding differs from the substitution's by `O(κ(L_ii) ε)` relative per
//! block; the test `fast_path_matches_the_default_one` bounds the differences of the means
//! and variances.

use faer::{Accum, MatMut, MatRef, Par};

use super::GpRegression;
use crate::cholesky::matmul_abt;
use crate::kernel::{exp_nonpositive, exp_nonpositive_fma};
use crate::GpError;


/// Posterior of the latent reward at one point (Eqs. 4, 5).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Prediction {
    /// `µ_R(x_*)`.
    pub mean: f64,
    /// `σ_R²(x_*)` of the latent function (without `σ_n²`), clamped at 0.
    pub variance: f64,
}

impl Prediction {
    /// `σ_R(x_*)`.
    pub fn std(&self) -> f64 {
        self.variance.sqrt()
    }
}

/// Reusable buffers for [`GpRegression::predict_batch`]; they grow on first use and are then
/// reused, so a steady-state prediction loop does not allocate.
#[derive(Debug, Clone)]
pub struct PredictScratch {
    chunk: usize,
    kt: Vec<f64>,
    zq: Vec<f64>,
    qn: Vec<f64>,
    /// [`PredictScratch::fast`]: `V` (`N × chunk`) beside `kt`, and the inverted diagonal
    /// blocks `L_ii⁻¹` (each `w × w` column-major at `(i·b²)..`).
    fast: bool,
    v: Vec<f64>,
    dinv: Vec<f64>,
}

/// Size `b` of the diagonal blocks the blocked solve inverts (module docs): large enough that
/// the products with `L_ii⁻¹` run in GEMM kernels, small enough that their extra `N b m` flops
/// stay ≈ 6 % of the solve's `N² m` at `N = 500` (16–48 measured within 1 % of each other).
const SOLVE_BLOCK: usize = 32;

impl Default for PredictScratch {
    fn default() -> Self {
        Self::new()
    }
}

impl PredictScratch {
    /// Empty scratch processing queries in blocks of 512.
    pub fn new() -> Self {
        Self::with_chunk(512)
    }

    /// Empty scratch processing queries in blocks of `chunk` (≥ 1); memory is
    /// `8·chunk·(N + D + 1)` bytes.
    pub fn with_chunk(chunk: usize) -> Self {
        Self { chunk: chunk.max(1), kt: Vec::new(), zq: Vec::new(), qn: Vec::new(), fast: false, v: Vec::new(), dinv: Vec::new() }
    }

    /// Opt-in fast path (module docs): fused multiply-adds in the kernel pass and the solve
    /// by inverted diagonal blocks, blocks of 256 queries (two `N × 256` buffers stay in L2
    /// at `N = 500`; 128–256 measured alike, 512 slower); memory
    /// `8·(256·(2N + D + 1) + N b)` bytes. The same model at different rounding (the test
    /// `fast_path_matches_the_default_one` states the tolerance); the default keeps the bits
    /// the gating's GP-UCB has always had.
    pub fn fast() -> Self {
        Self::fast_with_chunk(256)
    }

    /// [`PredictScratch::fast`] with blocks of `chunk` (≥ 1) queries.
    pub fn fast_with_chunk(chunk: usize) -> Self {
        Self { fast: true, ..Self::with_chunk(chunk) }
    }
}

impl GpRegression {
    /// Posterior mean and latent variance at `x` (Eqs. 4, 5). Allocates one length-`N`
    /// vector; use [`GpRegression::predict_batch`] in loops.
    ///
    /// # Panics
    /// If `x.len() != self.dim()` (see [`GpRegression::try_predict`] for a checked variant).
    pub fn predict(&self, x: &[f64]) -> Prediction {
        assert_eq!(x.len(), self.dim, "GpRegression::predict: input length must equal dim()");
        let mut k = vec![0.0; self.len()];
        self.kernel.cross_into(&self.x, x, &mut k);
        let w = self.weights();
        let mean = w.mean + k.iter().zip(&w.alpha).map(|(a, b)| a * b).sum::<f64>();
        self.chol.solve_lower_in_place(&mut k);
        let v: f64 = k.iter().map(|a| a * a).sum();
        Prediction { mean, variance: (self.kernel.variance() - v).max(0.0) }
    }

    /// Checked [`GpRegression::predict`].
    pub fn try_predict(&self, x: &[f64]) -> Result<Prediction, GpError> {
        if x.len() != self.dim {
            return Err(GpError::DimensionMismatch { what: "x", expected: self.dim, got: x.len() });
        }
        Ok(self.predict(x))
    }

    /// Batched prediction of the row-major query points `xs_row_major` (`M × D`) into
    /// `means[M]` and `variances[M]` (latent variances, Eq. 5).
    ///
    /// Per block of queries: `K_*ᵀ` (N × block) via one GEMM of the scaled inputs and
    /// `‖z_i − z_j‖² = ‖z_i‖² + ‖z_j‖² − 2 z_iᵀz_j`, then one blocked triangular solve
    /// `V = L⁻¹K_*ᵀ`; `σ² = σ_f² − colsum(V∘V)`. No allocation once `scratch` has grown.
    pub fn predict_batch(
        &self,
        xs_row_major: &[f64],
        means: &mut [f64],
        variances: &mut [f64],
        scratch: &mut PredictScratch,
    ) -> Result<(), GpError> {
        let d = self.dim;
        if !xs_row_major.len().is_multiple_of(d) {
            return Err(GpError::DimensionMismatch {
                what: "xs_row_major (multiple of dim)",
                expected: (xs_row_major.len() / d) * d,
                got: xs_row_major.len(),
            });
        }
        let m = xs_row_major.len() / d;
        if means.len() != m {
            return Err(GpError::DimensionMismatch { what: "means", expected: m, got: means.len() });
        }
        if variances.len() != m {
            return Err(GpError::DimensionMismatch { what: "variances", expected: m, got: variances.len() });
        }
        let n = self.len();
        let s2 = self.kernel.variance();
        if n == 0 {
            means.fill(self.weights().mean);
            variances.fill(s2);
            return Ok(());
        }
        let chunk = scratch.chunk.min(m.max(1));
        if scratch.kt.len() < n * chunk {
            scratch.kt.resize(n * chunk, 0.0);
        }
        if scratch.zq.len() < chunk * d {
            scratch.zq.resize(chunk * d, 0.0);
        }
        if scratch.qn.len() < chunk {
            scratch.qn.resize(chunk, 0.0);
        }
        if scratch.fast {
            if scratch.v.len() < n * chunk {
                scratch.v.resize(n * chunk, 0.0);
            }
            invert_diagonal_blocks(self.chol.l(), &mut scratch.dinv);
        }
        let ztrain = MatRef::from_row_major_slice(&self.z, n, d);
        let mut start = 0;
        while start < m {
            let mc = chunk.min(m - start);
            let q = &xs_row_major[start * d..(start + mc) * d];
            for j in 0..mc {
                let row = &q[j * d..(j + 1) * d];
                let out = &mut scratch.zq[j * d..(j + 1) * d];
                let mut s = 0.0;
                for dd in 0..d {
                    let v = (row[dd] - self.offset[dd]) / self.hyper.lengthscales[dd];
                    out[dd] = v;
                    s += v * v;
                }
                scratch.qn[j] = s;
            }
            let zq = MatRef::from_row_major_slice(&scratch.zq[..mc * d], mc, d);
            {
                let kt = MatMut::from_column_major_slice_mut(&mut scratch.kt[..n * mc], n, mc);
                matmul_abt(kt, ztrain, zq);
            }
            let w = self.weights();
            let (kt, qn, mu) = (&mut scratch.kt[..n * mc], &scratch.qn[..mc], &mut means[start..start + mc]);
            if scratch.fast {
                kernel_and_means_fma(kt, qn, &self.znorm, s2, &w.alpha, w.mean, mu);
                let kt = MatMut::from_column_major_slice_mut(&mut scratch.kt[..n * mc], n, mc);
                let v = MatMut::from_column_major_slice_mut(&mut scratch.v[..n * mc], n, mc);
                solve_by_inverted_blocks(self.chol.l(), &scratch.dinv, kt, v);
                variances_by_columns(&scratch.v[..n * mc], s2, &mut variances[start..start + mc]);
            } else {
                kernel_and_means(kt, qn, &self.znorm, s2, &w.alpha, w.mean, mu);
                let kt = MatMut::from_column_major_slice_mut(&mut scratch.kt[..n * mc], n, mc);
                self.chol.solve_lower_mat_in_place(kt);
                variances_from_solve(&scratch.kt[..n * mc], s2, &mut variances[start..start + mc]);
            }
            start += mc;
        }
        Ok(())
    }
}

/// `L_ii⁻¹` of every diagonal block (rows `i·b .. min((i+1)·b, N)`, `b = SOLVE_BLOCK`) of the
/// lower-triangular `l` into `out` (resized to `⌈N/b⌉ b²`; block `i` column-major with leading
/// dimension `w_i` at `i·b²`, its strict upper triangle zero), each by faer's triangular
/// solve against the identity: `N b²/3` flops.
fn invert_diagonal_blocks(l: MatRef<'_, f64>, out: &mut Vec<f64>) {
    let (n, b) = (l.nrows(), SOLVE_BLOCK);
    let blocks = n.div_ceil(b);
    out.resize(blocks * b * b, 0.0);
    for i in 0..blocks {
        let (r0, w) = (i * b, b.min(n - i * b));
        let mut inv = MatMut::from_column_major_slice_mut(&mut out[i * b * b..i * b * b + w * w], w, w);
        inv.fill(0.0);
        for k in 0..w {
            inv[(k, k)] = 1.0;
        }
        faer::linalg::triangular_solve::solve_lower_triangular_in_place(l.submatrix(r0, r0, w, w), inv, Par::Seq);
    }
}

/// `V = L⁻¹ K` block row by block row (left-looking; module docs): for each diagonal block `i`
/// (rows `r_i .. r_i + w_i`), one GEMM `K_i −= L_{i,<i} V_{<i}` with every row of `V` above it,
/// then `V_i = L_ii⁻¹ K_i`. `k` is overwritten by the updated right-hand sides; `dinv` is
/// [`invert_diagonal_blocks`] of `l`.
fn solve_by_inverted_blocks(l: MatRef<'_, f64>, dinv: &[f64], mut k: MatMut<'_, f64>, mut v: MatMut<'_, f64>) {
    let (n, b) = (l.nrows(), SOLVE_BLOCK);
    for i in 0..n.div_ceil(b) {
        let (r0, w) = (i * b, b.min(n - i * b));
        if r0 > 0 {
            let (v_done, _) = v.as_mut().split_at_row_mut(r0);
            faer::linalg::matmul::matmul(k.as_mut().subrows_mut(r0, w), Accum::Add, l.submatrix(r0, 0, w, r0), v_done.as_ref(), -1.0, Par::Seq);
        }
        let inv = MatRef::from_column_major_slice(&dinv[i * b * b..i * b * b + w * w], w, w);
        faer::linalg::matmul::matmul(v.as_mut().subrows_mut(r0, w), Accum::Replace, inv, k.as_ref().subrows(r0, w), 1.0, Par::Seq);
    }
}

/// `σ²_j = max(σ_f² − ‖V_j‖², 0)` with each column's sum of squares in eight interleaved partial
/// fused sums down the contiguous column (the fast path; another summation order than
/// [`variances_from_solve_generic`]).
#[inline(always)]
fn variances_by_columns_generic(v: &[f64], s2: f64, variances: &mut [f64]) {
    let n = v.len() / variances.len().max(1);
    for (col, var) in v.chunks_exact(n.max(1)).zip(variances.iter_mut()) {
        *var = (s2 - dot_fma(col, col)).max(0.0);
    }
}

/// Column blocks of this many queries share the loads of `α` (or of nothing, for the squares) in
/// the column sums: eight independent running sums instead of one, each over `i = 0, 1, …` in
/// order, so every sum is the one a single loop would form, bit for bit.
const LANES: usize = 8;

/// `out_j = Σ_i term(i, c_j[i])` for the length-`n` columns `c_j` of `cols` (column-major),
/// each sum formed left to right from `−0.0` exactly as `Iterator::sum` does, [`LANES`] columns
/// at a time (independent dependency chains, so the additions' latency overlaps).
#[inline(always)]
#[allow(clippy::needless_range_loop)] // `i` indexes eight columns and `term` at once
fn column_sums(cols: &[f64], n: usize, term: impl Fn(usize, f64) -> f64, out: &mut [f64]) {
    let m = out.len();
    debug_assert_eq!(cols.len(), n * m);
    let mut j = 0;
    while j + LANES <= m {
        let c: [&[f64]; LANES] = std::array::from_fn(|k| &cols[(j + k) * n..(j + k + 1) * n]);
        let mut acc = [-0.0f64; LANES];
        for i in 0..n {
            for k in 0..LANES {
                acc[k] += term(i, c[k][i]);
            }
        }
        out[j..j + LANES].copy_from_slice(&acc);
        j += LANES;
    }
    for (jj, o) in out.iter_mut().enumerate().skip(j) {
        let mut s = -0.0;
        for (i, &v) in cols[jj * n..(jj + 1) * n].iter().enumerate() {
            s += term(i, v);
        }
        *o = s;
    }
}

/// In place on the `N × m` block `kt` of inner products `z_iᵀ z_*j`:
/// `k_ij = σ_f² exp(−½ max(‖z_i‖² + ‖z_*j‖² − 2 z_iᵀ z_*j, 0))`, then
/// `µ_j = m + Σ_i k_ij α_i`. The element-wise pass is branch-free ([`exp_nonpositive`]) and
/// vectorises; the sums are [`column_sums`]. Same operations in the same order as one scalar
/// loop per query (no fused multiply-add is formed), so the result does not depend on the CPU
/// features [`simd`] finds.
#[inline(always)]
fn kernel_and_means_generic(
    kt: &mut [f64],
    qn: &[f64],
    znorm: &[f64],
    s2: f64,
    alpha: &[f64],
    mean: f64,
    means: &mut [f64],
) {
    let n = znorm.len();
    for (col, &q) in kt.chunks_exact_mut(n).zip(qn) {
        for (v, &zn) in col.iter_mut().zip(znorm) {
            let r2 = (zn + q - 2.0 * *v).max(0.0);
            *v = s2 * exp_nonpositive(-0.5 * r2);
        }
    }
    column_sums(kt, n, |i, v| v * alpha[i], means);
    for mu in means.iter_mut() {
        *mu += mean;
    }
}

/// [`kernel_and_means_generic`] with fused multiply-adds: `r² = max(fma(−2, v, ‖z_i‖² + ‖z_*j‖²), 0)`,
/// `k = σ_f² · exp_nonpositive_fma(−½ r²)`, and `µ_j` summed down each column in eight
/// interleaved fused partial sums ([`dot_fma`]; the fast path).
#[inline(always)]
fn kernel_and_means_fma_generic(
    kt: &mut [f64],
    qn: &[f64],
    znorm: &[f64],
    s2: f64,
    alpha: &[f64],
    mean: f64,
    means: &mut [f64],
) {
    let n = znorm.len();
    for ((col, &q), mu) in kt.chunks_exact_mut(n).zip(qn).zip(means.iter_mut()) {
        for (v, &zn) in col.iter_mut().zip(znorm) {
            let r2 = (-2.0f64).mul_add(*v, zn + q).max(0.0);
            *v = s2 * exp_nonpositive_fma(-0.5 * r2);
        }
        *mu = mean + dot_fma(col, alpha);
    }
}

/// `Σ_i a_i b_i` in [`LANES`] interleaved fused partial sums (the loop vectorises), then the
/// remainder.
#[inline(always)]
fn dot_fma(a: &[f64], b: &[f64]) -> f64 {
    let mut acc = [0.0f64; LANES];
    let (ca, cb) = (a.chunks_exact(LANES), b.chunks_exact(LANES));
    let tail = ca.remainder().iter().zip(cb.remainder()).fold(0.0, |s, (x, y)| x.mul_add(*y, s));
    for (x, y) in ca.zip(cb) {
        for k in 0..LANES {
            acc[k] = x[k].mul_add(y[k], acc[k]);
        }
    }
    acc.iter().sum::<f64>() + tail
}

/// `σ²_j = max(σ_f² − Σ_i V_ij², 0)` from the block `V = L⁻¹ K_*ᵀ` (column-major, `N × m`).
#[inline(always)]
fn variances_from_solve_generic(v: &[f64], s2: f64, variances: &mut [f64]) {
    let n = v.len() / variances.len().max(1);
    column_sums(v, n, |_, a| a * a, variances);
    for var in variances.iter_mut() {
        *var = (s2 - *var).max(0.0);
    }
}

/// Runs `$generic(args…)` in a build for AVX-512 or AVX2 when the CPU has it (the same code,
/// wider vectors; results are bit-identical, see [`kernel_and_means_generic`]).
///
/// `simd!(fma name, …)` is the same for code with `f64::mul_add`: builds for AVX-512 and for
/// AVX2 with FMA (where `mul_add` is one instruction), else the generic build, whose `mul_add`
/// is the C library's `fma` (slow, the same results).
macro_rules! simd {
    ($name:ident, $generic:ident, $args:tt) => {
        simd!(@build $name, $generic, "avx512f", "avx2", [], $args);
    };
    (fma $name:ident, $generic:ident, $args:tt) => {
        simd!(@build $name, $generic, "avx512f,fma", "avx2,fma", ["fma"], $args);
    };
    (@build $name:ident, $generic:ident, $f512:literal, $f2:literal, [$($extra:tt),*], ($($arg:ident: $ty:ty),*)) => {
        fn $name($($arg: $ty),*) {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = $f512)]
                unsafe fn avx512($($arg: $ty),*) {
                    $generic($($arg),*)
                }
                #[target_feature(enable = $f2)]
                unsafe fn avx2($($arg: $ty),*) {
                    $generic($($arg),*)
                }
                if std::arch::is_x86_feature_detected!("avx512f") $(&& std::arch::is_x86_feature_detected!($extra))* {
                    // SAFETY: the CPU has the features the function is compiled for.
                    return unsafe { avx512($($arg),*) };
                }
                if std::arch::is_x86_feature_detected!("avx2") $(&& std::arch::is_x86_feature_detected!($extra))* {
                    // SAFETY: as above.
                    return unsafe { avx2($($arg),*) };
                }
            }
            $generic($($arg),*)
        }
    };
}

simd!(fma kernel_and_means_fma, kernel_and_means_fma_generic,
    (kt: &mut [f64], qn: &[f64], znorm: &[f64], s2: f64, alpha: &[f64], mean: f64, means: &mut [f64]));
simd!(kernel_and_means, kernel_and_means_generic,
    (kt: &mut [f64], qn: &[f64], znorm: &[f64], s2: f64, alpha: &[f64], mean: f64, means: &mut [f64]));
simd!(variances_from_solve, variances_from_solve_generic, (v: &[f64], s2: f64, variances: &mut [f64]));
simd!(fma variances_by_columns, variances_by_columns_generic, (v: &[f64], s2: f64, variances: &mut [f64]));

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{GpConfig, Hyper};

    /// The block loop before the vectorised passes: one scalar loop per query for the kernel
    /// values and the mean, one per query for the variance.
    fn predict_batch_scalar(gp: &GpRegression, xs: &[f64], means: &mut [f64], variances: &mut [f64]) {
        let (n, d) = (gp.len(), gp.dim);
        let s2 = gp.kernel.variance();
        let m = xs.len() / d;
        let mut kt = vec![0.0; n * m];
        let mut zq = vec![0.0; m * d];
        let mut qn = vec![0.0; m];
        for j in 0..m {
            qn[j] = gp.scaled_row(&xs[j * d..(j + 1) * d], &mut zq[j * d..(j + 1) * d]);
        }
        let ztrain = MatRef::from_row_major_slice(&gp.z, n, d);
        matmul_abt(
            MatMut::from_column_major_slice_mut(&mut kt, n, m),
            ztrain,
            MatRef::from_row_major_slice(&zq, m, d),
        );
        let w = gp.weights();
        for j in 0..m {
            let col = &mut kt[j * n..(j + 1) * n];
            for (v, &zn) in col.iter_mut().zip(&gp.znorm) {
                let r2 = (zn + qn[j] - 2.0 * *v).max(0.0);
                *v = s2 * exp_nonpositive(-0.5 * r2);
            }
            let mu: f64 = col.iter().zip(&w.alpha).map(|(v, a)| v * a).sum();
            means[j] = w.mean + mu;
        }
        gp.chol.solve_lower_mat_in_place(MatMut::from_column_major_slice_mut(&mut kt, n, m));
        for j in 0..m {
            let v: f64 = kt[j * n..(j + 1) * n].iter().map(|a| a * a).sum();
            variances[j] = (s2 - v).max(0.0);
        }
    }

    /// `predict_batch` (eight-column sums, SIMD builds of the element-wise pass) returns the
    /// scalar loops' means and variances bit for bit, for block sizes that leave a remainder
    /// of columns, with queries on a training point and far from all data (kernel values 0:
    /// the sums of signed zeros).
    #[test]
    fn predict_batch_is_bit_identical_to_the_scalar_loops() {
        let (n, d, m) = (61, 4, 29);
        let mut state = 0x2545f4914f6cdd1du64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64 * 4.0 - 2.0
        };
        let x: Vec<f64> = (0..n * d).map(|_| next()).collect();
        let y: Vec<f64> = (0..n).map(|_| next()).collect();
        let mut q: Vec<f64> = (0..m * d).map(|_| next()).collect();
        q[..d].copy_from_slice(&x[..d]);
        q[d..2 * d].fill(1e3);
        let h = Hyper::new(1.3, 0.07, vec![0.9, 1.7, 0.5, 2.2]).unwrap();
        let gp = GpRegression::from_data(d, h, GpConfig::default(), &x, &y).unwrap();
        for chunk in [29, 8, 5, 1] {
            let (mut mu0, mut var0) = (vec![0.0; m], vec![0.0; m]);
            let (mut mu, mut var) = (vec![0.0; m], vec![0.0; m]);
            let mut scratch = PredictScratch::with_chunk(chunk);
            gp.predict_batch(&q, &mut mu, &mut var, &mut scratch).unwrap();
            for start in (0..m).step_by(chunk) {
                let e = (start + chunk).min(m);
                predict_batch_scalar(&gp, &q[start * d..e * d], &mut mu0[start..e], &mut var0[start..e]);
            }
            for j in 0..m {
                assert_eq!(mu[j].to_bits(), mu0[j].to_bits(), "chunk {chunk}, mean {j}");
                assert_eq!(var[j].to_bits(), var0[j].to_bits(), "chunk {chunk}, variance {j}");
            }
        }
    }

    /// The fast path ([`PredictScratch::fast`]) against the default path: the means agree to
    /// `1e-14 (|m| + σ_f² ‖α‖₁)` (the bound of the sum's rounding), the latent variances to
    /// `2e-14 σ_f²` absolute with a well-conditioned `K_y` (σ_n = 0.1) and to `1e-12 σ_f²` with a
    /// nearly singular one (σ_n = 1e-4; seen: ≤ 1.7e-15 and 5.6e-15), for `N` below, at and above multiples of the block
    /// size and query blocks with remainders; `N` within one block is the product with one
    /// inverse. The largest differences seen are printed.
    #[test]
    fn fast_path_matches_the_default_one() {
        let (d, m) = (3, 37);
        let mut state = 0x9e3779b97f4a7c15u64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64 * 4.0 - 2.0
        };
        for (n, sigma_n, tol) in [(20, 0.1, 2e-14), (64, 0.1, 2e-14), (97, 0.1, 2e-14), (203, 0.1, 2e-14), (203, 1e-4, 1e-12)] {
            let x: Vec<f64> = (0..n * d).map(|_| next()).collect();
            let y: Vec<f64> = (0..n).map(|_| next()).collect();
            let mut q: Vec<f64> = (0..m * d).map(|_| next()).collect();
            q[..d].copy_from_slice(&x[..d]);
            let h = Hyper::new(1.3, sigma_n, vec![0.9, 1.7, 0.5]).unwrap();
            let gp = GpRegression::from_data(d, h, GpConfig::default(), &x, &y).unwrap();
            let s2 = gp.kernel.variance();
            for chunk in [37, 8, 5] {
                let (mut mu0, mut var0) = (vec![0.0; m], vec![0.0; m]);
                let (mut mu, mut var) = (vec![0.0; m], vec![0.0; m]);
                gp.predict_batch(&q, &mut mu0, &mut var0, &mut PredictScratch::with_chunk(chunk)).unwrap();
                gp.predict_batch(&q, &mut mu, &mut var, &mut PredictScratch::fast_with_chunk(chunk)).unwrap();
                let worst = var.iter().zip(&var0).map(|(a, b)| (a - b).abs()).fold(0.0f64, f64::max);
                assert!(worst <= tol * s2, "N {n}, σ_n {sigma_n}, chunk {chunk}: |Δσ²| = {worst:e}");
                let w = gp.weights();
                let scale = w.mean.abs() + s2 * w.alpha.iter().map(|a| a.abs()).sum::<f64>();
                let worst_mu = mu.iter().zip(&mu0).map(|(a, b)| (a - b).abs()).fold(0.0f64, f64::max);
                assert!(worst_mu <= 1e-14 * scale, "N {n}, σ_n {sigma_n}, chunk {chunk}: |Δµ| = {worst_mu:e} of {scale:e}");
                eprintln!("N {n}, σ_n {sigma_n}, chunk {chunk}: |Δσ²| {:.1e} σ_f², |Δµ| {:.1e} of {scale:.1e}", worst / s2, worst_mu);
            }
        }
    }
}
