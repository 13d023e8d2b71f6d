//! Grasping (paper Sec. IV-B): grasp-location candidates by ICP against the contact-part
//! database, which grows with every successful grasp.
//!
//! # Frames
//! Everything here is in the **object frame** ([`prefhrl_grasp`]'s crate docs: origin at the
//! object's centre as it rests on the table, z up, turned by its yaw). The global context s̃ =
//! (object id, x, y, yaw) tells the object's pose on the table; the scene's cloud (world frame)
//! is moved into the object frame with it (the object id gives only the rest height of the
//! centre, which the pose needs). Contacts arrive in the object frame, and ω is in it too.
//!
//! # Candidates of `Scene(e)`
//! The cloud (object frame, voxel-downsampled with edge `cloud_voxel`, PCA normals pointing
//! away from its centroid) is matched by [`prefhrl_icp::SceneMatcher::candidates`]: N =
//! `partial_clouds` random partial clouds, each against every part of every grasp type (yaw
//! hypotheses, coarse-to-fine point-to-plane ICP with trimming), on `icp_threads` threads
//! (identical partial clouds matched once; the result does not depend on the thread count).
//! With `icp_prune_keep` = T > 0 a cheap stage 0 (`icp_prune_points` points per part,
//! `icp_prune_iterations` iterations) first ranks all (part, yaw) pairs of a type and only the
//! best T go on to the coarse pass (prefhrl_icp's matching docs; this changes the candidates
//! slightly, and is off by default). With `icp_part_prefilter` = Q > 0 only the Q parts of each
//! type whose source cloud's shape descriptor (σ₁ ≥ σ₂ ≥ σ₃, the spreads along its principal
//! axes, m) is nearest the scene cloud's are matched at all, so the ICP work of a scene is
//! bounded by Q·K parts however large the database grows (off by default = the exact search;
//! Q at or above a type's part count gives its exact candidates). Each accepted match gives a
//! candidate (k, s, d_icp): s ∈ R¹² = (thumb centre, thumb normal, index centre, index normal)
//! of the best part moved onto the partial and refined on the cloud (with `grasp.context_height`
//! every candidate's s has a 13th entry, the scene's [`perceived_height`], the same for all of
//! them), and
//!
//! **d_icp = [`prefhrl_icp::icp_prior`](d, d_scale) = −d / d_scale**, d the match's
//! [`truncated_error`] in metres (the inlier RMSE with the outliers counted at the ICP's
//! correspondence limit), `d_scale` (1 mm by default) its unit: a perfect match adds 0 to gating's score
//! E[CGP-UCB] + γ·d_icp, each d_scale of error lowers it by γ (so a good match RAISES the score
//! relative to a poor one).
//!
//! **Coverage** (`grasp.icp_coverage_weight` w > 0, not the paper; off by default): ICP's d
//! measures how well the part lies on the scene, not how much of the scene the part explains,
//! so the part of a small object (the small box's pinch, all of it within 3 cm of its contacts)
//! fits a larger one's surface (the ball) as well as a part of that larger object. With w > 0
//! each ICP candidate's error becomes d + w·max(0, d_cov − ½·d_max), d_cov =
//! [`coverage_error`] (m): the RMS distance from the scene points within `part_radius` of the
//! placed contact centres (those the part saw) to the placed part, each truncated at d_max =
//! `icp_max_distance`; so d_icp = −(d + w·[`coverage_excess`])/d_scale. Below ½·d_max the
//! coverage error is what two views of the same shape leave unexplained and does not count.
//! The choice of the best part within a (partial, type) is ICP's (d alone).
//!
//! **Fallback** (a grasp type without parts, i.e. during the demonstrations before the type's
//! first one lifted; a forced type without an accepted match; or no match at all): one
//! geometric candidate for the type, from the cloud's centroid c and its narrowest horizontal
//! principal axis u: thumb at c − a·u with normal −u, index at c + a·u with normal +u (a: the
//! cloud's largest extent along u from c), and d_icp = −`fallback_error`/d_scale (the prior of
//! a match as bad as the ICP's correspondence limit). With an empty cloud c = 0, u = x, a = 2 cm.
//! At most [`MAX_CANDIDATES`] candidates (the configuration keeps 3·N + 3 ≤ 64).
//!
//! # Database growth
//! `Outcome(e)` with `lifted = 1` adds one part to the grasp type of the outcome's option: the
//! thumb and index contact centres ([`prefhrl_grasp::finger_contact_centres`], from
//! the contacts and the executed ω's palm frame), with the cloud's normal nearest each centre
//! (within 1.5 cm; otherwise the direction away from the other finger), cut out of `Scene(e)`'s
//! cloud with radius `part_radius` and voxel edge `part_voxel`. Nothing grows on a failed
//! grasp. With `grasp.part_keep_margin` = m ≥ 0 a learning rollout's part is kept only if the
//! type it used matched the scene by ICP within m of the best type (its best d_icp ≥ the best
//! over the types − m; a type with no ICP match, and every demonstration, keeps it): a grasp of
//! another type's object that happened to lift it (the wrap of the large cylinder, the power
//! grasp of the can) adds no part that would make its type match such objects next time. A part needs at least `min_part_points` (100) points: a grasp on the side the camera
//! does not see adds none, and a part of a handful of points would fit any surface (it made
//! every grasp type match every object equally well). With `grasp.learning_parts = false` only
//! the demonstrations add parts: the database, and so the ICP prior, is the demonstrations'.
//!
//! # Order and episodes in flight
//! With F = `run.episodes_in_flight` the candidates of `Scene(e)` are computed against the
//! database of exactly the outcomes before e − F + 1: after `Outcome(e − F)` has been applied
//! and before `Outcome(e − F + 1)` is (F = 1: after `Outcome(e − 1)`, Algorithm 1). So with
//! F > 1 the physics' scenes ahead are matched while the robot executes the episodes before
//! them, and the database a match sees is at most F − 1 outcomes stale, always by the same
//! amount. Outcomes are applied in episode order, Outcome(a) only once Scene(a + F − 1) is
//! matched, so the machine's outputs do not depend on how Scene and Outcome messages
//! interleave (the journal replays them in any order) nor on the timing. Every random draw (the
//! partial clouds' seeds) comes from one RNG seeded from the run's seed, drawn in episode
//! order.
//!
//! # Matching ahead
//! The physics sends Scene(e) while the robot still executes an earlier episode, before the
//! outcomes its match must see are in. While the machine waits for them it matches Scene(e)
//! **ahead** against the database it has (span `candidates_ahead`): it prepares the cloud,
//! draws the partial clouds (if the database is not empty, as the final match would, in the
//! same place of the random stream) and registers every selected part
//! ([`prefhrl_icp::SceneMatcher::candidates_cached`]). When the outcomes are in, the final
//! match (span `candidates`) registers only the parts they added and redoes a (partial, type)'s
//! fine pass only where its winner changed. The candidates are those of matching Scene(e) from
//! scratch against the final database, bit for bit (prefhrl_icp's tests; the seed-1 runs'
//! episodes are byte-identical), so the order of Algorithm 1 is kept: at F = 1 the candidates
//! of e + 1 see the part of e. What moves is the work: most of it overlaps the rollout.


