//! `cargo run --release -p prefhrl-study --bin relabel -- [FLAGS]`
//!
//! Offline study of issue 11: lower-level learners for the ball task on real or *relabelled*
//! outcomes, scored by the true reward or by a preference GP, on one option or on the K = 2
//! task with the paper's protocol.
//!
//! * Task: `prefhrl-ball` with its defaults (execution noise N(0, 0.05²) on q̇). `--k2 0`: one
//!   option (left base), s ~ U(2, 6), 25 initial rollouts from the initial policy, then
//!   `--rollouts` (default 250) learning rollouts. `--k2 1`: both bases, 25 initial rollouts per
//!   option (left s ~ U(2, 6), right s ~ U(6, 10)), then `--rollouts` (default 500) learning
//!   rollouts with s ~ U(2, 10) and the option chosen by the upper level below.
//! * Learners (`--learner`): `creps` (C-REPS, `prefhrl_reps::reps_update`) or `ccmaes`
//!   (`prefhrl_reps::ccmaes_update`), every `--every` 5 rollouts of an option, on the option's
//!   latest `--window` real rollouts; with `--relabel M` each of them enters M times, at its own
//!   context and at M − 1 contexts s′ ~ U(option range) (one option: [2, 6]; K = 2: [2, 10]),
//!   with the relabelled outcome o′ = (‖p_goal(s′) − p_hit‖, v0) (`prefhrl_ball::relabel`). The
//!   `--radius r` draws s′ within ±r of the throw's own context instead (`--hindsight 1`:
//!   within ±r of the throw's hit point x_hit, where the throw is a hit). The
//!   ω of a relabelled sample is the commanded one: the execution noise does not depend on s,
//!   so (ω, o′(s′)) is a draw of the outcome of ω at s′.
//! * Scores (`--score`): `true` — R(o) = −Δp − 0.01 v0² + 3 of the (relabelled) noisy outcome,
//!   an upper bound; `pref` — the posterior mean R̄(o) of a preference GP over outcomes
//!   (`prefhrl-prefgp`, σ_h = 1/√2, σ_f from the evidence, length-scales initialised to the
//!   outcome spans, hyper-parameters fitted at the end of the initial rollouts and every 50
//!   rollouts, MAP refitted before every update) fitted to one synthetic preference per
//!   rollout between it and the previous one (u ≻ v iff R(u) + ε_u > R(v) + ε_v, ε ~ N(0, 1),
//!   own RNG). The learner never sees the true reward with `pref`. `--clamp 1`: outcomes are
//!   scored at their projection onto the box of the outcomes the model holds.
//! * Upper level (K = 2): the option with the higher estimate of its value at s, a
//!   Nadaraya–Watson mean (bandwidth 0.5) of the scores of its latest real samples (relabelled
//!   ones included, virtual ones not), an option without samples within 1.5 of s scoring −∞ (`--gate oracle`: the
//!   correct option, s < 6 → left; `--gaterelabel G`: the value estimate from the option's
//!   latest real rollouts each relabelled at G contexts over [2, 10], whatever the learner
//!   gets). Not the paper's GP-UCB: a stand-in to measure the lower
//!   level on the full task.
//! * `--fm V`: V virtual samples per update, ω ~ N(µ(s′), κ²Σ) (`--vspread κ`, default 1)
//!   at s′ ~ U(option range), scored by the score of the outcome a *forward model* predicts:
//!   per option, three GP regressions ω ↦ (p_hit,x, p_hit,z, v0) on the option's real throws
//!   (ARD SE, sample-mean prior, hyper-parameters with the preference model's schedule); no
//!   kinematics or ballistics in the learner. `--fmdeg 1|2`: instead, a local polynomial
//!   (linear / quadratic in ω, ridge least squares) on the option's latest `--fmwindow` (80)
//!   throws, refitted after every throw. `--fmexact 1`: the simulator's noise-free throw
//!   instead (an upper bound, not a learner). `--fmexec 1`: the model is fitted to the
//!   *executed* ω (what the joint encoders measure: commanded + noise), a noise-free map;
//!   `--fmkin 1`: its input is the arm's release state (p, ṗ) = FK(ω) (the robot's own
//!   kinematics; still nothing of the flight); `--fmnoise J`: a virtual sample's score is the
//!   mean over J draws of the execution noise (its std estimated from executed − commanded);
//!   `--inner N`: N C-REPS iterations per update, each on fresh virtual samples of the policy
//!   the previous iteration produced (what the pipeline's `learner.model_iterations` does).
//!   `--gpfit legacy`: the GP forward model's hyper-parameters by `HyperFitOptions::legacy()`
//!   (the ML-II fit before issue 18) instead of the default.
//! * `--vctx 1`: the virtual samples at the option's real contexts (drawn from all of them, as
//!   the pipeline's `learner.model_iterations`) instead of s′ ~ U(range); `--fmlocal h` (with
//!   `--vctx 1` and `--fmdeg`): the polynomial model that scores a virtual sample at s is fitted
//!   with weights exp(−½ (s_i − s)²/h²) on the throws' contexts (the pipeline's
//!   `gating.forward_model_bandwidth`). With `--fmdeg`, each seed also prints the forward model's
//!   one-step-ahead error |p̂_hit,x − p_hit,x| and |v̂0 − v0| over the last 100 rollouts (each
//!   throw predicted before the model is fitted to it).
//! * Other flags (defaults = configs/ball_throw_paper.toml where it has one): `--eps 1` (C-REPS KL
//!   bound), `--ent γ` (entropy bound), `--ridge 1e-2`, `--minstd 0.01`, `--features 10`
//!   (SE centres evenly over [2, 10]), `--bw 1`, `--parents μ` (C-CMA-ES, default all),
//!   `--mult m` (C-CMA-ES sample multiplicity; default the relabel factor M), `--seeds 8`.
//!
//! Printed per seed and as mean ± std over seeds 1..=`--seeds`: the mean true reward of the
//! learning rollouts in [0.4 R, 0.5 R) and [0.8 R, R) (R = `--rollouts`; for 500: 200–250 and
//! 400–500), the correct-option rate over [0.8 R, R) (K = 2), and the wall time of one run.
//! `STUDY_DIAG=1` adds diagnostics to stderr — among them, for seed 1 (every seed with
//! `STUDY_DIAG=all`), the within-context (s = 4) Spearman correlations every 100 rollouts.

