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
//! iterations on at most `coarse_max_points` points of the part (the **coarse pass**); only the
//! best pair per grasp type is then run to convergence, and its final error is the candidate's
//! d. This prunes most of the cost; `None` runs every pair fully.
//!
//! ## Pruning cascade (stage 0, off by default)
//! With `prune_keep = Some(T)`, a cheaper **stage 0** runs first over all P·M pairs of a grasp
//! type: at most `prune_iterations` ICP iterations on at most `prune_points` points of the part;
//! only the T pairs with the lowest stage-0 error d⁰ (ties: lower j·M + m) go on to the coarse
//! pass, which visits them in the usual (j, m) order. With T ≥ P·M the result is exactly that
//! of no stage 0. With `prune_points ≥ coarse_max_points` stage 0 is the first
//! `prune_iterations` iterations of the coarse pass itself (**resume mode**): a kept pair's
//! coarse registration continues from its stage-0 transform with the rest of the budget, so its
//! coarse result is bit-identical to the uncut one (for coarse sources of fewer than
//! 32·`coarse_stride` points, which the default 64 are), and the candidates differ from the
//! uncut ones only where the uncut coarse winner was not kept. Cost per pair, in
//! nearest-neighbour queries: coarse (c + 1)·min(n, `coarse_max_points`), stage 0
//! (`prune_iterations` + 1)·min(n, `prune_points`).
//!
//! ## Shape prefilter (off by default)
//! With `part_prefilter = Some(Q)`, before any ICP only the Q parts of each grasp type whose
//! source-cloud [`shape_descriptor`] (σ₁ ≥ σ₂ ≥ σ₃ of the cloud a part was cut from, m) is
//! nearest to the scene cloud's are matched, for every partial cloud of the scene
//! ([`ContactPartDb::nearest_by_shape`]; ties: the lower index). The kept parts are visited in
//! their database order, so with Q ≥ a type's part count the result is bit-identical to no
//! prefilter. It costs one 3×3 covariance per scene and one distance per stored part, so the ICP
//! work of a scene is bounded by Q·K parts whatever the database size; it changes the candidates
//! where the exact search's best part is not among the Q nearest shapes. With
//! `prefilter_source_radius = Some(r)` the parts are chosen per source object instead
//! ([`ContactPartDb::nearest_by_shape_per_source`]: parts grouped by source shape within r,
//! the Q nearest of every source; at most Q times the number of sources per type).
//!
//! ## Cost and exactness of [`SceneMatcher::candidates`]
//! * Partial clouds with identical point sets (on an object smaller than `partial_radius`
//!   every seed gives the whole cloud) are matched once; the copies differ only in `seed`.
//! * With `threads` > 1 the (distinct partial cloud, grasp type) units are matched on that many
//!   threads, each with its own buffers, and the results are put back in (partial, type) order:
//!   bit-identical for any thread count.
//! * Options are validated once per call, not per registration.
//! * Without trimming (`icp.trim_fraction` = 1) and with a finite correspondence limit ρ, each
//!   partial cloud's target gets a [`crate::NearGrid`] and every pass finds its correspondences
//!   by the bounded grid search (`near_grid`, default on): the nearest point within ρ, or none,
//!   which is all an untrimmed ICP uses, so the registrations and the candidates are the
//!   KD-tree's bit for bit (tests `near_grid.rs`; configs/grasp.toml's seeds 1–5 give
//!   byte-identical runs), at about 0.6 of the matching's CPU time (replay of a seed-1
//!   configs/grasp.toml run, episodes 36–99, load 6 on 2 cores: 107–111 ms of CPU per scene with
//!   the KD-tree, 63–70 ms with the grid).
//!
//! ## Matching ahead ([`SceneMatcher::candidates_cached`])
//! The partial clouds of a scene are drawn once ([`SceneMatcher::draw_partials`]) and every
//! registration of a (partial, grasp type, part) is kept in a [`MatchCache`], with each unit's
//! finished candidate (its winning pair (j, m) after the fine pass and refinement). A later
//! call on the same scene, against a database that has grown since (parts are only appended
//! and never change), registers only the parts it has not seen, re-runs the selection scan
//! over the cached results in the same (j, m) order, and redoes the fine pass only where the
//! winner changed: the candidates are those of one [`SceneMatcher::candidates`] call against
//! the grown database, bit for bit. The perception uses it to match a scene while the robot
//! still executes the episode before it, and to finish it when that episode's outcome has
//! added its part. Under a stage-0 cut that changes which pairs are kept the cache is not used
//! (the kept pairs depend on every selected part).
//!
//! [`icp_prior`] turns d into the prior term of Eq. 18 so that a better (smaller) error gives a
//! **larger** score.

