//! Contact parts and the contact-part database (paper Sec. IV-B, Fig. 5a).
//!
//! A **contact part** C_j is the neighbourhood, on an object's point cloud, of the contact
//! points of a successful grasp: every cloud point within `radius` of the thumb or index contact
//! centre. It is stored in its own **part frame**: origin at the centroid of the selected points,
//! axes parallel to the frame of the cloud it was cut from (so a part cut from a cloud in the
//! world frame keeps the world's "up"). With it are stored the thumb and index contacts (centre
//! and outward unit surface normal) in the same frame, and `frame`, the pose of the part frame
//! in the source cloud's frame.
//!
//! The **grasp location vector** of a part placed in a scene by a rigid transform H (part frame →
//! scene) is s = (H·c_thumb, R_H·n_thumb, H·c_index, R_H·n_index) ∈ R¹² (m, unit vectors).
//!
//! [`ContactPartDb`] keeps parts per grasp type k ∈ {0, …, K−1}; it is seeded from the
//! demonstrations and grows only through [`ContactPartDb::add`] (the caller decides success).
//!
//! ## Shape descriptor (the prefilter's index)
//! Each part also keeps the [`shape_descriptor`] of the cloud it was cut from: the square roots
//! of the eigenvalues of that cloud's 3×3 point covariance, largest first, σ₁ ≥ σ₂ ≥ σ₃ (m), the
//! spread of the object as the camera saw it along its principal axes. It does not change
//! under any rotation or translation of the cloud, so a part cut from an object at one pose
//! carries the same descriptor as the same object seen at another pose (up to the parts the
//! camera sees). [`ContactPartDb::nearest_by_shape`] ranks a type's parts by the Euclidean
//! distance of their descriptors to a scene's: the cheap index behind
//! [`crate::MatchOptions::part_prefilter`].
//!
//! ## Per source object ([`ContactPartDb::nearest_by_shape_per_source`])
//! Parts cut from one object carry nearly the same descriptor whatever its pose, so the Q
//! nearest parts can all come from one object while the best ICP match lies on another of
//! similar shape (measured: a flat block, whose type's parts come from a small box and a small
//! cylinder). The per-source rule groups a type's parts into **sources**: in index order each
//! part joins the first group whose first member's descriptor lies within a radius r of its own
//! (m), else it starts a group; the groups, a property of the database alone, stand for the
//! objects the parts were cut from, without the objects' identities. Every source then gives
//! its own Q nearest members (the union over the sources). The kept set contains the per-part
//! rule's Q nearest (the nearest Q overall lie among their sources' Q nearest), so wherever the
//! per-part rule finds the exact search's best match the per-source rule does too; its size is
//! at most Q times the number of sources, which grows with the objects seen, not with the parts
//! stored. With Q ≥ the type's part count: every part.

use nalgebra::{Isometry3, Matrix3, Point3, Translation3, UnitQuaternion, Vector3};

use crate::cloud::{PointCloud, centroid};
use crate::error::{IcpError, Result, check_positive};
use crate::kdtree::KdIndex;

/// Number of grasp types of the task (pinch, power, medium wrap).
pub const NUM_GRASP_TYPES: usize = 3;

/// One finger contact: centre (m) and outward unit surface normal.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Contact {
    /// Contact centre (m).
    pub centre: Point3<f64>,
    /// Unit normal (normalised on construction).
    pub normal: Vector3<f64>,
}

impl Contact {
    /// A contact; the normal is normalised, a zero or non-finite input is an error.
    pub fn new(centre: Point3<f64>, normal: Vector3<f64>) -> Result<Self> {
        let len = normal.norm();
        let finite = centre.iter().all(|v| v.is_finite());
        if !(finite && len.is_finite() && len > 0.0) {
            return Err(IcpError::NonFinite(0));
        }
        Ok(Self { centre, normal: normal / len })
    }

    /// This contact moved by `h`.
    pub fn transformed(&self, h: &Isometry3<f64>) -> Self {
        Self { centre: h * self.centre, normal: h.rotation * self.normal }
    }
}

/// Grasp location vector s ∈ R¹²: `[thumb centre (3), thumb normal (3), index centre (3),
/// index normal (3)]`.
pub fn location_vector(thumb: &Contact, index: &Contact) -> [f64; 12] {
    let mut s = [0.0; 12];
    s[0..3].copy_from_slice(thumb.centre.coords.as_slice());
    s[3..6].copy_from_slice(thumb.normal.as_slice());
    s[6..9].copy_from_slice(index.centre.coords.as_slice());
    s[9..12].copy_from_slice(index.normal.as_slice());
    s
}

/// Inverse of [`location_vector`] (normals re-normalised).
pub fn contacts_from_location(s: &[f64; 12]) -> Result<(Contact, Contact)> {
    Ok((
        Contact::new(Point3::new(s[0], s[1], s[2]), Vector3::new(s[3], s[4], s[5]))?,
        Contact::new(Point3::new(s[6], s[7], s[8]), Vector3::new(s[9], s[10], s[11]))?,
    ))
}