use std::time::Instant;

use prefhrl_ball::{BallOption, BallParams, ContextFreeOutcome, throw_noisy, true_reward};
use prefhrl_gp::{GpConfig, GpRegression, Hyper, HyperFitOptions, MeanFunction};
use prefhrl_prefgp::{HyperOptions, PreferenceGp, PreferenceHyper};
use prefhrl_reps::{
    CcmaesConfig, CcmaesState, ContextFeatures, CovarianceCorrection, LinearGaussianPolicy, RepsConfig, RepsWorkspace, Sample,
    ccmaes_update, reps_update_with,
};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

fn args() -> Vec<String> {
    std::env::args().collect()
}

fn num(name: &str, default: f64) -> f64 {
    let a = args();
    match a.iter().position(|x| x == name) {
        Some(i) => match a.get(i + 1).and_then(|v| v.parse().ok()) {
            Some(v) => v,
            None => {
                eprintln!("{name} needs a number");
                std::process::exit(2)
            }
        },
        None => default,
    }
}

fn word(name: &str, default: &str) -> String {
    let a = args();
    a.iter().position(|x| x == name).and_then(|i| a.get(i + 1).cloned()).unwrap_or_else(|| default.to_string())
}

#[derive(Clone, Copy, PartialEq)]
enum Learner {
    Creps,
    Ccmaes,
}

#[derive(Clone, Copy, PartialEq)]
enum Score {
    True,
    Pref,
}

struct Settings {
    k2: bool,
    rollouts: usize,
    initial: usize,
    every: usize,
    window: usize,
    relabel: usize,
    radius: Option<f64>,
    /// `--hindsight 1`: relabel around the throw's hit point x_hit (where it is a perfect
    /// throw, Δp′ ≈ 0) instead of around its own context.
    hindsight: bool,
    gate_relabel: usize,
    learner: Learner,
    score: Score,
    oracle_gate: bool,
    clamp: bool,
    reps: RepsConfig,
    cma: CcmaesConfig,
    virtual_samples: usize,
    virtual_spread: f64,
    exact_model: bool,
    fm_degree: usize,
    fm_window: usize,
    features: usize,
    bw: f64,
    /// `--fmexec 1`: the forward model is fitted to the *executed* ω (the joint state at release
    /// the robot's encoders measure), a noise-free map, instead of the commanded one.
    fm_executed: bool,
    /// `--fmnoise J`: a virtual sample's score is the mean over J draws of the execution noise
    /// (its std estimated from executed − commanded q̇ of the real throws) of the score of the
    /// model's outcome; 0: the outcome of ω itself.
    fm_noise_draws: usize,
    /// `--inner N`: N C-REPS iterations per update, each on freshly drawn virtual samples from
    /// the policy the previous iteration produced (the real samples in every iteration).
    inner: usize,
    /// `--fmkin 1`: the forward model's input is the release state (p, ṗ) = FK(ω) of the arm
    /// (the robot's own kinematics) instead of ω; it still knows nothing of the ball's flight.
    fm_kin: bool,
    /// `--gpfit legacy`: the forward model's GPs fit with `HyperFitOptions::legacy()` (the fit
    /// before issue 18) instead of the default.
    gp_legacy: bool,
    /// `--vctx 1`: virtual samples at the option's real contexts (drawn from all of them, as
    /// the pipeline's model iterations do) instead of s′ ~ U(range).
    vctx_real: bool,
    /// `--fmlocal h`: with `--vctx 1`, the polynomial model scoring a virtual sample at s is
    /// fitted with Gaussian weights of bandwidth h on the throws' contexts around s.
    fm_local: f64,
}

/// One real rollout as the learner keeps it.
struct Real {
    option: usize,
    s: f64,
    omega: Vec<f64>,
    free: ContextFreeOutcome,
    outcome: [f64; 2],
    model_index: usize,
}

/// The preference model of the outcome reward (ORM stand-in) and its oracle.
struct Orm {
    gp: PreferenceGp,
    rng: ChaCha8Rng,
    last: Option<(usize, f64)>,
    fitted: bool,
    clamp: Option<[f64; 4]>,
}

