//! A uniform grid over a small point set for **bounded** nearest-neighbour queries: the
//! nearest point within a radius ρ, or none.
//!
//! ICP's correspondences only count within `max_correspondence_distance` ρ when there is no
//! trimming ([`crate::icp`]): a pair farther apart is an outlier whatever its partner. So the
//! correspondence search needs the exact nearest point only where it lies within ρ, and
//! otherwise only the fact that none does. [`NearGrid::nearest_within`] gives exactly that, with
//! the squared distance computed as the KD-tree computes it, ((q_x − p_x)² + (q_y − p_y)²) +
//! (q_z − p_z)² (m²): where a point lies within ρ the answer (index and squared distance, bit for
//! bit) is [`crate::KdIndex::nearest`]'s, up to which of two points at exactly the same distance
//! is returned (a measure-zero case for measured clouds).
//!
//! # Layout and search
//! Cells are cubes of edge h = ρ / (R − 0.001), R = [`RINGS`] = 2, over the points' bounding
//! box (h larger if the box would need more than [`MAX_CELLS`] cells, R then smaller), stored
//! x-fastest; the points are sorted by cell, so the cells of one (y, z) row of a block are one
//! contiguous run of points. A query at q with cell c(q) = ⌊(q − min)/h⌋ scans the block of cells
//! within r = 1 of c(q) (per axis) and accepts its best point if its distance d ≤ (r − 10⁻⁶)·h:
//! every point within that distance of q differs from q by less than r·h along each axis, so it
//! lies in the block (the margin absorbs the rounding of ⌊·⌋). Otherwise it adds the shell of
//! cells at r + 1, and so on up to r = R = ⌈ρ / h + 10⁻⁶⌉, whose block holds every point within
//! ρ; its best point is returned if d ≤ ρ. Measured on a seed-1 grasp run's scenes (replay of
//! episodes 36–149, CPU per scene): R = 2 70 ms, R = 1 (one block of 1 cm cells) 90 ms, R = 3
//! 80 ms, R = 4 93 ms (load 8–9 on 2 cores).
//!
//! # Pruning
//! A point p of cell i is at least g_a(i)·h from q along each axis a, where g_a(i) is the
//! gap, in cells, from q's position u_a = (q_a − min_a)/h to the slab [i, i + 1): 0 in q's own
//! cell, i − u_a above it, u_a − (i + 1) below it (less a margin of 10⁻⁶ cells that absorbs the
//! rounding of u in the cell assignment). So d(p) ≥ LB(i) = (g_x² + g_y² + g_z²)·h², and the
//! computed d, a sum of three rounded squares, is at least LB·(1 − 10⁻⁹). A point replaces the
//! current best (bd) only if d < bd (ties keep the earlier), so a z-plane, a (y, z) row or the
//! end cells of a row's run with LB·(1 − 10⁻⁹) > bd hold no point that could replace it, now or
//! later (bd only falls): skipping them leaves the sequence of best updates, and so the answer,
//! index and d bit for bit, that of the exhaustive scan ([`NearGrid::nearest_within_exhaustive`]).
//! The search starts from bd = next_up(ρ²) instead of +∞ (only d ≤ ρ² is returned), so the
//! bound prunes before the first point is found; the remaining cells are visited in the same
//! order as before.

use nalgebra::Point3;

use crate::error::{IcpError, Result, check_positive};

/// ⌊x⌋ as an integer (saturating; NaN gives 0), without a call to libm's `floor` (which the
/// baseline x86-64 target does not inline): truncation toward zero, one less for a negative
/// non-integer.
#[inline]
fn floor_i64(x: f64) -> i64 {
    let i = x as i64;
    if (i as f64) > x { i - 1 } else { i }
}

/// R: the rings of cells around a query's cell that hold every point within ρ (the cell edge
/// is h = ρ / (R − 0.001)).
pub const RINGS: usize = 2;

/// Upper bound on the grid's cells (the cell edge grows to keep under it).
pub const MAX_CELLS: usize = 1 << 20;

/// Bounded nearest-neighbour grid (module docs).
#[derive(Clone, Debug)]
pub struct NearGrid {
    /// ρ: the query radius (m).
    radius: f64,
    /// h: the cell edge (m).
    cell: f64,
    /// The bounding box's minimum corner (m).
    min: [f64; 3],
    /// Cells per axis.
    dims: [usize; 3],
    /// start[c]..start[c + 1]: the points of cell c in `pts` / `ids`.
    start: Vec<u32>,
    /// The points, sorted by cell (m).
    pts: Vec<[f64; 3]>,
    /// Original index of each sorted point.
    ids: Vec<u32>,
    /// R: the block radius (cells) that holds every point within ρ.
    outer: i64,
}

