//! The messages of the prefhrl pipeline: one `#[repr(C)]`, `Copy`, fixed-capacity type per
//! topic, shared by every process (iceoryx2 style: payload types live in one library crate).
//!
//! Algorithm 1 of Pinsler et al. (ICRA 2018) runs as processes that exchange these messages, in
//! this order for episode `e` (one episode in flight):
//!
//! ```text
//! physics    --Scene(e)-------->  perception            (global context s̃, point cloud)
//! perception --Candidates(e)--->  gating                (local contexts s_i per option, d_ICP)
//! gating     --Action(e)------->  physics               (k*, s*, ω ~ π_l^k*(ω|s*))
//! physics    --Outcome(e)------>  orm, gating, perception  (o = φ(τ); never the true reward)
//! physics    --GroundTruth(e)-->  oracle (synthetic), supervisor (recorder)
//! orm        --Query(e)-------->  oracle                (only if E[KL] > λ)
//! oracle     --Preference(e)--->  orm                   (v ≻ u, or skipped)
//! orm        --RewardTable(e)-->  gating                (R̄(o_i) for every outcome so far)
//! gating     --Dataset(e)------>  learner               (D_k rows for the REPS update)
//! learner    --PolicySet(e)---->  gating                (π_l^k for every option)
//! ```
//!
//! Gating acts on episode `e+1` only once it holds `PolicySet(e)` and `RewardTable(e)`, which is
//! what makes the multi-process run equal to the in-process run for the same seed.
//!
//! Every message starts with a [`Header`]. Variable-length content is a fixed array plus a
//! length; the capacities are the named constants below. [`Message::validate`] checks a
//! received message (lengths in range, finite floats, known option index) before any state
//! machine sees it.

// The derive macro and the trait it implements (the same items iceoryx2::prelude re-exports).
use iceoryx2_bb_derive_macros::ZeroCopySend;
use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;

mod validate;
pub use validate::{ProtocolError, Validator};

/// Largest number of options (lower-level policies, grasp types) K.
pub const MAX_OPTIONS: usize = 4;
/// Largest dimension of a local context s (grasp location vector: R¹², and R¹³ with
/// `grasp.context_height`, whose 13th entry is the object's perceived height above the table).
pub const MAX_CONTEXT_DIM: usize = 13;
/// Largest dimension of the global context s̃ (object id, x, y, yaw, ...).
pub const MAX_GLOBAL_CONTEXT_DIM: usize = 8;
/// Largest dimension of the motion parameters ω (grasp: R¹⁰).
pub const MAX_OMEGA_DIM: usize = 10;
/// Largest dimension of an outcome o = φ(τ) (grasp: R³).
pub const MAX_OUTCOME_DIM: usize = 3;
/// Largest number of grasp-location candidates (s_i, k) in one [`Candidates`] message.
pub const MAX_CANDIDATES: usize = 64;
/// Largest number of points in a depth-camera point cloud.
pub const MAX_CLOUD_POINTS: usize = 4096;
/// Largest number of hand–object contact points reported with an outcome.
pub const MAX_CONTACTS: usize = 64;
/// Largest number of outcomes (episodes, demonstrations included) of one run.
pub const MAX_OUTCOMES: usize = 2048;
/// Largest number of rows in one [`Dataset`] message.
pub const MAX_DATASET_ROWS: usize = 2048;
/// Largest number of context features ψ(s) of a lower-level policy (bias included).
pub const MAX_FEATURES: usize = 32;
/// Largest length of a process name in a [`Heartbeat`].
pub const MAX_NAME_LEN: usize = 32;

/// Who sent a message.
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum ProcessId {
    Supervisor = 0,
    Physics = 1,
    Perception = 2,
    Gating = 3,
    Orm = 4,
    Learner = 5,
    Oracle = 6,
}

impl ProcessId {
    /// Every process of the pipeline (the supervisor included), in start order.
    pub const ALL: [ProcessId; 7] = [
        ProcessId::Supervisor,
        ProcessId::Physics,
        ProcessId::Perception,
        ProcessId::Gating,
        ProcessId::Orm,
        ProcessId::Learner,
        ProcessId::Oracle,
    ];

    /// The process's binary and service name.
    pub fn name(self) -> &'static str {
        match self {
            ProcessId::Supervisor => "supervisor",
            ProcessId::Physics => "physics",
            ProcessId::Perception => "perception",
            ProcessId::Gating => "gating",
            ProcessId::Orm => "orm",
            ProcessId::Learner => "learner",
            ProcessId::Oracle => "oracle",
        }
    }

    pub fn from_u32(v: u32) -> Option<Self> {
        Self::ALL.get(v as usize).copied()
    }

    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.iter().copied().find(|p| p.name() == name)
    }
}