// NaN-rejecting `!(x > 0)` checks are intended.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use std::collections::BTreeMap;

use nalgebra::{Matrix2, Point3, Vector3};
use prefhrl_config::Config;
use prefhrl_grasp::ObjectPose;
use prefhrl_icp::{Contact, ContactPart, ContactPartDb, IcpOptions, MatchCache, MatchOptions, Partials, PointCloud, SceneMatcher, icp_prior};
use prefhrl_protocol::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// Number of grasp types K.
pub const GRASP_TYPES: usize = prefhrl_icp::NUM_GRASP_TYPES;

/// A cloud normal within this distance of a contact centre is the contact's normal (m).
const NORMAL_SEARCH_RADIUS: f64 = 0.015;

/// The grasp-task settings perception uses (the `[grasp]` section of the run configuration).
#[derive(Debug, Clone, PartialEq)]
pub struct PerceptionSettings {
    /// N: random partial clouds matched per scene.
    pub partial_clouds: usize,
    /// Radius of a random partial cloud, m.
    pub partial_radius: f64,
    /// Initial yaw hypotheses of each ICP match.
    pub yaw_hypotheses: usize,
    /// ICP iteration limit.
    pub icp_iterations: usize,
    /// ICP correspondence distance limit, m.
    pub icp_max_distance: f64,
    /// ICP trimming: fraction of the closest correspondences kept.
    pub icp_trim_fraction: f64,
    /// Matches with a smaller inlier fraction are discarded.
    pub min_inlier_fraction: f64,
    /// Radius of the refinement of s on the cloud, m (0: none).
    pub refine_radius: f64,
    /// Voxel edge of the scene cloud, m (0: none).
    pub cloud_voxel: f64,
    /// Radius of a contact part around each contact centre, m.
    pub part_radius: f64,
    /// Voxel edge of a contact part, m (0: none).
    pub part_voxel: f64,
    /// Smallest number of cloud points of a contact part.
    pub min_part_points: usize,
    /// Unit of the ICP prior, m: d_icp = −d / d_scale.
    pub d_scale: f64,
    /// Matching error assigned to a fallback candidate, m.
    pub fallback_error: f64,
    /// Threads of the ICP matching of one scene (1: serial; the candidates do not depend on it).
    pub icp_threads: usize,
    /// Pruning cascade, stage 0: (part, yaw) pairs kept per grasp type and partial cloud for the
    /// coarse pass (0: off).
    pub icp_prune_keep: usize,
    /// Stage 0: points per part.
    pub icp_prune_points: usize,
    /// Stage 0: ICP iterations.
    pub icp_prune_iterations: usize,
    /// Shape prefilter: parts per grasp type matched per scene, the nearest in shape (0: off).
    pub icp_part_prefilter: usize,
    /// With the prefilter: the radius (m) that groups a type's parts into source objects by
    /// their source shape, each source then giving its Q nearest (0: off, the Q nearest parts;
    /// `prefhrl_icp::ContactPartDb::nearest_by_shape_per_source`).
    pub icp_prefilter_source_radius: f64,
    /// Which parts a type keeps (module docs, "Database growth"): `None` every successful
    /// grasp's; `Some(m)` only a learning rollout's whose type's best ICP prior on the scene
    /// was within m (units of d_scale) of the best type's.
    pub part_keep_margin: Option<f64>,
    /// `grasp.learning_parts`: false, only the demonstrations (forced scenes) add parts.
    pub learning_parts: bool,
    /// `grasp.context_height`: every candidate's s gets the scene's [`perceived_height`] as
    /// its 13th entry.
    pub context_height: bool,
    /// `grasp.icp_coverage_weight` w (0: off): every ICP candidate's error is d + w·d_cov
    /// ([`coverage_error`], module docs).
    pub coverage_weight: f64,
}

impl Default for PerceptionSettings {
    /// The `[grasp]` defaults of the run configuration (one source of truth for them).
    fn default() -> Self {
        PerceptionSettings::from_config(&Config::default())
    }
}

impl PerceptionSettings {
    /// The settings of a run configuration.
    pub fn from_config(config: &Config) -> Self {
        let g = &config.grasp;
        PerceptionSettings {
            partial_clouds: g.partial_clouds as usize,
            partial_radius: g.partial_radius,
            yaw_hypotheses: g.yaw_hypotheses as usize,
            icp_iterations: g.icp_iterations as usize,
            icp_max_distance: g.icp_max_distance,
            icp_trim_fraction: g.icp_trim_fraction,
            min_inlier_fraction: g.min_inlier_fraction,
            refine_radius: g.refine_radius,
            cloud_voxel: g.cloud_voxel,
            part_radius: g.part_radius,
            part_voxel: g.part_voxel,
            min_part_points: g.min_part_points as usize,
            d_scale: g.d_scale,
            fallback_error: g.fallback_error,
            icp_threads: g.icp_threads as usize,
            icp_prune_keep: g.icp_prune_keep as usize,
            icp_prune_points: g.icp_prune_points as usize,
            icp_prune_iterations: g.icp_prune_iterations as usize,
            icp_part_prefilter: g.icp_part_prefilter as usize,
            icp_prefilter_source_radius: g.icp_prefilter_source_radius,
            part_keep_margin: (g.part_keep_margin >= 0.0).then_some(g.part_keep_margin),
            learning_parts: g.learning_parts,
            context_height: g.context_height,
            coverage_weight: g.icp_coverage_weight,
        }
    }

    /// The ICP matching options of these settings.
    pub fn match_options(&self) -> MatchOptions {
        MatchOptions {
            partial_radius: self.partial_radius,
            icp: IcpOptions {
                max_iterations: self.icp_iterations,
                max_correspondence_distance: self.icp_max_distance,
                trim_fraction: self.icp_trim_fraction,
                ..IcpOptions::point_to_plane()
            },
            yaw_hypotheses: self.yaw_hypotheses,
            min_inlier_fraction: self.min_inlier_fraction,
            refine_radius: (self.refine_radius > 0.0).then_some(self.refine_radius),
            threads: self.icp_threads.max(1),
            prune_keep: (self.icp_prune_keep > 0).then_some(self.icp_prune_keep),
            prune_points: self.icp_prune_points,
            prune_iterations: self.icp_prune_iterations,
            part_prefilter: (self.icp_part_prefilter > 0).then_some(self.icp_part_prefilter),
            prefilter_source_radius: (self.icp_prefilter_source_radius > 0.0).then_some(self.icp_prefilter_source_radius),
            ..MatchOptions::default()
        }
    }
}

