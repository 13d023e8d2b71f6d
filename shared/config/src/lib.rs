//! The run configuration: one TOML file per experiment (configs/*.toml), read with serde.
//!
//! Every table rejects unknown fields; every value is range-checked by [`Config::validate`].
//! A bad file is reported with the file name, the line, and the dotted field path
//! (`orm.lambda`), so a user can fix it without reading code. Defaults are the constants of
//! docs/TASKS.md (the paper's protocol).

use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// What is wrong with a configuration file.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{file}: cannot read: {source}")]
    Io { file: String, source: std::io::Error },
    #[error("{file}:{line}: {message}")]
    Parse { file: String, line: usize, message: String },
    #[error("{file}:{line}: field `{field}`: {message}")]
    Invalid { file: String, line: usize, field: String, message: String },
}

/// The task a run solves.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Task {
    BallThrow,
    Grasp,
}

/// Where the preferences come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OracleMode {
    /// The supervisor starts `oracle synthetic` itself.
    Synthetic,
    /// The supervisor starts no oracle; one attaches with `oracle synthetic|human --run DIR`.
    Attach,
}

/// What the preference GP is defined on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RewardModelSpace {
    /// The paper's method: the outcome reward model p(R_o | D_≻, o) on o = φ(τ).
    Outcome,
    /// The "no ORM" baseline: preferences learned directly on (option, s, ω).
    ContextParameter,
}

/// Which outcome o = φ(τ) the grasping task reports (docs/TASKS.md "Grasping").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum GraspOutcome {
    /// docs/TASKS.md: (Δp_xy, Δp_z, Δq) of the object relative to the table.
    #[default]
    Tasks,
    /// (slip, tilt, Δq): the object's displacement (m) and rotation (rad) relative to the palm
    /// from the closed fingers to the end of the hold, and Δq relative to the table.
    Hand,
}

/// Which two outcomes a query compares.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum QueryPair {
    /// The new outcome against the previous one ("two subsequent outcomes", the paper).
    Previous,
    /// The new outcome against the outcome with the highest R̄ so far.
    Best,
    /// The new outcome against the member of a candidate pool (the latest `orm.pool_recent`
    /// outcomes, the best R̄ of each option, `orm.pool_spread` outcomes spread over the whole
    /// history) with the largest expected information gain (the paper's Eq. 10 criterion
    /// evaluated over the pool).
    MostInformative,
}

/// How the information of a query about a pair is computed (for λ and for the pool).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum QueryInformation {
    /// The paper's expected KL between the Laplace posteriors before and after the answer, each
    /// refitted (two Newton fits of M + 1 preferences per pair).
    #[default]
    ExpectedKl,
    /// The same mutual information between the answer and the latent rewards, from the pair's
    /// predictive difference alone (closed form, Houlsby et al. 2011; O(M²) per pair): cheap
    /// enough to search a pool for every outcome.
    Predictive,
}

/// The exploration weight β of CGP-UCB (Eq. 10).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum BetaConfig {
    Constant { value: f64 },
    /// β_t = 2 log(|D| t² π² / (6 δ)) with |D| = `domain_size` (Srinivas et al.).
    Srinivas { delta: f64, domain_size: f64 },
}

/// `[run]`: what the run is.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunConfig {
    pub task: Task,
    /// Seed of every RNG of the run (each process derives its own stream from it).
    pub seed: u64,
    /// Learning rollouts after the initial rollouts / demonstrations.
    pub rollouts: u64,
    /// Episodes in flight: 1 is Algorithm 1 exactly.
    pub episodes_in_flight: u32,
    /// Directory under which `runs/<run-id>/` is created.
    pub runs_dir: PathBuf,
}

impl Default for RunConfig {
    fn default() -> Self {
        RunConfig { task: Task::BallThrow, seed: 1, rollouts: 500, episodes_in_flight: 1, runs_dir: PathBuf::from("runs") }
    }
}

/// `[supervisor]`: process management.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SupervisorConfig {
    pub heartbeat_interval_ms: u64,
    /// A process silent for this long is considered hung and restarted.
    pub heartbeat_timeout_ms: u64,
    /// At most this many restarts of one process within `restart_window_ms` (the run fails
    /// on the next one).
    pub max_restarts: u32,
    /// The window of the restart budget (ms).
    pub restart_window_ms: u64,
    /// First restart delay; doubled on each further restart of the same process.
    pub restart_backoff_ms: u64,
    /// Time between the stop message and SIGTERM, and between SIGTERM and SIGKILL.
    pub stop_grace_ms: u64,
    pub progress_bar: bool,
}

impl Default for SupervisorConfig {
    fn default() -> Self {
        SupervisorConfig {
            heartbeat_interval_ms: 200,
            heartbeat_timeout_ms: 10_000,
            max_restarts: 5,
            restart_window_ms: 60_000,
            restart_backoff_ms: 100,
            stop_grace_ms: 2_000,
            progress_bar: true,
        }
    }
}

/// `[ball]`: the ball-throwing task (docs/TASKS.md).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BallConfig {
    /// K: 2 (left and right base) or 1 (the left base only, the K = 1 baseline).
    pub options: u32,
    /// Initial random rollouts per option before learning starts.
    pub initial_rollouts_per_option: u32,
    /// Environment noise on each executed joint velocity, rad/s.
    pub joint_velocity_noise_std: f64,
    /// Context range of the learning rollouts, s ~ U(lo, hi).
    pub context_range: [f64; 2],
}

impl Default for BallConfig {
    fn default() -> Self {
        BallConfig { options: 2, initial_rollouts_per_option: 25, joint_velocity_noise_std: 0.05, context_range: [2.0, 10.0] }
    }
}

/// `[grasp]`: the grasping task (docs/TASKS.md "Grasping"; paper Sec. IV-B): scenes, demonstrations,
/// the depth camera and the ICP matching of perception.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GraspConfig {
    /// Object ids (0..9, three per grasp type) drawn uniformly for the learning rollouts.
    pub objects: Vec<u32>,
    /// x and y of the object's centre ~ U(lo, hi), m.
    pub position_range: [f64; 2],
    /// Yaw of the object ~ U(lo, hi), rad.
    pub yaw_range: [f64; 2],
    /// Range noise σ of the depth camera, m.
    pub camera_noise_std: f64,
    /// Rays per image side of the depth camera (resolution² ≤ 4096 points).
    pub camera_resolution: u32,
    /// Demonstrations per grasp type (the paper: 12, on two objects of the type).
    pub demonstrations_per_type: u32,
    /// N: random partial clouds matched by ICP per scene (3·N + 3 ≤ 64 candidates).
    pub partial_clouds: u32,
    /// Radius of a random partial cloud, m.
    pub partial_radius: f64,
    /// Initial yaw hypotheses of each ICP match.
    pub yaw_hypotheses: u32,
    /// ICP iteration limit.
    pub icp_iterations: u32,
    /// ICP correspondence distance limit, m.
    pub icp_max_distance: f64,
    /// ICP trimming: fraction of the closest correspondences kept.
    pub icp_trim_fraction: f64,
    /// ICP matches with a smaller inlier fraction are discarded.
    pub min_inlier_fraction: f64,
    /// Radius of the refinement of a candidate's contacts on the cloud, m (0: none).
    pub refine_radius: f64,
    /// Voxel edge of the scene cloud before matching, m (0: none).
    pub cloud_voxel: f64,
    /// Radius of a contact part around each finger's contact centre, m.
    pub part_radius: f64,
    /// Voxel edge of a contact part, m (0: none).
    pub part_voxel: f64,
    /// A successful grasp adds a contact part only if it has at least this many cloud points
    /// (a handful of points fits any surface and would match every scene).
    pub min_part_points: u32,
    /// Unit of the ICP prior of Eq. 18, m: d_icp = −d / d_scale (higher = better match).
    pub d_scale: f64,
    /// Matching error given to a geometric fallback candidate, m.
    pub fallback_error: f64,
    /// Threads of the ICP matching of one scene (≥ 1; 1 = serial). The candidates do not
    /// depend on it (the distinct partial clouds are shared out among the threads).
    pub icp_threads: u32,
    /// Pruning cascade, stage 0: per grasp type and partial cloud only this many (part, yaw
    /// hypothesis) pairs, the best after a cheap ICP pass (`icp_prune_points` points,
    /// `icp_prune_iterations` iterations), go on to the coarse pass; 0 (default): off, every pair
    /// goes on. Changes the candidates slightly (a pair stage 0 ranks low is not tried).
    pub icp_prune_keep: u32,
    /// Stage 0: points per part (every ⌈n / this⌉-th), ≥ 6.
    pub icp_prune_points: u32,
    /// Stage 0: ICP iterations, ≥ 1.
    pub icp_prune_iterations: u32,
    /// Shape prefilter: per grasp type only this many contact parts, those whose source
    /// cloud's shape descriptor (the spreads σ₁ ≥ σ₂ ≥ σ₃ of its principal axes) is nearest
    /// the scene cloud's, are matched by ICP, so a scene's matching cost stops growing with
    /// the database; 0 (default): off, every part is matched (the exact search). With a value
    /// at or above a type's part count the candidates equal the exact search's.
    pub icp_part_prefilter: u32,
    /// With the shape prefilter: r > 0 (m) keeps the Q nearest parts of every source object (a
    /// type's parts grouped by source shape within r), so the kept parts do not all come from
    /// one object of similar shape (`prefhrl_icp`, "Per source object"); 0 (default): the Q
    /// nearest parts.
    pub icp_prefilter_source_radius: f64,
    /// The outcome o of a grasp rollout: "tasks" (default, docs/TASKS.md: the object's motion
    /// relative to the table) or "hand" (its slip and tilt relative to the palm during the
    /// lift and the hold, and Δq). The true reward is the same either way.
    pub outcome: GraspOutcome,
    /// Which contact parts a grasp type keeps: < 0 (default −1): every successful grasp's (the
    /// paper's rule); m ≥ 0: a learning rollout's only if its type's best ICP prior on the
    /// scene was within m (units of `d_scale`) of the best type's (processes/perception).
    pub part_keep_margin: f64,
    /// false (not the paper): only the demonstrations add contact parts, so the ICP prior stays
    /// the one the demonstrations give (a learning rollout's successful grasp of another type's
    /// object cannot make its type match such objects). true (default): every kept part of a
    /// successful grasp (the paper; `part_keep_margin` decides which).
    pub learning_parts: bool,
    /// How much deeper (m, ≥ 0) the scripted planner's pinch demonstrations place the palm
    /// than its default (prefhrl_grasp::plan_grasp: pad tips 5 mm below the top of a tall
    /// part): the demonstrations' ω, hence D_k and the lower-level policy fitted to it, start
    /// that much lower. 0 (default): the planner's pinch.
    pub pinch_demo_depth: f64,
    /// Not the paper (false: off): with `pinch_demo_depth` d > 0, every pinch demonstration
    /// reports its contacts d higher (object frame, +z), where the planner's own pinch puts its
    /// pads on the same vertical faces. Perception cuts the pinch's contact parts around them and
    /// physics computes the demonstration's grasp location s from them, so the ICP prior and the
    /// contexts are those of the planner's pinch, while the executed demonstrations' ω, hence the
    /// policy fitted to D_k, stay d deeper.
    pub pinch_demo_parts_at_plan: bool,
    /// The pinch objects the pinch demonstrations are made on (six each, in this order; the
    /// physics checks they are pinch objects). Empty (default): the type's first two, the small
    /// box and the small cylinder.
    pub pinch_demo_objects: Vec<u32>,
    /// Not the paper: perception appends to every candidate's grasp location s ∈ R¹² a 13th
    /// entry h, the object's height above the table as the depth camera sees it (m; a high
    /// quantile of the scene cloud's world z, processes/perception), so the lower level and
    /// the context-parameter GPs can tell a flat object from a tall one. false (default): s ∈ R¹².
    pub context_height: bool,
    /// Not the paper (0: off, ≥ 0): the weight w of the **coverage error** in the ICP prior of
    /// every matched candidate (processes/perception, "Coverage"): d = d_ICP + w·max(0, d_cov −
    /// ½·`icp_max_distance`), d_cov the RMS distance (m, each truncated at `icp_max_distance`)
    /// from every scene point within `part_radius` of the placed part's seen contact centres to
    /// the nearest point of the placed part, the reverse of the ICP's part → scene error. A part
    /// of a small object laid on a larger one (the small box's pinch part on the ball) fits the
    /// scene, but leaves most of the scene around its contacts unexplained.
    pub icp_coverage_weight: f64,
}