/// Derives the seed of one process's RNG stream from the run's seed (SplitMix64 of the pair),
/// so processes draw independent, reproducible streams.
pub fn stream_seed(run_seed: u64, process: ProcessId) -> u64 {
    let mut z = run_seed ^ (0x9E37_79B9_7F4A_7C15u64.wrapping_mul(process as u64 + 1));
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The common header of every message.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
pub struct Header {
    /// Run id; also part of every service name.
    pub run_id: u64,
    /// Episode the message belongs to (0-based, demonstrations and initial rollouts included).
    pub episode: u64,
    /// Per-sender, per-topic sequence number, starting at 0.
    pub sequence: u64,
    /// Send time, ns since the Unix epoch (0 in the in-process runner, which has no clock).
    pub send_time_ns: u64,
    /// [`ProcessId`] of the sender, as u32.
    pub sender: u32,
    /// [`Topic`] of the message, as u32 (lets the journal and validation check the kind).
    pub topic: u32,
    /// Message authentication code: SipHash-2-4 under the run's secret of the whole message
    /// with this field zero (the runtime sets it on send and checks it on receipt, so only the
    /// run's own processes take part); 0 in the in-process runner.
    pub mac: u64,
}

/// Byte offset of [`Header::mac`] in every message (the header comes first).
pub const MAC_OFFSET: usize = std::mem::offset_of!(Header, mac);

impl Header {
    pub const fn zeroed() -> Self {
        Header { run_id: 0, episode: 0, sequence: 0, send_time_ns: 0, sender: 0, topic: 0, mac: 0 }
    }
}

/// The task a run solves.
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TaskKind {
    BallThrow = 0,
    Grasp = 1,
}

/// Physics → perception: the global context s̃ ~ µ(s̃) of a new episode, and what the depth
/// camera sees of it.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
pub struct Scene {
    pub header: Header,
    /// [`TaskKind`] as u32.
    pub task: u32,
    /// Forced option during initial rollouts / demonstrations, [`NOT_FORCED`] when π_u chooses
    /// (read and write it through [`Scene::forced`] / [`Scene::set_forced`]).
    pub forced_option: u32,
    /// Number of valid entries in `global_context`.
    pub global_context_len: u32,
    /// Number of valid points in `cloud`.
    pub n_points: u32,
    /// s̃. Ball: (s). Grasp: (object id, x, y, yaw) of the object on the table.
    pub global_context: [f64; MAX_GLOBAL_CONTEXT_DIM],
    /// Depth-camera point cloud in the world frame, m (grasp only).
    pub cloud: [[f32; 3]; MAX_CLOUD_POINTS],
}

/// One grasp-location candidate (s_i, k) with its ICP matching error d_ICP.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
pub struct Candidate {
    pub option: u32,
    pub context_len: u32,
    /// Local context s_i.
    pub context: [f64; MAX_CONTEXT_DIM],
    /// ICP prior term of Eq. 18 for this candidate (0 for ball throwing).
    pub d_icp: f64,
}

/// Perception → gating: the local contexts S(s̃) × K to choose from.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
pub struct Candidates {
    pub header: Header,
    /// The scene's forced option, [`NOT_FORCED`] when π_u chooses ([`Candidates::forced`]).
    pub forced_option: u32,
    pub n: u32,
    pub items: [Candidate; MAX_CANDIDATES],
}

/// Gating → physics: the chosen option k*, local context s* and motion parameters ω.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
pub struct Action {
    pub header: Header,
    pub option: u32,
    pub context_len: u32,
    pub omega_len: u32,
    /// Index of the chosen candidate in the episode's [`Candidates`].
    pub candidate: u32,
    pub context: [f64; MAX_CONTEXT_DIM],
    /// Commanded ω.
    pub omega: [f64; MAX_OMEGA_DIM],
    /// E_ω[µ_R(s*, ω)] of the chosen pair (Eq. 12 with β = 0).
    pub predicted_mean: f64,
    /// E_ω[σ_R(s*, ω)] of the chosen pair.
    pub predicted_std: f64,
    /// The upper-level score that won (Eq. 12, plus γ·d_ICP for grasping).
    pub score: f64,
}

/// Physics → orm, gating, perception: the outcome o = φ(τ) of the rollout. Carries no reward.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
pub struct Outcome {
    pub header: Header,
    pub option: u32,
    pub context_len: u32,
    pub omega_len: u32,
    pub outcome_len: u32,
    pub context: [f64; MAX_CONTEXT_DIM],
    /// Commanded ω (what the learner chose; the executed one is in [`GroundTruth`]).
    pub omega: [f64; MAX_OMEGA_DIM],
    /// o. Ball: (Δp, v0). Grasp: (Δp_xy, Δp_z, Δq).
    pub outcome: [f64; MAX_OUTCOME_DIM],
    /// 1 if the object was lifted (grasp: δ_lift), else 0. Ball: 0.
    pub lifted: u32,
    /// Number of valid contact points (grasp, successful grasps only).
    pub n_contacts: u32,
    /// Hand–object contact points of a successful grasp, object frame, m.
    pub contacts: [[f32; 3]; MAX_CONTACTS],
    /// ω as the robot's joint encoders measured it when it was executed (commanded ω plus the
    /// environment's noise): proprioception, which a real robot has; it carries no reward.
    pub measured_omega: [f64; MAX_OMEGA_DIM],
    /// Length of [`Outcome::context_free`]; 0 where the task has no context-free outcome (grasp).
    pub context_free_len: u32,
    pub _pad: u32,
    /// The part of the outcome that does not depend on the context, from which the outcome at
    /// any other context follows (docs/TASKS.md). Ball: (p_hit,x, p_hit,z, v0).
    pub context_free: [f64; MAX_CONTEXT_FREE_DIM],
}

/// Capacity of [`Outcome::context_free`].
pub const MAX_CONTEXT_FREE_DIM: usize = 4;

/// Physics → oracle (synthetic) and recorder only: what the learners never see.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
pub struct GroundTruth {
    pub header: Header,
    pub option: u32,
    pub omega_len: u32,
    /// True reward R(τ).
    pub true_reward: f64,
    /// ω as executed, after the environment noise.
    pub executed_omega: [f64; MAX_OMEGA_DIM],
    /// Task-specific detail. Ball: (hit_x, hit_z, release_x, release_z). Grasp: (γ_grasp,
    /// γ_lift, success, the object's grasp type index).
    pub detail: [f64; 4],
    /// What a person watching the rollout would see, for the human oracle's drawings (no
    /// learner reads it). Ball: `[0]` = the context s (the goal's x); the executed ω gives the
    /// arm and, through the flight, the hit point. Grasp ([`GroundTruth::GRASP_VIEW`] layout):
    /// the scene's s̃ = (object id, x, y, yaw), the object's centre (x, y, z) and orientation
    /// (w, x, y, z) before the grasp and after the hold (world frame), and the closed fingers'
    /// joint angles (θ₁, θ₂ of thumb, index, middle).
    pub view: [f64; MAX_VIEW_DIM],
}

/// Length of [`GroundTruth::view`].
pub const MAX_VIEW_DIM: usize = 24;

impl GroundTruth {
    /// Offsets into [`GroundTruth::view`] for the grasping task: s̃ (4), object before (7),
    /// object after (7), finger angles (6).
    pub const GRASP_VIEW: GraspView = GraspView { scene: 0, before: 4, after: 11, fingers: 18 };
}

/// Where the parts of a grasp rollout's [`GroundTruth::view`] start.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GraspView {
    pub scene: usize,
    pub before: usize,
    pub after: usize,
    pub fingers: usize,
}

