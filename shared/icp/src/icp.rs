//! Iterative Closest Point: rigid registration of a *source* point set onto a *target* cloud.
//!
//! Each iteration
//! 1. **correspondences**: every source point s_i, moved by the current estimate T, is paired
//!    with its nearest target point q_{c(i)} (KD-tree, [`KdIndex::nearest`]);
//! 2. **outlier rejection**: a pair is an *inlier* iff its distance e_i = ‖T s_i − q_{c(i)}‖
//!    satisfies e_i ≤ `max_correspondence_distance` **and** e_i is among the
//!    ⌈`trim_fraction`·n⌉ smallest distances of the n source points (trimmed ICP);
//! 3. **update** over the inliers I:
//!    * [`IcpMethod::PointToPoint`]: the closed-form minimiser of Σ_I ‖R s_i + t − q_i‖²
//!      (Kabsch/Umeyama via the SVD of the 3×3 cross-covariance, with the reflection fix);
//!    * [`IcpMethod::PointToPlane`]: one Gauss-Newton step on Σ_I ((T s_i − q_i)·n_i)² +
//!      w‖T s_i − q_i‖² (w = `point_weight`, default 0.01) with the target normals n_i,
//!      linearised in a 6-vector (ω, v) about the inlier centroid c:
//!      p ↦ R(ω)(p − c) + c + v ≈ p + ω×(p − c) + v, residual r_i + ω·((p_i − c)×n_i) + v·n_i,
//!      solved from the 6×6 normal equations; the update uses the exact rotation exp(ω).
//! 4. **convergence** (optionally preceded by a coarse stage on a strided subset of the
//!    source, `coarse_stride`): stop when the update moves the inlier source centroid by less than
//!    `translation_tolerance` (m) **and** rotates by less than `rotation_tolerance` (rad), or
//!    after `max_iterations` updates.
//!
//! After the loop, correspondences and inliers are recomputed at the final transform and the
//! **matching error** is reported as
//!
//! d = rmse = sqrt( (1/|I|) Σ_{i∈I} ‖T s_i − q_{c(i)}‖² )   (metres, point-to-point, inliers only),
//!
//! with the inlier fraction |I|/n. The same d is reported for both methods, so errors of the two
//! variants are comparable. Buffers live in an [`IcpScratch`]; the iteration loop does not
//! allocate once the scratch has grown to the source size.

use nalgebra::{
    Isometry3, Matrix3, Matrix6, Point3, Rotation3, Translation3, UnitQuaternion, Vector3, Vector6,
};

use crate::cloud::PointCloud;
use crate::error::{IcpError, Result, check_positive};
use crate::grid::NearGrid;
use crate::kdtree::KdIndex;

/// The error metric minimised in each update.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum IcpMethod {
    /// Σ ‖T s − q‖², closed form (Kabsch). Needs no normals; linear convergence.
    PointToPoint,
    /// Σ ((T s − q)·n_q)², Gauss-Newton with target normals; typically converges in few steps.
    PointToPlane,
}

/// ICP parameters. Distances in metres, angles in radians.
#[derive(Clone, Debug, PartialEq)]
pub struct IcpOptions {
    /// Update rule.
    pub method: IcpMethod,
    /// Maximum number of updates (≥ 1).
    pub max_iterations: usize,
    /// Pairs farther apart than this are outliers (m, > 0; `f64::INFINITY` disables).
    pub max_correspondence_distance: f64,
    /// Fraction of the source points kept, the closest ones (∈ (0, 1]; 1 disables trimming).
    /// Set it near the expected overlap for partially overlapping clouds.
    pub trim_fraction: f64,
    /// Convergence threshold on the centroid displacement of one update (m).
    pub translation_tolerance: f64,
    /// Convergence threshold on the rotation angle of one update (rad).
    pub rotation_tolerance: f64,
    /// Weight w ≥ 0 of an added point-to-point term in the point-to-plane objective,
    /// Σ ((T s − q)·n)² + w ‖T s − q‖²: a small w (≈ 0.01–0.1) keeps the tangential directions
    /// of the Gauss-Newton system determined, which stops sliding on flat or curved patches and
    /// escapes the false minima plain point-to-plane has at large initial errors; 0 is pure
    /// point-to-plane. Ignored by point-to-point.
    pub point_weight: f64,
    /// Coarse-to-fine: if > 1, first iterate on every `coarse_stride`-th source point down to
    /// 100× the tolerances, then on all points (shares the `max_iterations` budget; skipped
    /// when the subset would hold fewer than 32 points). 1 disables it; default 4.
    pub coarse_stride: usize,
    /// Fewer inliers than this is an error (at least 3 for point-to-point, 6 for
    /// point-to-plane are used regardless).
    pub min_inliers: usize,
}