/// The shape descriptor of a cloud (module docs): (σ₁, σ₂, σ₃), the square roots of the
/// eigenvalues of the 3×3 covariance (1/n) Σ (p − p̄)(p − p̄)ᵀ, largest first (m). `None` for
/// no points or a non-finite result.
pub fn shape_descriptor(points: &[Point3<f64>]) -> Option<[f64; 3]> {
    let c = centroid(points)?;
    let mut cov = Matrix3::zeros();
    for p in points {
        let d = p - c;
        cov += d * d.transpose();
    }
    cov /= points.len() as f64;
    let eig = cov.symmetric_eigen();
    let mut s = [0.0; 3];
    for (v, e) in s.iter_mut().zip(eig.eigenvalues.iter()) {
        *v = e.max(0.0).sqrt();
    }
    s.sort_by(|a, b| b.total_cmp(a));
    s.iter().all(|v| v.is_finite()).then_some(s)
}

/// Euclidean distance of two shape descriptors (m).
pub fn shape_distance(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f64>().sqrt()
}

/// A contact part C_j in its part frame (module docs).
#[derive(Clone, Debug, PartialEq)]
pub struct ContactPart {
    points: Vec<Point3<f64>>,
    thumb: Contact,
    index: Contact,
    frame: Isometry3<f64>,
    radius: f64,
    /// [`shape_descriptor`] of the cloud the part was cut from (m).
    source_shape: [f64; 3],
}

impl ContactPart {
    /// Cuts a part out of `cloud` (in any frame F, e.g. the world at grasp time): the points
    /// within `radius` (m) of either contact centre, optionally voxel-downsampled with edge
    /// `voxel` (m). `thumb` / `index` are given in F. `tree` must index `cloud.points()`.
    /// Fails if fewer than `min_points` (at least 3) points are selected. The part's
    /// [`ContactPart::source_shape`] is the [`shape_descriptor`] of the whole `cloud`.
    pub fn from_cloud(
        cloud: &PointCloud,
        tree: &KdIndex,
        thumb: Contact,
        index: Contact,
        radius: f64,
        voxel: Option<f64>,
        min_points: usize,
    ) -> Result<Self> {
        check_positive("radius", radius, false)?;
        if tree.len() != cloud.len() {
            return Err(IcpError::LengthMismatch {
                what: "KD-tree size vs cloud",
                expected: cloud.len(),
                got: tree.len(),
            });
        }
        let mut idx = Vec::new();
        tree.within_into(&thumb.centre, radius, &mut idx);
        tree.within_into(&index.centre, radius, &mut idx);
        idx.sort_unstable();
        idx.dedup();
        let mut sel = cloud.select(&idx)?;
        if let Some(v) = voxel {
            sel = sel.voxel_downsample(v)?;
        }
        let source = shape_descriptor(cloud.points()).ok_or(IcpError::NonFinite(0))?;
        Ok(Self::from_points(sel.points().to_vec(), thumb, index, min_points)?.with_source_shape(source))
    }

    /// A part from points and contacts given in the same frame F; they are re-expressed in the
    /// part frame (origin at the points' centroid, axes of F). Its
    /// [`ContactPart::source_shape`] is the [`shape_descriptor`] of `points` themselves (the
    /// source cloud is not known here; [`ContactPart::with_source_shape`] sets it).
    pub fn from_points(
        points: Vec<Point3<f64>>,
        thumb: Contact,
        index: Contact,
        min_points: usize,
    ) -> Result<Self> {
        let need = min_points.max(3);
        if points.len() < need {
            return Err(IcpError::TooFewPoints { found: points.len(), required: need });
        }
        if let Some(i) = points.iter().position(|p| !p.iter().all(|v| v.is_finite())) {
            return Err(IcpError::NonFinite(i));
        }
        let c = centroid(&points).ok_or(IcpError::EmptyCloud)?;
        let frame = Isometry3::from_parts(Translation3::from(c.coords), UnitQuaternion::identity());
        let inv = frame.inverse();
        let points: Vec<_> = points.iter().map(|p| inv * p).collect();
        let radius = points.iter().map(|p| p.coords.norm()).fold(0.0, f64::max);
        let source_shape = shape_descriptor(&points).ok_or(IcpError::NonFinite(0))?;
        Ok(Self { points, thumb: thumb.transformed(&inv), index: index.transformed(&inv), frame, radius, source_shape })
    }

    /// This part with its source cloud's shape descriptor set to `shape` (m).
    pub fn with_source_shape(mut self, shape: [f64; 3]) -> Self {
        self.source_shape = shape;
        self
    }

    /// [`shape_descriptor`] of the cloud the part was cut from (m).
    pub fn source_shape(&self) -> &[f64; 3] {
        &self.source_shape
    }

    /// Points in the part frame (m).
    pub fn points(&self) -> &[Point3<f64>] {
        &self.points
    }

    /// Thumb contact in the part frame.
    pub fn thumb(&self) -> &Contact {
        &self.thumb
    }

    /// Index-finger contact in the part frame.
    pub fn index(&self) -> &Contact {
        &self.index
    }