impl Orm {
    fn new(seed: u64) -> Self {
        let hyper = PreferenceHyper { sigma_f: 1.0, sigma_h: std::f64::consts::FRAC_1_SQRT_2, lengthscales: vec![1.0; 2], linear: Vec::new() };
        let gp = PreferenceGp::new(2, hyper).unwrap_or_else(|e| panic!("preference GP: {e}"));
        Orm { gp, rng: ChaCha8Rng::seed_from_u64(seed ^ 0x0ac1e), last: None, fitted: false, clamp: None }
    }

    /// Adds an outcome and the oracle's answer to (it, previous).
    fn observe(&mut self, o: [f64; 2], r: f64) -> usize {
        let i = self.gp.add_outcome(&o).unwrap_or_else(|e| panic!("outcome: {e}"));
        if let Some((j, rj)) = self.last {
            let (e1, e2): (f64, f64) = (StandardNormal.sample(&mut self.rng), StandardNormal.sample(&mut self.rng));
            let (w, l) = if r + e1 > rj + e2 { (i, j) } else { (j, i) };
            self.gp.add_preference(w, l).unwrap_or_else(|e| panic!("preference: {e}"));
        }
        self.last = Some((i, r));
        i
    }

    fn fit_hyper(&mut self) {
        if !self.fitted {
            // Length-scales from the outcome spans (orm.initial_lengthscales_from_span).
            let n = self.gp.num_outcomes();
            let mut span = [f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY];
            for i in 0..n {
                if let Some(o) = self.gp.outcome(i) {
                    span = [span[0].min(o[0]), span[1].max(o[0]), span[2].min(o[1]), span[3].max(o[1])];
                }
            }
            let mut h = self.gp.hyper().clone();
            h.lengthscales = vec![(span[1] - span[0]).max(1e-3), (span[3] - span[2]).max(1e-3)];
            let _ = self.gp.set_hyper(h);
            self.fitted = true;
        }
        if let Err(e) = self.gp.fit_hyperparameters(&HyperOptions::default()) {
            eprintln!("preference hyper-parameters: {e} (kept)");
        }
    }

    fn fit(&mut self) {
        if let Err(e) = self.gp.fit() {
            eprintln!("preference MAP: {e}");
        }
    }

    fn score(&self, o: &[f64; 2]) -> f64 {
        let q = match self.clamp {
            Some([lo0, hi0, lo1, hi1]) => [o[0].clamp(lo0, hi0), o[1].clamp(lo1, hi1)],
            None => *o,
        };
        self.gp.predict(&q).map(|(m, _)| m).unwrap_or(f64::NEG_INFINITY)
    }

    /// With `--clamp 1`: relabelled outcomes are scored at their projection onto the box of the
    /// outcomes the model has seen (no extrapolation of R̄ beyond the data, where the GP
    /// reverts to its prior mean).
    fn update_clamp(&mut self, on: bool) {
        if !on {
            return;
        }
        let mut b = [f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY];
        for i in 0..self.gp.num_outcomes() {
            if let Some(o) = self.gp.outcome(i) {
                b = [b[0].min(o[0]), b[1].max(o[0]), b[2].min(o[1]), b[3].max(o[1])];
            }
        }
        self.clamp = Some(b);
    }
}

/// Forward model of one option: ω ↦ context-free outcome (p_hit, v0), three GP regressions
/// on ω (ARD SE, sample-mean prior mean), refitted with the preference model's schedule. It
/// knows nothing of the arm or of ballistics; it is fitted to the option's real throws only.
struct ForwardModel {
    gps: Vec<GpRegression>,
    /// Local polynomial alternative: degree (1 or 2), window, data and coefficients.
    degree: usize,
    window: usize,
    xs: Vec<Vec<f64>>,
    ys: Vec<[f64; 3]>,
    /// The context of each throw (for `--fmlocal`).
    ctx: Vec<f64>,
    coef: Vec<[f64; 3]>,
}

/// Regressors of the local polynomial model: 1, ω − ω̄ and (degree 2) the products.
fn poly_features(w: &[f64], degree: usize, out: &mut Vec<f64>) {
    out.clear();
    out.push(1.0);
    out.extend_from_slice(w);
    if degree >= 2 {
        for i in 0..w.len() {
            for j in i..w.len() {
                out.push(w[i] * w[j]);
            }
        }
    }
}

impl ForwardModel {
    fn new(dim: usize) -> Self {
        let cfg = GpConfig { mean: MeanFunction::SampleMean, ..GpConfig::default() };
        let gps = (0..3)
            .map(|_| {
                let h = Hyper::new(1.0, 0.1, vec![1.0; dim]).unwrap_or_else(|e| panic!("hyper: {e}"));
                GpRegression::with_config(dim, h, cfg).unwrap_or_else(|e| panic!("GP: {e}"))
            })
            .collect();
        ForwardModel { gps, degree: 0, window: 0, xs: Vec::new(), ys: Vec::new(), ctx: Vec::new(), coef: Vec::new() }
    }

    fn polynomial(degree: usize, window: usize) -> Self {
        ForwardModel { gps: Vec::new(), degree, window, xs: Vec::new(), ys: Vec::new(), ctx: Vec::new(), coef: Vec::new() }
    }

    /// Ridge least squares (λ = 1e-6 · mean diagonal) of each target on the regressors of the
    /// latest `window` throws.
    fn fit_polynomial(&mut self) {
        if let Some(c) = self.fit_weighted(None) {
            self.coef = c;
        }
    }