impl Default for IcpOptions {
    /// Point-to-plane (point weight 0.01), 30 iterations, 2 cm max distance, no trimming,
    /// 1e-6 m / 1e-6 rad, coarse stride 4.
    fn default() -> Self {
        Self {
            method: IcpMethod::PointToPlane,
            max_iterations: 30,
            max_correspondence_distance: 0.02,
            trim_fraction: 1.0,
            translation_tolerance: 1e-6,
            rotation_tolerance: 1e-6,
            point_weight: 0.01,
            coarse_stride: 4,
            min_inliers: 6,
        }
    }
}

impl IcpOptions {
    /// Point-to-point defaults (60 iterations, otherwise as [`Default`]).
    pub fn point_to_point() -> Self {
        Self { method: IcpMethod::PointToPoint, max_iterations: 60, ..Self::default() }
    }

    /// Point-to-plane defaults ([`Default`]).
    pub fn point_to_plane() -> Self {
        Self::default()
    }

    /// Checks every field's range.
    pub fn validate(&self) -> Result<()> {
        if self.max_iterations == 0 {
            return Err(IcpError::InvalidParameter {
                name: "max_iterations",
                reason: "must be ≥ 1".into(),
            });
        }
        check_positive("max_correspondence_distance", self.max_correspondence_distance, true)?;
        if !(self.trim_fraction > 0.0 && self.trim_fraction <= 1.0) {
            return Err(IcpError::InvalidParameter {
                name: "trim_fraction",
                reason: format!("must be in (0, 1], got {}", self.trim_fraction),
            });
        }
        for (name, v) in [
            ("point_weight", self.point_weight),
            ("translation_tolerance", self.translation_tolerance),
            ("rotation_tolerance", self.rotation_tolerance),
        ] {
            if !(v >= 0.0 && v.is_finite()) {
                return Err(IcpError::InvalidParameter { name, reason: format!("must be ≥ 0, got {v}") });
            }
        }
        Ok(())
    }
}

/// A registration target: points, optional normals and the KD-tree over the points. Build it
/// once and register many sources against it.
#[derive(Debug)]
pub struct IcpTarget {
    points: Vec<Point3<f64>>,
    normals: Option<Vec<Vector3<f64>>>,
    tree: KdIndex,
    /// Optional bounded-search grid ([`IcpTarget::with_near_grid`]).
    grid: Option<NearGrid>,
}

impl IcpTarget {
    /// From a cloud (normals copied if present; point-to-plane needs them).
    pub fn new(cloud: &PointCloud) -> Result<Self> {
        Self::from_points(cloud.points().to_vec(), cloud.normals().map(<[_]>::to_vec))
    }

    /// From points and optional unit normals (one per point).
    pub fn from_points(points: Vec<Point3<f64>>, normals: Option<Vec<Vector3<f64>>>) -> Result<Self> {
        if let Some(ns) = &normals
            && ns.len() != points.len()
        {
            return Err(IcpError::LengthMismatch {
                what: "target normals",
                expected: points.len(),
                got: ns.len(),
            });
        }
        let tree = KdIndex::build(&points)?;
        Ok(Self { points, normals, tree, grid: None })
    }