impl Default for GraspConfig {
    fn default() -> Self {
        GraspConfig {
            objects: (0..9).collect(),
            position_range: [-0.1, 0.1],
            yaw_range: [-std::f64::consts::PI, std::f64::consts::PI],
            camera_noise_std: 0.0015,
            camera_resolution: 64,
            demonstrations_per_type: 12,
            partial_clouds: 8,
            partial_radius: 0.08,
            yaw_hypotheses: 4,
            icp_iterations: 30,
            icp_max_distance: 0.01,
            icp_trim_fraction: 1.0,
            min_inlier_fraction: 0.3,
            refine_radius: 0.004,
            cloud_voxel: 0.003,
            part_radius: 0.03,
            part_voxel: 0.003,
            min_part_points: 100,
            d_scale: 0.001,
            fallback_error: 0.01,
            icp_threads: 1,
            icp_prune_keep: 0,
            icp_prune_points: 16,
            icp_prune_iterations: 2,
            icp_part_prefilter: 0,
            icp_prefilter_source_radius: 0.0,
            outcome: GraspOutcome::Tasks,
            part_keep_margin: -1.0,
            learning_parts: true,
            pinch_demo_depth: 0.0,
            pinch_demo_parts_at_plan: false,
            pinch_demo_objects: Vec::new(),
            context_height: false,
            icp_coverage_weight: 0.0,
        }
    }
}

/// `[orm]`: the outcome reward model and the active-learning criterion.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OrmConfig {
    pub space: RewardModelSpace,
    /// λ: ask only if p(r≻s)KL⁺ + p(s≻r)KL⁻ > λ. 0 asks about every pair with any gain.
    pub lambda: f64,
    pub pair: QueryPair,
    /// How the information of a pair is computed (not the paper: `predictive`).
    pub information: QueryInformation,
    /// Refit the preference GP's hyper-parameters every this many rollouts.
    pub hyper_every: u64,
    /// Unanswered queries allowed while rollouts go on (a bounded queue: when it is full, the
    /// outcome model waits for answers). 0 is Algorithm 1 exactly: each episode's reward table
    /// waits for the answer to its query (deterministic for a given seed).
    pub max_pending_queries: u32,
    /// Ask about every pair of the initial rollouts regardless of λ (bootstraps the preference
    /// model and its hyper-parameters; with λ > 0 and an empty model the expected KL of the
    /// prior is below any useful λ and no query would ever be asked). false: the criterion
    /// decides from the first pair on.
    pub query_initial_rollouts: bool,
    /// Unit of λ in nats: a query is asked if the expected KL > λ · `lambda_unit`. 1.0 is the
    /// paper's criterion as written; our Laplace-posterior KL of one noisy preference is
    /// ~0.001–0.03 nats once the model is trained, so the paper's λ ∈ {0.3, 0.5, 0.9} need a
    /// unit of about 0.02 to ask a comparable number of queries.
    pub lambda_unit: f64,
    /// σ_f of the preference GP before its first hyper-parameter fit (σ_h is 1/√2, so the
    /// prior ratio σ_f/σ_h is √2 · this). 1.0: the initial value used so far.
    pub initial_sigma_f: f64,
    /// Before the first hyper-parameter fit, set every length-scale to the span of the
    /// outcomes seen so far in its dimension (false: 1.0 in every dimension).
    pub initial_lengthscales_from_span: bool,
    /// Also fit the hyper-parameters when the number of answered preferences first reaches
    /// each of these counts (on top of the `hyper_every` schedule; empty: that schedule only).
    pub hyper_at_preferences: Vec<u64>,
    /// Bounds of the fitted length-scales as multiples of the outcomes' span in each
    /// dimension ([0.01, 100]: the preference GP's own default). An upper bound near 1 keeps
    /// the model from extrapolating a trend with confidence far outside the data.
    pub lengthscale_span_bounds: [f64; 2],
    /// Ask the first this many pairs regardless of λ (bootstraps an empty model: a threshold
    /// above the expected KL of the prior would otherwise never ask anything). 0: none.
    pub bootstrap_queries: u32,
    /// `pair = "most_informative"`: how many of the latest outcomes are in the pool.
    pub pool_recent: u32,
    /// `pair = "most_informative"`: how many outcomes spread evenly over the whole history are
    /// in the pool (besides the latest and each option's best).
    pub pool_spread: u32,
    /// The most queries the run may ask (a person's budget; bootstrap queries count). 0: no
    /// limit.
    pub max_queries: u32,
    /// With `max_queries` = B > 0 (not the paper): the budget is paced over the run, so that it
    /// is not spent on the first outcomes: by episode e at most max(`bootstrap_queries`,
    /// ⌈B·(e + 1)/E⌉) queries (E the run's episodes), the criterion deciding which outcomes get
    /// them. false: the first outcomes the criterion picks take the whole budget.
    pub pace_queries: bool,
    /// With `max_queries` = B > 0, `pace_queries` and `pair = "most_informative"`, q ∈ (0, 1]
    /// (not the paper): a paced query goes to an outcome whose best pair's information is at
    /// least the q-quantile of that of the latest ⌈2E/B⌉ outcomes, unless two are due; so the
    /// budget goes to the more informative outcomes instead of the first after each pacing
    /// step. 0: off (the first outcome after each step is asked).
    pub budget_quantile: f64,
    /// Lower bound of the fitted σ_f/σ_h, the preference model's prior scale of the reward
    /// against its preference noise (the preference GP's own default: 0.01). A few noisy
    /// answers make the evidence prefer a small σ_f, after which no pair seems informative
    /// and the criterion never asks again; a higher floor keeps the model humble.
    pub min_sigma_ratio: f64,
    /// Not the paper: add a linear term to the preference GP's SE kernel,
    /// k(o, o′) = k_SE(o, o′) + Σ_d w_d² o_d o′_d, its slopes' prior std w_d fitted with the
    /// other hyper-parameters. Every answer then informs one shared trend per outcome dimension
    /// (farther is worse, faster is worse) instead of only the outcomes near the compared ones.
    /// false: the paper's SE kernel.
    pub linear_kernel: bool,
    /// With `linear_kernel`: the slopes' prior std fitted one per outcome dimension (`ard`),
    /// or one shared scale over the outcome spans, w_d = w / span_d (`shared`), so that a
    /// dimension whose effect on the answers is weak is not pruned.
    pub linear_slope_prior: LinearSlopePrior,
    /// With `linear_kernel`: the lower bound of a slope's fitted prior std, as a multiple of
    /// σ_h per outcome span (1e-3: a dimension's trend can be pruned; e.g. 0.3 keeps it).
    pub linear_slope_floor: f64,
    /// With `linear_kernel`: the upper bound of a slope's fitted prior std, in the units of
    /// `linear_slope_floor` (default 100, the preference GP's own). Answers that separate the
    /// outcomes along a dimension push the fit to this bound, and the Laplace posterior keeps
    /// that prior std: the criterion then finds every pair that differs along it informative.
    pub linear_slope_ceiling: f64,
    /// The preference GP's hyper-parameter search: `default` (bit-identical to every earlier
    /// run) or `fast` (`HyperOptions::fast`: looser stopping, predicted warm starts; different
    /// rounding).
    pub hyper_fit: PreferenceHyperFit,
    /// Not the paper (`information = "predictive"` only): when a question is chosen (λ and the
    /// pool partner), the utility's trend is taken as uncertain by at least this std per
    /// outcome span, in units of σ_h: with `question_trend = "floor"` a dimension d whose
    /// fitted slope std w_d is below a σ_h / span_d gets the missing prior variance,
    /// var(g) + Σ_d max(0, (a σ_h / span_d)² − w_d²) Δo_d²; with `"added"` every dimension gets
    /// (a σ_h Δo_d / span_d)² on top of the posterior. A trend the fit has pruned (a weak
    /// effect, such as the ball's release speed) then still draws questions that contrast it,
    /// which is what the fit needs to find it. 0: off (the posterior alone).
    pub question_trend_std: f64,
    /// How `question_trend_std` widens the question's variance (see there).
    pub question_trend: QuestionTrend,
    /// Not the paper: an outcome that lies farther outside the box of the outcomes asked
    /// about so far (per dimension their min and max) than this fraction of the box's width is
    /// asked about whatever λ says (within `max_queries`). There the reward model extrapolates
    /// the trend of a few answers; its Laplace posterior can be confident and wrong (a policy
    /// running after a wrong release-speed trend draws no question), which an answer corrects.
    /// 0 (default): off.
    pub query_outside_answers: f64,
}

/// `orm.question_trend`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum QuestionTrend {
    /// Only what a dimension's fitted slope std lacks of the floor.
    #[default]
    Floor,
    /// The floor's variance on top of the posterior in every dimension.
    Added,
}