/// Orm → oracle: a request for a preference between two outcomes of the run.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
pub struct Query {
    pub header: Header,
    /// Unique per run; the answering [`Preference`] carries it back.
    pub query_id: u64,
    /// Outcome indices (= episodes) of the two outcomes r, s to compare.
    pub first: u64,
    pub second: u64,
    pub outcome_len: u32,
    pub _pad: u32,
    pub first_outcome: [f64; MAX_OUTCOME_DIM],
    pub second_outcome: [f64; MAX_OUTCOME_DIM],
    /// The active-learning criterion p(r≻s)·KL⁺ + p(s≻r)·KL⁻ that exceeded λ.
    pub expected_information_gain: f64,
}

/// Oracle → orm: the answer to a [`Query`].
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
pub struct Preference {
    pub header: Header,
    pub query_id: u64,
    /// Outcome index of the preferred outcome v in v ≻ u.
    pub winner: u64,
    /// Outcome index of u.
    pub loser: u64,
    /// 1 if the person skipped the query (winner/loser then meaningless).
    pub skipped: u32,
    pub _pad: u32,
}

/// Orm → gating: R̄(o_i) = E[R_o | D_≻, o_i] for every outcome so far (re-estimated after each
/// model update).
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
pub struct RewardTable {
    pub header: Header,
    /// Incremented each time the outcome reward model changes.
    pub model_version: u64,
    /// Number of preferences D_≻ the model was fitted on.
    pub n_preferences: u64,
    pub n: u32,
    /// 1 if a query was asked for this episode.
    pub queried: u32,
    /// R̄(o_i), indexed by outcome index.
    pub mean: [f64; MAX_OUTCOMES],
    /// The outcome model's posterior variance of R̄(o_i) (Laplace), indexed like `mean`; all 0
    /// unless `gating.target_noise_from_model` asks for it (it costs O(N·M²) per table).
    pub variance: [f64; MAX_OUTCOMES],
    /// The posterior mean as a function of any outcome o (Eqs. 7–8):
    /// R̄(o) = Σ_i β_i k(o, o_i), k(o, o′) = σ_f² exp(−½ Σ_d (o_d − o′_d)² / ℓ_d²), over the
    /// outcomes o_i (indexed like `mean`). `weights` holds β_i; σ_f and ℓ are below.
    pub weights: [f64; MAX_OUTCOMES],
    /// The outcomes o_i the weights sit on (first `outcome_len` entries of each; `n_support`
    /// of them), so the table is self-contained.
    pub support: [[f64; MAX_OUTCOME_DIM]; MAX_OUTCOMES],
    pub n_support: u32,
    pub _pad2: u32,
    /// σ_f of the preference model's SE kernel.
    pub kernel_sigma_f: f64,
    /// ℓ_d of the preference model's SE kernel (first `outcome_len` entries).
    pub kernel_lengthscales: [f64; MAX_OUTCOME_DIM],
    /// Slopes c_d of the preference kernel's linear term, if it has one (`orm.linear_kernel`):
    /// R̄(o) above plus Σ_d c_d o_d. All 0 without one.
    pub linear_slopes: [f64; MAX_OUTCOME_DIM],
    /// The slopes' Laplace posterior covariance Σ_c, row-major with row stride
    /// `MAX_OUTCOME_DIM` (entry (d, e) at `d · MAX_OUTCOME_DIM + e`): how firmly the answers pin
    /// the trend. All 0 without a linear term.
    pub linear_slope_cov: [f64; MAX_OUTCOME_DIM * MAX_OUTCOME_DIM],
    /// Number of entries of [`RewardTable::kernel_lengthscales`]; 0 if `weights` is not filled
    /// (the true-reward reference, a model without preferences).
    pub outcome_len: u32,
    pub _pad: u32,
}