    /// The same fit with Gaussian weights exp(−½ (s_i − s)²/h²) on the throws' contexts
    /// (`local = Some((s, h))`): a model local to the context it will score.
    fn fit_weighted(&self, local: Option<(f64, f64)>) -> Option<Vec<[f64; 3]>> {
        let n0 = self.xs.len().saturating_sub(self.window);
        let mut phi = Vec::new();
        let rows: Vec<Vec<f64>> = self.xs[n0..]
            .iter()
            .map(|x| {
                poly_features(x, self.degree, &mut phi);
                phi.clone()
            })
            .collect();
        let f = rows.first().map_or(0, Vec::len);
        if rows.len() < 2 {
            return None;
        }
        let mut g = vec![0.0; f * f];
        let mut b = vec![[0.0; 3]; f];
        for ((r, y), si) in rows.iter().zip(&self.ys[n0..]).zip(&self.ctx[n0..]) {
            let wt = match local {
                Some((s, h)) => (-0.5 * ((si - s) / h).powi(2)).exp(),
                None => 1.0,
            };
            for i in 0..f {
                for j in 0..f {
                    g[i * f + j] += wt * r[i] * r[j];
                }
                for t in 0..3 {
                    b[i][t] += wt * r[i] * y[t];
                }
            }
        }
        let tr = (0..f).map(|i| g[i * f + i]).sum::<f64>() / f as f64;
        for i in 0..f {
            g[i * f + i] += 1e-6 * tr;
        }
        let m = faer::Mat::<f64>::from_fn(f, f, |i, j| g[i * f + j]);
        let rhs = faer::Mat::<f64>::from_fn(f, 3, |i, t| b[i][t]);
        use faer::linalg::solvers::Solve;
        let Ok(llt) = m.llt(faer::Side::Lower) else { return None };
        let x = llt.solve(&rhs);
        Some((0..f).map(|i| [x[(i, 0)], x[(i, 1)], x[(i, 2)]]).collect())
    }

    fn predict_with(&self, coef: &[[f64; 3]], omega: &[f64]) -> ContextFreeOutcome {
        let mut phi = Vec::new();
        poly_features(omega, self.degree, &mut phi);
        let mut m = [0.0; 3];
        for (x, c) in phi.iter().zip(coef) {
            for t in 0..3 {
                m[t] += x * c[t];
            }
        }
        ContextFreeOutcome { p_hit: [m[0], m[1]], v0: m[2].max(0.0) }
    }

    fn push(&mut self, omega: &[f64], free: &ContextFreeOutcome, s: f64) {
        if self.degree > 0 {
            self.ctx.push(s);
            self.xs.push(omega.to_vec());
            self.ys.push([free.p_hit[0], free.p_hit[1], free.v0]);
            return;
        }
        for (gp, y) in self.gps.iter_mut().zip([free.p_hit[0], free.p_hit[1], free.v0]) {
            if let Err(e) = gp.push(omega, y) {
                eprintln!("forward model: {e}");
            }
        }
    }

    fn fit(&mut self, rng: &mut ChaCha8Rng, legacy: bool) {
        for gp in &mut self.gps {
            let base = if legacy { HyperFitOptions::legacy() } else { HyperFitOptions::default() };
            let opts = HyperFitOptions { restarts: 2, ..base };
            if let Err(e) = gp.fit_hyperparameters(&opts, rng) {
                eprintln!("forward model hyper-parameters: {e} (kept)");
            }
        }
    }

    fn predict(&self, omega: &[f64]) -> ContextFreeOutcome {
        if self.degree > 0 {
            return self.predict_with(&self.coef, omega);
        }
        let m: Vec<f64> = self.gps.iter().map(|gp| gp.predict(omega).mean).collect();
        ContextFreeOutcome { p_hit: [m[0], m[1]], v0: m[2].max(0.0) }
    }
}

thread_local! {
    /// Diagnostic: Σ|p̂_hit,x − p_hit,x|, Σ|v̂0 − v0|, count over the last 100 rollouts.
    static FM_ERR: std::cell::RefCell<(f64, f64, f64)> = const { std::cell::RefCell::new((0.0, 0.0, 0.0)) };
}

struct RunResult {
    mid: f64,
    end: f64,
    correct: f64,
    seconds: f64,
}