/// `orm.hyper_fit`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PreferenceHyperFit {
    #[default]
    Default,
    Fast,
}

/// How the linear term's slope scales are fitted (`orm.linear_slope_prior`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LinearSlopePrior {
    /// One w_d per dimension (relevance determination).
    #[default]
    Ard,
    /// w_d = w / span_d with one fitted w.
    Shared,
}

impl Default for OrmConfig {
    fn default() -> Self {
        OrmConfig {
            space: RewardModelSpace::Outcome,
            lambda: 0.0,
            pair: QueryPair::Previous,
            information: QueryInformation::ExpectedKl,
            hyper_every: 50,
            max_pending_queries: 0,
            query_initial_rollouts: false,
            lambda_unit: 1.0,
            initial_sigma_f: 1.0,
            initial_lengthscales_from_span: false,
            hyper_at_preferences: Vec::new(),
            lengthscale_span_bounds: [0.01, 100.0],
            bootstrap_queries: 0,
            pool_recent: 16,
            pool_spread: 8,
            max_queries: 0,
            pace_queries: false,
            budget_quantile: 0.0,
            min_sigma_ratio: 0.01,
            linear_kernel: false,
            linear_slope_prior: LinearSlopePrior::Ard,
            linear_slope_floor: 1e-3,
            linear_slope_ceiling: 100.0,
            question_trend_std: 0.0,
            question_trend: QuestionTrend::Floor,
            query_outside_answers: 0.0,
            hyper_fit: PreferenceHyperFit::Default,
        }
    }
}

/// `[gating]`: context-parameter GP reward models and the upper-level policy π_u.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GatingConfig {
    pub beta: BetaConfig,
    /// M in Eq. 12: samples ω_j ~ π_l^k(·|s) per candidate.
    pub ucb_samples: u32,
    /// Where the M draws of Eq. 12 come from: `policy`, π_l^k(·|s) itself (the paper); `executed`,
    /// the distribution a learning rollout's ω is drawn from, N(µ_k(s), κ²Σ_k) with κ =
    /// `action_spread` (not the paper). With κ < 1 the upper level then scores each option by
    /// what the robot will execute; scoring by the policy's own spread ranks an option whose
    /// Σ_k is still wide (one that has thrown little near s) below one that has narrowed, even
    /// where its mean throw is the better one. The same as `policy` when κ = 1.
    pub ucb_draws: UcbDraws,
    /// With `option_mean = "model"` (not the paper): the model's mean of option k at s averages
    /// R̄ over this many draws ω_j = µ_k(s) + κ L_k z_j (Σ_k = L_k L_kᵀ; κ as `ucb_draws`), the
    /// same standard normals z_j for every option (common random numbers: the options'
    /// difference is estimated with far less noise than from independent draws), from a random
    /// stream of their own. The forward model and a tabulated R̄ make a draw cheap; the GP's
    /// σ term keeps the M = `ucb_samples` draws. 0: the mean over those M draws.
    pub model_mean_draws: u32,
    /// With `option_mean = "model"` and `model_mean_draws` = N > 0 (not the paper): the model's
    /// mean of option k at s is what the option could reach near its policy rather than what
    /// the policy throws now. This many cross-entropy steps move a search mean m (from
    /// m₀ = µ_k(s)): the N draws m + κ_r L_k z_j (the same z_j as the mean's, κ_r =
    /// `model_mean_reach_spread`) are scored by R̄ of the forward model's outcome, and m becomes
    /// the mean of the best ⌈ρN⌉ of them (ρ = `model_mean_reach_elite`); the option's mean is
    /// then R̄ averaged over m + κ L_k z_j, as `model_mean_draws` averages it around µ_k(s). An
    /// option whose policy has not yet been trained at s (the other option's side of the
    /// boundary) is scored by what its arm can throw there, not by its policy's extrapolation.
    /// 0: off (the policy's own draws).
    pub model_mean_reach: u32,
    /// κ_r of `model_mean_reach` (> 0): the search draws' spread in units of the policy's L_k.
    pub model_mean_reach_spread: f64,
    /// ρ of `model_mean_reach`, in (0, 1]: the fraction of the draws that make the next mean.
    pub model_mean_reach_elite: f64,
    /// Refit the GP hyper-parameters every this many rollouts.
    pub hyper_every: u64,
    pub hyper_restarts: u32,
    /// γ of Eq. 18 (grasping).
    pub icp_gamma: f64,
    /// Grasping, not the paper: m ≥ 0 makes the ICP prior a gate as well as a term of the score:
    /// only candidates within m of the best prior, γ·(max_i d_ICP,i − d_ICP) ≤ m (score units),
    /// compete on Eq. 18's score, so the GP term can choose among the grasp types the
    /// perception finds about as likely but cannot outvote a clearly better match (m = 0: the
    /// prior's best type always). < 0 (default −1): off, Eq. 18 alone (the paper).
    pub icp_type_margin: f64,
    /// Use the sample mean of the targets as the GP's constant mean (paper: zero mean).
    pub constant_mean: bool,
    /// Use the minimum of an option's targets as its GP's constant prior mean (overrides
    /// `constant_mean`): away from its data an option's reward model is pessimistic, so π_u
    /// does not send an option into contexts it has never been tried in on the strength of its
    /// average reward elsewhere. false: as `constant_mean` says.
    pub pessimistic_mean: bool,
    /// Virtual samples per option scored by the GP mean and sent to REPS with the real ones
    /// (0: REPS on the real rollouts only, the paper).
    pub virtual_samples: u32,
    /// The virtual samples' search distribution is N(μ_k(s), κ² Σ_k + diag(σ_v²)) with κ this
    /// factor (broader than the policy, so the GP mean can pull REPS towards better ω the real
    /// rollouts have not reached yet). 1.0: the policy itself.
    pub virtual_spread: f64,
    /// σ_v of the virtual samples' search distribution, one per ω dimension (or one for all);
    /// empty: none.
    pub virtual_min_std: Vec<f64>,
    /// A reference rather than a method: the GP targets and REPS rewards are the true reward of
    /// each outcome instead of the outcome model's R̄(o) (queries are still asked and answered,
    /// their answers unused; both tasks: the gating then reads GroundTruth, which it never does
    /// otherwise). false: R̄(o), the paper.
    pub true_reward_targets: bool,
    /// Each GP target R̄(o_i) carries the outcome model's posterior variance of R̄(o_i) (times
    /// this factor) as its own extra noise variance (a heteroscedastic GP): an outcome the
    /// preference model knows little about moves the reward models little. 0: off (the paper:
    /// every target has the same noise σ_n²).
    pub target_noise_from_model: f64,
    /// The forward model of `learner.model_iterations` is fitted to an option's latest this
    /// many throws.
    pub forward_model_window: u32,
    /// h > 0: the forward model is local in the context (not the paper; ball_throw only): the
    /// model that scores ω at context s is refitted with weights exp(−½ (s_i − s)²/h²) on the
    /// option's throws (window at most 256). 0: one global fit per option.
    pub forward_model_bandwidth: f64,
    /// What predicts the context-free outcome (p_hit, v0) of an ω (not the paper; ball_throw
    /// only): `quadratic`, a least-squares quadratic map of the arm's release state fitted to
    /// the option's latest throws (it knows the arm, not the ball); `ballistic`, free flight
    /// under gravity from the release state over the ground as the hit points seen so far show
    /// it (piecewise linear through them; it knows the arm and free flight, learns the ground,
    /// never the landscape's formula).
    pub forward_model: ForwardModelKind,
    /// The mean term of the upper level's score E_ω[CGP-UCB(s, ω)] (Eq. 12): `gp`, the
    /// context-parameter GP's µ_R(s, ω) (the paper); `model`, R̄ of the outcome the forward
    /// model of `learner.model_iterations` predicts for ω at s (ball_throw only), which follows
    /// the policy as it improves, with the GP's σ_R(s, ω) still as the exploration term.
    pub option_mean: OptionMean,
    /// With `option_mean = "model"`: the model's mean at s is corrected by the local bias of
    /// its predictions for the option's own latest throws (Nadaraya–Watson over the context with
    /// this bandwidth, context units); 0: no correction.
    pub model_bias_bandwidth: f64,
    /// With `option_mean = "model"`, n₀ > 0 (not the paper): the model's mean of option k at s
    /// is shrunk towards the option's pessimistic mean (the minimum of its targets with
    /// `pessimistic_mean`; 0 without it) by how few of
    /// its latest throws are near s: µ = (n µ_model + n₀ µ_min)/(n + n₀), n = Σ_i
    /// exp(−½ (s_i − s)²/h²) over the forward model's window, h = `model_mean_bandwidth`. Where
    /// an option has not thrown, its model extrapolates; this keeps it from taking over the other
    /// option's contexts on that extrapolation alone. 0: off.
    pub model_mean_prior_count: f64,
    /// h of `model_mean_prior_count` (context units).
    pub model_mean_bandwidth: f64,
    /// Whose throws make the count n of `model_mean_prior_count`: `option`, option k's own
    /// latest throws (stop 11's choice); `all`, every option's latest throws, so that two options
    /// are shrunk alike at a context where both could throw and their model means decide. Where
    /// only one option has thrown both count those throws, so the shrinkage still guards what
    /// it was for (an option taking contexts that no throw has shown the ground of).
    pub model_mean_count: MeanCount,
    /// How the count n of `model_mean_prior_count` = n₀ weighs the pessimistic mean (not the
    /// paper): `count`, w = n₀/(n + n₀), the weight of n₀ prior throws against n real ones
    /// (stop 11's choice); `exponential`, w = exp(−n/n₀), as strong where an option has not
    /// thrown (w → 1 as n → 0) but vanishing once it has thrown there a few times. The
    /// pessimistic mean lies far below the options' means (the worst target of the run, ≈ −4.5
    /// against ≈ −0.8 in the ball task), so with `count` even n = 8 throws near s leave a pull
    /// of 0.2 × 3.7 ≈ 0.7 that depends on n, and the option with more throws near s wins
    /// contexts where the other's model mean is higher. µ = (1 − w) µ_model + w µ_min.
    pub model_mean_shrinkage: MeanShrinkage,
    /// κ (not the paper, which samples the policy): the executed ω of a learning rollout is
    /// drawn from N(µ_k(s), κ²Σ_k), the option's policy with its covariance scaled by κ². κ < 1
    /// explores less on the real robot; the model iterations still search with the policy's
    /// own Σ_k, and the forward model keeps learning from the spread of the execution noise
    /// and of the contexts. 1: the policy itself (the paper).
    pub action_spread: f64,
    /// A final exploitation phase (not the paper; 0: off): from learning rollout
    /// `exploit_after` + 1 on, the executed ω is drawn from N(µ_k(s), κ_e²Σ_k) with κ_e =
    /// `exploit_spread` instead of `action_spread` (κ_e = 0: the policy's mean ω = µ_k(s)
    /// itself). REPS still updates with the executed ω; π_u's score is unchanged (its ω samples
    /// are the policy's own).
    pub exploit_after: u32,
    /// κ_e of `exploit_after` (≥ 0).
    pub exploit_spread: f64,
    /// The ML-II fit of the context-parameter GPs' hyper-parameters: `default`, the fit of
    /// issue 18 (inverse length-scale variables, `ℓ ≤ 1e5 ×` the input's range, a smooth second
    /// start; `prefhrl_gp::HyperFitOptions::default`); `legacy`, the fit before it (`log ℓ`
    /// variables, `ℓ ≤ 1e2 ×` range, random starts in the whole bounds;
    /// `prefhrl_gp::HyperFitOptions::legacy`), kept to compare the learner with both.
    pub gp_fit: GpFit,
}

