//! Grasp-location candidates by matching contact parts onto an object cloud (paper Sec. IV-B).
//!
//! For an object cloud P and each of N random partial clouds p_i ⊂ P (all points of P within
//! `partial_radius` of a uniformly drawn seed point of P):
//! for each grasp type k and each stored part C_j of type k, ICP estimates H_ij (part frame →
//! cloud frame) such that H_ij C_j lies on p_i (source C_j, target p_i with P's normals), from
//! `yaw_hypotheses` initial guesses: the part origin put at the centroid of p_i, rotated about
//! `up` by 2πm/M, m = 0…M−1. Matches whose inlier fraction is below `min_inlier_fraction` are
//! discarded; the part j* with the lowest matching error d_ij (the ICP inlier RMSE, m; see
//! [`crate::icp`]) gives the candidate of (i, k):
//!
//! * `s` = (H·c_thumb, R·n_thumb, H·c_index, R·n_index) of C_j* moved by H_ij*, optionally
//!   **refined on P**: each centre is replaced by the mean of the points of P within
//!   `refine_radius` of it, each normal by the normalised mean of their normals (each flipped to
//!   agree with the transformed normal); with no point in range the transformed value is kept;
//! * `d_icp` = d_ij* (m); the grasp part p̂_i on P is [`SceneMatcher::grasp_part`].
//!
//! With `coarse_iterations = Some(c)`, every (part, hypothesis) pair first runs at most c ICP
//! iterations on at most `coarse_max_points` points of the part; only the best pair per grasp type is then run to convergence, and its final
//! error is the candidate's d. This prunes most of the cost; `None` runs every pair fully.
//!
//! [`icp_prior`] turns d into the prior term of Eq. 18 so that a better (smaller) error gives a
//! **larger** score.

use std::f64::consts::TAU;

use nalgebra::{Isometry3, Point3, Translation3, Unit, UnitQuaternion, Vector3};
use rand::{Rng, RngExt};

use crate::cloud::{PointCloud, centroid};
use crate::error::{IcpError, Result, check_positive};
use crate::icp::{IcpOptions, IcpResult, IcpScratch, IcpTarget, icp};
use crate::kdtree::KdIndex;
use crate::normals::{NormalOrientation, estimate_normals};
use crate::parts::{Contact, ContactPart, ContactPartDb, location_vector};

/// Parameters of [`match_candidates`]. Distances in metres.
#[derive(Clone, Debug, PartialEq)]
pub struct MatchOptions {
    /// Radius of a random partial cloud p_i around its seed point (m). Choose it about the
    /// extent of the stored parts (their [`ContactPart::radius`]) or a little larger.
    pub partial_radius: f64,
    /// ICP parameters of each part-to-partial match.
    pub icp: IcpOptions,
    /// Number M of initial rotations about `up` (≥ 1).
    pub yaw_hypotheses: usize,
    /// The axis of the yaw hypotheses (normalised; the world's vertical for objects on a table).
    pub up: Vector3<f64>,
    /// A match with a smaller inlier fraction is discarded (∈ [0, 1]).
    pub min_inlier_fraction: f64,
    /// Partial clouds with fewer points are skipped.
    pub min_partial_points: usize,
    /// Radius of the refinement of s on P (m); `None` keeps the transformed contacts.
    pub refine_radius: Option<f64>,
    /// k of the PCA normals estimated on P if the cloud has none (oriented away from P's
    /// centroid).
    pub normal_k: usize,
    /// Iteration budget of the coarse pass (module docs); `None` disables pruning.
    pub coarse_iterations: Option<usize>,
    /// In the coarse pass each part is represented by at most this many of its points (every
    /// ⌈n / this⌉-th point); the final pass always uses all points.
    pub coarse_max_points: usize,
}