fn run(st: &Settings, seed: u64) -> RunResult {
    let start = Instant::now();
    let p = BallParams::default();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let k_opts = if st.k2 { 2 } else { 1 };
    let centres: Vec<f64> = (0..st.features).map(|i| 2.0 + 8.0 * i as f64 / (st.features.max(2) - 1) as f64).collect();
    let feats = ContextFeatures::new(1, centres, vec![st.bw]).unwrap_or_else(|e| panic!("features: {e}"));
    let mut policies: Vec<LinearGaussianPolicy<ContextFeatures>> = (0..k_opts)
        .map(|k| {
            LinearGaussianPolicy::context_independent(feats.clone(), &p.initial_policy_means[k], &p.initial_policy_stds[k])
                .unwrap_or_else(|e| panic!("initial policy: {e}"))
        })
        .collect();
    let mut cma: Vec<CcmaesState> = policies.iter().map(CcmaesState::from_policy).collect();
    let mut since_update = vec![0usize; k_opts];
    let mut reals: Vec<Real> = Vec::new();
    let mut orm = Orm::new(seed);
    let mut models: Vec<ForwardModel> = (0..k_opts)
        .map(|_| if st.fm_degree == 0 { ForwardModel::new(if st.fm_kin { 4 } else { 6 }) } else { ForwardModel::polynomial(st.fm_degree, st.fm_window) })
        .collect();
    let mut ws = RepsWorkspace::new();
    let (mut noise_ss, mut noise_n) = (0.0f64, 0usize);
    let relabel_range = if st.k2 { (2.0, 10.0) } else { (2.0, 6.0) };
    let ranges = [(2.0, 6.0), (6.0, 10.0)];
    let mut learning: Vec<(f64, bool)> = Vec::new();
    // Latest scored samples per option, for the upper level.
    let mut scored: Vec<Vec<Sample>> = vec![Vec::new(); k_opts];
    let n_initial = st.initial * k_opts;
    let diag = std::env::var("STUDY_DIAG").is_ok_and(|v| v == "all" || seed == 1);
    // The diagnostics draw from their own generator, so they change no result.
    let mut diag_rng = ChaCha8Rng::seed_from_u64(seed ^ 0xd1a9);
    for t in 0..n_initial + st.rollouts {
        let initial = t < n_initial;
        let (k, s) = if initial {
            let k = t / st.initial;
            let (lo, hi) = ranges[k];
            (k, lo + (hi - lo) * rng.random::<f64>())
        } else {
            let (lo, hi) = if st.k2 { (2.0, 10.0) } else { (2.0, 6.0) };
            let s = lo + (hi - lo) * rng.random::<f64>();
            let k = if !st.k2 {
                0
            } else if st.oracle_gate {
                usize::from(s >= 6.0)
            } else {
                let v: Vec<f64> = scored.iter().map(|xs| nw_value(xs, s)).collect();
                usize::from(v[1] > v[0])
            };
            (k, s)
        };
        let option = BallOption::from_index(k).unwrap_or_else(|e| panic!("{e}"));
        let w = policies[k].sample(&[s], &mut rng).unwrap_or_else(|e| panic!("sample: {e}"));
        let w6: [f64; 6] = std::array::from_fn(|j| w[j]);
        let nt = throw_noisy(&p, option, &w6, s, &mut rng).unwrap_or_else(|e| panic!("throw: {e}"));
        let r_true = nt.throw.true_reward;
        if !initial {
            learning.push((r_true, !st.k2 || k == usize::from(s >= 6.0)));
        }
        let model_index = if st.score == Score::Pref { orm.observe(nt.throw.outcome, r_true) } else { 0 };
        reals.push(Real { option: k, s, omega: w, free: ContextFreeOutcome::of_throw(&nt.throw), outcome: nt.throw.outcome, model_index });
        let hyper_due = t + 1 == n_initial || (!initial && (t + 1 - n_initial) % 50 == 0);
        if st.score == Score::Pref && hyper_due {
            orm.fit_hyper();
        }
        if st.virtual_samples > 0 {
            let fit_to = if st.fm_executed { &nt.executed_omega } else { &w6 };
            // One-step-ahead error of the forward model on this throw (before it is fitted to it).
            if !initial && t + 100 >= n_initial + st.rollouts && st.fm_degree > 0 && !models[k].coef.is_empty() {
                let x = fm_input(&p, st.fm_kin, k, fit_to);
                let pred = match (st.fm_local > 0.0).then(|| models[k].fit_weighted(Some((s, st.fm_local)))).flatten() {
                    Some(c) => models[k].predict_with(&c, &x),
                    None => models[k].predict(&x),
                };
                let fr = ContextFreeOutcome::of_throw(&nt.throw);
                FM_ERR.with(|e| {
                    let mut e = e.borrow_mut();
                    e.0 += (pred.p_hit[0] - fr.p_hit[0]).abs();
                    e.1 += (pred.v0 - fr.v0).abs();
                    e.2 += 1.0;
                });
            }
            models[k].push(&fm_input(&p, st.fm_kin, k, fit_to), &ContextFreeOutcome::of_throw(&nt.throw), s);
            for j in 3..6 {
                noise_ss += (nt.executed_omega[j] - w6[j]).powi(2);
            }
            noise_n += 3;
            if st.fm_degree > 0 {
                models[k].fit_polynomial();
            } else if hyper_due {
                for m in &mut models {
                    m.fit(&mut rng, st.gp_legacy);
                }
            }
        }
        if diag && !initial && (t + 1 - n_initial) % 100 == 0 {
            // Within one context (s = 4, option 0): Spearman correlation with the exact
            // noise-free reward of (a) the forward model's score and (b) the preference GP's
            // score of the exact outcome, over 200 ω from the current policy.
            let (mut exact, mut model, mut pref) = (Vec::new(), Vec::new(), Vec::new());
            for _ in 0..200 {
                let w = policies[0].sample(&[4.0], &mut diag_rng).unwrap_or_else(|e| panic!("{e}"));
                let w6: [f64; 6] = std::array::from_fn(|j| w[j]);
                let Ok(th) = prefhrl_ball::throw(&p, BallOption::Left, &w6, 4.0) else { continue };
                exact.push(th.true_reward);
                let o = models[0].predict(&fm_input(&p, st.fm_kin, 0, &w)).outcome_at(&p, 4.0).unwrap_or([f64::INFINITY, 0.0]);
                model.push(true_reward(&p, o));
                pref.push(orm.score(&th.outcome));
            }
            eprintln!(
                "  rollout {}: within s = 4, Spearman with the exact reward: forward model {:.2}, preference GP {:.2}",
                t + 1 - n_initial,
                spearman(&model, &exact),
                if st.score == Score::Pref { spearman(&pref, &exact) } else { f64::NAN }
            );
        }
        since_update[k] += 1;
        let due = t + 1 >= n_initial && (t + 1 == n_initial || since_update[k] >= st.every);
        if !due {
            continue;
        }
        if st.score == Score::Pref {
            orm.fit();
            orm.update_clamp(st.clamp);
        }
        // At the end of the initial rollouts every option updates once.
        let to_update: Vec<usize> = if t + 1 == n_initial { (0..k_opts).collect() } else { vec![k] };
        for k in to_update {
            since_update[k] = 0;
            let mine: Vec<&Real> = reals.iter().filter(|r| r.option == k).collect();
            let recent = &mine[mine.len().saturating_sub(st.window)..];
            let mut samples = Vec::with_capacity(recent.len() * st.relabel.max(1));
            for r in recent {
                let own = match st.score {
                    Score::True => true_reward(&p, r.outcome),
                    Score::Pref => orm.gp.mean_at_outcomes().get(r.model_index).copied().unwrap_or(f64::NEG_INFINITY),
                };
                samples.push(Sample { context: vec![r.s], omega: r.omega.clone(), reward: own });
                for _ in 1..st.relabel {
                    let centre = if st.hindsight { r.free.p_hit[0].clamp(relabel_range.0, relabel_range.1) } else { r.s };
                    let (lo, hi) = match st.radius {
                        Some(rad) => ((centre - rad).max(relabel_range.0), (centre + rad).min(relabel_range.1)),
                        None => relabel_range,
                    };
                    let s2 = lo + (hi - lo) * rng.random::<f64>();
                    let o = r.free.outcome_at(&p, s2).unwrap_or_else(|e| panic!("relabel: {e}"));
                    let score = match st.score {
                        Score::True => true_reward(&p, o),
                        Score::Pref => orm.score(&o),
                    };
                    samples.push(Sample { context: vec![s2], omega: r.omega.clone(), reward: score });
                }
            }
            // The upper level's value estimate uses the real (relabelled) samples only; with
            // `--gaterelabel G` its own relabelling, G contexts over the whole range.
            if st.gate_relabel > 0 {
                let mut g = Vec::with_capacity(recent.len() * st.gate_relabel);
                for r in recent {
                    for _ in 0..st.gate_relabel {
                        let s2 = relabel_range.0 + (relabel_range.1 - relabel_range.0) * rng.random::<f64>();
                        let o = r.free.outcome_at(&p, s2).unwrap_or_else(|e| panic!("relabel: {e}"));
                        let score = match st.score {
                            Score::True => true_reward(&p, o),
                            Score::Pref => orm.score(&o),
                        };
                        g.push(Sample { context: vec![s2], omega: Vec::new(), reward: score });
                    }
                }
                scored[k] = g;
            } else {
                scored[k] = samples.clone();
            }
            // Virtual samples: ω from the (broadened) policy at s′, scored through the forward
            // model; with `--inner N` N updates, each on fresh virtual samples of the latest policy.
            let real_samples = samples;
            let noise_std = if noise_n > 0 { (noise_ss / noise_n as f64).sqrt() } else { 0.0 };
            let mut updated = Ok(policies[k].clone());
            // `--fmlocal h`: one model per real context of the option (they are where the
            // virtual samples are drawn with `--vctx 1`), fitted with weights on context distance.
            let local_coef: Option<std::collections::HashMap<u64, Vec<[f64; 3]>>> = (st.fm_local > 0.0 && st.vctx_real).then(|| {
                mine.iter().filter_map(|r| Some((r.s.to_bits(), models[k].fit_weighted(Some((r.s, st.fm_local)))?))).collect()
            });
            for _ in 0..st.inner {
                let Ok(pol) = updated.as_ref() else { break };
                let pol = pol.clone();
                let mut samples = real_samples.clone();
                for _ in 0..st.virtual_samples {
                    let s2 = if st.vctx_real {
                        mine[rng.random_range(0..mine.len())].s
                    } else {
                        relabel_range.0 + (relabel_range.1 - relabel_range.0) * rng.random::<f64>()
                    };
                    let mut w = pol.mean(&[s2]).unwrap_or_else(|e| panic!("mean: {e}"));
                    let l = pol.cholesky();
                    let z: Vec<f64> = (0..6).map(|_| StandardNormal.sample(&mut rng)).collect();
                    for i in 0..6 {
                        for j in 0..=i {
                            w[i] += st.virtual_spread * l[i * 6 + j] * z[j];
                        }
                    }
                    let score_of = |w: &[f64]| -> f64 {
                        let free = if st.exact_model {
                            let w6: [f64; 6] = std::array::from_fn(|j| w[j]);
                            prefhrl_ball::throw(&p, option_of(k), &w6, s2).map(|t| ContextFreeOutcome::of_throw(&t)).ok()
                        } else {
                            let x = fm_input(&p, st.fm_kin, k, w);
                            Some(match local_coef.as_ref().and_then(|m| m.get(&s2.to_bits())) {
                                Some(c) => models[k].predict_with(c, &x),
                                None => models[k].predict(&x),
                            })
                        };
                        let o = free.and_then(|f| f.outcome_at(&p, s2).ok()).unwrap_or([f64::INFINITY, 0.0]);
                        match st.score {
                            Score::True => true_reward(&p, o),
                            Score::Pref => orm.score(&o),
                        }
                    };
                    let score = if st.fm_noise_draws == 0 {
                        score_of(&w)
                    } else {
                        let mut acc = 0.0;
                        for _ in 0..st.fm_noise_draws {
                            let mut x = w.clone();
                            for xj in &mut x[3..6] {
                                let e: f64 = StandardNormal.sample(&mut rng);
                                *xj += noise_std * e;
                            }
                            acc += score_of(&x);
                        }
                        acc / st.fm_noise_draws as f64
                    };
                    if score.is_finite() {
                        samples.push(Sample { context: vec![s2], omega: w, reward: score });
                    }
                }
                updated = match st.learner {
                    Learner::Creps => reps_update_with(&pol, &samples, &st.reps, &mut ws).map(|r| r.policy),
                    Learner::Ccmaes => ccmaes_update(&pol, &mut cma[k], &samples, &st.cma).map(|r| r.policy),
                };
            }
            match updated {
                Ok(pol) => policies[k] = pol,
                Err(e) => eprintln!("seed {seed} rollout {t}: update of option {k} failed: {e}"),
            }
        }
    }
    if std::env::var_os("STUDY_DIAG").is_some() {
        if st.score == Score::Pref {
            let (a, b): (Vec<f64>, Vec<f64>) = reals.iter().map(|r| (orm.score(&r.outcome), true_reward(&p, r.outcome))).unzip();
            eprintln!("  preference GP: corr(R̄, R) over all outcomes {:.3}; hyper {:?}", corr(&a, &b), orm.gp.hyper());
        }
        for (k, pol) in policies.iter().enumerate() {
            let r2 = |v: Vec<f64>| v.iter().map(|x| (x * 100.0).round() / 100.0).collect::<Vec<_>>();
            let at = |s: f64| {
                let mu = pol.mean(&[s]).unwrap_or_default();
                let w6: [f64; 6] = std::array::from_fn(|j| mu[j]);
                prefhrl_ball::throw(&p, BallOption::from_index(k).unwrap_or(BallOption::Left), &w6, s).map(|t| (t.true_reward * 100.0).round() / 100.0).unwrap_or(-10.0)
            };
            eprintln!("  option {k}: std {:?}; mean at 4 {:?}; noise-free R of the mean at 2/4/6/8/10: {} {} {} {} {}", r2(pol.std_devs()), r2(pol.mean(&[4.0]).unwrap_or_default()), at(2.0), at(4.0), at(6.0), at(8.0), at(10.0));
            if st.fm_degree > 0 {
                let model_at = |s: f64| {
                    let mu = pol.mean(&[s]).unwrap_or_default();
                    let o = models[k].predict(&fm_input(&p, st.fm_kin, k, &mu)).outcome_at(&p, s).unwrap_or([f64::INFINITY, 0.0]);
                    (true_reward(&p, o) * 100.0).round() / 100.0
                };
                eprintln!("  option {k}: the model's R of the mean at 2/4/6/8/10: {} {} {} {} {}", model_at(2.0), model_at(4.0), model_at(6.0), model_at(8.0), model_at(10.0));
            }
        }
    }
    let n = st.rollouts;
    let mean = |a: usize, b: usize| learning[a..b].iter().map(|x| x.0).sum::<f64>() / (b - a) as f64;
    let correct = learning[4 * n / 5..].iter().filter(|x| x.1).count() as f64 / (n - 4 * n / 5) as f64;
    FM_ERR.with(|e| {
        let mut e = e.borrow_mut();
        if e.2 > 0.0 {
            eprintln!("  seed {seed}: forward model one-step error over the last 100 rollouts: |p_hit,x| {:.3} m, |v0| {:.3} m/s", e.0 / e.2, e.1 / e.2);
        }
        *e = (0.0, 0.0, 0.0);
    });
    RunResult { mid: mean(2 * n / 5, n / 2), end: mean(4 * n / 5, n), correct, seconds: start.elapsed().as_secs_f64() }
}