/// See [`GatingConfig::gp_fit`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GpFit {
    #[default]
    Default,
    Legacy,
}

/// See [`LearnerConfig::model_entropy_bound`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EntropyBound {
    Uniform,
    TowardsPrevious,
}

/// See [`LearnerConfig::model_outcomes`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ModelOutcomes {
    Any,
    Seen,
    Answered,
}

/// See [`LearnerConfig::model_dual`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ModelDual {
    Bracket,
    Newton,
    NewtonByContext,
}

/// See [`LearnerConfig::model_reward`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ModelReward {
    Exact,
    Table,
}

/// See [`LearnerConfig::model_contexts`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ModelContexts {
    Own,
    All,
    Near,
}

/// See [`GatingConfig::forward_model`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ForwardModelKind {
    Quadratic,
    Ballistic,
}

/// See [`GatingConfig::ucb_draws`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum UcbDraws {
    #[default]
    Policy,
    Executed,
}

/// See [`GatingConfig::model_mean_count`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MeanCount {
    #[default]
    Option,
    All,
}

/// See [`GatingConfig::model_mean_shrinkage`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MeanShrinkage {
    #[default]
    Count,
    Exponential,
}

impl MeanShrinkage {
    /// The weight w of the pessimistic mean for n throws near s and prior count n₀ > 0.
    pub fn weight(self, n: f64, n0: f64) -> f64 {
        match self {
            MeanShrinkage::Count => n0 / (n + n0),
            MeanShrinkage::Exponential => (-n / n0).exp(),
        }
    }

    /// µ = (1 − w) µ_model + w µ_min for n throws near s and prior count n₀ > 0; `count` in the
    /// form (n µ_model + n₀ µ_min)/(n + n₀) of stop 11, to the bit.
    pub fn shrink(self, mu_model: f64, mu_min: f64, n: f64, n0: f64) -> f64 {
        match self {
            MeanShrinkage::Count => (n * mu_model + n0 * mu_min) / (n + n0),
            shrinkage => {
                let w = shrinkage.weight(n, n0);
                (1.0 - w) * mu_model + w * mu_min
            }
        }
    }
}

/// See [`GatingConfig::option_mean`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OptionMean {
    Gp,
    Model,
}

impl Default for GatingConfig {
    fn default() -> Self {
        GatingConfig {
            beta: BetaConfig::Constant { value: 1.0 },
            ucb_samples: 20,
            ucb_draws: UcbDraws::Policy,
            model_mean_draws: 0,
            model_mean_reach: 0,
            model_mean_reach_spread: 1.0,
            model_mean_reach_elite: 0.25,
            hyper_every: 50,
            hyper_restarts: 2,
            icp_gamma: 0.0,
            icp_type_margin: -1.0,
            constant_mean: false,
            pessimistic_mean: false,
            virtual_samples: 0,
            virtual_spread: 1.0,
            virtual_min_std: Vec::new(),
            true_reward_targets: false,
            target_noise_from_model: 0.0,
            forward_model_window: 80,
            forward_model_bandwidth: 0.0,
            forward_model: ForwardModelKind::Quadratic,
            option_mean: OptionMean::Gp,
            model_bias_bandwidth: 0.0,
            model_mean_prior_count: 0.0,
            model_mean_bandwidth: 0.5,
            model_mean_count: MeanCount::Option,
            model_mean_shrinkage: MeanShrinkage::Count,
            action_spread: 1.0,
            exploit_after: 0,
            exploit_spread: 0.0,
            gp_fit: GpFit::Default,
        }
    }
}

/// Bias correction of the weighted residual covariance in the REPS policy update
/// (`prefhrl_reps::CovarianceCorrection`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CovarianceCorrectionConfig {
    /// The plain weighted residual covariance.
    None,
    /// Divide by 1 − Σ d_i² (reliability weights).
    Weights,
    /// Also account for the fitted mean parameters (the reps crate's default).
    Leverage,
}

/// `[learner]`: contextual REPS for the lower-level policies.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LearnerConfig {
    /// Update every option's policy every this many rollouts.
    pub update_every: u64,
    /// KL bound ε of Eq. 14.
    pub epsilon: f64,
    /// M context features ψ_m(s) = k_SE(s, s_m).
    pub features: u32,
    /// Bandwidth of ψ_m, in context units.
    pub feature_bandwidth: f64,
    /// The REPS sample window: use the latest this many real samples of an option (0: all).
    /// (`window` is accepted as the older name.)
    #[serde(alias = "window")]
    pub sample_window: u32,
    /// Ridge regularisation of the weighted ML update.
    pub regularization: f64,
    /// Minimum standard deviation of each ω dimension.
    pub min_std: f64,
    /// Per-ω-dimension minimum standard deviations, overriding `min_std` when not empty (the
    /// grasp's ω mixes palm positions in m with quaternion entries: one floor cannot suit both).
    pub min_std_per_dim: Vec<f64>,
    /// Per-ω-dimension maximum standard deviations u (not the paper; empty: none): every
    /// update's Σ_ω ⪯ diag(u²) in the Loewner order (eigenvalues lowered in that metric), so no
    /// direction explores more than u — the entropy bound's uniform scaling otherwise inflates
    /// the directions the reward does not select (the arm's null space) update after update.
    pub max_std_per_dim: Vec<f64>,
    /// Σ_new ⪰ this fraction of Σ_old per dimension (guards against premature collapse).
    pub min_shrink: f64,
    /// Bias correction of the weighted residual covariance.
    pub covariance_correction: CovarianceCorrectionConfig,
    /// γ (nats): at most this entropy decrease of a policy per update, H(π_new) ≥ H(π_old) − γ
    /// (the fitted Σ_ω is scaled up uniformly when the bound is hit). inf: no bound (the paper).
    pub max_entropy_decrease: f64,
    /// Whether gating's virtual samples enter the covariance of the REPS policy update (true)
    /// or only its mean (false: Σ_ω from the real rollouts alone, so a broad virtual-sample
    /// search distribution moves the mean without widening the policy).
    pub virtual_in_covariance: bool,
    /// Model-based policy improvement (not the paper): after each update's data arrive, this
    /// many C-REPS iterations per option, each on the option's real rollouts plus
    /// `model_samples` ω drawn from the policy the previous iteration produced, at the
    /// option's real contexts, and scored by R̄ of the outcome a forward model of the
    /// context-free outcome predicts for them (gating fits it to the option's latest
    /// `gating.forward_model_window` throws: measured ω → (p_hit, v0), through the arm's own
    /// forward kinematics). Needs a task with a context-free outcome (ball_throw). 0: off, the
    /// paper's single C-REPS step on the dataset.
    pub model_iterations: u32,
    /// ω drawn per model iteration and option.
    pub model_samples: u32,
    /// The KL bound ε of each model iteration.
    pub model_epsilon: f64,
    /// The entropy bound γ (nats) of each model iteration; inf: none.
    pub model_max_entropy_decrease: f64,
    /// How the model iterations' entropy bound restores entropy (not the paper): `uniform`
    /// scales the fitted Σ_ω by one factor, inflating the directions the reward does not select
    /// (the arm's null space) each time it acts; `towards_previous` moves Σ_ω from the fit
    /// towards the previous Σ_ω, so no direction grows beyond its previous spread.
    pub model_entropy_bound: EntropyBound,
    /// The model iterations' C-REPS tolerances (the paper's update keeps its own): the KL bound
    /// is met to ε(1 − `model_kl_tolerance`) ≤ KL ≤ ε, and the inner dual problem is solved to a
    /// whitened gradient of `model_inner_tolerance`. Each iteration's samples are fresh model draws,
    /// so looser tolerances than the single real-data step cost little (measured in
    /// docs/RESULTS.md). Defaults: the paper's update's 1e-3 and 1e-10.
    pub model_kl_tolerance: f64,
    pub model_inner_tolerance: f64,
    /// Each model iteration after an update's first starts its search for the temperature η
    /// at the previous iteration's η (a warm start), and every model iteration's search aims
    /// its secant steps inside the KL tolerance band: fewer dual evaluations, a slightly
    /// different η within the same tolerance. Default false: the paper update's search.
    pub model_warm_eta: bool,
    /// Where the model iterations draw their contexts (not the paper): `own` (default) the
    /// option's real contexts, where the upper level has used it; `all` every real context of
    /// the run, whichever option threw there. The ball's forward model is context-free (the hit
    /// point does not depend on the goal), so with `all` each option's policy is improved over
    /// the whole context range, and near the options' boundary the upper level compares two
    /// policies trained there instead of the one it happened to use; `near` the option's own
    /// and every other option's real context within `model_context_reach` of one of them (the
    /// contexts just past the option's edge, where the upper level weighs it against its
    /// neighbour).
    pub model_contexts: ModelContexts,
    /// With `model_contexts = "near"`: how far (context units) past the option's own contexts
    /// its model iterations draw from (default 0.5).
    pub model_context_reach: f64,
    /// Which outcomes R̄ scores in the model iterations (not the paper): `any` (default) the
    /// forward model's prediction as it is; `seen` its nearest point in the box of the outcomes
    /// the reward model was fitted on (per dimension their min and max), so that R̄ is constant
    /// beyond them: with few answers a fitted trend would otherwise reward outcomes far from
    /// every answer (release speeds no throw has had), and the policies run after it;
    /// `answered` the box of the outcomes some answered preference names (a runaway's own throws
    /// do not widen it until a question is asked about them).
    pub model_outcomes: ModelOutcomes,
    /// With `model_outcomes = "answered"` (not the paper): the box widened on each side by this
    /// fraction of its width per dimension (default 0). R̄ then still follows the answers'
    /// trend a little beyond them, so the policies can move out of the answered region (an
    /// optimum outside the first answers' outcomes is reachable) but not run away from it.
    pub model_outcome_margin: f64,
    /// Not the paper: the model iterations score an outcome by R̄ less this many posterior
    /// standard deviations of the trend's part of R̄(o) − R̄(ō), ō the mean of the answered
    /// outcomes (the preference kernel's linear term; its slopes' Laplace covariance travels in
    /// the reward table). With few answers a trend fitted to their noise would otherwise move
    /// the policies as far as a certain one; 0 (default): R̄ alone.
    pub model_trend_penalty: f64,
    /// Grasping: the features ψ(s) of the lower-level policies. "location" (default): M
    /// squared-exponential centres on the demonstrations' grasp locations (processes/learner,
    /// `grasp::refeature`). "height" (needs `grasp.context_height`): M centres on the perceived
    /// object height alone, evenly spaced over `height_range`, bandwidth `height_bandwidth`, so
    /// each object height has its own ω and its own REPS baseline, also for objects the
    /// demonstrations do not show.
    pub grasp_features: GraspFeatures,
    /// With `grasp_features = "height"`: [lowest, highest] centre, m (0 < lowest < highest).
    pub height_range: [f64; 2],
    /// With `grasp_features = "height"`: the centres' bandwidth along the height, m (> 0).
    pub height_bandwidth: f64,
    /// How each model iteration's C-REPS finds its temperature η (not the paper; the paper's
    /// single step keeps its own search): `bracket` (default) brackets η from η₀ = 1/√(2ε) by
    /// doubling steps, then Illinois regula falsi, with ν from 0 (≈ 10 η evaluations and 44
    /// Newton steps on ν per iteration in the default); `newton` takes Newton steps on ln KL(ln η)
    /// with the profile's exact slope, started at the previous model iteration's η and ν (both
    /// in normalised-reward units), each inner solve from the predicted ν. The same tolerances
    /// (`model_kl_tolerance`, `model_inner_tolerance`) and the same guarantee KL ≤ ε.
    /// `newton_by_context`: `newton` with the inner problem over ν summed per context (the
    /// model draws share the option's real contexts, so the N ≈ 1000 samples have only as many
    /// distinct value features as contexts: `prefhrl_reps::reps_update_grouped`); the same
    /// solution to the solver's tolerances, not bit-identical.
    pub model_dual: ModelDual,
    /// How the model iterations evaluate R̄ at their draws' predicted outcomes (not the paper):
    /// `exact` (default) the kernel sum over every support outcome at each draw; `table` the
    /// SE part interpolated (bicubic Hermite on exact values and derivatives) on a grid of
    /// 1/8 length-scale, its nodes evaluated once per update and option where draws fall
    /// (`prefhrl_policy::tabulated`; within 4e-6 Σ|β_i σ_f²| of the exact value, exact outside
    /// the grid and with `model_outcomes` "seen" / "answered").
    pub model_reward: ModelReward,
}