    /// The target with a [`NearGrid`] of radius ρ = `radius` (m): registrations whose options
    /// have `max_correspondence_distance` = ρ and no trimming (`trim_fraction` = 1) then find
    /// their correspondences with [`NearGrid::nearest_within`] instead of the KD-tree. The
    /// result is the same, bit for bit (module docs of [`crate::grid`]: the inliers and their
    /// distances are the KD-tree's; an outlier's partner is never used), and cheaper. Other
    /// options use the KD-tree.
    pub fn with_near_grid(mut self, radius: f64) -> Result<Self> {
        self.grid = Some(NearGrid::build(&self.points, radius)?);
        Ok(self)
    }

    /// Target points (m).
    pub fn points(&self) -> &[Point3<f64>] {
        &self.points
    }

    /// Target normals, if any.
    pub fn normals(&self) -> Option<&[Vector3<f64>]> {
        self.normals.as_deref()
    }

    /// The KD-tree over the points.
    pub fn tree(&self) -> &KdIndex {
        &self.tree
    }
}

/// Reusable buffers of [`icp`]: grown to the source size once, then reused without allocation.
#[derive(Clone, Debug, Default)]
pub struct IcpScratch {
    corr: Vec<u32>,
    /// T·s_i of the last [`correspond`] (reused by the update, which needs the same points).
    moved: Vec<Point3<f64>>,
    d2: Vec<f64>,
    sel: Vec<f64>,
    sub: Vec<Point3<f64>>,
}

impl IcpScratch {
    /// Scratch pre-sized for sources of up to `n` points.
    pub fn with_capacity(n: usize) -> Self {
        Self {
            corr: Vec::with_capacity(n),
            moved: Vec::with_capacity(n),
            d2: Vec::with_capacity(n),
            sel: Vec::with_capacity(n),
            sub: Vec::with_capacity(n),
        }
    }

    fn prepare(&mut self, n: usize) {
        self.corr.clear();
        self.corr.resize(n, 0);
        self.moved.clear();
        self.moved.resize(n, Point3::origin());
        self.d2.clear();
        self.d2.resize(n, 0.0);
        self.sel.clear();
        self.sel.resize(n, 0.0);
    }
}

/// Outcome of one registration.
#[derive(Clone, Debug, PartialEq)]
pub struct IcpResult {
    /// T: maps source coordinates into the target frame (q ≈ T·s).
    pub transform: Isometry3<f64>,
    /// d: RMSE (m) of the inlier point-to-point distances at `transform` (module docs).
    pub rmse: f64,
    /// |I| / n: inliers over source points, at `transform`.
    pub inlier_fraction: f64,
    /// |I| at `transform`.
    pub inliers: usize,
    /// Updates performed.
    pub iterations: usize,
    /// True if the tolerances were met before `max_iterations`.
    pub converged: bool,
}

/// Registers `source` onto `target` starting from `init` (see the module docs for the exact
/// algorithm and the definition of the returned error).
pub fn icp(
    source: &[Point3<f64>],
    target: &IcpTarget,
    init: &Isometry3<f64>,
    opts: &IcpOptions,
    scratch: &mut IcpScratch,
) -> Result<IcpResult> {
    opts.validate()?;
    icp_prevalidated(source, target, init, opts, scratch)
}