/// One row of D_k: (s_i, ω_i, R_i).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
pub struct DatasetRow {
    pub option: u32,
    /// [`RowKind`] as u32 (read it through [`DatasetRow::kind`]).
    pub kind: u32,
    pub context: [f64; MAX_CONTEXT_DIM],
    pub omega: [f64; MAX_OMEGA_DIM],
    pub reward: f64,
}

/// `forced_option` of a [`Scene`] or [`Candidates`] when the upper-level policy π_u chooses the
/// option (the wire value; in code use `forced()` / `set_forced()`).
pub const NOT_FORCED: u32 = u32::MAX;

impl Scene {
    /// The option the scene forces (initial rollouts, demonstrations), `None` when π_u chooses.
    pub fn forced(&self) -> Option<u32> {
        (self.forced_option != NOT_FORCED).then_some(self.forced_option)
    }

    pub fn set_forced(&mut self, option: Option<u32>) {
        self.forced_option = option.unwrap_or(NOT_FORCED);
    }
}

impl Candidates {
    /// The option the scene forces, `None` when π_u chooses.
    pub fn forced(&self) -> Option<u32> {
        (self.forced_option != NOT_FORCED).then_some(self.forced_option)
    }

    pub fn set_forced(&mut self, option: Option<u32>) {
        self.forced_option = option.unwrap_or(NOT_FORCED);
    }
}

/// What a [`DatasetRow`] is.
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RowKind {
    /// A real rollout with target R̄(o_i).
    Real = 0,
    /// A virtual sample scored by the context-parameter GP mean µ_R(s, ω).
    Virtual = 1,
}

impl DatasetRow {
    /// The row's kind; `None` for a value no sender writes (validation rejects such rows).
    pub fn kind(&self) -> Option<RowKind> {
        match self.kind {
            0 => Some(RowKind::Real),
            1 => Some(RowKind::Virtual),
            _ => None,
        }
    }

    pub fn is_real(&self) -> bool {
        self.kind() == Some(RowKind::Real)
    }

    pub fn is_virtual(&self) -> bool {
        self.kind() == Some(RowKind::Virtual)
    }
}

/// Gating → learner: the samples each option's REPS update uses, sent once per episode.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
pub struct Dataset {
    pub header: Header,
    /// 1 if the learner must update the policies of this episode (every `update_every`).
    pub update: u32,
    pub context_len: u32,
    pub omega_len: u32,
    pub n: u32,
    pub rows: [DatasetRow; MAX_DATASET_ROWS],
    /// What the learner needs to score ω it draws itself (`learner.model_iterations`): the
    /// reward of outcomes and a forward model of the context-free outcome per option.
    pub surrogate: Surrogate,
}

/// Capacity of [`ForwardModel::coefficients`]: the quadratic regressors of a 4-D input.
pub const MAX_FORWARD_FEATURES: usize = 16;

/// Capacity of [`ForwardModel::throws`] (`gating.forward_model_window` at most this when the
/// model is local, `gating.forward_model_bandwidth` > 0).
pub const MAX_FORWARD_THROWS: usize = 256;

/// One throw a forward model was fitted to: its context s, the model's input x(ω) and the
/// context-free outcome c it produced.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
pub struct ForwardThrow {
    pub context: f64,
    pub input: [f64; 4],
    pub output: [f64; MAX_CONTEXT_FREE_DIM],
}