/// One candidate (s_i, k) as perception publishes it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GraspCandidate {
    pub option: u32,
    pub s: [f64; 12],
    /// The Eq. 18 prior term (module docs).
    pub d_icp: f64,
    /// True for a geometric fallback.
    pub fallback: bool,
}

/// A matched scene, kept until its outcome is applied.
struct Prepared {
    /// The object-frame cloud with normals and its KD-tree (`None`: empty or invalid cloud).
    matcher: Option<SceneMatcher>,
    /// The scene's best ICP prior per grasp type (−∞: no ICP candidate of the type).
    best_prior: [f64; GRASP_TYPES],
    /// A demonstration's scene (a forced type).
    forced: bool,
}

/// A scene matched ahead (module docs, "Matching ahead"): its prepared cloud, its partial
/// clouds (drawn when the database was not empty) and the registrations made so far.
struct Ahead {
    episode: u64,
    matcher: Option<SceneMatcher>,
    partials: Option<Partials>,
    cache: MatchCache,
}

/// The perception state machine of the grasping task.
pub struct GraspPerception {
    settings: PerceptionSettings,
    opts: MatchOptions,
    db: ContactPartDb,
    rng: ChaCha8Rng,
    scenes: BTreeMap<u64, Box<Scene>>,
    prepared: BTreeMap<u64, Prepared>,
    outcomes: BTreeMap<u64, Box<Outcome>>,
    /// Next episode to match (scenes before it are matched).
    next_match: u64,
    /// Outcomes applied (episodes before it).
    applied: u64,
    /// F − 1: how many outcomes the database lags behind the scene being matched.
    lag: u64,
    /// (episode, grasp type) of every part added.
    added: Vec<(u64, usize)>,
    /// The next scene, matched ahead against the database before the outcomes it waits for.
    ahead: Option<Ahead>,
}

impl GraspPerception {
    pub fn new(config: &Config, _run_id: u64) -> anyhow::Result<Self> {
        Self::with_settings(config, PerceptionSettings::from_config(config))
    }

    pub fn with_settings(config: &Config, settings: PerceptionSettings) -> anyhow::Result<Self> {
        let opts = settings.match_options();
        opts.validate()?;
        anyhow::ensure!(
            GRASP_TYPES * settings.partial_clouds + GRASP_TYPES <= MAX_CANDIDATES,
            "perception: {} partial clouds give more than {MAX_CANDIDATES} candidates",
            settings.partial_clouds
        );
        anyhow::ensure!(settings.d_scale > 0.0 && settings.d_scale.is_finite(), "perception: d_scale must be > 0");
        Ok(GraspPerception {
            settings,
            opts,
            db: ContactPartDb::for_task(),
            rng: ChaCha8Rng::seed_from_u64(stream_seed(config.run.seed, ProcessId::Perception)),
            scenes: BTreeMap::new(),
            prepared: BTreeMap::new(),
            outcomes: BTreeMap::new(),
            next_match: 0,
            applied: 0,
            lag: u64::from(config.run.episodes_in_flight.max(1)) - 1,
            added: Vec::new(),
            ahead: None,
        })
    }

    /// The contact-part database.
    pub fn db(&self) -> &ContactPartDb {
        &self.db
    }

    /// (episode, grasp type) of every part added so far.
    pub fn parts_added(&self) -> &[(u64, usize)] {
        &self.added
    }

    /// The candidates of `scene` against the current database, outside the episode bookkeeping
    /// (for benchmarks and inspection; draws from the machine's RNG).
    pub fn candidates_for(&mut self, scene: &Scene) -> Vec<GraspCandidate> {
        self.match_scene(scene, None).0
    }

    /// The object-frame cloud of a scene (`None` if s̃ names no object or the cloud is empty).
    pub fn object_frame_cloud(scene: &Scene) -> Option<PointCloud> {
        let gc = &scene.global_context;
        if scene.global_context_len < 4 || !(gc[0] >= 0.0 && gc[0].fract() == 0.0) {
            return None;
        }
        let spec = prefhrl_grasp::object(gc[0] as u32).ok()?;
        let inv = spec.isometry(&ObjectPose::new(gc[1], gc[2], gc[3])).inverse();
        let n = (scene.n_points as usize).min(MAX_CLOUD_POINTS);
        let pts: Vec<Point3<f64>> =
            scene.cloud[..n].iter().map(|p| inv * Point3::new(p[0] as f64, p[1] as f64, p[2] as f64)).collect();
        if pts.is_empty() {
            return None;
        }
        PointCloud::new(pts).ok()
    }

    /// The scene's object-frame cloud, downsampled, prepared for matching.
    fn prepare(&self, scene: &Scene) -> Option<SceneMatcher> {
        let mut cloud = Self::object_frame_cloud(scene);
        if let (Some(c), true) = (&cloud, self.settings.cloud_voxel > 0.0) {
            cloud = c.voxel_downsample(self.settings.cloud_voxel).ok();
        }
        cloud.as_ref().and_then(|c| SceneMatcher::new(c, &self.opts).ok())
    }

    /// Matches `scene` ahead against the current database (module docs, "Matching ahead"):
    /// draws its partial clouds if the database is not empty (as its final match would, in
    /// the same place of the random stream) and registers every selected part.
    fn match_ahead(&mut self, scene: &Scene) -> Ahead {
        let mut matcher = self.prepare(scene);
        let mut partials = None;
        let mut cache = MatchCache::default();
        if let Some(m) = matcher.as_mut()
            && !self.db.is_empty()
        {
            let p = m.draw_partials(self.settings.partial_clouds, &mut self.rng, &self.opts);
            if let Err(err) = m.candidates_cached(&self.db, &p, &self.opts, &mut cache) {
                tracing::debug!(episode = scene.header.episode, %err, "ICP matching ahead failed (the final match reports it)");
            }
            partials = Some(p);
        }
        Ahead { episode: scene.header.episode, matcher, partials, cache }
    }

