//! R̄ of the preference model tabulated for the model iterations (`learner.model_reward =
//! "table"`, not the paper).
//!
//! The model iterations score every virtual sample of every iteration by R̄(o) =
//! offset + Σ_i w_i exp(−½ |y − y_i|²) + cᵀo, w_i = β_i σ_f², y = (o_1/ℓ_1, o_2/ℓ_2) the
//! outcome in length-scales ([`RewardFunction`]): a kernel sum over all N support outcomes
//! (up to 550) for each of 20 × 1000 draws per option and update. The draws of one update land
//! in a small part of the outcome plane, so [`TabulatedReward`] evaluates the SE part only at
//! the nodes of a grid of spacing h = [`TABLE_STEP`] length-scales near them, each node once
//! and only when a draw first falls into one of its cells, and interpolates between them by
//! bicubic Hermite interpolation on the nodes' exact values and derivatives,
//!
//! F(y) = Σ_i w_i e_i,  ∂F/∂y_1 = −Σ_i w_i e_i (y_1 − y_i,1),  ∂F/∂y_2 likewise,
//! ∂²F/∂y_1∂y_2 = Σ_i w_i e_i (y_1 − y_i,1)(y_2 − y_i,2),  e_i = exp(−½ |y − y_i|²),
//!
//! (exact for bicubic polynomials, C¹ across cells; the error of a unit Gaussian is
//! ≤ h⁴ max|∂⁴|/384 per direction, 3 h⁴/384 = 1.9e-6 at h = 1/8, so |R̄_table − R̄| ≤ 4e-6 · Σ_i |w_i|
//! and far less where the weights' signs cancel). The linear term c ᵀ o and the offset are
//! added exactly. The grid spans the support's box widened by [`TABLE_MARGIN`] length-scales;
//! an outcome outside it (and NaN) is scored exactly.
//!
//! Only the 2-D SE part is tabulated: a reward function of another dimension, or one that
//! scores outcomes at their nearest point of a box (`learner.model_outcomes = "seen"` /
//! `"answered"`), has no table ([`TabulatedReward::new`] gives `None`) and the caller scores
//! exactly.

use prefhrl_gp::exp_nonpositive;

use crate::surrogate::RewardFunction;

/// The grid spacing h, in length-scales.
pub const TABLE_STEP: f64 = 0.125;
/// How far the grid reaches beyond the box of the support outcomes, in length-scales.
pub const TABLE_MARGIN: f64 = 4.0;
/// The most nodes a table's grid may have (a larger grid, from length-scales far below the
/// outcomes' span, is not built); only the tiles of 8 × 8 nodes that draws reach are stored.
pub const MAX_TABLE_NODES: usize = 1 << 18;

/// A node not evaluated yet.
const PENDING: [f64; 4] = [f64::NAN; 4];

/// R̄ with its SE part interpolated on a lazily filled grid (module docs).
#[derive(Debug, Clone)]
pub struct TabulatedReward {
    exact: RewardFunction,
    /// 1/ℓ_d.
    inv: [f64; 2],
    /// The support in length-scales (y_i,1 and y_i,2) and w_i.
    support: [Vec<f64>; 2],
    weights: Vec<f64>,
    offset: f64,
    slopes: [f64; 2],
    /// y of node (0, 0).
    origin: [f64; 2],
    /// Nodes per dimension (≥ 2).
    dims: [usize; 2],
    /// Tiles of [`TILE`] × [`TILE`] nodes per dimension (⌈dims / TILE⌉).
    tiles_dims: [usize; 2],
    /// Per tile (ti, tj) at ti + tj · tiles_dims[0]: where its nodes start in `nodes`, or
    /// `u32::MAX` before a node of it is needed (a tile is allocated on first use, so a table
    /// costs memory only where draws fall).
    tiles: Vec<u32>,
    /// Per node (F, h ∂F/∂y_1, h ∂F/∂y_2, h² ∂²F/∂y_1∂y_2) (the derivatives in grid units), node
    /// (i mod TILE, j mod TILE) of its tile at (i mod TILE) + (j mod TILE) · TILE; [`PENDING`]
    /// until evaluated.
    nodes: Vec<[f64; 4]>,
    evaluated: usize,
}

/// Nodes per tile and dimension.
const TILE: usize = 8;