impl NearGrid {
    /// The grid of `points` for queries of radius `radius` (m, finite and > 0). Fails on an
    /// empty or non-finite point set.
    pub fn build(points: &[Point3<f64>], radius: f64) -> Result<Self> {
        check_positive("radius", radius, false)?;
        if points.is_empty() {
            return Err(IcpError::EmptyCloud);
        }
        let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
        for (i, p) in points.iter().enumerate() {
            if !(p.x.is_finite() && p.y.is_finite() && p.z.is_finite()) {
                return Err(IcpError::NonFinite(i));
            }
            for a in 0..3 {
                lo[a] = lo[a].min(p[a]);
                hi[a] = hi[a].max(p[a]);
            }
        }
        let mut cell = radius / (RINGS as f64 - 0.001);
        let cells_at = |h: f64| -> [usize; 3] { std::array::from_fn(|a| ((hi[a] - lo[a]) / h).floor() as usize + 1) };
        let mut dims = cells_at(cell);
        while dims.iter().product::<usize>() > MAX_CELLS {
            cell *= 1.5;
            dims = cells_at(cell);
        }
        let outer = (radius / cell + 1e-6).ceil() as i64;
        let n_cells = dims[0] * dims[1] * dims[2];
        let key = |p: &Point3<f64>| -> usize {
            let c: [usize; 3] = std::array::from_fn(|a| (floor_i64((p[a] - lo[a]) / cell).max(0) as usize).min(dims[a] - 1));
            c[0] + dims[0] * (c[1] + dims[1] * c[2])
        };
        let mut start = vec![0u32; n_cells + 1];
        let keys: Vec<usize> = points.iter().map(key).collect();
        for &k in &keys {
            start[k + 1] += 1;
        }
        for c in 0..n_cells {
            start[c + 1] += start[c];
        }
        let mut fill = start.clone();
        let mut pts = vec![[0.0; 3]; points.len()];
        let mut ids = vec![0u32; points.len()];
        for (i, (&k, p)) in keys.iter().zip(points).enumerate() {
            let slot = fill[k] as usize;
            fill[k] += 1;
            pts[slot] = [p.x, p.y, p.z];
            ids[slot] = i as u32;
        }
        Ok(Self { radius, cell, min: lo, dims, start, pts, ids, outer })
    }

    /// ρ, the radius the grid answers (m).
    pub fn radius(&self) -> f64 {
        self.radius
    }

    /// The nearest point within ρ of `q` (inclusive): `Some((index, squared distance in m²))`,
    /// the squared distance computed as [`crate::KdIndex::nearest`] does; `None` if no point
    /// lies within ρ (module docs, "Pruning": the answer is that of the exhaustive scan,
    /// [`NearGrid::nearest_within_exhaustive`], bit for bit).
    #[inline]
    pub fn nearest_within(&self, q: &Point3<f64>) -> Option<(usize, f64)> {
        self.search(q, true)
    }

    /// [`NearGrid::nearest_within`] without the pruning of cells by their lower bound: every
    /// point of every scanned block is compared (the reference the pruned search is tested
    /// against; the same answer, bit for bit).
    pub fn nearest_within_exhaustive(&self, q: &Point3<f64>) -> Option<(usize, f64)> {
        self.search(q, false)
    }

    #[inline]
    fn search(&self, q: &Point3<f64>, prune: bool) -> Option<(usize, f64)> {
        let u: [f64; 3] = std::array::from_fn(|a| (q[a] - self.min[a]) / self.cell);
        let c: [i64; 3] = std::array::from_fn(|a| floor_i64(u[a]));
        // f: q's position within its cell, in cells (≈ [0, 1)).
        let f: [f64; 3] = std::array::from_fn(|a| u[a] - c[a] as f64);
        let rho2 = self.radius * self.radius;
        // Only a point with d ≤ ρ² can be returned, so the search starts from the bound
        // next_up(ρ²) (a point is taken iff d < bound): the same answer as from +∞, and the
        // pruning has a finite bound from the first cell on.
        let mut best = (usize::MAX, if prune { rho2.next_up() } else { f64::INFINITY });
        self.scan(q, &c, &f, 1, 0, prune, &mut best);
        let mut r = 1;
        // Block r holds every point within (r − 10⁻⁶)·h of q: a point found within that is the
        // nearest; otherwise the next shell.
        while r < self.outer && best.1 > ((r as f64 - 1e-6) * self.cell).powi(2) {
            self.scan(q, &c, &f, r + 1, r, prune, &mut best);
            r += 1;
        }
        (best.0 != usize::MAX && best.1 <= rho2).then(|| (self.ids[best.0] as usize, best.1))
    }