impl Default for MatchOptions {
    /// 4 cm partials, point-to-plane ICP (1 cm max distance, 90 % trimming, 30 iterations),
    /// 4 yaw hypotheses about +z, ≥ 50 % inliers, 20-point partials, 4 mm refinement, k = 12,
    /// 6 coarse iterations on at most 64 points per part.
    fn default() -> Self {
        Self {
            partial_radius: 0.04,
            icp: IcpOptions {
                max_correspondence_distance: 0.01,
                trim_fraction: 0.9,
                ..IcpOptions::point_to_plane()
            },
            yaw_hypotheses: 4,
            up: Vector3::z(),
            min_inlier_fraction: 0.5,
            min_partial_points: 20,
            refine_radius: Some(0.004),
            normal_k: 12,
            coarse_iterations: Some(6),
            coarse_max_points: 64,
        }
    }
}

impl MatchOptions {
    /// Checks every field's range.
    pub fn validate(&self) -> Result<()> {
        check_positive("partial_radius", self.partial_radius, false)?;
        self.icp.validate()?;
        if self.yaw_hypotheses == 0 {
            return Err(IcpError::InvalidParameter { name: "yaw_hypotheses", reason: "must be ≥ 1".into() });
        }
        if !(self.up.norm() > 0.0 && self.up.iter().all(|v| v.is_finite())) {
            return Err(IcpError::InvalidParameter { name: "up", reason: "must be a finite non-zero vector".into() });
        }
        if !(0.0..=1.0).contains(&self.min_inlier_fraction) {
            return Err(IcpError::InvalidParameter {
                name: "min_inlier_fraction",
                reason: format!("must be in [0, 1], got {}", self.min_inlier_fraction),
            });
        }
        if let Some(r) = self.refine_radius {
            check_positive("refine_radius", r, false)?;
        }
        if self.coarse_max_points < 6 {
            return Err(IcpError::InvalidParameter { name: "coarse_max_points", reason: "must be ≥ 6".into() });
        }
        if self.coarse_iterations == Some(0) {
            return Err(IcpError::InvalidParameter { name: "coarse_iterations", reason: "must be ≥ 1".into() });
        }
        Ok(())
    }
}

/// One grasp-location candidate: the best part of one grasp type on one partial cloud.
#[derive(Clone, Debug, PartialEq)]
pub struct Candidate {
    /// Grasp type k.
    pub grasp_type: usize,
    /// Grasp location vector s ∈ R¹² (module docs), in the cloud's frame.
    pub s: [f64; 12],
    /// Matching error d_ICP of the chosen part (inlier RMSE, m).
    pub d_icp: f64,
    /// Index j* of the chosen part within its grasp type.
    pub part: usize,
    /// H_ij*: part frame → cloud frame.
    pub transform: Isometry3<f64>,
    /// Inlier fraction of the chosen match.
    pub inlier_fraction: f64,
    /// Index in P of the seed point of the partial cloud p_i.
    pub seed: usize,
}

/// An object cloud prepared for matching: the cloud with normals, its KD-tree and the ICP
/// scratch. Build once per scene, query many times.
#[derive(Debug)]
pub struct SceneMatcher {
    cloud: PointCloud,
    tree: KdIndex,
    scratch: IcpScratch,
    idx: Vec<usize>,
    sub: Vec<Point3<f64>>,
}

impl SceneMatcher {
    /// Prepares `cloud` (copied); normals are estimated (k = `opts.normal_k`, away from the
    /// centroid) if it has none.
    pub fn new(cloud: &PointCloud, opts: &MatchOptions) -> Result<Self> {
        if cloud.is_empty() {
            return Err(IcpError::EmptyCloud);
        }
        let mut cloud = cloud.clone();
        let tree = KdIndex::build(cloud.points())?;
        if cloud.normals().is_none() {
            let n = estimate_normals(cloud.points(), &tree, opts.normal_k, NormalOrientation::AwayFromCentroid)?;
            cloud.set_normals(n)?;
        }
        Ok(Self { cloud, tree, scratch: IcpScratch::default(), idx: Vec::new(), sub: Vec::new() })
    }