use std::f64::consts::TAU;

use nalgebra::{Isometry3, Point3, Translation3, Unit, UnitQuaternion, Vector3};
use rand::{Rng, RngExt};

use crate::cloud::{PointCloud, centroid};
use crate::error::{IcpError, Result, check_positive};
use crate::icp::{IcpOptions, IcpResult, IcpScratch, IcpTarget, icp_prevalidated};
use crate::kdtree::KdIndex;
use crate::normals::{NormalOrientation, estimate_normals};
use crate::parts::{Contact, ContactPart, ContactPartDb, location_vector, shape_descriptor};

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
    /// Worker threads of [`SceneMatcher::candidates`] (≥ 1; 1 = serial). The distinct partial
    /// clouds are shared out among them; the result does not depend on this number.
    pub threads: usize,
    /// Stage 0 of the pruning cascade (module docs): per grasp type only the `prune_keep` best
    /// (part, hypothesis) pairs of the stage-0 pass go on to the coarse pass. `None` (the
    /// default) runs every pair through it.
    pub prune_keep: Option<usize>,
    /// Stage 0: each part is represented by at most this many of its points (≥ 6; every
    /// ⌈n / this⌉-th point).
    pub prune_points: usize,
    /// Stage 0: ICP iteration budget (≥ 1).
    pub prune_iterations: usize,
    /// Shape prefilter (module docs): per grasp type only the Q parts whose source shape is
    /// nearest the scene's are matched (≥ 1). `None` (the default): every part.
    pub part_prefilter: Option<usize>,
    /// With `part_prefilter`: `Some(r)` keeps the Q nearest parts of every source object (module
    /// docs; r > 0, m, the radius that groups parts by source shape). `None` (the default): the Q nearest
    /// parts.
    pub prefilter_source_radius: Option<f64>,
    /// Correspondences by the bounded grid search ([`crate::grid`]) where it applies (no
    /// trimming, a finite correspondence limit): the same candidates, bit for bit, as the
    /// KD-tree's, and cheaper. `false` searches the KD-tree (the reference the tests compare
    /// with). Default `true`.
    pub near_grid: bool,
}