impl TabulatedReward {
    /// The table of `f`; `None` (score exactly) for a reward function that is not 2-D, has no
    /// support, is bounded by a box, or whose grid would exceed [`MAX_TABLE_NODES`].
    pub fn new(f: &RewardFunction) -> Option<Self> {
        let parts = f.parts();
        if parts.bounded || parts.inv_lengthscales.len() != 2 || parts.scaled.len() != 2 {
            return None;
        }
        let n = parts.weights.len();
        if n == 0 || parts.scaled.iter().any(|s| s.len() != n) {
            return None;
        }
        let inv = [parts.inv_lengthscales[0], parts.inv_lengthscales[1]];
        if !inv.iter().all(|v| v.is_finite() && *v > 0.0) {
            return None;
        }
        let mut origin = [0.0; 2];
        let mut dims = [0usize; 2];
        for d in 0..2 {
            let (lo, hi) = parts.scaled[d].iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &y| (lo.min(y), hi.max(y)));
            if !(lo.is_finite() && hi.is_finite()) {
                return None;
            }
            origin[d] = lo - TABLE_MARGIN;
            let cells = ((hi - lo + 2.0 * TABLE_MARGIN) / TABLE_STEP).ceil();
            if !(cells >= 1.0 && cells < MAX_TABLE_NODES as f64) {
                return None;
            }
            dims[d] = cells as usize + 1;
        }
        dims[0].checked_mul(dims[1]).filter(|&t| t <= MAX_TABLE_NODES)?;
        let tiles_dims = [dims[0].div_ceil(TILE), dims[1].div_ceil(TILE)];
        let slopes = match parts.slopes {
            [] => [0.0; 2],
            [a, b] => [*a, *b],
            _ => return None,
        };
        Some(TabulatedReward {
            exact: f.clone(),
            inv,
            support: [parts.scaled[0].clone(), parts.scaled[1].clone()],
            weights: parts.weights.to_vec(),
            offset: parts.offset,
            slopes,
            origin,
            dims,
            tiles_dims,
            tiles: vec![u32::MAX; tiles_dims[0] * tiles_dims[1]],
            // Room for 16 tiles (32 KB) before the first growth.
            nodes: Vec::with_capacity(16 * TILE * TILE),
            evaluated: 0,
        })
    }

    /// How many nodes have been evaluated (each costs one kernel sum over the support).
    pub fn nodes_evaluated(&self) -> usize {
        self.evaluated
    }

    /// The exact R̄ this table interpolates.
    pub fn exact(&self) -> &RewardFunction {
        &self.exact
    }

    /// R̄(o): interpolated inside the grid, exact outside it.
    pub fn eval(&mut self, o: &[f64; 2]) -> f64 {
        let g0 = (o[0] * self.inv[0] - self.origin[0]) / TABLE_STEP;
        let g1 = (o[1] * self.inv[1] - self.origin[1]) / TABLE_STEP;
        if !(g0 >= 0.0 && g1 >= 0.0 && g0 < (self.dims[0] - 1) as f64 && g1 < (self.dims[1] - 1) as f64) {
            return self.exact.eval(o);
        }
        let (i, j) = (g0 as usize, g1 as usize);
        let (u, v) = (g0 - i as f64, g1 - j as f64);
        let corners = [(i, j), (i + 1, j), (i, j + 1), (i + 1, j + 1)];
        let mut values = [[0.0; 4]; 4];
        for (slot, &(a, b)) in values.iter_mut().zip(&corners) {
            *slot = self.node(a, b);
        }
        // Cubic Hermite basis: value weights A_0, A_1 and slope weights B_0, B_1 at u and v.
        let basis = |t: f64| {
            let (t2, t3) = (t * t, t * t * t);
            ([2.0 * t3 - 3.0 * t2 + 1.0, -2.0 * t3 + 3.0 * t2], [t3 - 2.0 * t2 + t, t3 - t2])
        };
        let ((au, bu), (av, bv)) = (basis(u), basis(v));
        let mut se = 0.0;
        for (c, node) in values.iter().enumerate() {
            let (a, b) = (c & 1, c >> 1);
            se += node[0] * au[a] * av[b] + node[1] * bu[a] * av[b] + node[2] * au[a] * bv[b] + node[3] * bu[a] * bv[b];
        }
        self.offset + se + self.slopes[0] * o[0] + self.slopes[1] * o[1]
    }

    /// Node (i, j), evaluated on first use.
    #[inline]
    fn node(&mut self, i: usize, j: usize) -> [f64; 4] {
        let tile = &mut self.tiles[i / TILE + (j / TILE) * self.tiles_dims[0]];
        if *tile == u32::MAX {
            *tile = (self.nodes.len() / (TILE * TILE)) as u32;
            self.nodes.resize(self.nodes.len() + TILE * TILE, PENDING);
        }
        let idx = *tile as usize * TILE * TILE + i % TILE + (j % TILE) * TILE;
        if self.nodes[idx][0].is_nan() {
            let y = [self.origin[0] + i as f64 * TABLE_STEP, self.origin[1] + j as f64 * TABLE_STEP];
            self.nodes[idx] = node_sums(y, &self.support[0], &self.support[1], &self.weights);
            self.evaluated += 1;
        }
        self.nodes[idx]
    }
}