/// Per option: a least-squares model of the context-free outcome, c(ω) ≈ Bᵀ φ(x(ω)), with
/// x(ω) the task's input map (ball: the arm's release state (p, ṗ) from its own forward
/// kinematics) and φ(x) = (1, x, x_i x_j (i ≤ j)).
///
/// With `local_bandwidth` h > 0 the model is *local in the context*: the scorer refits B at
/// each context s it scores, weighting the throws by exp(−½ (s_i − s)²/h²) (see
/// `prefhrl_policy::surrogate::local_model`); the throws travel with the model for that, and
/// `coefficients` is the unweighted fit (the fallback where no throw is near s).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
pub struct ForwardModel {
    /// 0: no model for this option (too few throws).
    pub n_features: u32,
    pub output_len: u32,
    /// Throws in `throws` (0 for a global model; for a ballistic model the ground points).
    pub n_throws: u32,
    /// 0: the least-squares model `coefficients` (quadratic, global or local); 1: ballistic —
    /// free flight over the piecewise-linear ground through the hit points held in `throws`
    /// (`output[0..2]` = p_hit, sorted by x; see `prefhrl_policy::ballistic`), `n_features`
    /// still telling whether the option has a model.
    pub kind: u32,
    /// h (context units); 0: the global fit `coefficients` everywhere.
    pub local_bandwidth: f64,
    /// B, row j for regressor j, column for output.
    pub coefficients: [[f64; MAX_CONTEXT_FREE_DIM]; MAX_FORWARD_FEATURES],
    pub throws: [ForwardThrow; MAX_FORWARD_THROWS],
}

/// How the learner scores an outcome o it predicts (see [`Dataset::surrogate`]).
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SurrogateKind {
    /// No surrogate: the learner uses the dataset's rows only.
    None = 0,
    /// R̄(o) of the preference model ([`RewardTable::weights`] over `support`).
    PreferenceMean = 1,
    /// The task's true reward R(o) (the true-reward reference only).
    TrueReward = 2,
}

/// R̄ as a function of the outcome, and the forward models.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
pub struct Surrogate {
    /// [`SurrogateKind`] as u32.
    pub kind: u32,
    pub outcome_len: u32,
    pub n_support: u32,
    pub _pad: u32,
    pub sigma_f: f64,
    pub lengthscales: [f64; MAX_OUTCOME_DIM],
    /// Offset added to R̄ (the same for every outcome; keeps scores comparable with the rows).
    pub offset: f64,
    /// Slopes c_d of the linear term (`RewardTable::linear_slopes`): R̄ adds Σ_d c_d o_d.
    pub linear_slopes: [f64; MAX_OUTCOME_DIM],
    /// Their posterior covariance (`RewardTable::linear_slope_cov`, the same layout).
    pub linear_slope_cov: [f64; MAX_OUTCOME_DIM * MAX_OUTCOME_DIM],
    pub support: [[f64; MAX_OUTCOME_DIM]; MAX_OUTCOMES],
    pub weights: [f64; MAX_OUTCOMES],
    pub forward: [ForwardModel; MAX_OPTIONS],
}

impl Surrogate {
    pub fn kind(&self) -> SurrogateKind {
        match self.kind {
            1 => SurrogateKind::PreferenceMean,
            2 => SurrogateKind::TrueReward,
            _ => SurrogateKind::None,
        }
    }

    /// R̄(o) = offset + Σ_i β_i σ_f² exp(−½ Σ_d (o_d − o_i,d)² / ℓ_d²) + Σ_d c_d o_d
    /// (PreferenceMean only).
    pub fn preference_mean(&self, o: &[f64]) -> f64 {
        let d = (self.outcome_len as usize).min(MAX_OUTCOME_DIM).min(o.len());
        let n = (self.n_support as usize).min(MAX_OUTCOMES);
        let s2 = self.sigma_f * self.sigma_f;
        let mut acc = 0.0;
        for (x, b) in self.support[..n].iter().zip(&self.weights[..n]) {
            let mut q = 0.0;
            for j in 0..d {
                let t = (o[j] - x[j]) / self.lengthscales[j];
                q += t * t;
            }
            acc += b * (-0.5 * q).exp();
        }
        let trend: f64 = self.linear_slopes[..d].iter().zip(o).map(|(c, x)| c * x).sum();
        self.offset + s2 * acc + trend
    }
}

impl ForwardModel {
    /// [`ForwardModel::kind`] of the least-squares model.
    pub const KIND_QUADRATIC: u32 = 0;
    /// [`ForwardModel::kind`] of the ballistic model over the observed ground.
    pub const KIND_BALLISTIC: u32 = 1;

    /// Whether this is a model at all: a least-squares fit (`n_features` > 0) or a ballistic
    /// model with at least one ground point.
    pub fn has_model(&self) -> bool {
        self.n_features > 0 || (self.kind == Self::KIND_BALLISTIC && self.n_throws > 0)
    }

    /// φ(x) = (1, x, x_i x_j for i ≤ j) into `out` (its length: 1 + n + n(n+1)/2).
    pub fn regressors(x: &[f64], out: &mut Vec<f64>) {
        out.clear();
        out.push(1.0);
        out.extend_from_slice(x);
        for i in 0..x.len() {
            for j in i..x.len() {
                out.push(x[i] * x[j]);
            }
        }
    }

    /// Bᵀ φ(x) into `out[..output_len]`; `None` without a model.
    pub fn predict(&self, x: &[f64], phi: &mut Vec<f64>, out: &mut [f64]) -> Option<()> {
        let f = self.n_features as usize;
        if f == 0 {
            return None;
        }
        Self::regressors(x, phi);
        if phi.len() != f {
            return None;
        }
        let m = (self.output_len as usize).min(out.len());
        for (t, o) in out[..m].iter_mut().enumerate() {
            *o = phi.iter().zip(&self.coefficients[..f]).map(|(p, c)| p * c[t]).sum();
        }
        Some(())
    }
}