/// The lower-level context features of the grasping task (`learner.grasp_features`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum GraspFeatures {
    /// Centres on the demonstrations' grasp locations (all entries of s).
    #[default]
    Location,
    /// Centres on a grid of perceived object heights (s₁₃ only).
    Height,
}

impl LearnerConfig {
    /// The floor of each of the `omega_dim` standard deviations: `min_std_per_dim`, or `min_std`
    /// for every dimension.
    pub fn std_floors(&self, omega_dim: usize) -> Vec<f64> {
        if self.min_std_per_dim.len() == omega_dim { self.min_std_per_dim.clone() } else { vec![self.min_std; omega_dim] }
    }
}

impl Default for LearnerConfig {
    fn default() -> Self {
        LearnerConfig {
            update_every: 5,
            epsilon: 0.5,
            features: 10,
            feature_bandwidth: 1.0,
            sample_window: 0,
            regularization: 1e-6,
            min_std: 0.01,
            min_std_per_dim: Vec::new(),
            max_std_per_dim: Vec::new(),
            min_shrink: 0.0,
            covariance_correction: CovarianceCorrectionConfig::Leverage,
            max_entropy_decrease: f64::INFINITY,
            virtual_in_covariance: true,
            model_iterations: 0,
            model_samples: 1000,
            model_epsilon: 2.0,
            model_max_entropy_decrease: 0.2,
            model_entropy_bound: EntropyBound::Uniform,
            model_kl_tolerance: 1e-3,
            model_inner_tolerance: 1e-10,
            model_warm_eta: false,
            model_contexts: ModelContexts::Own,
            model_context_reach: 0.5,
            model_outcomes: ModelOutcomes::Any,
            model_outcome_margin: 0.0,
            model_trend_penalty: 0.0,
            grasp_features: GraspFeatures::Location,
            height_range: [0.02, 0.2],
            height_bandwidth: 0.01,
            model_dual: ModelDual::Bracket,
            model_reward: ModelReward::Exact,
        }
    }
}

/// `[oracle]`: the synthetic oracle (docs/TASKS.md: true reward + N(0, 1) noise per query).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OracleConfig {
    pub mode: OracleMode,
    pub noise_std: f64,
}

impl Default for OracleConfig {
    fn default() -> Self {
        OracleConfig { mode: OracleMode::Synthetic, noise_std: 1.0 }
    }
}

/// A whole run configuration.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    pub run: RunConfig,
    pub supervisor: SupervisorConfig,
    pub ball: BallConfig,
    pub grasp: GraspConfig,
    pub orm: OrmConfig,
    pub gating: GatingConfig,
    pub learner: LearnerConfig,
    pub oracle: OracleConfig,
}

/// Dimensions of the run's spaces, from the task.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Dims {
    /// K.
    pub options: u32,
    /// dim s.
    pub context: u32,
    /// dim ω.
    pub omega: u32,
    /// dim o.
    pub outcome: u32,
}

impl Config {
    /// The ball task's constants of this run: docs/TASKS.md's defaults with the `[ball]`
    /// section's execution noise and context range; for the K = 1 baseline the left base's
    /// initial contexts are drawn from the whole range.
    pub fn ball_params(&self) -> prefhrl_ball::BallParams {
        let mut p = prefhrl_ball::BallParams {
            qdot_noise_std: self.ball.joint_velocity_noise_std,
            context_range: self.ball.context_range,
            ..prefhrl_ball::BallParams::default()
        };
        if self.ball.options == 1 {
            p.initial_context_ranges[0] = self.ball.context_range;
        }
        p
    }