    /// Pose of the part frame in the frame of the cloud it was cut from.
    pub fn frame(&self) -> &Isometry3<f64> {
        &self.frame
    }

    /// Largest distance of a part point from the part origin (m).
    pub fn radius(&self) -> f64 {
        self.radius
    }

    /// s = location vector of the contacts moved by `h` (part frame → scene).
    pub fn location_vector(&self, h: &Isometry3<f64>) -> [f64; 12] {
        location_vector(&self.thumb.transformed(h), &self.index.transformed(h))
    }
}

/// Contact parts per grasp type. Grows only through [`ContactPartDb::add`].
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ContactPartDb {
    types: Vec<Vec<ContactPart>>,
}

impl ContactPartDb {
    /// An empty database for `num_types` grasp types.
    pub fn new(num_types: usize) -> Self {
        Self { types: vec![Vec::new(); num_types] }
    }

    /// An empty database for the task's K = [`NUM_GRASP_TYPES`] grasp types.
    pub fn for_task() -> Self {
        Self::new(NUM_GRASP_TYPES)
    }

    /// Number of grasp types K.
    pub fn num_types(&self) -> usize {
        self.types.len()
    }

    /// Adds a part (from a demonstration or a successful grasp) to `grasp_type`; returns its
    /// index j within that type.
    pub fn add(&mut self, grasp_type: usize, part: ContactPart) -> Result<usize> {
        let num_types = self.types.len();
        let list = self
            .types
            .get_mut(grasp_type)
            .ok_or(IcpError::BadGraspType { grasp_type, num_types })?;
        list.push(part);
        Ok(list.len() - 1)
    }

    /// The parts of `grasp_type`.
    pub fn parts(&self, grasp_type: usize) -> Result<&[ContactPart]> {
        self.types
            .get(grasp_type)
            .map(Vec::as_slice)
            .ok_or(IcpError::BadGraspType { grasp_type, num_types: self.types.len() })
    }

    /// Number of parts of `grasp_type` (0 for an unknown type).
    pub fn len_of(&self, grasp_type: usize) -> usize {
        self.types.get(grasp_type).map_or(0, Vec::len)
    }

    /// Total number of parts over all types.
    pub fn len(&self) -> usize {
        self.types.iter().map(Vec::len).sum()
    }

    /// True if no type holds a part.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The indices of the (at most) `q` parts of `grasp_type` whose
    /// [`ContactPart::source_shape`] is nearest to `shape` (Euclidean, m; ties: the lower
    /// index), in ascending index order. With `q` ≥ the type's part count: every index.
    pub fn nearest_by_shape(&self, grasp_type: usize, shape: &[f64; 3], q: usize) -> Result<Vec<usize>> {
        let parts = self.parts(grasp_type)?;
        if q >= parts.len() {
            return Ok((0..parts.len()).collect());
        }
        let mut ranked: Vec<(f64, usize)> =
            parts.iter().enumerate().map(|(j, p)| (shape_distance(p.source_shape(), shape), j)).collect();
        if q > 0 {
            ranked.select_nth_unstable_by(q - 1, |a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        }
        let mut kept: Vec<usize> = ranked[..q].iter().map(|&(_, j)| j).collect();
        kept.sort_unstable();
        Ok(kept)
    }

    /// The sources of `grasp_type`'s parts (module docs, "Per source object"): groups of part
    /// indices (ascending within a group; groups in the order of their first member), each part
    /// in the first group whose first member's source shape is within `radius` (m) of its own.
    pub fn sources(&self, grasp_type: usize, radius: f64) -> Result<Vec<Vec<usize>>> {
        let parts = self.parts(grasp_type)?;
        let mut groups: Vec<Vec<usize>> = Vec::new();
        for (j, p) in parts.iter().enumerate() {
            match groups.iter_mut().find(|g| shape_distance(parts[g[0]].source_shape(), p.source_shape()) <= radius) {
                Some(g) => g.push(j),
                None => groups.push(vec![j]),
            }
        }
        Ok(groups)
    }

    /// The parts of `grasp_type` the per-source rule keeps for a scene of descriptor `shape`
    /// (module docs, "Per source object"): the union over the sources of [`Self::sources`]
    /// (with `radius`, m) of each source's `q` nearest members (distance ties: the lower index),
    /// in ascending index order. With `q` ≥ the type's part count: every index.
    pub fn nearest_by_shape_per_source(&self, grasp_type: usize, shape: &[f64; 3], q: usize, radius: f64) -> Result<Vec<usize>> {
        let parts = self.parts(grasp_type)?;
        if q >= parts.len() {
            return Ok((0..parts.len()).collect());
        }
        let mut kept = Vec::new();
        for source in self.sources(grasp_type, radius)? {
            let mut ranked: Vec<(f64, usize)> = source.into_iter().map(|j| (shape_distance(parts[j].source_shape(), shape), j)).collect();
            ranked.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
            kept.extend(ranked.into_iter().take(q).map(|(_, j)| j));
        }
        kept.sort_unstable();
        Ok(kept)
    }
}
