//! Surface normals by principal component analysis over the k nearest neighbours.
//!
//! For a point p with neighbours N_k(p) (itself included), the covariance
//! C = 1/k · Σ_{q∈N_k(p)} (q − q̄)(q − q̄)ᵀ is formed; its eigenvector of the smallest eigenvalue
//! is the normal of the least-squares plane through N_k(p). The sign is then fixed by
//! [`NormalOrientation`]: towards a viewpoint (a camera sees the side facing it) or away from
//! the cloud's centroid (for closed synthetic objects).

use nalgebra::{Matrix3, Point3, Vector3};

use crate::cloud::{PointCloud, centroid};
use crate::error::{IcpError, Result};
use crate::kdtree::KdIndex;

/// How to choose the sign of an estimated normal n at point p.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum NormalOrientation {
    /// n · (v − p) ≥ 0: the normal faces the viewpoint v (e.g. the depth camera's centre).
    Viewpoint(Point3<f64>),
    /// n · (p − c) ≥ 0 with c the cloud's centroid: outward for convex, closed shapes.
    AwayFromCentroid,
    /// Leave the sign the eigen-solver gives.
    Unoriented,
}

/// Estimates one unit normal per point of `points` from its `k` nearest neighbours
/// (`k` ≥ 3, capped at the number of points). `tree` must index `points`.
///
/// A degenerate neighbourhood (all neighbours coincide) gets the orientation's reference
/// direction (or +z) instead of an arbitrary eigenvector.
pub fn estimate_normals(
    points: &[Point3<f64>],
    tree: &KdIndex,
    k: usize,
    orientation: NormalOrientation,
) -> Result<Vec<Vector3<f64>>> {
    if k < 3 {
        return Err(IcpError::InvalidParameter { name: "k", reason: format!("must be ≥ 3, got {k}") });
    }
    if points.len() < 3 {
        return Err(IcpError::TooFewPoints { found: points.len(), required: 3 });
    }
    if tree.len() != points.len() {
        return Err(IcpError::LengthMismatch {
            what: "KD-tree size vs points",
            expected: points.len(),
            got: tree.len(),
        });
    }
    let c = centroid(points).ok_or(IcpError::EmptyCloud)?;
    let mut out = Vec::with_capacity(points.len());
    for p in points {
        let nb = tree.knn(p, k);
        let mean: Vector3<f64> = nb.iter().map(|&(j, _)| points[j].coords).sum::<Vector3<f64>>()
            / nb.len() as f64;
        let mut cov = Matrix3::zeros();
        for &(j, _) in &nb {
            let d = points[j].coords - mean;
            cov += d * d.transpose();
        }
        let reference = match orientation {
            NormalOrientation::Viewpoint(v) => v - p,
            NormalOrientation::AwayFromCentroid => p - c,
            NormalOrientation::Unoriented => Vector3::z(),
        };
        let mut n = if cov.norm() <= 1e-30 {
            reference.try_normalize(1e-12).unwrap_or_else(Vector3::z)
        } else {
            smallest_eigenvector(&cov)
        };
        if !matches!(orientation, NormalOrientation::Unoriented) && n.dot(&reference) < 0.0 {
            n = -n;
        }
        out.push(n);
    }
    Ok(out)
}

/// Estimates and stores normals on `cloud` (builds its own KD-tree).
pub fn estimate_cloud_normals(
    cloud: &mut PointCloud,
    k: usize,
    orientation: NormalOrientation,
) -> Result<()> {
    let tree = KdIndex::build(cloud.points())?;
    let n = estimate_normals(cloud.points(), &tree, k, orientation)?;
    cloud.set_normals(n)
}

/// Unit eigenvector of the smallest eigenvalue of a symmetric 3×3 matrix.
pub(crate) fn smallest_eigenvector(m: &Matrix3<f64>) -> Vector3<f64> {
    let eig = m.symmetric_eigen();
    let mut imin = 0;
    for i in 1..3 {
        if eig.eigenvalues[i] < eig.eigenvalues[imin] {
            imin = i;
        }
    }
    let v: Vector3<f64> = eig.eigenvectors.column(imin).into_owned();
    v.try_normalize(1e-300).unwrap_or_else(Vector3::z)
}
