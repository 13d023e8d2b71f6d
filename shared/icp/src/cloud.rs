//! Point clouds: positions (f64, metres) with optional unit normals, conversions from the
//! pipeline's f32 buffers, rigid transforms, voxel downsampling, additive noise and random
//! partial sub-clouds (the paper's "random partial point clouds p_i ⊂ P").

use std::collections::HashMap;

use nalgebra::{Isometry3, Point3, Vector3};
use rand::{Rng, RngExt};
use rand_distr::{Distribution, Normal};

use crate::error::{IcpError, Result, check_positive};
use crate::kdtree::KdIndex;

/// A set of 3-D points in metres, optionally with one unit normal per point.
///
/// Invariants (enforced by the constructors and setters): every coordinate is finite, and if
/// normals are present there is exactly one per point.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PointCloud {
    points: Vec<Point3<f64>>,
    normals: Option<Vec<Vector3<f64>>>,
}

fn check_finite_points(points: &[Point3<f64>]) -> Result<()> {
    match points.iter().position(|p| !(p.x.is_finite() && p.y.is_finite() && p.z.is_finite())) {
        Some(i) => Err(IcpError::NonFinite(i)),
        None => Ok(()),
    }
}

impl PointCloud {
    /// A cloud without normals. Fails on a non-finite coordinate.
    pub fn new(points: Vec<Point3<f64>>) -> Result<Self> {
        check_finite_points(&points)?;
        Ok(Self { points, normals: None })
    }

    /// A cloud with one normal per point (normalised here; a zero normal is rejected).
    pub fn with_normals(points: Vec<Point3<f64>>, normals: Vec<Vector3<f64>>) -> Result<Self> {
        let mut c = Self::new(points)?;
        c.set_normals(normals)?;
        Ok(c)
    }

    /// From the pipeline's `[x, y, z]` f32 triples (metres).
    pub fn from_xyz_f32(xyz: &[[f32; 3]]) -> Result<Self> {
        Self::new(xyz.iter().map(|p| Point3::new(p[0] as f64, p[1] as f64, p[2] as f64)).collect())
    }

    /// From a flat f32 buffer `x0 y0 z0 x1 y1 z1 …` (metres).
    pub fn from_flat_f32(xyz: &[f32]) -> Result<Self> {
        if !xyz.len().is_multiple_of(3) {
            return Err(IcpError::BadFlatLength(xyz.len()));
        }
        Self::new(
            xyz.chunks_exact(3)
                .map(|c| Point3::new(c[0] as f64, c[1] as f64, c[2] as f64))
                .collect(),
        )
    }

    /// Positions as f32 triples (for the pipeline).
    pub fn to_xyz_f32(&self) -> Vec<[f32; 3]> {
        self.points.iter().map(|p| [p.x as f32, p.y as f32, p.z as f32]).collect()
    }

    /// Sets (replaces) the normals; each is normalised, a zero or non-finite one is an error.
    pub fn set_normals(&mut self, mut normals: Vec<Vector3<f64>>) -> Result<()> {
        if normals.len() != self.points.len() {
            return Err(IcpError::LengthMismatch {
                what: "normals",
                expected: self.points.len(),
                got: normals.len(),
            });
        }
        for (i, n) in normals.iter_mut().enumerate() {
            let norm = n.norm();
            if !(norm.is_finite() && norm > 0.0) {
                return Err(IcpError::NonFinite(i));
            }
            *n /= norm;
        }
        self.normals = Some(normals);
        Ok(())
    }

    /// Drops the normals.
    pub fn clear_normals(&mut self) {
        self.normals = None;
    }

    /// The positions (m).
    pub fn points(&self) -> &[Point3<f64>] {
        &self.points
    }