    /// Candidates of one scene against the current database (draws from `rng` unless `ahead`
    /// drew its partial clouds), and the prepared cloud.
    fn match_scene(&mut self, scene: &Scene, ahead: Option<Ahead>) -> (Vec<GraspCandidate>, Prepared) {
        let (mut matcher, partials, mut cache) = match ahead {
            Some(a) => (a.matcher, a.partials, a.cache),
            None => (self.prepare(scene), None, MatchCache::default()),
        };
        let mut out = Vec::new();
        if let Some(m) = matcher.as_mut()
            && !self.db.is_empty()
        {
            let partials = match partials {
                Some(p) => p,
                None => m.draw_partials(self.settings.partial_clouds, &mut self.rng, &self.opts),
            };
            {
                match m.candidates_cached(&self.db, &partials, &self.opts, &mut cache) {
                    Ok(cands) => {
                        let mut idx = Vec::new();
                        for c in cands {
                            let mut d = truncated_error(c.d_icp, c.inlier_fraction, self.settings.icp_max_distance);
                            if self.settings.coverage_weight > 0.0 {
                                let part = self.db.parts(c.grasp_type).ok().and_then(|p| p.get(c.part));
                                let cov = match part {
                                    Some(part) => coverage_error(m.cloud(), m.tree(), part, &c.transform, self.settings.part_radius, self.settings.icp_max_distance, &mut idx),
                                    None => self.settings.icp_max_distance,
                                };
                                d += self.settings.coverage_weight * coverage_excess(cov, self.settings.icp_max_distance);
                            }
                            let prior = icp_prior(d, self.settings.d_scale);
                            if prior.is_finite() && c.s.iter().all(|v| v.is_finite()) {
                                out.push(GraspCandidate { option: c.grasp_type as u32, s: c.s, d_icp: prior, fallback: false });
                            }
                        }
                    }
                    Err(err) => tracing::warn!(episode = scene.header.episode, %err, "ICP matching failed"),
                }
            }
        }
        let fallback_prior = -self.settings.fallback_error / self.settings.d_scale;
        let s_fallback = fallback_location(matcher.as_ref().map(|m| m.cloud()));
        let forced = scene.forced();
        for k in 0..GRASP_TYPES as u32 {
            let has = out.iter().any(|c| c.option == k);
            let need = self.db.len_of(k as usize) == 0 || (forced == Some(k) && !has) || out.is_empty();
            if need && !has {
                out.push(GraspCandidate { option: k, s: s_fallback, d_icp: fallback_prior, fallback: true });
            }
        }
        if out.len() > MAX_CANDIDATES {
            out.truncate(MAX_CANDIDATES);
        }
        let mut best_prior = [f64::NEG_INFINITY; GRASP_TYPES];
        for c in out.iter().filter(|c| !c.fallback) {
            let b = &mut best_prior[c.option as usize % GRASP_TYPES];
            *b = b.max(c.d_icp);
        }
        (out, Prepared { matcher, best_prior, forced: forced.is_some() })
    }

    /// Adds the part of a successful grasp (module docs); returns whether one was added.
    fn apply_outcome(&mut self, o: &Outcome, prepared: &Prepared) -> bool {
        if o.lifted != 1 || o.n_contacts == 0 {
            return false;
        }
        let e = o.header.episode;
        let k = o.option as usize;
        if !self.settings.learning_parts && !prepared.forced {
            tracing::debug!(episode = e, "part not kept: only the demonstrations add parts (grasp.learning_parts = false)");
            return false;
        }
        if let Some(margin) = self.settings.part_keep_margin
            && !prepared.forced
            && k < GRASP_TYPES
            && prepared.best_prior[k].is_finite()
        {
            let best = prepared.best_prior.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            if prepared.best_prior[k] < best - margin {
                tracing::debug!(episode = e, grasp_type = k, "part not kept: the type's parts matched the scene worse than another type's");
                return false;
            }
        }
        let Some(m) = prepared.matcher.as_ref() else {
            tracing::debug!(episode = e, "successful grasp without a cloud: no part");
            return false;
        };
        let mut omega = [0.0; 10];
        omega.copy_from_slice(&o.omega[..10]);
        let n = (o.n_contacts as usize).min(MAX_CONTACTS);
        let Some((t, i)) = prefhrl_grasp::finger_contact_centres(&o.contacts[..n], &omega) else {
            tracing::debug!(episode = e, "contacts do not split into thumb and index: no part");
            return false;
        };
        let (t, i) = (Point3::new(t[0], t[1], t[2]), Point3::new(i[0], i[1], i[2]));
        let normal_at = |p: &Point3<f64>, away: Vector3<f64>| -> Vector3<f64> {
            let (j, d2) = m.tree().nearest(p);
            match m.cloud().normals() {
                Some(ns) if d2 <= NORMAL_SEARCH_RADIUS * NORMAL_SEARCH_RADIUS && j < ns.len() => ns[j],
                _ => away,
            }
        };
        let (tn, inn) = (normal_at(&t, t - i), normal_at(&i, i - t));
        let (Ok(thumb), Ok(index)) = (Contact::new(t, tn), Contact::new(i, inn)) else {
            return false;
        };
        let voxel = (self.settings.part_voxel > 0.0).then_some(self.settings.part_voxel);
        match ContactPart::from_cloud(m.cloud(), m.tree(), thumb, index, self.settings.part_radius, voxel, self.settings.min_part_points) {
            Ok(part) => match self.db.add(k, part) {
                Ok(_) => {
                    self.added.push((e, k));
                    true
                }
                Err(err) => {
                    tracing::warn!(episode = e, %err, "part rejected by the database");
                    false
                }
            },
            Err(err) => {
                tracing::debug!(episode = e, %err, "no contact part (contacts out of the camera's view?)");
                false
            }
        }
    }

    fn progress<O: Outbox>(&mut self, out: &mut O) {
        loop {
            // Scene(e) is matched with the outcomes before e − lag applied; Outcome(a) is applied
            // once Scene(a + lag) is matched (module docs), so when a match runs exactly
            // e − lag outcomes are in.
            let e = self.next_match;
            if self.applied >= e.saturating_sub(self.lag) && self.scenes.contains_key(&e) {
                let Some(scene) = self.scenes.remove(&e) else { return };
                let ahead = self.ahead.take().filter(|a| a.episode == e);
                let _span = tracing::info_span!("candidates", episode = e, ahead = ahead.is_some()).entered();
                let (cands, prepared) = self.match_scene(&scene, ahead);
                let forced = scene.forced();
                let height = self.settings.context_height.then(|| perceived_height(&scene));
                out.publish::<Candidates>(e, |m| {
                    m.set_forced(forced);
                    m.n = cands.len() as u32;
                    for (slot, c) in m.items.iter_mut().zip(&cands) {
                        slot.option = c.option;
                        slot.context_len = 12;
                        slot.context[..12].copy_from_slice(&c.s);
                        if let Some(h) = height {
                            slot.context_len = 13;
                            slot.context[12] = h;
                        }
                        slot.d_icp = c.d_icp;
                    }
                });
                self.prepared.insert(e, prepared);
                self.next_match += 1;
            } else {
                let a = self.applied;
                if a + self.lag < self.next_match && self.outcomes.contains_key(&a) {
                    let (Some(o), Some(p)) = (self.outcomes.remove(&a), self.prepared.remove(&a)) else { return };
                    let _span = tracing::info_span!("contact_part_db", episode = a).entered();
                    self.apply_outcome(&o, &p);
                    self.applied += 1;
                } else if self.ahead.as_ref().is_none_or(|h| h.episode != e)
                    && !self.db.is_empty()
                    && let Some(scene) = self.scenes.get(&e)
                {
                    // Nothing else to do until an outcome arrives: match Scene(e) ahead.
                    let scene = scene.clone();
                    let _span = tracing::info_span!("candidates_ahead", episode = e).entered();
                    self.ahead = Some(self.match_ahead(&scene));
                } else {
                    return;
                }
            }
        }
    }
}