/// One lower-level policy π_l^k(ω|s) = N(ω | Wᵀψ(s), Σ_ω), ψ(s) = (1, k_SE(s, s_1), …, k_SE(s, s_M)).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
pub struct PolicyParams {
    /// Number of features including the bias: 1 + M.
    pub n_features: u32,
    pub context_len: u32,
    pub omega_len: u32,
    pub _pad: u32,
    /// Context feature centres s_m, row m−1 for feature m (row-major, MAX_CONTEXT_DIM stride).
    pub centers: [[f64; MAX_CONTEXT_DIM]; MAX_FEATURES],
    /// Bandwidth of ψ_m per context dimension.
    pub bandwidth: [f64; MAX_CONTEXT_DIM],
    /// W, row j for feature j, column for ω dimension.
    pub weights: [[f64; MAX_OMEGA_DIM]; MAX_FEATURES],
    /// Σ_ω, row-major.
    pub covariance: [[f64; MAX_OMEGA_DIM]; MAX_OMEGA_DIM],
}

/// Learner → gating: the current lower-level policies of every option.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
pub struct PolicySet {
    pub header: Header,
    /// Number of REPS updates so far.
    pub version: u64,
    /// Episodes whose data these policies have seen: 0 for the initial policies (published on
    /// Start), e+1 for the policies after episode e's [`Dataset`]. Gating acts on episode e
    /// only with a PolicySet of `episodes_incorporated == e` (one episode in flight).
    pub episodes_incorporated: u64,
    pub n_options: u32,
    pub _pad: u32,
    /// KL(p_new‖q) reached by the last update of each option.
    pub last_kl: [f64; MAX_OPTIONS],
    pub options: [PolicyParams; MAX_OPTIONS],
}

/// Every process → supervisor: alive, and its counters.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
pub struct Heartbeat {
    pub header: Header,
    pub pid: u32,
    /// How long the process's main thread has been inside the handling of its current input
    /// (or tick), in ms; 0 while it waits for input. The supervisor restarts a process that
    /// stays busy beyond the hang timeout (its heartbeat thread beats on regardless).
    pub busy_ms: u32,
    pub handled: u64,
    /// Messages rejected by validation and dropped.
    pub dropped: u64,
    /// Last episode the process completed.
    pub last_episode: u64,
}

/// Run control commands.
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Command {
    /// Start the run (physics begins episode 0). `value` = total number of episodes.
    Start = 0,
    /// Stop: finish, flush and exit.
    Stop = 1,
}

/// Supervisor → every process.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
pub struct RunControl {
    pub header: Header,
    /// [`Command`] as u32.
    pub command: u32,
    pub _pad: u32,
    pub value: u64,
}

/// Calls macro `$m` with the payload type of every topic, in topic order — the one list of the
/// topics: the protocol's own tables below and every per-topic dispatch elsewhere (the runtime's
/// publishers and subscribers, the journal, the in-process runner) are generated from it.
///
/// ```
/// macro_rules! count { ($($t:ident),*) => { [$(stringify!($t)),*].len() } }
/// assert_eq!(prefhrl_protocol::for_each_topic!(count), prefhrl_protocol::Topic::ALL.len());
/// ```
#[macro_export]
macro_rules! for_each_topic {
    ($m:ident) => {
        $m! { Scene, Candidates, Action, Outcome, GroundTruth, Query, Preference, RewardTable, Dataset, PolicySet, Heartbeat, RunControl }
    };
}

/// The topics (one iceoryx2 publish-subscribe service each), numbered in [`for_each_topic`]'s
/// order; each topic carries the message type of the same name.
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Topic {
    Scene = 0,
    Candidates = 1,
    Action = 2,
    Outcome = 3,
    GroundTruth = 4,
    Query = 5,
    Preference = 6,
    RewardTable = 7,
    Dataset = 8,
    PolicySet = 9,
    Heartbeat = 10,
    RunControl = 11,
}

