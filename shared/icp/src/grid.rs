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
//! # Where a query's time goes (session 16)
//! Counted over a 40-rollout seed-1 configs/grasp.toml run (16 M queries): block 1 holds
//! 18.8 points on average (≈ 0.7 per cell), 26 % of the queries still need the shell (98 more
//! cells) even under the early stop below, and 15 % find no point within ρ; a query costs
//! ≈ 125 ns. So the cost is most likely in the row runs' bounds and loop set-up (≈ 18 runs per
//! query), not in the ≈ 36 points compared (not measured directly). Exact
//! variants measured on a replay of that run (CPU per scene, episodes 36–75, A B A B, load
//! 3.6–5.9) and not kept, none faster: pruning z-planes, rows and row ends by a lower bound
//! (slower), a two-pass selection (the minimum over four lanes, then the first point at it;
//! 52.6 / 55.1 ms against 52.7 / 52.9), stopping after block 1 by q's position in its cell
//! (52.2 / 55.5 against 51.9 / 55.0), block 1 as one precomputed list per cell (57.4 / 58.7
//! against 53.8 / 55.4: the build costs more than the rows saved), and one target per partial
//! shared by its grasp types and by the two calls of a scene (52.4 / 52.5 against 52.9 / 52.3),
//! and a per-row occupancy bitmask that skips empty runs and trims their empty end cells
//! (56.9 / 57.7 against 53.9 / 55.9; 65.7 / 69.8 when the mask's row was found by an integer
//! division, so each run's set-up costs a few ns and most runs are not empty).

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
    /// lies within ρ (module docs).
    #[inline]
    pub fn nearest_within(&self, q: &Point3<f64>) -> Option<(usize, f64)> {
        let c: [i64; 3] = std::array::from_fn(|a| floor_i64((q[a] - self.min[a]) / self.cell));
        let mut best = (usize::MAX, f64::INFINITY);
        self.scan(q, &c, 1, 0, &mut best);
        let mut r = 1;
        // Block r holds every point within (r − 10⁻⁶)·h of q: a point found within that is the
        // nearest; otherwise the next shell.
        while r < self.outer && best.1 > ((r as f64 - 1e-6) * self.cell).powi(2) {
            self.scan(q, &c, r + 1, r, &mut best);
            r += 1;
        }
        (best.0 != usize::MAX && best.1 <= self.radius * self.radius).then(|| (self.ids[best.0] as usize, best.1))
    }

    /// Lowers `best` (sorted slot, squared distance) to the nearest point of the cells within
    /// `r` of cell `c` along every axis but not within `skip` of it along every axis (`skip` = 0:
    /// the whole block); ties keep the earlier.
    #[inline]
    fn scan(&self, q: &Point3<f64>, c: &[i64; 3], r: i64, skip: i64, best: &mut (usize, f64)) {
        let range = |a: usize| -> Option<(i64, i64)> {
            let lo = (c[a] - r).max(0);
            let hi = (c[a] + r).min(self.dims[a] as i64 - 1);
            (lo <= hi).then_some((lo, hi))
        };
        let (Some((x0, x1)), Some((y0, y1)), Some((z0, z1))) = (range(0), range(1), range(2)) else { return };
        let (qx, qy, qz) = (q.x, q.y, q.z);
        let mut run = |row: usize, xa: i64, xb: i64| {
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
            for y in y0..=y1 {
                let row = self.dims[0] * (y as usize + self.dims[1] * z as usize);
                if skip > 0 && (z - c[2]).abs() <= skip && (y - c[1]).abs() <= skip {
                    // This row's middle cells were scanned: only its two ends.
                    run(row, x0, x1.min(c[0] - skip - 1));
                    run(row, x0.max(c[0] + skip + 1), x1);
                } else {
                    run(row, x0, x1);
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