/// (F, h ∂F/∂y_1, h ∂F/∂y_2, h² ∂²F/∂y_1∂y_2) at y (module docs), in blocks of 64 support points
/// whose exponentials are taken on one array (the loop vectorises).
fn node_sums(y: [f64; 2], s0: &[f64], s1: &[f64], w: &[f64]) -> [f64; 4] {
    const B: usize = 64;
    let n = w.len().min(s0.len()).min(s1.len());
    let (mut d0, mut d1, mut e) = ([0.0f64; B], [0.0f64; B], [0.0f64; B]);
    let mut acc = [0.0f64; 4];
    let mut start = 0;
    while start < n {
        let m = (n - start).min(B);
        for k in 0..m {
            d0[k] = y[0] - s0[start + k];
            d1[k] = y[1] - s1[start + k];
            e[k] = -0.5 * (d0[k] * d0[k] + d1[k] * d1[k]);
        }
        for x in e[..m].iter_mut() {
            *x = exp_nonpositive(*x);
        }
        for k in 0..m {
            let we = w[start + k] * e[k];
            acc[0] += we;
            acc[1] -= we * d0[k];
            acc[2] -= we * d1[k];
            acc[3] += we * d0[k] * d1[k];
        }
        start += m;
    }
    [acc[0], acc[1] * TABLE_STEP, acc[2] * TABLE_STEP, acc[3] * TABLE_STEP * TABLE_STEP]
}

#[cfg(test)]
mod tests {
    use super::*;
    use prefhrl_protocol::*;
    use rand::{RngExt, SeedableRng};

    /// A preference-mean surrogate of `n` random support outcomes over miss distances [0, 8] m
    /// and release speeds [4, 16] m/s, length-scales `l`, weights in [−½, ½) and slopes `c`.
    fn surrogate(rng: &mut rand_chacha::ChaCha8Rng, n: usize, l: [f64; 2], c: [f64; 2]) -> Box<Dataset> {
        let mut d = Dataset::boxed_zeroed();
        let s = &mut d.surrogate;
        (s.kind, s.outcome_len, s.n_support, s.sigma_f, s.offset) = (SurrogateKind::PreferenceMean as u32, 2, n as u32, 1.3, -0.2);
        s.lengthscales[..2].copy_from_slice(&l);
        s.linear_slopes[..2].copy_from_slice(&c);
        for i in 0..n {
            s.support[i][..2].copy_from_slice(&[rng.random::<f64>() * 8.0, 4.0 + rng.random::<f64>() * 12.0]);
            s.weights[i] = rng.random::<f64>() - 0.5;
        }
        d
    }