    /// The unit normals, if any.
    pub fn normals(&self) -> Option<&[Vector3<f64>]> {
        self.normals.as_deref()
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// True if the cloud holds no point.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// Mean position, `None` for an empty cloud.
    pub fn centroid(&self) -> Option<Point3<f64>> {
        centroid(&self.points)
    }

    /// Applies the rigid transform `h` in place: p ← h·p, n ← R·n.
    pub fn transform_mut(&mut self, h: &Isometry3<f64>) {
        for p in &mut self.points {
            *p = h * *p;
        }
        if let Some(ns) = &mut self.normals {
            for n in ns {
                *n = h.rotation * *n;
            }
        }
    }

    /// A transformed copy (see [`PointCloud::transform_mut`]).
    pub fn transformed(&self, h: &Isometry3<f64>) -> Self {
        let mut c = self.clone();
        c.transform_mut(h);
        c
    }

    /// The sub-cloud of the given indices (normals carried along). Out-of-range indices are an
    /// error.
    pub fn select(&self, indices: &[usize]) -> Result<Self> {
        let n = self.points.len();
        if let Some(&bad) = indices.iter().find(|&&i| i >= n) {
            return Err(IcpError::InvalidParameter {
                name: "indices",
                reason: format!("index {bad} out of range for {n} points"),
            });
        }
        Ok(Self {
            points: indices.iter().map(|&i| self.points[i]).collect(),
            normals: self.normals.as_ref().map(|ns| indices.iter().map(|&i| ns[i]).collect()),
        })
    }

    /// Voxel-grid downsampling: space is cut into cubes of edge `voxel` (m) aligned with the
    /// origin; each occupied cube is replaced by the mean of its points (and the normalised
    /// mean of its normals, falling back to the first normal if they cancel). Output order is
    /// the order in which cubes are first hit, so the result is deterministic.
    pub fn voxel_downsample(&self, voxel: f64) -> Result<Self> {
        check_positive("voxel", voxel, false)?;
        let mut slot: HashMap<[i64; 3], usize> = HashMap::with_capacity(self.points.len());
        let mut sums: Vec<(Vector3<f64>, Vector3<f64>, usize, usize)> = Vec::new();
        for (i, p) in self.points.iter().enumerate() {
            let key = [
                (p.x / voxel).floor() as i64,
                (p.y / voxel).floor() as i64,
                (p.z / voxel).floor() as i64,
            ];
            let s = *slot.entry(key).or_insert_with(|| {
                sums.push((Vector3::zeros(), Vector3::zeros(), 0, i));
                sums.len() - 1
            });
            let e = &mut sums[s];
            e.0 += p.coords;
            if let Some(ns) = &self.normals {
                e.1 += ns[i];
            }
            e.2 += 1;
        }
        let points = sums.iter().map(|(s, _, c, _)| Point3::from(*s / *c as f64)).collect();
        let normals = self.normals.as_ref().map(|ns| {
            sums.iter()
                .map(|(_, n, _, first)| {
                    let len = n.norm();
                    if len > 1e-9 { *n / len } else { ns[*first] }
                })
                .collect()
        });
        Ok(Self { points, normals })
    }

    /// Adds isotropic Gaussian noise of standard deviation `sigma` (m) to every coordinate.
    /// Normals are left unchanged.
    pub fn add_gaussian_noise<R: Rng + ?Sized>(&mut self, sigma: f64, rng: &mut R) -> Result<()> {
        if sigma == 0.0 {
            return Ok(());
        }
        check_positive("sigma", sigma, false)?;
        let normal = Normal::new(0.0, sigma).map_err(|e| IcpError::InvalidParameter {
            name: "sigma",
            reason: e.to_string(),
        })?;
        for p in &mut self.points {
            p.x += normal.sample(rng);
            p.y += normal.sample(rng);
            p.z += normal.sample(rng);
        }
        Ok(())
    }
}

/// Mean of `points`, `None` if empty.
pub fn centroid(points: &[Point3<f64>]) -> Option<Point3<f64>> {
    if points.is_empty() {
        return None;
    }
    let s: Vector3<f64> = points.iter().map(|p| p.coords).sum();
    Some(Point3::from(s / points.len() as f64))
}

/// A random partial cloud by radius: picks a seed point uniformly from the cloud and returns
/// `(seed index, indices of all points within radius (m) of it, sorted)`. `tree` must index
/// `cloud.points()`.
pub fn random_partial_radius<R: Rng + ?Sized>(
    cloud: &PointCloud,
    tree: &KdIndex,
    radius: f64,
    rng: &mut R,
) -> Result<(usize, Vec<usize>)> {
    check_positive("radius", radius, true)?;
    check_tree(cloud, tree)?;
    let seed = rng.random_range(0..cloud.len());
    Ok((seed, tree.within(&cloud.points[seed], radius)))
}

/// A random partial cloud by fraction: picks a seed point uniformly and returns
/// `(seed index, indices of its ⌈fraction·n⌉ nearest points, sorted)`, i.e. a compact patch
/// holding `fraction` of the cloud. `fraction` ∈ (0, 1].
pub fn random_partial_fraction<R: Rng + ?Sized>(
    cloud: &PointCloud,
    tree: &KdIndex,
    fraction: f64,
    rng: &mut R,
) -> Result<(usize, Vec<usize>)> {
    if !(fraction > 0.0 && fraction <= 1.0) {
        return Err(IcpError::InvalidParameter {
            name: "fraction",
            reason: format!("must be in (0, 1], got {fraction}"),
        });
    }
    check_tree(cloud, tree)?;
    let seed = rng.random_range(0..cloud.len());
    let k = ((fraction * cloud.len() as f64).ceil() as usize).clamp(1, cloud.len());
    let mut idx: Vec<usize> = tree.knn(&cloud.points[seed], k).into_iter().map(|(i, _)| i).collect();
    idx.sort_unstable();
    Ok((seed, idx))
}

fn check_tree(cloud: &PointCloud, tree: &KdIndex) -> Result<()> {
    if cloud.is_empty() {
        return Err(IcpError::EmptyCloud);
    }
    if tree.len() != cloud.len() {
        return Err(IcpError::LengthMismatch {
            what: "KD-tree size vs cloud",
            expected: cloud.len(),
            got: tree.len(),
        });
    }
    Ok(())
}