    /// Reads and validates a configuration file.
    pub fn load(path: &Path) -> Result<Config, ConfigError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io { file: file.clone(), source })?;
        Config::from_toml(&text, &file)
    }

    /// Parses and validates TOML text; `file` names it in errors.
    pub fn from_toml(text: &str, file: &str) -> Result<Config, ConfigError> {
        let config: Config = toml::from_str(text).map_err(|e| {
            let line = e.span().map(|s| line_of_offset(text, s.start)).unwrap_or(0);
            // Name the field the error is on (toml's message alone does not for a wrong type).
            let message = match e.span().and_then(|s| field_at_offset(text, s.start)) {
                Some(field) if !e.message().contains(&format!("`{field}`")) => format!("field `{field}`: {}", e.message()),
                _ => e.message().to_string(),
            };
            ConfigError::Parse { file: file.to_string(), line, message }
        })?;
        config.validate().map_err(|(field, message)| ConfigError::Invalid {
            file: file.to_string(),
            line: line_of_field(text, &field),
            field,
            message,
        })?;
        Ok(config)
    }

    /// The resolved configuration as TOML (written into the run directory).
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).unwrap_or_else(|e| format!("# cannot serialise config: {e}\n"))
    }

    pub fn dims(&self) -> Dims {
        match self.run.task {
            Task::BallThrow => Dims { options: self.ball.options, context: 1, omega: 6, outcome: 2 },
            Task::Grasp => Dims { options: 3, context: if self.grasp.context_height { 13 } else { 12 }, omega: 10, outcome: 3 },
        }
    }

    /// Initial rollouts (ball) or demonstrations (grasp) before learning.
    pub fn initial_episodes(&self) -> u64 {
        match self.run.task {
            Task::BallThrow => self.ball.initial_rollouts_per_option as u64 * self.ball.options as u64,
            Task::Grasp => 3 * self.grasp.demonstrations_per_type as u64,
        }
    }

    /// Every episode of the run: initial ones plus learning rollouts.
    pub fn total_episodes(&self) -> u64 {
        self.initial_episodes() + self.run.rollouts
    }

    /// Checks every value; returns (dotted field path, what is wrong).
    pub fn validate(&self) -> Result<(), (String, String)> {
        fn bad(field: &str, msg: impl Into<String>) -> Result<(), (String, String)> {
            Err((field.to_string(), msg.into()))
        }
        fn pos(field: &str, v: f64) -> Result<(), (String, String)> {
            if v.is_finite() && v > 0.0 { Ok(()) } else { bad(field, format!("must be a finite number > 0, got {v}")) }
        }
        fn nonneg(field: &str, v: f64) -> Result<(), (String, String)> {
            if v.is_finite() && v >= 0.0 { Ok(()) } else { bad(field, format!("must be a finite number ≥ 0, got {v}")) }
        }
        let c = self;
        if c.run.rollouts == 0 {
            bad("run.rollouts", "must be ≥ 1")?;
        }
        if c.total_episodes() > protocol_max_outcomes() {
            bad("run.rollouts", format!("initial episodes + rollouts = {} exceeds the pipeline's capacity of {} outcomes", c.total_episodes(), protocol_max_outcomes()))?;
        }
        if !(1..=8).contains(&c.run.episodes_in_flight) {
            bad("run.episodes_in_flight", format!("must be in 1..=8, got {}", c.run.episodes_in_flight))?;
        }
        if c.supervisor.heartbeat_interval_ms == 0 {
            bad("supervisor.heartbeat_interval_ms", "must be ≥ 1")?;
        }
        if c.supervisor.heartbeat_timeout_ms <= c.supervisor.heartbeat_interval_ms {
            bad("supervisor.heartbeat_timeout_ms", format!("must exceed supervisor.heartbeat_interval_ms ({})", c.supervisor.heartbeat_interval_ms))?;
        }
        if !(1..=2).contains(&c.ball.options) {
            bad("ball.options", format!("must be 1 or 2, got {}", c.ball.options))?;
        }
        if c.ball.initial_rollouts_per_option == 0 {
            bad("ball.initial_rollouts_per_option", "must be ≥ 1")?;
        }
        nonneg("ball.joint_velocity_noise_std", c.ball.joint_velocity_noise_std)?;
        let [lo, hi] = c.ball.context_range;
        if !(lo.is_finite() && hi.is_finite() && lo < hi && lo >= -8.0 && hi <= 20.0) {
            bad("ball.context_range", format!("must be [lo, hi] with −8 ≤ lo < hi ≤ 20, got [{lo}, {hi}]"))?;
        }
        nonneg("orm.lambda", c.orm.lambda)?;
        nonneg("gating.target_noise_from_model", c.gating.target_noise_from_model)?;
        if !(c.orm.question_trend_std >= 0.0 && c.orm.question_trend_std.is_finite()) {
            bad("orm.question_trend_std", format!("must be a finite number ≥ 0 (0: off), got {}", c.orm.question_trend_std))?;
        }
        if c.orm.question_trend_std > 0.0 && c.orm.information != QueryInformation::Predictive {
            bad("orm.question_trend_std", format!("needs orm.information = \"predictive\", got {} with {:?}", c.orm.question_trend_std, c.orm.information))?;
        }
        if !(c.orm.linear_slope_floor > 0.0 && c.orm.linear_slope_floor < 100.0) {
            bad("orm.linear_slope_floor", format!("must be in (0, 100), got {}", c.orm.linear_slope_floor))?;
        }
        if !(c.orm.linear_slope_ceiling > c.orm.linear_slope_floor && c.orm.linear_slope_ceiling <= 1e4) {
            bad(
                "orm.linear_slope_ceiling",
                format!("must be above orm.linear_slope_floor ({}) and at most 1e4, got {}", c.orm.linear_slope_floor, c.orm.linear_slope_ceiling),
            )?;
        }
        if !(c.orm.min_sigma_ratio > 0.0 && c.orm.min_sigma_ratio < 100.0) {
            bad("orm.min_sigma_ratio", format!("must be in (0, 100), got {}", c.orm.min_sigma_ratio))?;
        }
        pos("orm.lambda_unit", c.orm.lambda_unit)?;
        if !(0.0..=1.0).contains(&c.orm.budget_quantile) {
            bad("orm.budget_quantile", format!("must be in [0, 1] (0: off), got {}", c.orm.budget_quantile))?;
        }
        pos("orm.initial_sigma_f", c.orm.initial_sigma_f)?;
        let [llo, lhi] = c.orm.lengthscale_span_bounds;
        if !(llo.is_finite() && lhi.is_finite() && llo > 0.0 && llo <= lhi) {
            bad("orm.lengthscale_span_bounds", format!("must be [lo, hi] with 0 < lo ≤ hi, got [{llo}, {lhi}]"))?;
        }
        if c.orm.pair == QueryPair::MostInformative && c.orm.pool_recent + c.orm.pool_spread == 0 {
            bad("orm.pool_recent", "with pair = \"most_informative\", orm.pool_recent + orm.pool_spread must be ≥ 1")?;
        }
        if c.orm.hyper_every == 0 {
            bad("orm.hyper_every", "must be ≥ 1")?;
        }
        if c.orm.max_pending_queries > 1024 {
            bad("orm.max_pending_queries", format!("must be ≤ 1024, got {}", c.orm.max_pending_queries))?;
        }
        match c.gating.beta {
            BetaConfig::Constant { value } => nonneg("gating.beta.value", value)?,
            BetaConfig::Srinivas { delta, domain_size } => {
                if !(delta > 0.0 && delta < 1.0) {
                    bad("gating.beta.delta", format!("must be in (0, 1), got {delta}"))?;
                }
                pos("gating.beta.domain_size", domain_size)?;
            }
        }
        if c.gating.ucb_samples == 0 {
            bad("gating.ucb_samples", "must be ≥ 1")?;
        }
        if c.gating.hyper_every == 0 {
            bad("gating.hyper_every", "must be ≥ 1")?;
        }
        nonneg("gating.icp_gamma", c.gating.icp_gamma)?;
        if !c.gating.icp_type_margin.is_finite() {
            bad("gating.icp_type_margin", format!("must be finite (< 0: off), got {}", c.gating.icp_type_margin))?;
        }
        if c.gating.virtual_samples > 1024 {
            bad("gating.virtual_samples", format!("must be ≤ 1024, got {}", c.gating.virtual_samples))?;
        }
        pos("gating.virtual_spread", c.gating.virtual_spread)?;
        let dw = c.dims().omega as usize;
        if !(c.gating.virtual_min_std.is_empty() || c.gating.virtual_min_std.len() == 1 || c.gating.virtual_min_std.len() == dw) {
            bad("gating.virtual_min_std", format!("must have 0, 1 or {dw} (the ω dimension) entries, got {}", c.gating.virtual_min_std.len()))?;
        }
        if let Some(v) = c.gating.virtual_min_std.iter().find(|v| !(v.is_finite() && **v >= 0.0)) {
            bad("gating.virtual_min_std", format!("entries must be finite numbers ≥ 0, got {v}"))?;
        }
        nonneg("gating.model_bias_bandwidth", c.gating.model_bias_bandwidth)?;
        nonneg("gating.model_mean_prior_count", c.gating.model_mean_prior_count)?;
        pos("gating.model_mean_bandwidth", c.gating.model_mean_bandwidth)?;
        pos("gating.action_spread", c.gating.action_spread)?;
        nonneg("gating.exploit_spread", c.gating.exploit_spread)?;
        if c.gating.model_mean_reach > 0 {
            if c.gating.option_mean != OptionMean::Model || c.gating.model_mean_draws < 4 {
                bad("gating.model_mean_reach", format!("needs option_mean = \"model\" and model_mean_draws ≥ 4 (the draws it searches with), got {} with model_mean_draws = {}", c.gating.model_mean_reach, c.gating.model_mean_draws))?;
            }
            if c.gating.model_mean_reach > 50 {
                bad("gating.model_mean_reach", format!("must be ≤ 50, got {}", c.gating.model_mean_reach))?;
            }
        }
        pos("gating.model_mean_reach_spread", c.gating.model_mean_reach_spread)?;
        if !(c.gating.model_mean_reach_elite > 0.0 && c.gating.model_mean_reach_elite <= 1.0) {
            bad("gating.model_mean_reach_elite", format!("must be in (0, 1], got {}", c.gating.model_mean_reach_elite))?;
        }
        if c.gating.forward_model == ForwardModelKind::Ballistic && c.run.task != Task::BallThrow {
            bad("gating.forward_model", "\"ballistic\" needs a task with a context-free outcome (ball_throw); use \"quadratic\"")?;
        }
        if c.gating.option_mean == OptionMean::Model && c.run.task != Task::BallThrow {
            bad("gating.option_mean", "\"model\" needs a task with a context-free outcome (ball_throw); use \"gp\"")?;
        }
        if c.learner.model_iterations > 0 {
            if c.run.task != Task::BallThrow {
                bad("learner.model_iterations", format!("needs a task with a context-free outcome (ball_throw); this run's task has none, set it to 0 (got {})", c.learner.model_iterations))?;
            }
            if c.learner.model_iterations > 100 {
                bad("learner.model_iterations", format!("must be ≤ 100, got {}", c.learner.model_iterations))?;
            }
            if c.learner.model_samples == 0 || c.learner.model_samples > 100_000 {
                bad("learner.model_samples", format!("must be in 1..=100000, got {}", c.learner.model_samples))?;
            }
            pos("learner.model_epsilon", c.learner.model_epsilon)?;
            if !(c.learner.model_kl_tolerance > 0.0 && c.learner.model_kl_tolerance < 1.0) {
                bad("learner.model_kl_tolerance", format!("must be in (0, 1), got {}", c.learner.model_kl_tolerance))?;
            }
            if !(c.learner.model_inner_tolerance > 0.0 && c.learner.model_inner_tolerance.is_finite()) {
                bad("learner.model_inner_tolerance", format!("must be a finite number > 0, got {}", c.learner.model_inner_tolerance))?;
            }
            if !(c.learner.model_max_entropy_decrease > 0.0) {
                bad("learner.model_max_entropy_decrease", format!("must be > 0 (inf: no bound), got {}", c.learner.model_max_entropy_decrease))?;
            }
            if c.gating.forward_model_window < 16 {
                bad("gating.forward_model_window", format!("must be ≥ 16 (the quadratic model has 15 coefficients), got {}", c.gating.forward_model_window))?;
            }
            if !(c.gating.forward_model_bandwidth >= 0.0) || !c.gating.forward_model_bandwidth.is_finite() {
                bad("gating.forward_model_bandwidth", format!("must be a finite number ≥ 0 (0: a global model), got {}", c.gating.forward_model_bandwidth))?;
            }
            if c.gating.forward_model_bandwidth > 0.0 && c.gating.forward_model_window as usize > PROTOCOL_MAX_FORWARD_THROWS {
                bad("gating.forward_model_window", format!("must be ≤ {} with a local model (gating.forward_model_bandwidth > 0), got {}", PROTOCOL_MAX_FORWARD_THROWS, c.gating.forward_model_window))?;
            }
            if c.gating.forward_model == ForwardModelKind::Ballistic && c.gating.forward_model_bandwidth > 0.0 {
                bad("gating.forward_model", format!("\"ballistic\" is one model for every context; it cannot be local (gating.forward_model_bandwidth = {}, use 0)", c.gating.forward_model_bandwidth))?;
            }
        }
        if !(c.orm.query_outside_answers >= 0.0 && c.orm.query_outside_answers <= 10.0) {
            bad("orm.query_outside_answers", format!("must be in [0, 10] (a fraction of the box's width), got {}", c.orm.query_outside_answers))?;
        }
        if !(c.learner.model_outcome_margin >= 0.0 && c.learner.model_outcome_margin <= 10.0) {
            bad("learner.model_outcome_margin", format!("must be in [0, 10] (a fraction of the box's width), got {}", c.learner.model_outcome_margin))?;
        }
        if !(c.learner.model_context_reach > 0.0 && c.learner.model_context_reach.is_finite()) {
            bad("learner.model_context_reach", format!("must be > 0 and finite (context units), got {}", c.learner.model_context_reach))?;
        }
        if !(c.learner.model_trend_penalty >= 0.0 && c.learner.model_trend_penalty <= 100.0) {
            bad("learner.model_trend_penalty", format!("must be in [0, 100] (posterior standard deviations), got {}", c.learner.model_trend_penalty))?;
        }
        if c.learner.model_trend_penalty > 0.0 && (c.learner.model_iterations == 0 || !c.orm.linear_kernel) {
            bad("learner.model_trend_penalty", "acts on the model iterations' R̄ trend; it needs learner.model_iterations > 0 and orm.linear_kernel = true")?;
        }
        if c.learner.model_outcome_margin > 0.0 && c.learner.model_outcomes != ModelOutcomes::Answered {
            bad("learner.model_outcome_margin", "widens the box of learner.model_outcomes = \"answered\"; set that or leave the margin 0")?;
        }
        if c.learner.model_outcomes != ModelOutcomes::Any && c.learner.model_iterations == 0 {
            bad("learner.model_outcomes", "\"seen\" and \"answered\" bound the outcomes of the model iterations, and learner.model_iterations is 0; set it > 0 or use \"any\"")?;
        }
        if c.learner.model_contexts == ModelContexts::All && c.learner.model_iterations == 0 {
            bad("learner.model_contexts", "\"all\" chooses the contexts of the model iterations, and learner.model_iterations is 0; set it > 0 or use \"own\"")?;
        }
        if c.learner.update_every == 0 {
            bad("learner.update_every", "must be ≥ 1")?;
        }
        pos("learner.epsilon", c.learner.epsilon)?;
        if c.learner.features == 0 || c.learner.features > 31 {
            bad("learner.features", format!("must be in 1..=31, got {}", c.learner.features))?;
        }
        pos("learner.feature_bandwidth", c.learner.feature_bandwidth)?;
        if c.learner.grasp_features == GraspFeatures::Height {
            if !(c.run.task == Task::Grasp && c.grasp.context_height) {
                bad("learner.grasp_features", "\"height\" needs run.task = \"grasp\" and grasp.context_height = true (the height is s's 13th entry)")?;
            }
            let [lo, hi] = c.learner.height_range;
            if !(lo.is_finite() && hi.is_finite() && lo > 0.0 && lo < hi) {
                bad("learner.height_range", format!("must be [lowest, highest] with 0 < lowest < highest (m), got [{lo}, {hi}]"))?;
            }
            pos("learner.height_bandwidth", c.learner.height_bandwidth)?;
        }
        nonneg("learner.regularization", c.learner.regularization)?;
        pos("learner.min_std", c.learner.min_std)?;
        if !(c.learner.min_std_per_dim.is_empty() || c.learner.min_std_per_dim.len() == dw) {
            bad("learner.min_std_per_dim", format!("must have 0 or {dw} (the ω dimension) entries, got {}", c.learner.min_std_per_dim.len()))?;
        }
        if let Some(v) = c.learner.min_std_per_dim.iter().find(|v| !(v.is_finite() && **v > 0.0)) {
            bad("learner.min_std_per_dim", format!("entries must be finite numbers > 0, got {v}"))?;
        }
        if !(c.learner.max_std_per_dim.is_empty() || c.learner.max_std_per_dim.len() == dw) {
            bad("learner.max_std_per_dim", format!("must have 0 or {dw} (the ω dimension) entries, got {}", c.learner.max_std_per_dim.len()))?;
        }
        let floors = c.learner.std_floors(dw);
        if let Some((j, v)) = c.learner.max_std_per_dim.iter().enumerate().find(|(j, v)| !(v.is_finite() && **v >= floors[*j])) {
            bad("learner.max_std_per_dim", format!("entry {j} must be a finite number ≥ that dimension's minimum std {}, got {v}", floors[j]))?;
        }
        if !(c.learner.min_shrink >= 0.0 && c.learner.min_shrink <= 1.0) {
            bad("learner.min_shrink", format!("must be in [0, 1], got {}", c.learner.min_shrink))?;
        }
        if c.learner.max_entropy_decrease.is_nan() || c.learner.max_entropy_decrease < 0.0 {
            bad("learner.max_entropy_decrease", format!("must be ≥ 0 (inf: no bound), got {}", c.learner.max_entropy_decrease))?;
        }
        nonneg("oracle.noise_std", c.oracle.noise_std)?;
        let g = &c.grasp;
        if g.objects.is_empty() {
            bad("grasp.objects", "must name at least one object")?;
        }
        if let Some(id) = g.objects.iter().find(|&&id| id >= 9) {
            bad("grasp.objects", format!("object ids are 0..=8, got {id}"))?;
        }
        let [lo, hi] = g.position_range;
        if !(lo.is_finite() && hi.is_finite() && lo <= hi && lo >= -0.2 && hi <= 0.2) {
            bad("grasp.position_range", format!("must be [lo, hi] with −0.2 ≤ lo ≤ hi ≤ 0.2 m, got [{lo}, {hi}]"))?;
        }
        let [lo, hi] = g.yaw_range;
        if !(lo.is_finite() && hi.is_finite() && lo <= hi) {
            bad("grasp.yaw_range", format!("must be [lo, hi] with lo ≤ hi, got [{lo}, {hi}]"))?;
        }
        nonneg("grasp.camera_noise_std", g.camera_noise_std)?;
        if !(1..=64).contains(&g.camera_resolution) {
            bad("grasp.camera_resolution", format!("must be in 1..=64 (resolution² ≤ 4096 points), got {}", g.camera_resolution))?;
        }
        if !(1..=12).contains(&g.demonstrations_per_type) {
            bad("grasp.demonstrations_per_type", format!("must be in 1..=12, got {}", g.demonstrations_per_type))?;
        }
        if !(1..=20).contains(&g.partial_clouds) {
            bad("grasp.partial_clouds", format!("must be in 1..=20 (3·N + 3 ≤ 64 candidates), got {}", g.partial_clouds))?;
        }
        pos("grasp.partial_radius", g.partial_radius)?;
        if g.yaw_hypotheses == 0 {
            bad("grasp.yaw_hypotheses", "must be ≥ 1")?;
        }
        if g.icp_iterations == 0 {
            bad("grasp.icp_iterations", "must be ≥ 1")?;
        }
        pos("grasp.icp_max_distance", g.icp_max_distance)?;
        if !(g.icp_trim_fraction > 0.0 && g.icp_trim_fraction <= 1.0) {
            bad("grasp.icp_trim_fraction", format!("must be in (0, 1], got {}", g.icp_trim_fraction))?;
        }
        if !(0.0..=1.0).contains(&g.min_inlier_fraction) {
            bad("grasp.min_inlier_fraction", format!("must be in [0, 1], got {}", g.min_inlier_fraction))?;
        }
        nonneg("grasp.refine_radius", g.refine_radius)?;
        nonneg("grasp.cloud_voxel", g.cloud_voxel)?;
        pos("grasp.part_radius", g.part_radius)?;
        nonneg("grasp.part_voxel", g.part_voxel)?;
        if g.min_part_points < 3 {
            bad("grasp.min_part_points", format!("must be ≥ 3, got {}", g.min_part_points))?;
        }
        pos("grasp.d_scale", g.d_scale)?;
        nonneg("grasp.fallback_error", g.fallback_error)?;
        nonneg("grasp.icp_prefilter_source_radius", g.icp_prefilter_source_radius)?;
        nonneg("grasp.pinch_demo_depth", g.pinch_demo_depth)?;
        nonneg("grasp.icp_coverage_weight", g.icp_coverage_weight)?;
        if g.pinch_demo_depth > 0.02 {
            bad("grasp.pinch_demo_depth", format!("{} m would put the pads into the table", g.pinch_demo_depth))?;
        }
        if !g.pinch_demo_objects.is_empty() && 6 * g.pinch_demo_objects.len() < g.demonstrations_per_type as usize {
            bad(
                "grasp.pinch_demo_objects",
                format!("{} objects give {} demonstrations, fewer than demonstrations_per_type = {}", g.pinch_demo_objects.len(), 6 * g.pinch_demo_objects.len(), g.demonstrations_per_type),
            )?;
        }
        if !(1..=64).contains(&g.icp_threads) {
            bad("grasp.icp_threads", format!("must be in 1..=64, got {}", g.icp_threads))?;
        }
        if g.icp_prune_points < 6 {
            bad("grasp.icp_prune_points", format!("must be ≥ 6, got {}", g.icp_prune_points))?;
        }
        if g.icp_prune_iterations == 0 {
            bad("grasp.icp_prune_iterations", "must be ≥ 1")?;
        }
        Ok(())
    }
}