/// The quantile of the scene cloud's heights that [`perceived_height`] reports.
pub const HEIGHT_QUANTILE: f64 = 0.95;

/// The object's height above the table as the depth camera sees it (m): the
/// [`HEIGHT_QUANTILE`] quantile (nearest rank) of the world-frame z of the scene's cloud (the
/// table's top is z = 0 and the camera ray-casts the object alone), so neither the object's
/// identity nor its pose enters, and the camera's noise (`grasp.camera_noise_std`, 1.5 mm) moves
/// it by about that much rather than by the maximum's few σ. A cloud seen from above has its top
/// face among its highest points, so for a box or cylinder this is close to its full height, for
/// the ball a little below its top. An empty cloud or a non-finite point gives 0.
pub fn perceived_height(scene: &Scene) -> f64 {
    let n = (scene.n_points as usize).min(MAX_CLOUD_POINTS);
    let mut z: Vec<f64> = scene.cloud[..n].iter().map(|p| f64::from(p[2])).collect();
    if z.is_empty() || z.iter().any(|v| !v.is_finite()) {
        return 0.0;
    }
    z.sort_by(f64::total_cmp);
    let rank = ((HEIGHT_QUANTILE * z.len() as f64).ceil() as usize).clamp(1, z.len());
    z[rank - 1].max(0.0)
}

/// The matching error of a candidate: the RMSE of the part's points against the partial cloud
/// with every non-inlier counted at the correspondence limit d_max,
/// √(f·rmse² + (1 − f)·d_max²), f the inlier fraction (m). Unlike the inlier RMSE alone it
/// penalises a part that does not lie on the object everywhere (a part of a larger object
/// hanging over a small one's edges), which is what tells the grasp types apart.
pub fn truncated_error(rmse: f64, inlier_fraction: f64, d_max: f64) -> f64 {
    let f = inlier_fraction.clamp(0.0, 1.0);
    (f * rmse * rmse + (1.0 - f) * d_max * d_max).sqrt()
}

/// The **coverage error** of `part` placed on `cloud` by `h` (part frame → cloud frame), m: the
/// reverse of the ICP's part → scene error. The region is every cloud point q within `radius`
/// of a placed contact centre (h·c_thumb, h·c_index; the rule that cut the part from its own
/// cloud) **that the part saw**: a contact without a part point within d_max of its centre
/// (one that faced away from the camera, as many wrap contacts do) adds no region, since the
/// part cannot explain the scene there. Then
///
/// d_cov = √( mean_q min(‖h⁻¹q − nearest part point‖, d_max)² ),
///
/// 0 where the part explains every scene point around its seen contacts, d_max where it
/// explains none (also for an empty region). `tree` indexes `cloud.points()`; `idx` is scratch.
pub fn coverage_error(
    cloud: &PointCloud,
    tree: &prefhrl_icp::KdIndex,
    part: &ContactPart,
    h: &nalgebra::Isometry3<f64>,
    radius: f64,
    d_max: f64,
    idx: &mut Vec<usize>,
) -> f64 {
    idx.clear();
    let Ok(part_tree) = prefhrl_icp::KdIndex::build(part.points()) else { return d_max };
    for c in [part.thumb(), part.index()] {
        // Only a contact the part saw (a part point within d_max of its centre).
        if part_tree.nearest(&c.centre).1 <= d_max * d_max {
            tree.within_into(&(h * c.centre), radius, idx);
        }
    }
    idx.sort_unstable();
    idx.dedup();
    if idx.is_empty() {
        return d_max;
    }
    let inv = h.inverse();
    let pts = cloud.points();
    let sum: f64 = idx
        .iter()
        .map(|&i| {
            let (_, d2) = part_tree.nearest(&(inv * pts[i]));
            d2.min(d_max * d_max)
        })
        .sum();
    (sum / idx.len() as f64).sqrt()
}

/// The part of a coverage error d_cov beyond the floor ½·d_max (m): max(0, d_cov − d_max/2).
/// The right type's parts leave 2–3.5 mm of the scene around their contacts unexplained by the
/// views alone (what the camera saw of the source and of the scene differ; measured with
/// `grasp_prior 8`: power on the ball 2.9 mm, power and wrap on the can 2.2 mm), a small
/// object's part on a large one 6–7 mm (the pinch on the ball 6.7 mm): only the excess counts.
pub fn coverage_excess(d_cov: f64, d_max: f64) -> f64 {
    (d_cov - 0.5 * d_max).max(0.0)
}

/// The geometric fallback location of a cloud (module docs).
pub fn fallback_location(cloud: Option<&PointCloud>) -> [f64; 12] {
    let (c, u, a) = match cloud.and_then(|c| c.centroid().map(|m| (c, m))) {
        Some((cloud, c)) => {
            let mut cov = Matrix2::zeros();
            for p in cloud.points() {
                let d = nalgebra::Vector2::new(p.x - c.x, p.y - c.y);
                cov += d * d.transpose();
            }
            let eig = cov.symmetric_eigen();
            let j = if eig.eigenvalues[0] <= eig.eigenvalues[1] { 0 } else { 1 };
            let v = eig.eigenvectors.column(j);
            let mut u = Vector3::new(v[0], v[1], 0.0);
            if !(u.norm() > 1e-9) {
                u = Vector3::x();
            }
            let u = u.normalize();
            // A sign convention, so the fallback does not depend on the eigen solver's.
            let u = if u.x < 0.0 || (u.x == 0.0 && u.y < 0.0) { -u } else { u };
            let a = cloud.points().iter().map(|p| (p - c).dot(&u).abs()).fold(0.0, f64::max);
            (c, u, if a > 1e-4 { a } else { 0.02 })
        }
        None => (Point3::origin(), Vector3::x(), 0.02),
    };
    let t = c - u * a;
    let i = c + u * a;
    [t.x, t.y, t.z, -u.x, -u.y, -u.z, i.x, i.y, i.z, u.x, u.y, u.z]
}

impl StateMachine for GraspPerception {
    fn process(&self) -> ProcessId {
        ProcessId::Perception
    }