    /// The prepared cloud (with normals).
    pub fn cloud(&self) -> &PointCloud {
        &self.cloud
    }

    /// The KD-tree over the cloud.
    pub fn tree(&self) -> &KdIndex {
        &self.tree
    }

    /// N random partial clouds, each matched against every grasp type: up to N·K candidates
    /// (a type without parts, or without an acceptable match, yields none for that partial).
    pub fn candidates<R: Rng + ?Sized>(
        &mut self,
        db: &ContactPartDb,
        n_partials: usize,
        rng: &mut R,
        opts: &MatchOptions,
    ) -> Result<Vec<Candidate>> {
        opts.validate()?;
        let mut out = Vec::with_capacity(n_partials * db.num_types());
        for _ in 0..n_partials {
            let seed = rng.random_range(0..self.cloud.len());
            out.extend(self.match_partial(db, seed, opts)?);
        }
        Ok(out)
    }

    /// The candidates of the partial cloud around point `seed` of the cloud (deterministic).
    pub fn match_partial(
        &mut self,
        db: &ContactPartDb,
        seed: usize,
        opts: &MatchOptions,
    ) -> Result<Vec<Candidate>> {
        opts.validate()?;
        let Some(seed_pt) = self.cloud.points().get(seed).copied() else {
            return Err(IcpError::InvalidParameter {
                name: "seed",
                reason: format!("index {seed} out of range for {} points", self.cloud.len()),
            });
        };
        self.idx.clear();
        self.tree.within_into(&seed_pt, opts.partial_radius, &mut self.idx);
        self.idx.sort_unstable();
        if self.idx.len() < opts.min_partial_points.max(6) {
            return Ok(Vec::new());
        }
        let pts: Vec<Point3<f64>> = self.idx.iter().map(|&i| self.cloud.points()[i]).collect();
        let normals = self.cloud.normals().map(|ns| self.idx.iter().map(|&i| ns[i]).collect());
        let cp = centroid(&pts).ok_or(IcpError::EmptyCloud)?;
        let target = IcpTarget::from_points(pts, normals)?;
        let up = Unit::new_normalize(opts.up);
        let inits: Vec<Isometry3<f64>> = (0..opts.yaw_hypotheses)
            .map(|m| {
                let yaw = TAU * m as f64 / opts.yaw_hypotheses as f64;
                Isometry3::from_parts(Translation3::from(cp.coords), UnitQuaternion::from_axis_angle(&up, yaw))
            })
            .collect();
        let coarse = opts.coarse_iterations.map(|c| IcpOptions {
            max_iterations: c.min(opts.icp.max_iterations),
            ..opts.icp.clone()
        });
        let mut out = Vec::new();
        for k in 0..db.num_types() {
            let parts = db.parts(k)?;
            let mut best: Option<(usize, IcpResult)> = None;
            for (j, part) in parts.iter().enumerate() {
                self.sub.clear();
                let src: &[Point3<f64>] = if coarse.is_some() && part.points().len() > opts.coarse_max_points {
                    let stride = part.points().len().div_ceil(opts.coarse_max_points);
                    self.sub.extend(part.points().iter().step_by(stride));
                    &self.sub
                } else {
                    part.points()
                };
                for init in &inits {
                    let o = coarse.as_ref().unwrap_or(&opts.icp);
                    let Ok(r) = icp(src, &target, init, o, &mut self.scratch) else { continue };
                    // In the coarse pass the fraction is checked after refinement only.
                    if coarse.is_none() && r.inlier_fraction < opts.min_inlier_fraction {
                        continue;
                    }
                    if best.as_ref().is_none_or(|(_, b)| r.rmse < b.rmse) {
                        best = Some((j, r));
                    }
                }
            }
            let Some((j, mut r)) = best else { continue };
            if coarse.is_some() {
                let Ok(fine) = icp(parts[j].points(), &target, &r.transform, &opts.icp, &mut self.scratch)
                else {
                    continue;
                };
                r = fine;
                if r.inlier_fraction < opts.min_inlier_fraction {
                    continue;
                }
            }
            let s = match opts.refine_radius {
                Some(rad) => self.refined_location(&parts[j], &r.transform, rad),
                None => parts[j].location_vector(&r.transform),
            };
            out.push(Candidate {
                grasp_type: k,
                s,
                d_icp: r.rmse,
                part: j,
                transform: r.transform,
                inlier_fraction: r.inlier_fraction,
                seed,
            });
        }
        Ok(out)
    }