/// Mirror of `prefhrl_protocol::MAX_FORWARD_THROWS` (a test in the gating checks the two agree).
pub const PROTOCOL_MAX_FORWARD_THROWS: usize = 256;

/// Mirror of `prefhrl_protocol::MAX_OUTCOMES` (this crate does not depend on the protocol; a
/// test in the supervisor checks the two agree).
pub const fn protocol_max_outcomes() -> u64 {
    2048
}

/// The dotted path (`table.key`) of the `key = value` line that contains byte `offset`, if any.
fn field_at_offset(text: &str, offset: usize) -> Option<String> {
    let offset = offset.min(text.len());
    let line_start = text[..offset].rfind('\n').map_or(0, |i| i + 1);
    let line = text[line_start..].lines().next().unwrap_or("").trim();
    let (key, _) = line.split_once('=')?;
    let key = key.trim().trim_matches('"');
    if key.is_empty() || key.starts_with('[') {
        return None;
    }
    let table = text[..line_start]
        .lines()
        .rev()
        .map(str::trim)
        .find(|l| l.starts_with('[') && !l.starts_with("[["))
        .map(|l| l.trim_matches(|c| c == '[' || c == ']').trim().to_string());
    Some(match table {
        Some(t) if !t.is_empty() => format!("{t}.{key}"),
        _ => key.to_string(),
    })
}

fn line_of_offset(text: &str, offset: usize) -> usize {
    text[..offset.min(text.len())].bytes().filter(|&b| b == b'\n').count() + 1
}