macro_rules! topic_tables {
    ($($t:ident),*) => {
        impl Topic {
            /// Every topic, in number order.
            pub const ALL: [Topic; [$(Topic::$t),*].len()] = [$(Topic::$t),*];

            /// Size in bytes of the topic's payload type.
            pub fn payload_size(self) -> usize {
                match self { $(Topic::$t => size_of::<$t>(),)* }
            }
        }

        // SAFETY: every field of these types is an integer, a float, or an array/struct of them.
        $(unsafe impl Message for $t {
            const TOPIC: Topic = Topic::$t;
            fn header(&self) -> &Header { &self.header }
            fn header_mut(&mut self) -> &mut Header { &mut self.header }
            fn validate(&self, v: &Validator) -> Result<(), ProtocolError> { v.$t(self) }
        })*

        /// A received message, borrowed (from shared memory in the pipeline, from a queue in the
        /// in-process runner). State machines take this as their input.
        #[derive(Debug, Clone, Copy)]
        pub enum Input<'a> {
            $($t(&'a $t),)*
        }

        impl<'a> Input<'a> {
            pub fn topic(&self) -> Topic {
                match self { $(Input::$t(_) => Topic::$t,)* }
            }

            pub fn header(&self) -> &'a Header {
                match *self { $(Input::$t(m) => &m.header,)* }
            }

            pub fn validate(&self, v: &Validator) -> Result<(), ProtocolError> {
                match *self { $(Input::$t(m) => m.validate(v),)* }
            }

            /// The message's raw bytes (for the journal).
            pub fn as_bytes(&self) -> &'a [u8] {
                match *self { $(Input::$t(m) => as_bytes(m),)* }
            }

            /// Reinterprets raw payload bytes of `topic` (e.g. a journal record) as a message.
            /// Returns `None` if the length does not match or the buffer is misaligned.
            pub fn from_bytes(topic: Topic, bytes: &'a [u8]) -> Option<Input<'a>> {
                fn cast<T: Message>(bytes: &[u8]) -> Option<&T> {
                    if bytes.len() != size_of::<T>() || (bytes.as_ptr() as usize) % align_of::<T>() != 0 {
                        return None;
                    }
                    // SAFETY: length and alignment checked; every bit pattern of these plain-data
                    // types is a valid value (integers and floats only).
                    Some(unsafe { &*(bytes.as_ptr() as *const T) })
                }
                Some(match topic { $(Topic::$t => Input::$t(cast(bytes)?),)* })
            }
        }
    };
}
for_each_topic!(topic_tables);

impl Topic {
    pub fn name(self) -> &'static str {
        match self {
            Topic::Scene => "scene",
            Topic::Candidates => "candidates",
            Topic::Action => "action",
            Topic::Outcome => "outcome",
            Topic::GroundTruth => "ground_truth",
            Topic::Query => "query",
            Topic::Preference => "preference",
            Topic::RewardTable => "reward_table",
            Topic::Dataset => "dataset",
            Topic::PolicySet => "policy_set",
            Topic::Heartbeat => "heartbeat",
            Topic::RunControl => "run_control",
        }
    }

    pub fn from_u32(v: u32) -> Option<Self> {
        Self::ALL.get(v as usize).copied()
    }

    /// The iceoryx2 service name of this topic in run `run_id`: runs never cross.
    pub fn service_name(self, run_id: u64) -> String {
        format!("prefhrl/{run_id:016x}/{}", self.name())
    }
}

/// What a sender puts into every header: who sends, for which episode, with which sequence
/// number. [`Stamp::header`] makes the whole header; the runtime's publishers and the in-process
/// runner's outbox both stamp through it, and number their sends with a [`Sequencer`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Stamp {
    pub sender: ProcessId,
    pub episode: u64,
    pub sequence: u64,
}

impl Stamp {
    /// The header of a message of `topic` in run `run_id` sent at `send_time_ns` (0: no clock).
    pub fn header(&self, run_id: u64, topic: Topic, send_time_ns: u64) -> Header {
        Header {
            run_id,
            episode: self.episode,
            sequence: self.sequence,
            send_time_ns,
            sender: self.sender as u32,
            topic: topic as u32,
            mac: 0,
        }
    }
}

/// One sender's sequence numbers: per topic, from 0, in publish order.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Sequencer {
    next: [u64; Topic::ALL.len()],
}

impl Sequencer {
    /// The sequence number of the next message on `topic` (and counts it).
    pub fn next(&mut self, topic: Topic) -> u64 {
        let n = &mut self.next[topic as usize];
        let s = *n;
        *n += 1;
        s
    }
}

/// A payload type of one topic.
///
/// # Safety
/// Implementors must be `#[repr(C)]` plain data for which the all-zero bit pattern is a valid
/// value (only integers, floats and arrays/structs of them).
pub unsafe trait Message: Copy + ZeroCopySend + core::fmt::Debug + Send + 'static {
    const TOPIC: Topic;
    fn header(&self) -> &Header;
    fn header_mut(&mut self) -> &mut Header;
    /// Checks what a receiver relies on; see [`Validator`].
    fn validate(&self, v: &Validator) -> Result<(), ProtocolError>;

    /// Writes the all-zero value into `slot` in place (no stack copy of a large payload).
    fn zero_in_place(slot: &mut core::mem::MaybeUninit<Self>) -> &mut Self {
        // SAFETY: the trait's contract: all-zero is a valid value of Self.
        unsafe {
            core::ptr::write_bytes(slot.as_mut_ptr(), 0, 1);
            slot.assume_init_mut()
        }
    }

    /// A boxed all-zero value, built on the heap.
    fn boxed_zeroed() -> Box<Self> {
        let mut b = Box::<Self>::new_uninit();
        Self::zero_in_place(&mut b);
        // SAFETY: zero_in_place initialised it.
        unsafe { b.assume_init() }
    }
}