    /// s of `part` placed by `h`, each contact refined on the cloud within `radius` (module
    /// docs).
    pub fn refined_location(&mut self, part: &ContactPart, h: &Isometry3<f64>, radius: f64) -> [f64; 12] {
        let thumb = self.refine_contact(&part.thumb().transformed(h), radius);
        let index = self.refine_contact(&part.index().transformed(h), radius);
        location_vector(&thumb, &index)
    }

    fn refine_contact(&mut self, c: &Contact, radius: f64) -> Contact {
        self.idx.clear();
        self.tree.within_into(&c.centre, radius, &mut self.idx);
        if self.idx.is_empty() {
            return *c;
        }
        let pts = self.cloud.points();
        let mut sp = Vector3::zeros();
        let mut sn = Vector3::zeros();
        for &i in &self.idx {
            sp += pts[i].coords;
            if let Some(ns) = self.cloud.normals() {
                let n = ns[i];
                sn += if n.dot(&c.normal) < 0.0 { -n } else { n };
            }
        }
        let centre = Point3::from(sp / self.idx.len() as f64);
        let normal = sn.try_normalize(1e-9).unwrap_or(c.normal);
        Contact { centre, normal }
    }

    /// The grasp part p̂ on the cloud: indices (sorted) of the cloud points within `radius` (m)
    /// of some point of `part` moved by `h`.
    pub fn grasp_part(&self, part: &ContactPart, h: &Isometry3<f64>, radius: f64) -> Vec<usize> {
        let mut out = Vec::new();
        for p in part.points() {
            self.tree.within_into(&(h * p), radius, &mut out);
        }
        out.sort_unstable();
        out.dedup();
        out
    }
}

/// The paper's candidate generation in one call: prepares `cloud` ([`SceneMatcher::new`]) and
/// returns [`SceneMatcher::candidates`].
pub fn match_candidates<R: Rng + ?Sized>(
    db: &ContactPartDb,
    cloud: &PointCloud,
    n_partials: usize,
    rng: &mut R,
    opts: &MatchOptions,
) -> Result<Vec<Candidate>> {
    opts.validate()?;
    SceneMatcher::new(cloud, opts)?.candidates(db, n_partials, rng, opts)
}

/// The ICP prior term of Eq. 18, **d_prior = −d / d_scale** (dimensionless; d and d_scale in m).
///
/// Eq. 18 reads argmax E[CGP-UCB] + γ·d_ICP with γ > 0; taken literally with d an error this
/// would favour bad matches. The upper-level score must use γ·d_prior instead: a perfect match
/// (d = 0) adds 0, every millimetre-scale error d_scale lowers the score by γ. Non-finite or
/// negative d is treated as no match (−∞).
pub fn icp_prior(d: f64, d_scale: f64) -> f64 {
    if !(d.is_finite() && d >= 0.0 && d_scale > 0.0) {
        return f64::NEG_INFINITY;
    }
    -d / d_scale
}

/// A bounded alternative prior, **exp(−d² / (2σ²))** ∈ (0, 1] (1 for a perfect match, → 0 for a
/// poor one); also rises as the match improves. Non-finite or negative d gives 0.
pub fn icp_prior_gaussian(d: f64, sigma: f64) -> f64 {
    if !(d.is_finite() && d >= 0.0 && sigma > 0.0) {
        return 0.0;
    }
    (-(d * d) / (2.0 * sigma * sigma)).exp()
}