/// Finds the line that sets `field` (dotted path `table.key[.sub]`), or the table header, or 0.
pub fn line_of_field(text: &str, field: &str) -> usize {
    let parts: Vec<&str> = field.split('.').collect();
    let (table, key) = match parts.as_slice() {
        [t, k, ..] => (*t, *k),
        _ => return 0,
    };
    let mut in_table = false;
    let mut table_line = 0;
    for (i, raw) in text.lines().enumerate() {
        let line = raw.trim();
        if line.starts_with('[') {
            let name = line.trim_matches(|c| c == '[' || c == ']').trim();
            in_table = name == table || name.starts_with(&format!("{table}."));
            if name == table {
                table_line = i + 1;
            }
            continue;
        }
        if in_table {
            if let Some((k, _)) = line.split_once('=') {
                if k.trim() == key {
                    return i + 1;
                }
            }
        } else if let Some((k, _)) = line.split_once('=') {
            // Dotted keys at top level: `orm.lambda = 0.3`.
            if k.trim() == format!("{table}.{key}") {
                return i + 1;
            }
        }
    }
    table_line
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_round_trip() {
        let c = Config::default();
        c.validate().expect("defaults valid");
        let back = Config::from_toml(&c.to_toml(), "resolved.toml").expect("round trip");
        assert_eq!(back, c);
    }

    #[test]
    fn unknown_field_names_file_and_line() {
        let text = "[run]\nseed = 3\n\n[orm]\nlambdaa = 0.3\n";
        let e = Config::from_toml(text, "x.toml").unwrap_err().to_string();
        assert!(e.starts_with("x.toml:5:"), "{e}");
        assert!(e.contains("lambdaa"), "{e}");
    }

    #[test]
    fn bad_value_names_field_and_line() {
        let text = "[run]\nseed = 3\n[orm]\nlambda = -1.0\n";
        let e = Config::from_toml(text, "y.toml").unwrap_err().to_string();
        assert!(e.contains("y.toml:4"), "{e}");
        assert!(e.contains("orm.lambda"), "{e}");
    }

    #[test]
    fn wrong_type_is_a_parse_error_with_line() {
        let text = "[run]\nseed = \"three\"\n";
        let e = Config::from_toml(text, "z.toml").unwrap_err().to_string();
        assert!(e.starts_with("z.toml:2:"), "{e}");
        assert!(e.contains("run.seed"), "{e}");
    }

    #[test]
    fn mean_shrinkage_weights_are_the_stated_forms() {
        // count: n₀ prior throws against n real ones; exponential: 1 with no throw, e^{-1} at
        // n = n₀, and below the count form's weight once n > n₀ (where count's long tail is).
        let n0 = 2.0;
        for n in [0.0, 0.5, 2.0, 8.7, 13.1] {
            assert_eq!(MeanShrinkage::Count.weight(n, n0), n0 / (n + n0));
        }
        assert_eq!(MeanShrinkage::Exponential.weight(0.0, n0), 1.0);
        assert!((MeanShrinkage::Exponential.weight(n0, n0) - (-1.0f64).exp()).abs() < 1e-15);
        for n in [3.0, 8.7, 13.1] {
            assert!(MeanShrinkage::Exponential.weight(n, n0) < MeanShrinkage::Count.weight(n, n0));
        }
        let c = Config::from_toml("[gating]\nmodel_mean_shrinkage = \"exponential\"\n", "s.toml").expect("valid");
        assert_eq!(c.gating.model_mean_shrinkage, MeanShrinkage::Exponential);
        assert_eq!(Config::default().gating.model_mean_shrinkage, MeanShrinkage::Count);
    }

    #[test]
    fn exploration_options_parse_and_bad_values_are_named() {
        let c = Config::from_toml(
            "[gating]\nvirtual_samples = 300\nvirtual_spread = 2.0\nvirtual_min_std = [0.1, 0.1, 0.1, 0.3, 0.3, 0.3]\n[learner]\nmax_entropy_decrease = 0.3\nvirtual_in_covariance = false\n",
            "v.toml",
        )
        .expect("valid");
        assert_eq!((c.gating.virtual_spread, c.gating.virtual_min_std.len()), (2.0, 6));
        assert_eq!((c.learner.max_entropy_decrease, c.learner.virtual_in_covariance), (0.3, false));
        let d = Config::default();
        assert!(d.learner.max_entropy_decrease.is_infinite() && d.learner.virtual_in_covariance && d.gating.virtual_spread == 1.0);
        assert!(d.gating.virtual_min_std.is_empty() && !d.gating.true_reward_targets);
        for (text, line, field) in [
            ("[run]\nseed = 1\n[learner]\nmax_entropy_decrease = -0.1\n", 4, "learner.max_entropy_decrease"),
            ("[gating]\nvirtual_spread = 0.0\n", 2, "gating.virtual_spread"),
            ("[gating]\nexploit_spread = -0.5\n", 2, "gating.exploit_spread"),
            ("[gating]\nmodel_mean_reach = 3\n", 2, "gating.model_mean_reach"),
            ("[gating]\nmodel_mean_reach_spread = 0.0\n", 2, "gating.model_mean_reach_spread"),
            ("[gating]\nmodel_mean_reach_elite = 1.5\n", 2, "gating.model_mean_reach_elite"),
            ("[gating]\nvirtual_min_std = [0.1, 0.2]\n", 2, "gating.virtual_min_std"),
            ("[gating]\nvirtual_min_std = [-0.1]\n", 2, "gating.virtual_min_std"),
            ("[learner]\nmin_std_per_dim = [0.1, 0.2]\n", 2, "learner.min_std_per_dim"),
            ("[learner]\nmin_std_per_dim = [0.1, 0.1, 0.1, 0.1, 0.1, 0.0]\n", 2, "learner.min_std_per_dim"),
        ] {
            let e = Config::from_toml(text, "w.toml").unwrap_err().to_string();
            assert!(e.starts_with(&format!("w.toml:{line}:")) && e.contains(&format!("`{field}`")), "{e}");
        }
    }

    #[test]
    fn grasp_runs_validate_and_bad_grasp_fields_are_named() {
        let c = Config::from_toml("[run]\ntask = \"grasp\"\n[grasp]\ndemonstrations_per_type = 4\n", "g.toml").expect("grasp config");
        assert_eq!(c.initial_episodes(), 12);
        assert_eq!(c.dims(), Dims { options: 3, context: 12, omega: 10, outcome: 3 });
        let e = Config::from_toml("[run]\ntask = \"grasp\"\n[grasp]\nobjects = [1, 9]\n", "h.toml").unwrap_err().to_string();
        assert!(e.contains("h.toml:4") && e.contains("grasp.objects"), "{e}");
    }

    #[test]
    fn grasp_outcome_and_part_keeping_default_to_the_paper_and_parse() {
        let d = Config::default().grasp;
        assert_eq!(d.outcome, GraspOutcome::Tasks, "docs/TASKS.md's outcome by default");
        assert!(d.part_keep_margin < 0.0, "every part kept by default");
        let c = Config::from_toml("[grasp]\noutcome = \"hand\"\npart_keep_margin = 0.5\n", "p.toml").expect("valid");
        assert_eq!((c.grasp.outcome, c.grasp.part_keep_margin), (GraspOutcome::Hand, 0.5));
        for (text, field) in [("[grasp]\noutcome = \"palm\"\n", "grasp.outcome"), ("[grasp]\npart_keep_margin = \"no\"\n", "grasp.part_keep_margin")] {
            let e = Config::from_toml(text, "q.toml").unwrap_err().to_string();
            assert!(e.starts_with("q.toml:2:") && e.contains(&format!("`{field}`")), "{e}");
        }
    }

    #[test]
    fn icp_speed_fields_default_off_parse_and_bad_values_are_named() {
        let d = Config::default().grasp;
        assert_eq!((d.icp_threads, d.icp_prune_keep, d.icp_prune_points, d.icp_prune_iterations), (1, 0, 16, 2));
        let c = Config::from_toml(
            "[grasp]\nicp_threads = 2\nicp_prune_keep = 8\nicp_prune_points = 24\nicp_prune_iterations = 3\n",
            "p.toml",
        )
        .expect("valid");
        assert_eq!((c.grasp.icp_threads, c.grasp.icp_prune_keep, c.grasp.icp_prune_points, c.grasp.icp_prune_iterations), (2, 8, 24, 3));
        assert_eq!(d.icp_part_prefilter, 0, "the prefilter is off by default");
        let c = Config::from_toml("[grasp]\nicp_part_prefilter = 6\n", "p.toml").expect("valid");
        assert_eq!(c.grasp.icp_part_prefilter, 6);
        for (text, field) in [
            ("[grasp]\nicp_threads = 0\n", "grasp.icp_threads"),
            ("[grasp]\nicp_threads = 65\n", "grasp.icp_threads"),
            ("[grasp]\nicp_prune_points = 5\n", "grasp.icp_prune_points"),
            ("[grasp]\nicp_prune_iterations = 0\n", "grasp.icp_prune_iterations"),
            ("[grasp]\nicp_prefilter_source_radius = -0.001\n", "grasp.icp_prefilter_source_radius"),
            ("[grasp]\npinch_demo_depth = -0.001\n", "grasp.pinch_demo_depth"),
            ("[grasp]\npinch_demo_depth = 0.05\n", "grasp.pinch_demo_depth"),
            ("[grasp]\npinch_demo_objects = [2]\n", "grasp.pinch_demo_objects"),
            ("[learner]\ngrasp_features = \"height\"\n", "learner.grasp_features"),
            ("[gating]\nicp_type_margin = nan\n", "gating.icp_type_margin"),
            ("[grasp]\nicp_part_prefilter = -1\n", "grasp.icp_part_prefilter"),
            ("[grasp]\nicp_part_prefilter = 2.5\n", "grasp.icp_part_prefilter"),
            ("[grasp]\nicp_coverage_weight = -0.5\n", "grasp.icp_coverage_weight"),
            ("[grasp]\nicp_coverage_weight = inf\n", "grasp.icp_coverage_weight"),
        ] {
            let e = Config::from_toml(text, "q.toml").unwrap_err().to_string();
            assert!(e.starts_with("q.toml:2:") && e.contains(&format!("`{field}`")), "{e}");
        }
    }

    #[test]
    fn the_height_context_and_its_features_are_validated() {
        let d = Config::default();
        assert!(!d.grasp.context_height && d.learner.grasp_features == GraspFeatures::Location, "off by default");
        let grasp = "[run]\ntask = \"grasp\"\n[grasp]\ncontext_height = true\n[learner]\ngrasp_features = \"height\"\n";
        let c = Config::from_toml(grasp, "h.toml").expect("valid");
        assert_eq!(c.dims().context, 13, "s gets the height as its 13th entry");
        let mut off = c.clone();
        off.grasp.context_height = false;
        assert_eq!(off.dims().context, 12);
        for (extra, field, line) in [
            ("height_range = [0.1, 0.05]\n", "learner.height_range", 7),
            ("height_range = [0.0, 0.05]\n", "learner.height_range", 7),
            ("height_bandwidth = 0.0\n", "learner.height_bandwidth", 7),
        ] {
            let e = Config::from_toml(&format!("{grasp}{extra}"), "q.toml").unwrap_err().to_string();
            assert!(e.starts_with(&format!("q.toml:{line}:")) && e.contains(&format!("`{field}`")), "{e}");
        }
        // Height features without the height in s.
        let e = Config::from_toml("[run]\ntask = \"grasp\"\n[learner]\ngrasp_features = \"height\"\n", "q.toml").unwrap_err().to_string();
        assert!(e.starts_with("q.toml:4:") && e.contains("`learner.grasp_features`"), "{e}");
    }
}