/// The forward model's input for ω of option k: ω itself, or with `--fmkin 1` the release
/// state (p_x, p_z, ṗ_x, ṗ_z) of the arm.
fn fm_input(p: &BallParams, kin: bool, k: usize, w: &[f64]) -> Vec<f64> {
    if !kin {
        return w.to_vec();
    }
    let w6: [f64; 6] = std::array::from_fn(|j| w[j]);
    let (pos, vel) = prefhrl_ball::release_state(p, option_of(k), &w6);
    vec![pos[0], pos[1], vel[0], vel[1]]
}

fn option_of(k: usize) -> BallOption {
    if k == 0 { BallOption::Left } else { BallOption::Right }
}

/// Nadaraya–Watson mean of the scores near s (bandwidth 0.5); −∞ without samples within 1.5.
fn nw_value(samples: &[Sample], s: f64) -> f64 {
    let (mut num, mut den) = (0.0, 0.0);
    for x in samples {
        let d = x.context[0] - s;
        if d.abs() < 1.5 {
            let w = (-0.5 * (d / 0.5).powi(2)).exp();
            num += w * x.reward;
            den += w;
        }
    }
    if den > 1e-3 { num / den } else { f64::NEG_INFINITY }
}

fn ranks(a: &[f64]) -> Vec<f64> {
    let mut idx: Vec<usize> = (0..a.len()).collect();
    idx.sort_by(|&i, &j| a[i].total_cmp(&a[j]));
    let mut r = vec![0.0; a.len()];
    for (k, &i) in idx.iter().enumerate() {
        r[i] = k as f64;
    }
    r
}

