//! KD-tree over 3-D points ([kiddo]'s immutable, balanced tree), with the three queries the
//! crate needs: nearest neighbour, k nearest neighbours and radius search.
//!
//! Distances returned are **squared Euclidean distances in m²** (the tree's native metric);
//! radii passed in are plain distances in m.

use std::num::NonZero;

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::Point3;

use crate::error::{IcpError, Result};

/// A balanced KD-tree over a fixed set of points; items are indices into the slice it was
/// built from.
pub struct KdIndex {
    tree: ImmutableKdTree<f64, 3>,
    len: usize,
}

impl std::fmt::Debug for KdIndex {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("KdIndex").field("len", &self.len).finish()
    }
}

impl KdIndex {
    /// Builds the tree over `points` (O(n log n)). Fails on an empty slice or a non-finite
    /// coordinate.
    pub fn build(points: &[Point3<f64>]) -> Result<Self> {
        if points.is_empty() {
            return Err(IcpError::EmptyCloud);
        }
        let mut raw = Vec::with_capacity(points.len());
        for (i, p) in points.iter().enumerate() {
            if !(p.x.is_finite() && p.y.is_finite() && p.z.is_finite()) {
                return Err(IcpError::NonFinite(i));
            }
            raw.push([p.x, p.y, p.z]);
        }
        Ok(Self { tree: ImmutableKdTree::new_from_slice(&raw), len: points.len() })
    }

    /// Number of indexed points.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Always false (an index is never built over an empty set).
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Nearest indexed point to `q`: `(index, squared distance in m²)`. Allocation-free.
    #[inline]
    pub fn nearest(&self, q: &Point3<f64>) -> (usize, f64) {
        let nn = self.tree.nearest_one::<SquaredEuclidean>(&[q.x, q.y, q.z]);
        (nn.item as usize, nn.distance)
    }

    /// The `k` nearest indexed points to `q` (fewer if the tree is smaller), sorted by
    /// increasing distance: `(index, squared distance in m²)`.
    pub fn knn(&self, q: &Point3<f64>, k: usize) -> Vec<(usize, f64)> {
        let Some(k) = NonZero::new(k.min(self.len)) else {
            return Vec::new();
        };
        self.tree
            .nearest_n::<SquaredEuclidean>(&[q.x, q.y, q.z], k)
            .into_iter()
            .map(|n| (n.item as usize, n.distance))
            .collect()
    }

    /// Indices of all points within distance `radius` (m, inclusive) of `q`, appended to `out`
    /// in no particular order.
    pub fn within_into(&self, q: &Point3<f64>, radius: f64, out: &mut Vec<usize>) {
        let r2 = radius * radius;
        for n in self.tree.within_unsorted::<SquaredEuclidean>(&[q.x, q.y, q.z], r2) {
            out.push(n.item as usize);
        }
    }

    /// Indices of all points within distance `radius` (m) of `q`, sorted by index.
    pub fn within(&self, q: &Point3<f64>, radius: f64) -> Vec<usize> {
        let mut out = Vec::new();
        self.within_into(q, radius, &mut out);
        out.sort_unstable();
        out
    }
}