    fn subscriptions(&self) -> &'static [Topic] {
        &[Topic::Scene, Topic::Outcome]
    }

    fn handle<O: Outbox>(&mut self, input: Input<'_>, out: &mut O) {
        match input {
            Input::Scene(s) => {
                if s.header.episode >= self.next_match {
                    self.scenes.insert(s.header.episode, Box::new(*s));
                }
            }
            Input::Outcome(o) => {
                if o.header.episode >= self.applied {
                    self.outcomes.insert(o.header.episode, Box::new(*o));
                }
            }
            _ => return,
        }
        self.progress(out);
    }

    fn last_episode(&self) -> u64 {
        self.next_match
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use prefhrl_config::Task;
    use prefhrl_grasp::{Demonstration, GraspParams};

    /// A flat grid of 1 mm spacing over ±5 cm in the plane z = 0, with its KD-tree.
    fn plane() -> (PointCloud, prefhrl_icp::KdIndex) {
        let pts: Vec<Point3<f64>> = (-50..=50).flat_map(|i| (-50..=50).map(move |j| Point3::new(i as f64 * 1e-3, j as f64 * 1e-3, 0.0))).collect();
        let tree = prefhrl_icp::KdIndex::build(&pts).expect("tree");
        (PointCloud::new(pts).expect("cloud"), tree)
    }

    /// The part cut from the cloud with the region's own radius explains every point of the
    /// region (d_cov = 0); a 1 cm disk placed on the plane leaves the 1–3 cm ring unexplained:
    /// on the continuous disk d_cov² = (1/R²)·(∫₁² 2r(r − 1)² dr + ∫₂³ 2r·1 dr) cm² = 0.685 cm²
    /// (R = 3 cm, d_max = 1 cm), d_cov = 0.828 cm.
    #[test]
    fn the_coverage_error_is_zero_for_the_own_cut_and_the_ring_integral_for_a_small_disk() {
        let (cloud, tree) = plane();
        let c = Contact::new(Point3::new(0.0, 0.0, 0.0), Vector3::z()).expect("contact");
        let mut idx = Vec::new();
        let full = ContactPart::from_cloud(&cloud, &tree, c, c, 0.03, None, 3).expect("part");
        let d = coverage_error(&cloud, &tree, &full, full.frame(), 0.03, 0.01, &mut idx);
        assert!(d.abs() < 1e-12, "{d}");
        let small = ContactPart::from_cloud(&cloud, &tree, c, c, 0.01, None, 3).expect("part");
        let d = coverage_error(&cloud, &tree, &small, small.frame(), 0.03, 0.01, &mut idx);
        assert!((d - 0.00828).abs() < 0.0003, "{d}");
        // Moved 2 cm off (and the region with it) the small disk still leaves the same ring.
        let h = nalgebra::Isometry3::translation(0.02, 0.0, 0.0) * small.frame();
        let moved = coverage_error(&cloud, &tree, &small, &h, 0.03, 0.01, &mut idx);
        assert!((moved - d).abs() < 0.0002, "{moved} vs {d}");
        // A second contact 4 cm away that the part did not see (no part point within d_max)
        // adds no region: the same ring around the seen one.
        let far = Contact::new(Point3::new(0.04, 0.0, 0.0), Vector3::z()).expect("contact");
        let near: Vec<Point3<f64>> = cloud.points().iter().filter(|p| p.coords.norm() <= 0.01).copied().collect();
        let one_seen = ContactPart::from_points(near, c, far, 3).expect("part");
        let d1 = coverage_error(&cloud, &tree, &one_seen, one_seen.frame(), 0.03, 0.01, &mut idx);
        assert!((d1 - d).abs() < 1e-12, "{d1} vs {d}");
        assert_eq!((coverage_excess(0.003, 0.01), coverage_excess(0.007, 0.01)), (0.0, 0.007 - 0.005));
        // Placed 5 cm above the plane, no scene point lies within 3 cm of its contacts: d_max.
        let up = nalgebra::Isometry3::translation(0.0, 0.0, 0.05) * small.frame();
        assert_eq!(coverage_error(&cloud, &tree, &small, &up, 0.03, 0.01, &mut idx), 0.01);
    }

    fn config() -> Config {
        let mut c = Config::default();
        c.run.task = Task::Grasp;
        c.run.seed = 3;
        c
    }

    fn scene(e: u64, object_id: u32, pose: ObjectPose, forced: u32) -> Box<Scene> {
        let mut rng = ChaCha8Rng::seed_from_u64(100 + e);
        let cloud = prefhrl_grasp::depth_cloud(&GraspParams::default(), object_id, &pose, &mut rng).unwrap();
        let mut s = Scene::boxed_zeroed();
        s.header.episode = e;
        s.task = TaskKind::Grasp as u32;
        s.forced_option = forced;
        s.global_context_len = 4;
        s.global_context[..4].copy_from_slice(&[object_id as f64, pose.x, pose.y, pose.yaw]);
        s.n_points = cloud.len() as u32;
        s.cloud[..cloud.len()].copy_from_slice(&cloud);
        s
    }

    /// The outcome of executing a demonstration in rapier (or the same outcome marked failed).
    fn outcome(e: u64, d: &Demonstration, force_fail: bool) -> Box<Outcome> {
        let r = prefhrl_grasp::rollout(&GraspParams::default(), d.object_id, &d.pose, d.grasp_type, &d.omega).unwrap();
        let mut o = Outcome::boxed_zeroed();
        o.header.episode = e;
        o.option = d.grasp_type.index() as u32;
        o.context_len = 12;
        o.omega_len = 10;
        o.outcome_len = 3;
        o.omega[..10].copy_from_slice(&d.omega);
        o.outcome[..3].copy_from_slice(&r.outcome);
        if !force_fail {
            o.lifted = r.lifted as u32;
            o.n_contacts = r.contacts_object_frame.len() as u32;
            o.contacts[..r.contacts_object_frame.len()].copy_from_slice(&r.contacts_object_frame);
        }
        o
    }

    fn demos(n: usize) -> Vec<Demonstration> {
        prefhrl_grasp::demonstration_schedule(12).into_iter().take(n).collect()
    }

    #[test]
    fn object_frame_cloud_sits_on_the_object() {
        let pose = ObjectPose::new(0.05, -0.03, 1.1);
        let s = scene(0, 3, pose, u32::MAX);
        let cloud = GraspPerception::object_frame_cloud(&s).unwrap();
        let spec = prefhrl_grasp::object(3).unwrap();
        let worst = cloud.points().iter().map(|p| spec.signed_distance([p.x, p.y, p.z]).abs()).fold(0.0, f64::max);
        assert!(worst < 0.01, "object-frame cloud off the surface by {worst} m");
        let mut bad = s.clone();
        bad.global_context[0] = 42.0;
        assert!(GraspPerception::object_frame_cloud(&bad).is_none());
    }

    /// The perceived height is each object's height on the table to a few mm at random poses, and
    /// tells the flat block (2 cm) from the other pinch objects (5 and 6 cm); with
    /// `grasp.context_height` it is every candidate's 13th entry, without it s stays 12-D.
    #[test]
    fn the_perceived_height_is_the_object_s_height_and_the_13th_entry_of_s() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for id in 0..9u32 {
            let spec = prefhrl_grasp::object(id).unwrap();
            let top = 2.0 * spec.rest_height();
            for _ in 0..4 {
                let (_, pose) = prefhrl_grasp::sample_context(&mut rng);
                let h = perceived_height(&scene(0, id, pose, u32::MAX));
                // Within 6 mm below the top (the ball's hull is round up there) and 5 mm above (the
                // camera's noise, σ = 1.5 mm, on a large top face).
                assert!(h > top - 0.006 && h < top + 0.005, "object {id}: perceived {h} m, height {top} m");
            }
        }
        let pose = ObjectPose::new(0.02, 0.01, 0.4);
        let flat = perceived_height(&scene(0, 2, pose, u32::MAX));
        for id in [0, 1] {
            assert!(perceived_height(&scene(0, id, pose, u32::MAX)) > flat + 0.025, "object {id} against the flat block");
        }
        let mut empty = scene(0, 2, pose, u32::MAX);
        empty.n_points = 0;
        assert_eq!(perceived_height(&empty), 0.0);

        let mut c = config();
        c.grasp.context_height = true;
        for (settings, len) in [(PerceptionSettings::from_config(&c), 13), (PerceptionSettings::default(), 12)] {
            let mut p = GraspPerception::with_settings(&c, settings).unwrap();
            let mut out = SentLog::default();
            let sc = scene(0, 2, pose, 0);
            p.handle(Input::Scene(&sc), &mut out);
            let cs = out.of::<Candidates>().next().unwrap();
            for item in &cs.items[..cs.n as usize] {
                assert_eq!(item.context_len, len);
                assert_eq!(item.context[12], if len == 13 { perceived_height(&sc) } else { 0.0 });
            }
        }
    }

    #[test]
    fn empty_database_gives_one_fallback_per_type() {
        let mut p = GraspPerception::new(&config(), 1).unwrap();
        let mut out = SentLog::default();
        p.handle(Input::Scene(&scene(0, 0, ObjectPose::new(0.0, 0.0, 0.3), 0)), &mut out);
        let cs: Vec<&Candidates> = out.of::<Candidates>().collect();
        assert_eq!(cs.len(), 1);
        let c = cs[0];
        assert_eq!(c.n, 3);
        assert_eq!(c.forced_option, 0);
        for (k, item) in c.items[..3].iter().enumerate() {
            assert_eq!(item.option, k as u32);
            assert_eq!(item.context_len, 12);
            assert!(item.context[..12].iter().all(|v| v.is_finite()));
            assert_eq!(item.d_icp, -10.0);
        }
    }

    /// The database grows on a lifted outcome only; candidates then come from ICP, within the
    /// message's capacity, with 12-D finite contexts and priors ≤ 0.
    #[test]
    fn database_grows_on_success_only_and_candidates_fit_the_message() {
        let ds = demos(6);
        // Every demonstration's part counts here (the wrap parts seen from the side can have
        // fewer than the default 100 points).
        let settings = PerceptionSettings { min_part_points: 10, ..PerceptionSettings::default() };
        let mut p = GraspPerception::with_settings(&config(), settings).unwrap();
        let mut out = SentLog::default();
        for (e, d) in ds.iter().enumerate() {
            let e = e as u64;
            p.handle(Input::Scene(&scene(e, d.object_id, d.pose, d.grasp_type.index() as u32)), &mut out);
            let before = p.db().len();
            // Episodes 1 and 4 (power) are reported as failures: no growth.
            let fail = e == 1 || e == 4;
            p.handle(Input::Outcome(&outcome(e, d, fail)), &mut out);
            if fail {
                assert_eq!(p.db().len(), before, "grew on a failed grasp");
            } else {
                assert_eq!(p.db().len(), before + 1, "episode {e}: no part from a lifted demonstration");
            }
        }
        assert_eq!((p.db().len_of(0), p.db().len_of(1), p.db().len_of(2)), (2, 0, 2));
        assert_eq!(p.parts_added().iter().map(|a| a.0).collect::<Vec<_>>(), vec![0, 2, 3, 5]);
        p.handle(Input::Scene(&scene(6, 7, ObjectPose::new(-0.04, 0.06, -2.0), u32::MAX)), &mut out);
        let c = out.of::<Candidates>().last().unwrap();
        assert_eq!(c.header.episode, 6);
        assert!(c.n >= 1 && c.n as usize <= MAX_CANDIDATES);
        let items = &c.items[..c.n as usize];
        assert!(items.iter().any(|i| i.option == 1 && i.d_icp == -10.0), "power has no part: fallback");
        assert!(items.iter().any(|i| i.option != 1 && i.d_icp > -10.0), "ICP candidates for the types with parts");
        for i in items {
            assert_eq!(i.context_len, 12);
            assert!(i.context[..12].iter().all(|v| v.is_finite()));
            assert!(i.d_icp <= 0.0 && i.d_icp.is_finite());
            for n in [&i.context[3..6], &i.context[9..12]] {
                assert!((n.iter().map(|v| v * v).sum::<f64>().sqrt() - 1.0).abs() < 1e-6);
            }
        }
    }

    /// `grasp.learning_parts = false`: a demonstration (forced scene) adds its part, a learning
    /// rollout's lifted grasp (the same grasp on an unforced scene) adds none; with the default
    /// (true) it adds one.
    #[test]
    fn without_learning_parts_only_the_demonstrations_grow_the_database() {
        let d = demos(1)[0];
        for learning_parts in [false, true] {
            let settings = PerceptionSettings { min_part_points: 10, learning_parts, ..PerceptionSettings::default() };
            let mut p = GraspPerception::with_settings(&config(), settings).unwrap();
            let mut out = SentLog::default();
            p.handle(Input::Scene(&scene(0, d.object_id, d.pose, d.grasp_type.index() as u32)), &mut out);
            p.handle(Input::Outcome(&outcome(0, &d, false)), &mut out);
            assert_eq!(p.db().len(), 1, "the demonstration's part");
            p.handle(Input::Scene(&scene(1, d.object_id, d.pose, u32::MAX)), &mut out);
            let o = outcome(1, &d, false);
            assert_eq!(o.lifted, 1);
            p.handle(Input::Outcome(&o), &mut out);
            assert_eq!(p.db().len(), 1 + learning_parts as usize, "learning_parts = {learning_parts}");
        }
    }

    /// Scene(e) before or after Outcome(e − 1), and outcomes before their scenes: the same
    /// candidates.
    #[test]
    fn arrival_order_does_not_change_the_candidates() {
        let ds = demos(4);
        let scenes: Vec<_> = ds.iter().enumerate().map(|(e, d)| scene(e as u64, d.object_id, d.pose, d.grasp_type.index() as u32)).collect();
        let outcomes: Vec<_> = ds.iter().enumerate().map(|(e, d)| outcome(e as u64, d, false)).collect();
        let last = scene(4, 6, ObjectPose::new(0.02, 0.01, 0.4), u32::MAX);
        for f in [1, 3] {
        let mut c = config();
        c.run.episodes_in_flight = f;
        let run = |order: &[(bool, usize)]| {
            let mut p = GraspPerception::new(&c, 1).unwrap();
            let mut out = SentLog::default();
            for &(is_scene, e) in order {
                if is_scene {
                    let s = if e == 4 { &last } else { &scenes[e] };
                    p.handle(Input::Scene(s), &mut out);
                } else {
                    p.handle(Input::Outcome(&outcomes[e]), &mut out);
                }
            }
            let mut cs: Vec<_> = out.of::<Candidates>().map(|c| (c.header.episode, c.n, c.items[..c.n as usize].to_vec())).collect();
            cs.sort_by_key(|c| c.0);
            cs
        };
        let in_order: Vec<(bool, usize)> = (0..4).flat_map(|e| [(true, e), (false, e)]).chain([(true, 4)]).collect();
        let scenes_first: Vec<(bool, usize)> = (0..5).map(|e| (true, e)).chain((0..4).map(|e| (false, e))).collect();
        let outcomes_first: Vec<(bool, usize)> = (0..4).rev().map(|e| (false, e)).chain((0..5).rev().map(|e| (true, e))).collect();
        let a = run(&in_order);
        assert_eq!(a.len(), 5, "F = {f}");
        assert_eq!(a, run(&scenes_first), "F = {f}");
        assert_eq!(a, run(&outcomes_first), "F = {f}");
        }
    }

    /// F = 3: Scene(e) is matched against the outcomes before e − 2 exactly: it waits for
    /// Outcome(e − 3), and Outcome(e − 2)'s part is never in its database, whenever it arrives.
    #[test]
    fn with_episodes_in_flight_a_scene_sees_the_database_f_minus_1_outcomes_stale() {
        let ds = demos(6);
        let scenes: Vec<_> = ds.iter().enumerate().map(|(e, d)| scene(e as u64, d.object_id, d.pose, d.grasp_type.index() as u32)).collect();
        let outcomes: Vec<_> = ds.iter().enumerate().map(|(e, d)| outcome(e as u64, d, false)).collect();
        let mut c = config();
        c.run.episodes_in_flight = 3;
        let feed = |n_outcomes: usize| {
            let mut p = GraspPerception::new(&c, 1).unwrap();
            let mut out = SentLog::default();
            for s in &scenes {
                p.handle(Input::Scene(s), &mut out);
            }
            for o in &outcomes[..n_outcomes] {
                p.handle(Input::Outcome(o), &mut out);
            }
            let cs: Vec<_> = out.of::<Candidates>().map(|c| (c.header.episode, c.items[..c.n as usize].to_vec())).collect();
            (cs, p.parts_added().iter().map(|a| a.0).collect::<Vec<_>>())
        };
        // Scenes 0..=2 need no outcome; Scene(3) waits for Outcome(0), Scene(5) for Outcome(2).
        let (none, _) = feed(0);
        assert_eq!(none.iter().map(|c| c.0).collect::<Vec<_>>(), vec![0, 1, 2]);
        let (two, added_two) = feed(2);
        assert_eq!(two.iter().map(|c| c.0).collect::<Vec<_>>(), vec![0, 1, 2, 3, 4]);
        let (all, added_all) = feed(6);
        assert_eq!(all.len(), 6);
        assert_eq!(&all[..5], &two[..], "later outcomes change no earlier match");
        // Outcome(a) waits for Scene(a + 2): 4 and 5 wait for scenes 6 and 7, which never come.
        assert!(added_two.iter().all(|&e| e < 2), "{added_two:?}");
        assert!(added_all.iter().all(|&e| e < 4), "{added_all:?}");
        assert!(!added_all.is_empty(), "a demonstration added a part");
    }

    /// `grasp.icp_part_prefilter` reaches the matcher (0: off), and a prefilter at or above
    /// every type's part count gives the exact search's candidates in the machine.
    #[test]
    fn part_prefilter_setting_reaches_the_matcher_and_at_the_database_size_changes_nothing() {
        let mut c = config();
        assert_eq!(PerceptionSettings::from_config(&c).match_options().part_prefilter, None);
        c.grasp.icp_part_prefilter = 5;
        assert_eq!(PerceptionSettings::from_config(&c).match_options().part_prefilter, Some(5));
        let ds = demos(6);
        let last = scene(6, 7, ObjectPose::new(-0.04, 0.06, -2.0), u32::MAX);
        let run = |q: usize, c: &Config| {
            let settings = PerceptionSettings { min_part_points: 10, icp_part_prefilter: q, ..PerceptionSettings::from_config(c) };
            let mut p = GraspPerception::with_settings(c, settings).unwrap();
            let mut out = SentLog::default();
            for (e, d) in ds.iter().enumerate() {
                p.handle(Input::Scene(&scene(e as u64, d.object_id, d.pose, d.grasp_type.index() as u32)), &mut out);
                p.handle(Input::Outcome(&outcome(e as u64, d, false)), &mut out);
            }
            p.handle(Input::Scene(&last), &mut out);
            let largest = (0..GRASP_TYPES).map(|k| p.db().len_of(k)).max().unwrap_or(0);
            let cs: Vec<_> = out.of::<Candidates>().map(|c| c.items[..c.n as usize].to_vec()).collect();
            (cs, largest)
        };
        let (exact, largest) = run(0, &c);
        assert!(largest >= 2, "the demonstrations add parts");
        assert_eq!(run(largest, &c).0, exact);
        // One part per type: the last scene's candidates change or not, but stay well-formed.
        let (one, _) = run(1, &c);
        assert_eq!(one.len(), exact.len());
        assert!(one.last().unwrap().iter().all(|i| i.d_icp <= 0.0 && i.context[..12].iter().all(|v| v.is_finite())));
    }

    #[test]
    fn fallback_straddles_the_narrow_axis() {
        let s = scene(0, 2, ObjectPose::new(0.0, 0.0, 0.0), u32::MAX); // flat block 5 × 3 cm
        let cloud = GraspPerception::object_frame_cloud(&s).unwrap();
        let f = fallback_location(Some(&cloud));
        // The narrow axis of the flat block is y.
        assert!(f[10].abs() > 0.9, "index normal {:?}", &f[9..12]);
        assert!(f[3..6].iter().zip(&f[9..12]).all(|(a, b)| (a + b).abs() < 1e-12));
        assert!(fallback_location(None).iter().all(|v| v.is_finite()));
    }
}