/// Views a message as its raw bytes (for the journal).
pub fn as_bytes<T: Message>(msg: &T) -> &[u8] {
    // SAFETY: T is plain data (Message contract); padding bytes are part of the representation
    // and are zero for messages built through `Message::zero_in_place`.
    unsafe { core::slice::from_raw_parts(msg as *const T as *const u8, size_of::<T>()) }
}

/// Where a state machine's outputs go. The pipeline's implementation loans a sample from the
/// topic's iceoryx2 publisher and lets `fill` write into shared memory in place; the in-process
/// runner's writes into a queue. The header (run id, episode, sequence, sender, time) is filled
/// by the outbox; `fill` writes the body and the episode.
pub trait Outbox {
    fn publish<T: Message>(&mut self, episode: u64, fill: impl FnOnce(&mut T));
}

/// One message an outbox kept: its topic, its episode and the message itself.
pub type SentMessage = (Topic, u64, Box<dyn core::any::Any + Send>);

/// An [`Outbox`] that keeps every published message on the heap, in publish order, with the
/// episode written into its header (sequence, sender and time stay 0): the one outbox of the
/// process crates' tests, the benchmarks and the offline tools that drive a state machine
/// without the pipeline.
#[derive(Default)]
pub struct SentLog(pub Vec<SentMessage>);

impl SentLog {
    /// The kept messages of type `T`, in publish order.
    pub fn of<T: Message>(&self) -> impl Iterator<Item = &T> {
        self.0.iter().filter_map(|(_, _, m)| m.downcast_ref::<T>())
    }

    /// Takes every kept message out of the log.
    pub fn take(&mut self) -> Vec<SentMessage> {
        std::mem::take(&mut self.0)
    }

    /// Takes every kept message out of the log and returns those of type `T`.
    pub fn take_of<T: Message>(&mut self) -> Vec<Box<T>> {
        self.take().into_iter().filter_map(|(_, _, m)| m.downcast::<T>().ok()).collect()
    }

    /// The episodes of the kept messages of `topic`, in publish order.
    pub fn episodes(&self, topic: Topic) -> Vec<u64> {
        self.0.iter().filter(|(t, _, _)| *t == topic).map(|(_, e, _)| *e).collect()
    }
}

impl Outbox for SentLog {
    fn publish<T: Message>(&mut self, episode: u64, fill: impl FnOnce(&mut T)) {
        let mut m = T::boxed_zeroed();
        fill(&mut m);
        m.header_mut().episode = episode;
        self.0.push((T::TOPIC, episode, m));
    }
}

/// A process's pure logic: inputs in, outputs through an [`Outbox`]. No IPC, no clock; every
/// random draw comes from an RNG seeded from the run's seed.
pub trait StateMachine {
    /// The process this machine is.
    fn process(&self) -> ProcessId;
    /// The topics it reads.
    fn subscriptions(&self) -> &'static [Topic];
    /// Handles one validated input.
    fn handle<O: Outbox>(&mut self, input: Input<'_>, out: &mut O);
    /// Called when no message arrived for a while (the runtime's wait tick, ≤ the heartbeat
    /// interval). Machines driven only by messages leave it empty; the human oracle uses it to
    /// publish answers typed at the terminal.
    fn on_tick<O: Outbox>(&mut self, _out: &mut O) {}
    /// True when the machine asks its process to exit (the human oracle after "quit"). Pipeline
    /// machines never do: the supervisor stops them.
    fn wants_to_stop(&self) -> bool {
        false
    }
    /// Last episode whose work this machine has finished (for heartbeats and progress).
    fn last_episode(&self) -> u64 {
        0
    }
    /// True once the machine has nothing left to do in this run.
    fn finished(&self) -> bool {
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn service_names_carry_the_run_id() {
        let a = Topic::Outcome.service_name(1);
        let b = Topic::Outcome.service_name(2);
        assert_ne!(a, b);
        assert!(a.contains("0000000000000001"));
    }

    #[test]
    fn bytes_round_trip() {
        let mut m = Action::boxed_zeroed();
        m.option = 1;
        m.omega[2] = 0.5;
        m.header.episode = 7;
        let bytes = as_bytes(&*m).to_vec();
        // Vec<u8> is only byte-aligned; copy into an aligned buffer as the journal reader does.
        let mut aligned = vec![0u64; bytes.len().div_ceil(8)];
        let buf = unsafe {
            core::slice::from_raw_parts_mut(aligned.as_mut_ptr() as *mut u8, bytes.len())
        };
        buf.copy_from_slice(&bytes);
        match Input::from_bytes(Topic::Action, buf) {
            Some(Input::Action(a)) => assert_eq!(a, &*m),
            other => panic!("wrong decode: {other:?}"),
        }
        assert!(Input::from_bytes(Topic::Outcome, buf).is_none());
    }

    #[test]
    fn topic_and_process_ids_round_trip() {
        for t in Topic::ALL {
            assert_eq!(Topic::from_u32(t as u32), Some(t));
        }
        for p in ProcessId::ALL {
            assert_eq!(ProcessId::from_u32(p as u32), Some(p));
            assert_eq!(ProcessId::from_name(p.name()), Some(p));
        }
    }
}