    /// Inside the grid the table is within 4e-6 · Σ|w_i| of the exact R̄ (module docs) at random
    /// points, for length-scales from the default's lower bound (0.2 × the span) to the span, with
    /// and without the linear term; outside the grid it is the exact R̄ bit for bit.
    #[test]
    fn the_table_is_within_its_error_bound_of_the_exact_reward() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(31);
        for (l, c) in [([1.6, 2.4], [0.0, 0.0]), ([8.0, 12.0], [-0.7, 0.05]), ([3.0, 5.0], [-0.3, -0.02])] {
            let d = surrogate(&mut rng, 550, l, c);
            let f = RewardFunction::from_surrogate(&d.surrogate).unwrap();
            let mut t = TabulatedReward::new(&f).expect("a table");
            let sum_w: f64 = (0..550).map(|i| (d.surrogate.weights[i] * 1.3 * 1.3).abs()).sum();
            let bound = 4e-6 * sum_w;
            let mut worst = 0.0f64;
            for _ in 0..20_000 {
                let o = [rng.random::<f64>() * 9.0 - 0.5, 3.0 + rng.random::<f64>() * 14.0];
                let (a, b) = (t.eval(&o), f.eval(&o));
                worst = worst.max((a - b).abs());
                assert!((a - b).abs() <= bound, "ℓ {l:?}: {a} vs {b} at {o:?} (bound {bound:.2e})");
            }
            assert!(worst > 0.0, "the table interpolates");
            // Far outside the grid: exact.
            for o in [[-60.0, 8.0], [4.0, 300.0], [f64::NAN, 8.0]] {
                let (a, b) = (t.eval(&o), f.eval(&o));
                assert!(a.to_bits() == b.to_bits(), "{o:?}: {a} vs {b}");
            }
        }
    }

    /// At a node the table is the node's exact kernel sum (to round-off), and a node is evaluated
    /// once however many outcomes fall into its cells.
    #[test]
    fn nodes_are_exact_and_evaluated_once() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(32);
        let d = surrogate(&mut rng, 200, [2.0, 3.0], [0.1, -0.2]);
        let f = RewardFunction::from_surrogate(&d.surrogate).unwrap();
        let mut t = TabulatedReward::new(&f).unwrap();
        let o = [(t.origin[0] + 40.0 * TABLE_STEP) / t.inv[0], (t.origin[1] + 50.0 * TABLE_STEP) / t.inv[1]];
        let (a, b) = (t.eval(&o), f.eval(&o));
        assert!((a - b).abs() < 1e-12 * (1.0 + b.abs()), "{a} vs {b}");
        let after_first = t.nodes_evaluated();
        assert!(after_first <= 4);
        for _ in 0..1000 {
            let p = [o[0] + rng.random::<f64>() * 0.9 * TABLE_STEP / t.inv[0], o[1] + rng.random::<f64>() * 0.9 * TABLE_STEP / t.inv[1]];
            t.eval(&p);
        }
        assert_eq!(t.nodes_evaluated(), 4, "one cell: its four nodes");
    }

    /// The ranking of outcomes within one context, which is what REPS uses: over 1000 outcomes
    /// clustered as one policy's draws are (spread 0.3 m and 0.5 m/s), the table orders every pair
    /// whose exact values differ by more than twice the error bound the same way.
    #[test]
    fn the_table_keeps_the_order_of_clustered_outcomes() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(33);
        let d = surrogate(&mut rng, 550, [1.6, 2.4], [-0.5, -0.03]);
        let f = RewardFunction::from_surrogate(&d.surrogate).unwrap();
        let mut t = TabulatedReward::new(&f).unwrap();
        let sum_w: f64 = (0..550).map(|i| (d.surrogate.weights[i] * 1.3 * 1.3).abs()).sum();
        let pts: Vec<[f64; 2]> = (0..1000).map(|_| [0.5 + 0.3 * rng.random::<f64>(), 7.0 + 0.5 * rng.random::<f64>()]).collect();
        let exact: Vec<f64> = pts.iter().map(|o| f.eval(o)).collect();
        let table: Vec<f64> = pts.iter().map(|o| t.eval(o)).collect();
        for i in 0..pts.len() {
            for j in 0..i {
                if (exact[i] - exact[j]).abs() > 8e-6 * sum_w {
                    assert_eq!(exact[i] > exact[j], table[i] > table[j], "pair {i}, {j}");
                }
            }
        }
        assert!(t.nodes_evaluated() < 200, "{} nodes for one cluster", t.nodes_evaluated());
    }

    /// No table for a bounded reward function (the caller scores exactly) or another dimension.
    #[test]
    fn a_bounded_or_other_dimensional_reward_has_no_table() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(34);
        let d = surrogate(&mut rng, 50, [2.0, 3.0], [0.0, 0.0]);
        let f = RewardFunction::from_surrogate(&d.surrogate).unwrap();
        assert!(TabulatedReward::new(&f.clone().within_support()).is_none());
        let mut d3 = surrogate(&mut rng, 50, [2.0, 3.0], [0.0, 0.0]);
        d3.surrogate.outcome_len = 3;
        d3.surrogate.lengthscales[2] = 1.0;
        assert!(TabulatedReward::new(&RewardFunction::from_surrogate(&d3.surrogate).unwrap()).is_none());
    }
}