/// [`icp`] without the check of `opts` (the caller has validated them once; the matching's
/// inner loop runs thousands of registrations with the same options).
pub(crate) fn icp_prevalidated(
    source: &[Point3<f64>],
    target: &IcpTarget,
    init: &Isometry3<f64>,
    opts: &IcpOptions,
    scratch: &mut IcpScratch,
) -> Result<IcpResult> {
    if source.is_empty() {
        return Err(IcpError::EmptyCloud);
    }
    let normals = match opts.method {
        IcpMethod::PointToPlane => Some(target.normals().ok_or(IcpError::MissingNormals)?),
        IcpMethod::PointToPoint => None,
    };
    let min_inl = opts.min_inliers.max(match opts.method {
        IcpMethod::PointToPoint => 3,
        IcpMethod::PointToPlane => 6,
    });
    let mut t = *init;
    let mut iterations = 0;
    if opts.coarse_stride > 1 && source.len() / opts.coarse_stride >= min_inl.max(32) {
        // Coarse stage: every `coarse_stride`-th source point, to 100× looser tolerances.
        let mut sub = std::mem::take(&mut scratch.sub);
        sub.clear();
        sub.extend(source.iter().step_by(opts.coarse_stride));
        scratch.prepare(sub.len());
        let loose = (opts.translation_tolerance * 100.0, opts.rotation_tolerance * 100.0);
        let r = iterate(&sub, target, normals, opts, scratch, &mut t, opts.max_iterations, loose, min_inl);
        scratch.sub = sub;
        iterations += r?.0;
    }
    scratch.prepare(source.len());
    let tol = (opts.translation_tolerance, opts.rotation_tolerance);
    let left = opts.max_iterations.saturating_sub(iterations).max(1);
    let (it, converged) = iterate(source, target, normals, opts, scratch, &mut t, left, tol, min_inl)?;
    iterations += it;
    let thr = correspond(source, target, &t, opts, scratch);
    let (mut sum, mut inl) = (0.0, 0usize);
    for &d in &scratch.d2 {
        if d <= thr {
            sum += d;
            inl += 1;
        }
    }
    if inl == 0 {
        return Err(IcpError::TooFewCorrespondences { found: 0, required: min_inl });
    }
    Ok(IcpResult {
        transform: t,
        rmse: (sum / inl as f64).sqrt(),
        inlier_fraction: inl as f64 / source.len() as f64,
        inliers: inl,
        iterations,
        converged,
    })
}

/// The update loop: at most `max_it` updates of `t`; returns (updates, converged).
#[allow(clippy::too_many_arguments)]
fn iterate(
    source: &[Point3<f64>],
    target: &IcpTarget,
    normals: Option<&[Vector3<f64>]>,
    opts: &IcpOptions,
    scratch: &mut IcpScratch,
    t: &mut Isometry3<f64>,
    max_it: usize,
    (trans_tol, rot_tol): (f64, f64),
    min_inl: usize,
) -> Result<(usize, bool)> {
    let mut iterations = 0;
    while iterations < max_it {
        let thr = correspond(source, target, t, opts, scratch);
        let inl = scratch.d2.iter().filter(|&&d| d <= thr).count();
        if inl < min_inl {
            return Err(IcpError::TooFewCorrespondences { found: inl, required: min_inl });
        }
        // Inlier source centroid, for the convergence test and the linearisation point.
        let mut cs = Vector3::zeros();
        for (s, &d) in source.iter().zip(&scratch.d2) {
            if d <= thr {
                cs += s.coords;
            }
        }
        let cs = Point3::from(cs / inl as f64);
        let next = match normals {
            None => kabsch_step(source, target, scratch, thr, &cs),
            Some(ns) => plane_step(target, ns, scratch, thr, t, &(*t * cs), opts.point_weight),
        };
        iterations += 1;
        let Some(next) = next else { return Ok((iterations, false)) };
        let dtrans = (next * cs - *t * cs).norm();
        let drot = (next.rotation * t.rotation.inverse()).angle();
        *t = next;
        if dtrans < trans_tol && drot < rot_tol {
            return Ok((iterations, true));
        }
    }
    Ok((iterations, false))
}

/// Convenience wrapper: builds the target and a scratch, then runs [`icp`].
pub fn icp_clouds(
    source: &PointCloud,
    target: &PointCloud,
    init: &Isometry3<f64>,
    opts: &IcpOptions,
) -> Result<IcpResult> {
    let tgt = IcpTarget::new(target)?;
    let mut scratch = IcpScratch::with_capacity(source.len());
    icp(source.points(), &tgt, init, opts, &mut scratch)
}