    /// Lowers `best` (sorted slot, squared distance) to the nearest point of the cells within
    /// `r` of cell `c` along every axis but not within `skip` of it along every axis (`skip` = 0:
    /// the whole block); ties keep the earlier. `f` is q's position within cell `c` (cells).
    /// With `prune`, a z-plane, a row or a row's end cells whose lower bound exceeds the current
    /// best d are not scanned (module docs, "Pruning").
    #[inline]
    #[allow(clippy::too_many_arguments)]
    fn scan(&self, q: &Point3<f64>, c: &[i64; 3], f: &[f64; 3], r: i64, skip: i64, prune: bool, best: &mut (usize, f64)) {
        let range = |a: usize| -> Option<(i64, i64)> {
            let lo = (c[a] - r).max(0);
            let hi = (c[a] + r).min(self.dims[a] as i64 - 1);
            (lo <= hi).then_some((lo, hi))
        };
        let (Some((x0, x1)), Some((y0, y1)), Some((z0, z1))) = (range(0), range(1), range(2)) else { return };
        // Lower bound on the squared distance (cells²) from q to any point of cell i along
        // axis a: the gap to the cell's slab, less a margin of 10⁻⁶ cells for the rounding of
        // u = (p − min)/h in the cell assignment and of f.
        let gap2 = |a: usize, i: i64| -> f64 {
            let g = if i > c[a] {
                (i - c[a]) as f64 - f[a]
            } else if i < c[a] {
                (c[a] - i - 1) as f64 + f[a]
            } else {
                0.0
            };
            let g = (g - 1e-6).max(0.0);
            g * g
        };
        // Bound in m² with a relative margin of 10⁻⁹ for the rounding of the computed d
        // (a few ulps) and of this product.
        let h2 = self.cell * self.cell * (1.0 - 1e-9);
        let (qx, qy, qz) = (q.x, q.y, q.z);
        let mut run = |row: usize, mut xa: i64, mut xb: i64, lb_yz: f64, best: &mut (usize, f64)| {
            if prune {
                // The gap along x shrinks toward c_x from either end of the run.
                while xa <= xb && (lb_yz + gap2(0, xa)) * h2 > best.1 {
                    xa += 1;
                }
                while xb >= xa && (lb_yz + gap2(0, xb)) * h2 > best.1 {
                    xb -= 1;
                }
            }
            if xa > xb {
                return;
            }
            let (s, e) = (self.start[row + xa as usize] as usize, self.start[row + xb as usize + 1] as usize);
            // Branch-free: the same strict comparison as a selection.
            let (mut bi, mut bd) = *best;
            for (k, p) in self.pts[s..e].iter().enumerate() {
                let (dx, dy, dz) = (qx - p[0], qy - p[1], qz - p[2]);
                let d = dx * dx + dy * dy + dz * dz;
                let better = d < bd;
                bd = if better { d } else { bd };
                bi = if better { s + k } else { bi };
            }
            *best = (bi, bd);
        };
        for z in z0..=z1 {
            let lb_z = if prune { gap2(2, z) } else { 0.0 };
            if prune && lb_z * h2 > best.1 {
                continue;
            }
            for y in y0..=y1 {
                let lb_yz = if prune { lb_z + gap2(1, y) } else { 0.0 };
                if prune && lb_yz * h2 > best.1 {
                    continue;
                }
                let row = self.dims[0] * (y as usize + self.dims[1] * z as usize);
                if skip > 0 && (z - c[2]).abs() <= skip && (y - c[1]).abs() <= skip {
                    // This row's middle cells were scanned: only its two ends.
                    run(row, x0, x1.min(c[0] - skip - 1), lb_yz, best);
                    run(row, x0.max(c[0] + skip + 1), x1, lb_yz, best);
                } else {
                    run(row, x0, x1, lb_yz, best);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::KdIndex;
    use rand::{RngExt, SeedableRng};

    /// On random clouds and queries (near and far), the grid's answer is the KD-tree's
    /// nearest point, bit for bit, exactly where that lies within ρ, and none otherwise.
    #[test]
    fn bounded_nearest_is_the_kd_tree_s_nearest_within_the_radius() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(7);
        let mut within = 0;
        for trial in 0..40 {
            let n = rng.random_range(1..600);
            let spread = if trial % 3 == 0 { 0.01 } else { 0.08 };
            let pts: Vec<Point3<f64>> = (0..n)
                .map(|_| Point3::new(rng.random_range(-spread..spread), rng.random_range(-spread..spread), rng.random_range(-spread * 0.2..spread * 0.2)))
                .collect();
            let radius = [0.01, 0.003, 0.05][trial % 3];
            let grid = NearGrid::build(&pts, radius).unwrap();
            let tree = KdIndex::build(&pts).unwrap();
            for _ in 0..500 {
                let q = Point3::new(rng.random_range(-0.12..0.12), rng.random_range(-0.12..0.12), rng.random_range(-0.03..0.03));
                let (j, d) = tree.nearest(&q);
                match grid.nearest_within(&q) {
                    Some((i, e)) => {
                        assert!(d <= radius * radius, "trial {trial}: grid found {e} beyond the radius, tree {d}");
                        assert_eq!((i, e.to_bits()), (j, d.to_bits()), "trial {trial} at {q:?}");
                        within += 1;
                    }
                    None => assert!(d > radius * radius, "trial {trial}: tree has {j} at {d} within {radius}² at {q:?}"),
                }
            }
        }
        assert!(within > 2000, "the queries must exercise the near case ({within})");
    }

    /// The pruned search equals the exhaustive scan, index and d bit for bit, on random clouds,
    /// on lattice clouds with duplicated points (exact ties, points on cell faces) queried at
    /// lattice and cell-boundary positions, and on sparse clouds with many empty cells.
    #[test]
    fn pruned_search_is_the_exhaustive_scan_bit_for_bit() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(11);
        let mut found = 0;
        for trial in 0..60 {
            let radius = [0.01, 0.004, 0.03][trial % 3];
            let pts: Vec<Point3<f64>> = match trial % 4 {
                // Lattice of step radius/2 with every point twice: ties everywhere.
                0 => {
                    let step = radius * 0.5;
                    let mut v = Vec::new();
                    for i in 0..8 {
                        for j in 0..8 {
                            for k in 0..3 {
                                let p = Point3::new(i as f64 * step, j as f64 * step, k as f64 * step);
                                v.push(p);
                                v.push(p);
                            }
                        }
                    }
                    v
                }
                // Sparse: a few points far apart (mostly empty cells).
                1 => (0..rng.random_range(1..12)).map(|_| Point3::new(rng.random_range(-0.1..0.1), rng.random_range(-0.1..0.1), rng.random_range(-0.1..0.1))).collect(),
                _ => (0..rng.random_range(1..800)).map(|_| Point3::new(rng.random_range(-0.05..0.05), rng.random_range(-0.05..0.05), rng.random_range(-0.01..0.01))).collect(),
            };
            let grid = NearGrid::build(&pts, radius).unwrap();
            for n in 0..1500 {
                let q = if trial % 4 == 0 && n % 2 == 0 {
                    // On the lattice, between lattice points, or on a cell face.
                    let step = radius * 0.25;
                    Point3::new(rng.random_range(-2..18) as f64 * step, rng.random_range(-2..18) as f64 * step, rng.random_range(-2..6) as f64 * step)
                } else if n % 5 == 0 {
                    let h = grid.cell;
                    Point3::new(grid.min[0] + rng.random_range(-2..20) as f64 * h, grid.min[1] + rng.random_range(-2..20) as f64 * h, grid.min[2] + rng.random_range(-2..6) as f64 * h)
                } else {
                    Point3::new(rng.random_range(-0.07..0.07), rng.random_range(-0.07..0.07), rng.random_range(-0.03..0.03))
                };
                let a = grid.nearest_within(&q);
                let b = grid.nearest_within_exhaustive(&q);
                assert_eq!(a.map(|(i, d)| (i, d.to_bits())), b.map(|(i, d)| (i, d.to_bits())), "trial {trial} at {q:?}");
                found += a.is_some() as usize;
            }
        }
        assert!(found > 20000, "the queries must exercise the near case ({found})");
    }

    #[test]
    fn floor_i64_is_floor() {
        for x in [0.0, -0.0, 0.5, -0.5, 1.0, -1.0, 2.999999, -2.000001, -3.0, 1e-300, -1e-300, 7.0e12, -7.0e12] {
            assert_eq!(floor_i64(x), x.floor() as i64, "{x}");
        }
        assert_eq!(floor_i64(f64::NAN), 0);
    }

    #[test]
    fn a_large_box_stays_within_the_cell_budget() {
        let pts = vec![Point3::new(0.0, 0.0, 0.0), Point3::new(10.0, 10.0, 10.0)];
        let grid = NearGrid::build(&pts, 0.001).unwrap();
        assert!(grid.start.len() <= MAX_CELLS + 1);
        assert_eq!(grid.nearest_within(&Point3::new(10.0, 10.0, 10.0005)).map(|x| x.0), Some(1));
        assert_eq!(grid.nearest_within(&Point3::new(5.0, 5.0, 5.0)), None);
        assert!(NearGrid::build(&[], 0.01).is_err());
        assert!(NearGrid::build(&pts, 0.0).is_err());
    }
}