fn spearman(a: &[f64], b: &[f64]) -> f64 {
    corr(&ranks(a), &ranks(b))
}

fn corr(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len() as f64;
    let (ma, mb) = (a.iter().sum::<f64>() / n, b.iter().sum::<f64>() / n);
    let sab: f64 = a.iter().zip(b).map(|(x, y)| (x - ma) * (y - mb)).sum();
    let saa: f64 = a.iter().map(|x| (x - ma).powi(2)).sum();
    let sbb: f64 = b.iter().map(|y| (y - mb).powi(2)).sum();
    sab / (saa * sbb).sqrt()
}

fn mean_sd(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    let m = v.iter().sum::<f64>() / n;
    let sd = (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0).max(1.0)).sqrt();
    (m, sd)
}

fn main() {
    let k2 = num("--k2", 0.0) > 0.5;
    let relabel = num("--relabel", 1.0).max(1.0) as usize;
    let learner = match word("--learner", "creps").as_str() {
        "creps" => Learner::Creps,
        "ccmaes" => Learner::Ccmaes,
        other => {
            eprintln!("--learner {other}: expected creps or ccmaes");
            std::process::exit(2)
        }
    };
    let score = match word("--score", "true").as_str() {
        "true" => Score::True,
        "pref" => Score::Pref,
        other => {
            eprintln!("--score {other}: expected true or pref");
            std::process::exit(2)
        }
    };
    let oracle_gate = word("--gate", "greedy") == "oracle";
    let ent = num("--ent", f64::INFINITY);
    let min_std = num("--minstd", 0.01);
    let ridge = num("--ridge", 1e-2);
    let parents = num("--parents", 0.0) as usize;
    let st = Settings {
        k2,
        rollouts: num("--rollouts", if k2 { 500.0 } else { 250.0 }) as usize,
        initial: 25,
        every: num("--every", 5.0) as usize,
        window: num("--window", 40.0) as usize,
        relabel,
        radius: { let r = num("--radius", f64::INFINITY); r.is_finite().then_some(r) },
        hindsight: num("--hindsight", 0.0) != 0.0,
        gate_relabel: num("--gaterelabel", 0.0) as usize,
        learner,
        score,
        oracle_gate,
        clamp: num("--clamp", 0.0) > 0.5,
        reps: RepsConfig {
            epsilon: num("--eps", 1.0),
            ridge,
            min_variance: vec![min_std * min_std],
            covariance_correction: CovarianceCorrection::None,
            max_entropy_decrease: ent.is_finite().then_some(ent),
            ..RepsConfig::default()
        },
        cma: CcmaesConfig {
            parents: (parents > 0).then_some(parents),
            ridge: num("--cmaridge", 1e-4),
            min_variance: vec![min_std * min_std],
            sample_multiplicity: num("--mult", relabel as f64),
            ..CcmaesConfig::default()
        },
        virtual_samples: num("--fm", 0.0) as usize,
        virtual_spread: num("--vspread", 1.0),
        exact_model: num("--fmexact", 0.0) > 0.5,
        fm_degree: num("--fmdeg", 0.0) as usize,
        fm_window: num("--fmwindow", 80.0) as usize,
        vctx_real: num("--vctx", 0.0) != 0.0,
        fm_local: num("--fmlocal", 0.0),
        features: num("--features", 10.0) as usize,
        bw: num("--bw", 1.0),
        fm_executed: num("--fmexec", 0.0) > 0.5,
        fm_noise_draws: num("--fmnoise", 0.0) as usize,
        inner: num("--inner", 1.0).max(1.0) as usize,
        fm_kin: num("--fmkin", 0.0) > 0.5,
        gp_legacy: word("--gpfit", "default") == "legacy",
    };
    let seeds = num("--seeds", 8.0) as u64;
    let (mut mids, mut ends, mut corrects, mut secs) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for seed in 1..=seeds {
        let r = run(&st, seed);
        eprintln!("seed {seed}: {:.3} / {:.3}, correct {:.1} %, {:.1} s", r.mid, r.end, 100.0 * r.correct, r.seconds);
        mids.push(r.mid);
        ends.push(r.end);
        corrects.push(r.correct);
        secs.push(r.seconds);
    }
    let (m1, s1) = mean_sd(&mids);
    let (m2, s2) = mean_sd(&ends);
    let (c, cs) = mean_sd(&corrects);
    let (w, ws) = mean_sd(&secs);
    let n = st.rollouts;
    println!(
        "rollouts {}-{}: {m1:.2} ± {s1:.2} | {}-{}: {m2:.2} ± {s2:.2} | correct {:.1} % ± {:.1} | {w:.1} ± {ws:.1} s per run | {} seeds",
        2 * n / 5,
        n / 2,
        4 * n / 5,
        n,
        100.0 * c,
        100.0 * cs,
        seeds
    );
}