/// Fills `scratch.corr` / `scratch.d2` for the transform `t` and returns the squared-distance
/// threshold below which (inclusive) a pair is an inlier.
fn correspond(
    source: &[Point3<f64>],
    target: &IcpTarget,
    t: &Isometry3<f64>,
    opts: &IcpOptions,
    scratch: &mut IcpScratch,
) -> f64 {
    let grid = target.grid.as_ref().filter(|g| opts.trim_fraction >= 1.0 && g.radius() == opts.max_correspondence_distance);
    let pairs = source.iter().zip(scratch.corr.iter_mut()).zip(scratch.d2.iter_mut()).zip(scratch.moved.iter_mut());
    if let Some(grid) = grid {
        // Bounded search: a pair beyond the correspondence limit is an outlier (d² = ∞ > thr).
        for (((s, c), d2), m) in pairs {
            *m = t * s;
            let (j, d) = grid.nearest_within(m).unwrap_or((0, f64::INFINITY));
            *c = j as u32;
            *d2 = d;
        }
    } else {
        let tree = &target.tree;
        for (((s, c), d2), m) in pairs {
            *m = t * s;
            let (j, d) = tree.nearest(m);
            *c = j as u32;
            *d2 = d;
        }
    }
    let mut thr = opts.max_correspondence_distance * opts.max_correspondence_distance;
    if opts.trim_fraction < 1.0 {
        let n = source.len();
        let k = ((opts.trim_fraction * n as f64).ceil() as usize).clamp(1, n);
        scratch.sel.copy_from_slice(&scratch.d2);
        let (_, kth, _) = scratch.sel.select_nth_unstable_by(k - 1, f64::total_cmp);
        thr = thr.min(*kth);
    }
    thr
}

/// Closed-form point-to-point update over the inliers: the full transform (not an increment).
fn kabsch_step(
    source: &[Point3<f64>],
    target: &IcpTarget,
    scratch: &IcpScratch,
    thr: f64,
    cs: &Point3<f64>,
) -> Option<Isometry3<f64>> {
    let tp = &target.points;
    let mut cq = Vector3::zeros();
    let mut n = 0usize;
    for (&j, &d) in scratch.corr.iter().zip(&scratch.d2) {
        if d <= thr {
            cq += tp[j as usize].coords;
            n += 1;
        }
    }
    let cq = Point3::from(cq / n as f64);
    let mut h = Matrix3::zeros();
    for ((s, &j), &d) in source.iter().zip(&scratch.corr).zip(&scratch.d2) {
        if d <= thr {
            h += (s - cs) * (tp[j as usize] - cq).transpose();
        }
    }
    let svd = h.svd(true, true);
    let (u, vt) = (svd.u?, svd.v_t?);
    let v = vt.transpose();
    let mut d = Matrix3::identity();
    if (v * u.transpose()).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    let r = v * d * u.transpose();
    let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    let trans = cq.coords - rot * cs.coords;
    Some(Isometry3::from_parts(Translation3::from(trans), rot))
}