impl Default for MatchOptions {
    /// 4 cm partials, point-to-plane ICP (1 cm max distance, 90 % trimming, 30 iterations),
    /// 4 yaw hypotheses about +z, ≥ 50 % inliers, 20-point partials, 4 mm refinement, k = 12,
    /// 6 coarse iterations on at most 64 points per part, one thread, no stage 0 (its budget,
    /// when enabled: 2 iterations on at most 16 points), no shape prefilter, the grid search.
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
            threads: 1,
            prune_keep: None,
            prune_points: 16,
            prune_iterations: 2,
            part_prefilter: None,
            prefilter_source_radius: None,
            near_grid: true,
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
        if self.threads == 0 {
            return Err(IcpError::InvalidParameter { name: "threads", reason: "must be ≥ 1".into() });
        }
        if self.prune_keep == Some(0) {
            return Err(IcpError::InvalidParameter { name: "prune_keep", reason: "must be ≥ 1".into() });
        }
        if self.prune_points < 6 {
            return Err(IcpError::InvalidParameter { name: "prune_points", reason: "must be ≥ 6".into() });
        }
        if self.prune_iterations == 0 {
            return Err(IcpError::InvalidParameter { name: "prune_iterations", reason: "must be ≥ 1".into() });
        }
        if self.part_prefilter == Some(0) {
            return Err(IcpError::InvalidParameter { name: "part_prefilter", reason: "must be ≥ 1".into() });
        }
        if let Some(r) = self.prefilter_source_radius {
            check_positive("prefilter_source_radius", r, false)?;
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

/// The random partial clouds of one scene ([`SceneMatcher::draw_partials`]).
#[derive(Clone, Debug, PartialEq)]
pub struct Partials {
    /// Seed point (index into the cloud) of each partial, in draw order.
    seeds: Vec<usize>,
    /// Sorted cloud indices of each partial.
    sets: Vec<Vec<usize>>,
    /// The partials matched: the first of each distinct point set.
    distinct: Vec<usize>,
    /// first[i]: the slot in `distinct` of partial i's point set.
    first: Vec<usize>,
}

impl Partials {
    /// The seed points, in draw order.
    pub fn seeds(&self) -> &[usize] {
        &self.seeds
    }
}

/// The registrations of one (distinct partial, grasp type) of a scene, kept between calls.
#[derive(Clone, Debug, Default)]
struct UnitCache {
    /// Part j → the pass's result of each of its M yaw hypotheses (`None`: the registration
    /// failed).
    pass: std::collections::BTreeMap<usize, Vec<Option<IcpResult>>>,
    /// The winning pair (j, m) of the last call and its candidate after the fine pass and the
    /// refinement (`None`: rejected there).
    finished: Option<((usize, usize), Option<Candidate>)>,
}

/// What [`SceneMatcher::candidates_cached`] keeps of a scene between calls: the registration of
/// every (distinct partial, grasp type, part) matched so far, and each unit's finished
/// candidate. Parts of the database never change once added, so a later call needs to register
/// only the parts added since (module docs, "Matching ahead").
#[derive(Debug, Default)]
pub struct MatchCache {
    units: Vec<std::sync::Mutex<UnitCache>>,
}

impl MatchCache {
    /// Number of (partial, grasp type, part) registrations held.
    pub fn registered(&self) -> usize {
        self.units.iter().map(|u| u.lock().map_or(0, |u| u.pass.len())).sum()
    }
}

/// Buffers of one matching worker (one per thread), reused across partial clouds and scenes.
#[derive(Clone, Debug, Default)]
struct Worker {
    scratch: IcpScratch,
    /// The strided subset of a part (coarse pass, stage 0).
    sub: Vec<Point3<f64>>,
    /// Radius-query results (refinement).
    idx: Vec<usize>,
    /// Stage 0: (score, pair index j·M + m) of every pair of a grasp type.
    rank: Vec<(f64, usize)>,
    /// Stage 0: whether pair j·M + m goes on to the coarse pass.
    keep: Vec<bool>,
    /// Stage 0 in resume mode: the result of pair j·M + m, continued by the coarse pass.
    stage0: Vec<Option<IcpResult>>,
}

/// An object cloud prepared for matching: the cloud with normals, its KD-tree and the ICP
/// scratch. Build once per scene, query many times.
#[derive(Debug)]
pub struct SceneMatcher {
    cloud: PointCloud,
    tree: KdIndex,
    /// [`shape_descriptor`] of `cloud` (m).
    shape: [f64; 3],
    /// One per thread (grown on demand, kept across calls).
    workers: Vec<Worker>,
    idx: Vec<usize>,
}

/// `points` if it has at most `max` points, else every ⌈n / max⌉-th of them (copied into `out`).
fn strided<'a>(points: &'a [Point3<f64>], max: usize, out: &'a mut Vec<Point3<f64>>) -> &'a [Point3<f64>] {
    if points.len() > max {
        out.clear();
        out.extend(points.iter().step_by(points.len().div_ceil(max)));
        out
    } else {
        points
    }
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
        let shape = shape_descriptor(cloud.points()).ok_or(IcpError::NonFinite(0))?;
        Ok(Self { cloud, tree, shape, workers: vec![Worker::default()], idx: Vec::new() })
    }

    /// The [`shape_descriptor`] of the prepared cloud (m).
    pub fn shape(&self) -> &[f64; 3] {
        &self.shape
    }

    /// Per grasp type, the indices (ascending) of the parts the matching of this scene visits:
    /// all of them, or with `opts.part_prefilter = Some(Q)` the Q nearest in shape (module
    /// docs).
    pub fn selected_parts(&self, db: &ContactPartDb, opts: &MatchOptions) -> Result<Vec<Vec<usize>>> {
        (0..db.num_types())
            .map(|k| match (opts.part_prefilter, opts.prefilter_source_radius) {
                (Some(q), Some(r)) => db.nearest_by_shape_per_source(k, &self.shape, q, r),
                (Some(q), None) => db.nearest_by_shape(k, &self.shape, q),
                (None, _) => Ok((0..db.len_of(k)).collect()),
            })
            .collect()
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
    /// (a type without parts, or without an acceptable match, yields none for that partial),
    /// in partial order and, within a partial, in grasp-type order.
    ///
    /// The N seeds are drawn from `rng` first (one `random_range` each, as N calls of
    /// [`SceneMatcher::match_partial`] would). A partial cloud with the same point set as an
    /// earlier one of the call (a seed on a small object whose whole cloud lies within
    /// `partial_radius` of it) is not matched again: its candidates are the earlier one's with
    /// its own `seed`. The distinct ones are matched on `opts.threads` threads. The result is
    /// the same as N serial [`SceneMatcher::match_partial`] calls, bit for bit, for any number
    /// of threads.
    pub fn candidates<R: Rng + ?Sized>(
        &mut self,
        db: &ContactPartDb,
        n_partials: usize,
        rng: &mut R,
        opts: &MatchOptions,
    ) -> Result<Vec<Candidate>> {
        opts.validate()?;
        let partials = self.draw_partials(n_partials, rng, opts);
        self.candidates_cached(db, &partials, opts, &mut MatchCache::default())
    }

    /// The N random partial clouds of [`SceneMatcher::candidates`]: N seeds drawn from `rng`
    /// (one `random_range` each), their point sets, and which are copies of an earlier one.
    pub fn draw_partials<R: Rng + ?Sized>(&self, n_partials: usize, rng: &mut R, opts: &MatchOptions) -> Partials {
        let seeds: Vec<usize> = (0..n_partials).map(|_| rng.random_range(0..self.cloud.len())).collect();
        let sets: Vec<Vec<usize>> = seeds
            .iter()
            .map(|&s| {
                let mut idx = Vec::new();
                self.tree.within_into(&self.cloud.points()[s], opts.partial_radius, &mut idx);
                idx.sort_unstable();
                idx
            })
            .collect();
        // first[i]: the slot in `distinct` of partial i's point set.
        let mut distinct: Vec<usize> = Vec::new();
        let mut first = Vec::with_capacity(n_partials);
        for i in 0..n_partials {
            match distinct.iter().position(|&d| sets[d] == sets[i]) {
                Some(slot) => first.push(slot),
                None => {
                    first.push(distinct.len());
                    distinct.push(i);
                }
            }
        }
        Partials { seeds, sets, distinct, first }
    }

    /// [`SceneMatcher::candidates`] on partial clouds drawn before ([`SceneMatcher::draw_partials`]),
    /// reusing the registrations `cache` holds from earlier calls on the same scene and
    /// partials (module docs, "Matching ahead"): the result is that of
    /// [`SceneMatcher::candidates`] with the same draws against `db`, bit for bit, however
    /// many parts were added to `db` since the cache was filled (parts are only appended).
    /// `opts` must be the same in every call with one cache.
    pub fn candidates_cached(
        &mut self,
        db: &ContactPartDb,
        partials: &Partials,
        opts: &MatchOptions,
        cache: &mut MatchCache,
    ) -> Result<Vec<Candidate>> {
        opts.validate()?;
        let Partials { seeds, sets, distinct, first } = partials;
        let n_partials = seeds.len();
        let n_types = db.num_types();
        let units = distinct.len() * n_types;
        if cache.units.len() != units {
            cache.units = (0..units).map(|_| std::sync::Mutex::new(UnitCache::default())).collect();
        }
        let cells = &cache.units;
        let selected = self.selected_parts(db, opts)?;
        let selected = &selected;
        let (cloud, tree) = (&self.cloud, &self.tree);
        // One unit per (distinct partial, grasp type), handed out in that order to whichever
        // worker is free; a unit's result does not depend on the worker, and they are put back
        // in unit order. A unit's cache cell is locked by the one worker matching it.
        let threads = if n_types == 0 { 1 } else { opts.threads.min(units).max(1) };
        if self.workers.len() < threads {
            self.workers.resize_with(threads, Worker::default);
        }
        let run_unit = |u: usize, worker: &mut Worker| -> Result<Vec<Candidate>> {
            let (slot, k) = (u / n_types, u % n_types);
            let i = distinct[slot];
            let mut cell = cells[u].lock().unwrap_or_else(std::sync::PoisonError::into_inner);
            match_set(cloud, tree, db, selected, k..k + 1, &sets[i], seeds[i], opts, worker, Some(&mut cell))
        };
        let mut by_unit: Vec<Option<Result<Vec<Candidate>>>> = Vec::with_capacity(units);
        if threads == 1 {
            // Serial: in unit order, stopping at the first error (as the threaded results are
            // read below).
            for u in 0..units {
                let r = run_unit(u, &mut self.workers[0]);
                let failed = r.is_err();
                by_unit.push(Some(r));
                if failed {
                    break;
                }
            }
            by_unit.resize_with(units, || None);
        } else {
            let next = std::sync::atomic::AtomicUsize::new(0);
            let per_worker: Vec<Vec<(usize, Result<Vec<Candidate>>)>> = std::thread::scope(|scope| {
                let handles: Vec<_> = self.workers[..threads]
                    .iter_mut()
                    .map(|worker| {
                        let (next, run_unit) = (&next, &run_unit);
                        scope.spawn(move || {
                            let mut done = Vec::new();
                            loop {
                                let u = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                                if u >= units {
                                    return done;
                                }
                                done.push((u, run_unit(u, worker)));
                            }
                        })
                    })
                    .collect();
                handles
                    .into_iter()
                    .map(|h| h.join().unwrap_or_else(|panic| std::panic::resume_unwind(panic)))
                    .collect()
            });
            by_unit.resize_with(units, || None);
            for (u, r) in per_worker.into_iter().flatten() {
                by_unit[u] = Some(r);
            }
        }
        // Partial by partial, types in order; the first error (in that order) ends it.
        let mut results: Vec<Vec<Candidate>> = Vec::with_capacity(distinct.len());
        let mut error: Option<(usize, IcpError)> = None;
        'partials: for slot in 0..distinct.len() {
            let mut cands = Vec::new();
            for unit in &mut by_unit[slot * n_types..(slot + 1) * n_types] {
                match unit.take() {
                    Some(Ok(c)) => cands.extend(c),
                    Some(Err(e)) => {
                        error = Some((slot, e));
                        break 'partials;
                    }
                    None => unreachable!("every unit before the first error is matched"),
                }
            }
            results.push(cands);
        }
        let mut out = Vec::with_capacity(n_partials * n_types);
        for (i, &slot) in first.iter().enumerate() {
            // Slots are numbered in order of first appearance, so the first partial at or past
            // the failed slot is its first occurrence: where a serial loop stops.
            if let Some((bad, e)) = &error
                && slot >= *bad
            {
                return Err(e.clone());
            }
            out.extend(results[slot].iter().map(|c| Candidate { seed: seeds[i], ..c.clone() }));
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
        let selected = self.selected_parts(db, opts)?;
        match_set(&self.cloud, &self.tree, db, &selected, 0..db.num_types(), &self.idx, seed, opts, &mut self.workers[0], None)
    }

    /// s of `part` placed by `h`, each contact refined on the cloud within `radius` (module
    /// docs).
    pub fn refined_location(&mut self, part: &ContactPart, h: &Isometry3<f64>, radius: f64) -> [f64; 12] {
        refined_location(&self.cloud, &self.tree, part, h, radius, &mut self.idx)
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

/// The candidates of the grasp types `types` on the partial cloud of the (sorted) indices `idx`
/// into `cloud` (`seed`: its seed point, reported in the candidates), visiting of type k only
/// the parts `selected[k]` (ascending indices). `opts` are validated by the caller. With
/// `cache` (one grasp type only: `types` of length 1) the registrations of parts matched in an
/// earlier call on the same partial are reused and the new ones stored (not under a stage-0
/// cut, whose kept pairs depend on every selected part).
#[allow(clippy::too_many_arguments)]
fn match_set(
    cloud: &PointCloud,
    tree: &KdIndex,
    db: &ContactPartDb,
    selected: &[Vec<usize>],
    types: std::ops::Range<usize>,
    idx: &[usize],
    seed: usize,
    opts: &MatchOptions,
    w: &mut Worker,
    mut cache: Option<&mut UnitCache>,
) -> Result<Vec<Candidate>> {
    debug_assert!(cache.is_none() || types.len() == 1, "a cache holds one grasp type");
    if idx.len() < opts.min_partial_points.max(6) {
        return Ok(Vec::new());
    }
    let pts: Vec<Point3<f64>> = idx.iter().map(|&i| cloud.points()[i]).collect();
    let normals = cloud.normals().map(|ns| idx.iter().map(|&i| ns[i]).collect());
    let cp = centroid(&pts).ok_or(IcpError::EmptyCloud)?;
    let mut target = IcpTarget::from_points(pts, normals)?;
    // Without trimming, every pass (stage 0, coarse, fine) finds its correspondences by the
    // bounded grid search: the same registrations, bit for bit, and cheaper (crate::grid).
    let rho = opts.icp.max_correspondence_distance;
    if opts.near_grid && opts.icp.trim_fraction >= 1.0 && rho.is_finite() {
        target = target.with_near_grid(rho)?;
    }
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
    // The pass after stage 0: the coarse pass, or the full registration without one.
    let pass = coarse.as_ref().unwrap_or(&opts.icp);
    let pass_points = if coarse.is_some() { opts.coarse_max_points } else { usize::MAX };
    // Resume mode (module docs): stage 0 is the start of the pass itself.
    let resume = opts.prune_points >= pass_points;
    let stage0 = IcpOptions { max_iterations: opts.prune_iterations.min(pass.max_iterations), ..opts.icp.clone() };
    let rest = IcpOptions { max_iterations: pass.max_iterations - stage0.max_iterations, ..pass.clone() };
    let n_inits = inits.len();
    let mut out = Vec::new();
    for k in types {
        let parts = db.parts(k)?;
        let sel = selected.get(k).map_or(&[][..], Vec::as_slice);
        let n_pairs = parts.len() * n_inits;
        // Stage 0: keep[j·M + m] for the `prune_keep` best pairs of the selected parts (all of
        // their pairs without it).
        w.keep.clear();
        let mut pruned = false;
        match opts.prune_keep {
            Some(t) if t < sel.len() * n_inits => {
                pruned = true;
                w.rank.clear();
                w.stage0.clear();
                if resume {
                    w.stage0.resize(n_pairs, None);
                }
                for &j in sel {
                    let part = &parts[j];
                    let src = strided(part.points(), if resume { pass_points } else { opts.prune_points }, &mut w.sub);
                    for (m, init) in inits.iter().enumerate() {
                        let r = icp_prevalidated(src, &target, init, &stage0, &mut w.scratch).ok();
                        w.rank.push((r.as_ref().map_or(f64::INFINITY, |r| r.rmse), j * n_inits + m));
                        if resume {
                            w.stage0[j * n_inits + m] = r;
                        }
                    }
                }
                w.rank.select_nth_unstable_by(t - 1, |a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
                w.keep.resize(n_pairs, false);
                for &(_, pair) in &w.rank[..t] {
                    w.keep[pair] = true;
                }
            }
            _ => {
                w.keep.resize(n_pairs, false);
                for &j in sel {
                    w.keep[j * n_inits..(j + 1) * n_inits].fill(true);
                }
                w.stage0.clear();
            }
        }
        let mut cell = if pruned { None } else { cache.as_deref_mut() };
        // The first pair (in (j, m) order) with the least error wins: ties keep the earlier.
        let mut best: Option<(usize, usize, IcpResult)> = None;
        let mut fresh: Vec<Option<IcpResult>> = Vec::with_capacity(n_inits);
        for &j in sel {
            let part = &parts[j];
            if !w.keep[j * n_inits..(j + 1) * n_inits].contains(&true) {
                continue;
            }
            let have = cell.as_ref().is_some_and(|c| c.pass.contains_key(&j));
            if !have {
                {
                    fresh.clear();
                    let src = strided(part.points(), pass_points, &mut w.sub);
                    for (m, init) in inits.iter().enumerate() {
                        let pair = j * n_inits + m;
                        let r = if !w.keep[pair] {
                            None
                        } else {
                            match w.stage0.get(pair) {
                                // Resume: continue stage 0's registration with the rest of the budget.
                                Some(None) => None,
                                Some(Some(r0)) if r0.converged || rest.max_iterations == 0 => Some(r0.clone()),
                                Some(Some(r0)) => icp_prevalidated(src, &target, &r0.transform, &rest, &mut w.scratch).ok(),
                                None => icp_prevalidated(src, &target, init, pass, &mut w.scratch).ok(),
                            }
                        };
                        fresh.push(r);
                    }
                }
                if let Some(c) = cell.as_deref_mut() {
                    c.pass.insert(j, std::mem::take(&mut fresh));
                }
            }
            let results: &[Option<IcpResult>] = match cell.as_deref() {
                Some(c) => c.pass.get(&j).map_or(&[][..], Vec::as_slice),
                None => &fresh,
            };
            for (m, r) in results.iter().enumerate() {
                let Some(r) = r else { continue };
                // In the coarse pass the fraction is checked after refinement only.
                if coarse.is_none() && r.inlier_fraction < opts.min_inlier_fraction {
                    continue;
                }
                if best.as_ref().is_none_or(|(_, _, b)| r.rmse < b.rmse) {
                    best = Some((j, m, r.clone()));
                }
            }
        }
        let Some((j, m, mut r)) = best else { continue };
        if let Some(c) = cell.as_deref()
            && let Some(((cj, cm), done)) = &c.finished
            && (*cj, *cm) == (j, m)
        {
            out.extend(done.clone().map(|c| Candidate { seed, ..c }));
            continue;
        }
        let finish = |r: &mut IcpResult, w: &mut Worker| -> Option<Candidate> {
            if coarse.is_some() {
                let fine = icp_prevalidated(parts[j].points(), &target, &r.transform, &opts.icp, &mut w.scratch).ok()?;
                *r = fine;
                if r.inlier_fraction < opts.min_inlier_fraction {
                    return None;
                }
            }
            let s = match opts.refine_radius {
                Some(rad) => refined_location(cloud, tree, &parts[j], &r.transform, rad, &mut w.idx),
                None => parts[j].location_vector(&r.transform),
            };
            Some(Candidate { grasp_type: k, s, d_icp: r.rmse, part: j, transform: r.transform, inlier_fraction: r.inlier_fraction, seed })
        };
        let done = finish(&mut r, w);
        if let Some(c) = cell {
            c.finished = Some(((j, m), done.clone()));
        }
        out.extend(done);
    }
    Ok(out)
}

/// s of `part` placed by `h`, each contact refined on `cloud` within `radius` (module docs);
/// `idx` is a buffer.
fn refined_location(
    cloud: &PointCloud,
    tree: &KdIndex,
    part: &ContactPart,
    h: &Isometry3<f64>,
    radius: f64,
    idx: &mut Vec<usize>,
) -> [f64; 12] {
    let thumb = refine_contact(cloud, tree, &part.thumb().transformed(h), radius, idx);
    let index = refine_contact(cloud, tree, &part.index().transformed(h), radius, idx);
    location_vector(&thumb, &index)
}

fn refine_contact(cloud: &PointCloud, tree: &KdIndex, c: &Contact, radius: f64, idx: &mut Vec<usize>) -> Contact {
    idx.clear();
    tree.within_into(&c.centre, radius, idx);
    if idx.is_empty() {
        return *c;
    }
    let pts = cloud.points();
    let mut sp = Vector3::zeros();
    let mut sn = Vector3::zeros();
    for &i in idx.iter() {
        sp += pts[i].coords;
        if let Some(ns) = cloud.normals() {
            let n = ns[i];
            sn += if n.dot(&c.normal) < 0.0 { -n } else { n };
        }
    }
    let centre = Point3::from(sp / idx.len() as f64);
    let normal = sn.try_normalize(1e-9).unwrap_or(c.normal);
    Contact { centre, normal }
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