/// One Gauss-Newton point-to-plane step, linearised about the moved inlier centroid `c`, on
/// the moved source points T·s_i and correspondences of the last [`correspond`] (at `t`).
fn plane_step(
    target: &IcpTarget,
    normals: &[Vector3<f64>],
    scratch: &IcpScratch,
    thr: f64,
    t: &Isometry3<f64>,
    c: &Point3<f64>,
    w: f64,
) -> Option<Isometry3<f64>> {
    let tp = &target.points;
    let mut a = Matrix6::<f64>::zeros();
    let mut b = Vector6::<f64>::zeros();
    for ((&p, &j), &d) in scratch.moved.iter().zip(&scratch.corr).zip(&scratch.d2) {
        if d > thr {
            continue;
        }
        let j = j as usize;
        let n = normals[j];
        let r = (p - tp[j]).dot(&n);
        let cr = (p - c).cross(&n);
        let jac = [cr.x, cr.y, cr.z, n.x, n.y, n.z];
        // a += jac·jacᵀ over one triangle: jac_r·jac_c = jac_c·jac_r bit for bit.
        for r0 in 0..6 {
            for c0 in r0..6 {
                let v = jac[r0] * jac[c0];
                a[(r0, c0)] += v;
                if c0 != r0 {
                    a[(c0, r0)] += v;
                }
            }
            b[r0] += jac[r0] * r;
        }
        if w > 0.0 {
            // The point-to-point rows: e = p − q, J = ∂e/∂(ω, v) = [−[p − c]ₓ | I] (3 × 6),
            // added as (w·Jᵀ)·J and (w·Jᵀ)·e. Written out over J's non-zero entries (q = p − c
            // = (x, y, z), −[q]ₓ = [[0, z, −y], [−z, 0, x], [y, −x, 0]]), each entry the same
            // products summed in the same order as the dense 6×3·3×6 product: the dropped
            // terms are the products with J's zeros, ±0, which leave a non-zero sum unchanged.
            let e = p - tp[j];
            let q = p - c;
            let (x, y, z) = (q.x, q.y, q.z);
            let (wx, wy, wz) = (w * x, w * y, w * z);
            // Rows 0–2, columns 0–2: Σ_k (w·J_kr)·J_kc.
            a[(0, 0)] += wz * z + wy * y;
            a[(0, 1)] += -(wy * x);
            a[(0, 2)] += -(wz * x);
            a[(1, 0)] += -(wx * y);
            a[(1, 1)] += wz * z + wx * x;
            a[(1, 2)] += -(wz * y);
            a[(2, 0)] += -(wx * z);
            a[(2, 1)] += -(wy * z);
            a[(2, 2)] += wy * y + wx * x;
            // Rows 0–2, columns 3–5 (w·J_cr) and rows 3–5, columns 0–2 (w·J_rc).
            a[(0, 4)] += -wz;
            a[(0, 5)] += wy;
            a[(1, 3)] += wz;
            a[(1, 5)] += -wx;
            a[(2, 3)] += -wy;
            a[(2, 4)] += wx;
            a[(3, 1)] += wz;
            a[(3, 2)] += -wy;
            a[(4, 0)] += -wz;
            a[(4, 2)] += wx;
            a[(5, 0)] += wy;
            a[(5, 1)] += -wx;
            // Rows 3–5, columns 3–5: w·I.
            a[(3, 3)] += w;
            a[(4, 4)] += w;
            a[(5, 5)] += w;
            b[0] += -(wz * e.y) + wy * e.z;
            b[1] += wz * e.x + -(wx * e.z);
            b[2] += -(wy * e.x) + wx * e.y;
            b[3] += w * e.x;
            b[4] += w * e.y;
            b[5] += w * e.z;
        }
    }
    // Tiny Tikhonov term keeps degenerate geometry (a plane, a sphere) solvable; it only
    // affects directions the data does not constrain.
    let damp = 1e-12 * (a.trace() / 6.0).max(1e-30);
    for i in 0..6 {
        a[(i, i)] += damp;
    }
    let x = a.cholesky()?.solve(&(-b));
    if !x.iter().all(|v| v.is_finite()) {
        return None;
    }
    let omega = Vector3::new(x[0], x[1], x[2]);
    let v = Vector3::new(x[3], x[4], x[5]);
    let rot = UnitQuaternion::from_scaled_axis(omega);
    // Δ(p) = R(ω)(p − c) + c + v
    let delta = Isometry3::from_parts(Translation3::from(c.coords + v - rot * c.coords), rot);
    Some(delta * t)
}

/// Error of an estimated pose against the truth: `(rotation angle of est·truth⁻¹ in rad,
/// ‖t_est − t_truth‖ in m)`.
pub fn pose_error(estimate: &Isometry3<f64>, truth: &Isometry3<f64>) -> (f64, f64) {
    let dr = (estimate.rotation * truth.rotation.inverse()).angle();
    let dt = (estimate.translation.vector - truth.translation.vector).norm();
    (dr, dt)
}
