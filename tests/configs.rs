//! Malformed configurations exit 2 with a message naming the field, for both `validate` and
//! `start` (which must not start anything).

use prefhrl_tests::*;

const CASES: &[(&str, &str, &str)] = &[
    ("unknown field", "[orm]\nlambdaa = 0.3\n", "lambdaa"),
    ("unknown table", "[gatting]\nucb_samples = 3\n", "gatting"),
    ("wrong type", "[run]\nseed = \"three\"\n", "run.seed"),
    ("wrong type, float for integer", "[run]\nrollouts = 2.5\n", "run.rollouts"),
    ("negative lambda", "[orm]\nlambda = -0.5\n", "orm.lambda"),
    ("zero rollouts", "[run]\nrollouts = 0\n", "run.rollouts"),
    ("reversed context_range", "[ball]\ncontext_range = [5.0, 2.0]\n", "ball.context_range"),
    ("short context_range", "[ball]\ncontext_range = [1.0]\n", "ball.context_range"),
    ("three options", "[ball]\noptions = 3\n", "ball.options"),
    ("zero epsilon", "[learner]\nepsilon = 0.0\n", "learner.epsilon"),
    ("too many features", "[learner]\nfeatures = 40\n", "learner.features"),
    ("unknown task", "[run]\ntask = \"juggle\"\n", "run.task"),
    ("timeout below interval", "[supervisor]\nheartbeat_interval_ms = 500\nheartbeat_timeout_ms = 100\n", "supervisor.heartbeat_timeout_ms"),
    ("srinivas delta", "[gating.beta]\nkind = \"srinivas\"\ndelta = 2.0\ndomain_size = 10.0\n", "gating.beta.delta"),
    ("unknown oracle mode", "[oracle]\nmode = \"telepathy\"\n", "oracle.mode"),
    ("model iterations on grasp", "[run]\ntask = \"grasp\"\n[learner]\nmodel_iterations = 5\n", "learner.model_iterations"),
    ("zero model samples", "[learner]\nmodel_iterations = 5\nmodel_samples = 0\n", "learner.model_samples"),
    ("tiny forward-model window", "[learner]\nmodel_iterations = 5\n[gating]\nforward_model_window = 4\n", "gating.forward_model_window"),
    ("negative forward-model bandwidth", "[learner]\nmodel_iterations = 5\n[gating]\nforward_model_bandwidth = -1.0\n", "gating.forward_model_bandwidth"),
    ("local forward-model window too large", "[learner]\nmodel_iterations = 5\n[gating]\nforward_model_bandwidth = 0.5\nforward_model_window = 300\n", "gating.forward_model_window"),
    ("model KL tolerance of 1", "[learner]\nmodel_iterations = 5\nmodel_kl_tolerance = 1.0\n", "learner.model_kl_tolerance"),
    ("zero action spread", "[gating]\naction_spread = 0.0\n", "gating.action_spread"),
    ("zero model-mean bandwidth", "[gating]\nmodel_mean_bandwidth = 0.0\n", "gating.model_mean_bandwidth"),
    ("budget quantile above 1", "[orm]\nbudget_quantile = 1.5\n", "orm.budget_quantile"),
    ("negative model-mean prior count", "[gating]\nmodel_mean_prior_count = -2.0\n", "gating.model_mean_prior_count"),
    ("unknown option mean", "[gating]\noption_mean = \"oracle\"\n", "gating.option_mean"),
    ("model option mean on grasp", "[run]\ntask = \"grasp\"\n[gating]\noption_mean = \"model\"\n", "gating.option_mean"),
    ("unknown forward model", "[gating]\nforward_model = \"cubic\"\n", "gating.forward_model"),
    ("ballistic forward model on grasp", "[run]\ntask = \"grasp\"\n[gating]\nforward_model = \"ballistic\"\n", "gating.forward_model"),
    ("local ballistic forward model", "[learner]\nmodel_iterations = 5\n[gating]\nforward_model = \"ballistic\"\nforward_model_bandwidth = 0.5\n", "gating.forward_model"),
    ("max std of the wrong length", "[learner]\nmax_std_per_dim = [0.2, 0.5]\n", "learner.max_std_per_dim"),
    ("max std below the floor", "[learner]\nmin_std = 0.1\nmax_std_per_dim = [0.2, 0.2, 0.2, 0.05, 0.5, 0.5]\n", "learner.max_std_per_dim"),
    ("unknown entropy bound", "[learner]\nmodel_entropy_bound = \"sideways\"\n", "learner.model_entropy_bound"),
    ("unknown model contexts", "[learner]\nmodel_iterations = 5\nmodel_contexts = \"nearby\"\n", "learner.model_contexts"),
    ("seen model outcomes without model iterations", "[learner]\nmodel_iterations = 0\nmodel_outcomes = \"seen\"\n", "learner.model_outcomes"),
    ("all model contexts without model iterations", "[learner]\nmodel_iterations = 0\nmodel_contexts = \"all\"\n", "learner.model_contexts"),
];

#[test]
fn malformed_configs_exit_2_naming_the_field() {
    let dir = temp_dir("configs");
    let mut failures = Vec::new();
    for (i, (what, text, field)) in CASES.iter().enumerate() {
        let path = dir.join(format!("bad{i}.toml"));
        std::fs::write(&path, text).unwrap();
        for cmd in ["validate", "start"] {
            let out = supervisor(&[cmd, path.to_str().unwrap()]);
            let stderr = String::from_utf8_lossy(&out.stderr);
            if out.status.code() != Some(2) || !stderr.contains(field) {
                failures.push(format!("{cmd} / {what}: exit {:?}, stderr: {stderr}", out.status.code()));
            }
        }
    }
    assert!(CASES.len() >= 10);
    assert!(failures.is_empty(), "{}", failures.join("\n"));
    // No run directory was created for any of them.
    assert!(!dir.join("runs").exists());
}

#[test]
fn usage_errors_exit_2() {
    let dir = temp_dir("usage");
    let good = small_config(&dir, 5, "");
    let cases: Vec<Vec<String>> = vec![
        vec!["start".into()],
        vec!["frobnicate".into()],
        vec!["start".into(), good.display().to_string(), "--rollouts".into(), "0".into()],
        vec!["start".into(), good.display().to_string(), "--seed".into(), "minus-one".into()],
        vec!["validate".into(), dir.join("missing.toml").display().to_string()],
        vec!["status".into(), dir.join("no-such-run").display().to_string()],
    ];
    for args in cases {
        let a: Vec<&str> = args.iter().map(String::as_str).collect();
        let out = supervisor(&a);
        assert_eq!(out.status.code(), Some(2), "{a:?}: {}", String::from_utf8_lossy(&out.stderr));
    }
    let out = supervisor(&["start", good.to_str().unwrap(), "--rollouts", "0"]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("run.rollouts"));
    let out = supervisor(&["validate", good.to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
}

/// Every configuration shipped in configs/ is valid (`supervisor validate` exits 0), and the
/// grasp variants differ from their base (configs/grasp_stop17_default.toml, the default of stops
/// 12–17) only in the settings their header names.
#[test]
fn shipped_configs_validate() {
    let dir = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../configs");
    let mut n = 0;
    let levers = dir.join("levers");
    for entry in std::fs::read_dir(&dir).unwrap().chain(std::fs::read_dir(&levers).unwrap()) {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "toml") {
            let out = supervisor(&["validate", path.to_str().unwrap()]);
            assert!(out.status.success(), "{}: {}", path.display(), String::from_utf8_lossy(&out.stderr));
            n += 1;
        }
    }
    assert!(n >= 10, "{n} configs found in {}", dir.display());
    // configs/grasp_fast.toml: grasp_paper.toml with 4 episodes in flight and the ICP cascade.
    let base = prefhrl_config::Config::load(&dir.join("grasp_paper.toml")).unwrap();
    let mut fast = prefhrl_config::Config::load(&dir.join("grasp_fast.toml")).unwrap();
    assert_eq!((fast.run.episodes_in_flight, fast.grasp.icp_prune_keep), (4, 16));
    fast.run.episodes_in_flight = base.run.episodes_in_flight;
    (fast.grasp.icp_prune_keep, fast.grasp.icp_prune_points, fast.grasp.icp_prune_iterations) =
        (base.grasp.icp_prune_keep, base.grasp.icp_prune_points, base.grasp.icp_prune_iterations);
    assert_eq!(format!("{fast:?}"), format!("{base:?}"), "grasp_fast.toml differs from grasp_paper.toml elsewhere");
    levers_differ_from_their_base_only_where_they_say(&dir);
    grasp_configs_differ_from_the_paper_only_where_they_say(&dir);
}

/// configs/grasp_paper.toml is the paper's method (Eq. 18's score alone, every successful
/// grasp's contact part kept, the outcome of docs/TASKS.md); configs/grasp_stop17_default.toml
/// (only the demonstrations' parts, the exact search; the default of stops 12–17) and the grasp
/// levers differ from them only in the settings their headers name; configs/grasp.toml (since
/// session 18) is the lever grasp_deep4_cov_spread0_5.toml, and configs/grasp_person.toml differs
/// from it only in the query settings.
fn grasp_configs_differ_from_the_paper_only_where_they_say(dir: &std::path::Path) {
    use prefhrl_config::{Config, GraspFeatures, GraspOutcome, Task};
    let load = |name: &str| Config::load(&dir.join(name)).unwrap();
    let same = |a: &Config, b: &Config, what: &str| assert_eq!(format!("{a:?}"), format!("{b:?}"), "{what}");
    let paper = load("grasp_paper.toml");
    assert_eq!(paper.run.task, Task::Grasp);
    assert!(paper.gating.icp_gamma > 0.0, "Eq. 18's ICP term");
    assert!(paper.gating.icp_type_margin < 0.0, "no ICP gate: Eq. 18 alone");
    assert!(paper.grasp.learning_parts && paper.grasp.part_keep_margin < 0.0, "every successful grasp's part (the paper's rule)");
    assert_eq!(paper.grasp.outcome, GraspOutcome::Tasks, "the outcome of docs/TASKS.md");
    assert_eq!(paper.grasp.icp_prefilter_source_radius, 0.0);
    assert_eq!(paper.orm.lambda, 0.0, "every pair of subsequent outcomes queried");
    // The default of stops 12-17, the base of every lever below (grasp.toml until session 18).
    let default = load("grasp_stop17_default.toml");
    let mut c = default.clone();
    assert_eq!((c.grasp.learning_parts, c.grasp.icp_part_prefilter), (false, 0));
    (c.grasp.learning_parts, c.grasp.icp_part_prefilter) = (true, paper.grasp.icp_part_prefilter);
    same(&c, &paper, "grasp_stop17_default.toml against grasp_paper.toml");
    // Session 18's default: stop 17's with the deeper pinch demonstrations, half the spread on the
    // robot and the coverage term, i.e. the lever grasp_deep4_cov_spread0_5.toml.
    let new_default = load("grasp.toml");
    same(&new_default, &load("grasp_deep4_cov_spread0_5.toml"), "grasp.toml against grasp_deep4_cov_spread0_5.toml");
    let mut c = new_default.clone();
    assert_eq!((c.grasp.pinch_demo_depth, c.grasp.icp_coverage_weight, c.gating.action_spread), (0.004, 0.25, 0.5));
    (c.grasp.pinch_demo_depth, c.grasp.icp_coverage_weight, c.gating.action_spread) = (0.0, 0.0, 1.0);
    same(&c, &default, "grasp.toml against grasp_stop17_default.toml");
    let mut c = load("grasp_person.toml");
    assert_eq!(c.orm.max_queries, 40);
    c.orm = new_default.orm.clone();
    same(&c, &new_default, "grasp_person.toml against grasp.toml");
    let mut c = load("grasp_std3.toml");
    assert_eq!(c.learner.min_std, 0.003);
    c.learner.min_std = default.learner.min_std;
    same(&c, &load("grasp_gate_frozen_exact.toml"), "grasp_std3.toml against grasp_gate_frozen_exact.toml");
    // Session 13's levers on grasp.toml: the lower level's noise floor and deeper pinch demonstrations.
    let levers13: [(&str, fn(&mut Config)); 5] = [
        ("grasp_std1.toml", |c| c.learner.min_std = 0.001),
        ("grasp_std1_5.toml", |c| c.learner.min_std = 0.0015),
        ("grasp_deep4.toml", |c| c.grasp.pinch_demo_depth = 0.004),
        ("grasp_demo02.toml", |c| c.grasp.pinch_demo_objects = vec![0, 2]),
        ("grasp_deep4_std1_5.toml", |c| (c.grasp.pinch_demo_depth, c.learner.min_std) = (0.004, 0.0015)),
    ];
    for (name, lever) in levers13 {
        let mut expected = default.clone();
        lever(&mut expected);
        assert_ne!(format!("{expected:?}"), format!("{default:?}"), "{name}: the lever changes something");
        same(&load(name), &expected, name);
    }
    // Session 14's levers on grasp.toml: the perceived height in s, the lower level's features on
    // it, and fewer partial clouds per scene.
    let levers14: [(&str, fn(&mut Config)); 5] = [
        ("grasp_height.toml", |c| {
            c.grasp.context_height = true;
            (c.learner.grasp_features, c.learner.height_range, c.learner.height_bandwidth) = (GraspFeatures::Height, [0.02, 0.2], 0.01);
        }),
        ("grasp_height_s.toml", |c| c.grasp.context_height = true),
        ("grasp_height_deep4.toml", |c| {
            (c.grasp.context_height, c.grasp.pinch_demo_depth) = (true, 0.004);
            (c.learner.grasp_features, c.learner.height_range, c.learner.height_bandwidth) = (GraspFeatures::Height, [0.02, 0.2], 0.01);
        }),
        ("grasp_p6.toml", |c| c.grasp.partial_clouds = 6),
        ("grasp_p7.toml", |c| c.grasp.partial_clouds = 7),
    ];
    for (name, lever) in levers14 {
        let mut expected = default.clone();
        lever(&mut expected);
        assert_ne!(format!("{expected:?}"), format!("{default:?}"), "{name}: the lever changes something");
        same(&load(name), &expected, name);
    }
    // Session 15's lever on grasp.toml: the height features with the pinch demonstrated on the
    // small box and the flat block.
    let levers15: [(&str, fn(&mut Config)); 1] = [("grasp_height_demo02.toml", |c| {
        (c.grasp.context_height, c.grasp.pinch_demo_objects) = (true, vec![0, 2]);
        (c.learner.grasp_features, c.learner.height_range, c.learner.height_bandwidth) = (GraspFeatures::Height, [0.02, 0.2], 0.01);
    })];
    for (name, lever) in levers15 {
        let mut expected = default.clone();
        lever(&mut expected);
        assert_ne!(format!("{expected:?}"), format!("{default:?}"), "{name}: the lever changes something");
        same(&load(name), &expected, name);
    }
    // Session 17's levers on grasp.toml: less exploration on the robot (gating.action_spread κ),
    // a final exploitation phase, each alone and with session 13's deeper pinch demonstrations.
    let levers17: [(&str, fn(&mut Config)); 7] = [
        ("grasp_deep4_plan_spread0_5.toml", |c| (c.grasp.pinch_demo_depth, c.grasp.pinch_demo_parts_at_plan, c.gating.action_spread) = (0.004, true, 0.5)),
        ("grasp_spread0_5.toml", |c| c.gating.action_spread = 0.5),
        ("grasp_deep4_spread0_5.toml", |c| (c.grasp.pinch_demo_depth, c.gating.action_spread) = (0.004, 0.5)),
        ("grasp_deep4_spread0_25.toml", |c| (c.grasp.pinch_demo_depth, c.gating.action_spread) = (0.004, 0.25)),
        ("grasp_deep4_spread0_75.toml", |c| (c.grasp.pinch_demo_depth, c.gating.action_spread) = (0.004, 0.75)),
        ("grasp_exploit200.toml", |c| (c.gating.exploit_after, c.gating.exploit_spread) = (200, 0.0)),
        ("grasp_deep4_exploit200.toml", |c| (c.grasp.pinch_demo_depth, c.gating.exploit_after, c.gating.exploit_spread) = (0.004, 200, 0.0)),
    ];
    for (name, lever) in levers17 {
        let mut expected = default.clone();
        lever(&mut expected);
        assert_ne!(format!("{expected:?}"), format!("{default:?}"), "{name}: the lever changes something");
        same(&load(name), &expected, name);
    }
    // Session 18's levers: the ICP prior's coverage term (grasp.icp_coverage_weight).
    let levers18: [(&str, fn(&mut Config)); 1] = [(
        "grasp_deep4_cov_spread0_5.toml",
        |c| (c.grasp.pinch_demo_depth, c.grasp.icp_coverage_weight, c.gating.action_spread) = (0.004, 0.25, 0.5),
    )];
    for (name, lever) in levers18 {
        let mut expected = default.clone();
        lever(&mut expected);
        assert_ne!(format!("{expected:?}"), format!("{default:?}"), "{name}: the lever changes something");
        same(&load(name), &expected, name);
    }
    assert_eq!((default.grasp.icp_coverage_weight, paper.grasp.icp_coverage_weight), (0.0, 0.0), "ICP's own error alone");
    assert_eq!((default.gating.action_spread, default.gating.exploit_after), (1.0, 0), "grasp_stop17_default.toml: the policy itself on every rollout");
    assert_eq!((paper.gating.action_spread, paper.gating.exploit_after), (1.0, 0), "the paper samples the policy");
    assert!(!default.grasp.pinch_demo_parts_at_plan && !paper.grasp.pinch_demo_parts_at_plan);
    assert!(!paper.grasp.context_height && paper.learner.grasp_features == GraspFeatures::Location, "the paper's s: the grasp location alone");
    assert_eq!((paper.grasp.pinch_demo_depth, paper.grasp.pinch_demo_objects.len()), (0.0, 0), "the planner's own pinch demonstrations");
    let levers: [(&str, fn(&mut Config)); 8] = [
        ("grasp_gate.toml", |c| c.gating.icp_type_margin = 0.0),
        ("grasp_frozen.toml", |c| c.grasp.learning_parts = false),
        ("grasp_gate_frozen_exact.toml", |c| (c.gating.icp_type_margin, c.grasp.learning_parts, c.grasp.icp_part_prefilter) = (0.0, false, 0)),
        ("grasp_gate_frozen.toml", |c| (c.gating.icp_type_margin, c.grasp.learning_parts) = (0.0, false)),
        ("grasp_gate_frozen_hand.toml", |c| (c.gating.icp_type_margin, c.grasp.learning_parts, c.grasp.outcome) = (0.0, false, GraspOutcome::Hand)),
        ("grasp_hand.toml", |c| c.grasp.outcome = GraspOutcome::Hand),
        ("grasp_keep.toml", |c| c.grasp.part_keep_margin = 0.0),
        ("grasp_hand_keep.toml", |c| (c.grasp.outcome, c.grasp.part_keep_margin) = (GraspOutcome::Hand, 0.0)),
    ];
    for (name, lever) in levers {
        let mut expected = paper.clone();
        lever(&mut expected);
        assert_ne!(format!("{expected:?}"), format!("{paper:?}"), "{name}: the lever changes something");
        same(&load(name), &expected, name);
    }
}

/// configs/levers/*.toml (issue 11's rows in docs/RESULTS.md): each differs from its base only
/// in the settings its header names.
fn levers_differ_from_their_base_only_where_they_say(dir: &std::path::Path) {
    use prefhrl_config::{BetaConfig, Config, EntropyBound, ForwardModelKind, MeanCount, MeanShrinkage, ModelContexts, ModelDual, ModelOutcomes, ModelReward, QueryInformation, QueryPair, QuestionTrend, UcbDraws};
    let same = |a: &Config, b: &Config, what: &str| assert_eq!(format!("{a:?}"), format!("{b:?}"), "{what}");
    // Stop 16: the default (since session 18 levers/stop17_default.toml) is levers/speed_exact.toml (the default before it) with the Newton
    // temperature search and the tabulated R̄; every lever below was built on the default before
    // stop 16, so "ball_throw.toml" below means levers/speed_exact.toml.
    let speed_exact = Config::load(&dir.join("levers/speed_exact.toml")).unwrap();
    let mut c = Config::load(&dir.join("levers/stop17_default.toml")).unwrap();
    assert_eq!((c.learner.model_dual, c.learner.model_reward), (ModelDual::Newton, ModelReward::Table));
    (c.learner.model_dual, c.learner.model_reward) = (ModelDual::Bracket, ModelReward::Exact);
    same(&c, &speed_exact, "levers/stop17_default.toml against levers/speed_exact.toml");
    // Session 18: levers/speed_by_context.toml is stop 17's default with the model iterations'
    // dual summed per context.
    let mut c = Config::load(&dir.join("levers/speed_by_context.toml")).unwrap();
    assert_eq!(c.learner.model_dual, ModelDual::NewtonByContext);
    c.learner.model_dual = ModelDual::Newton;
    same(&c, &Config::load(&dir.join("levers/stop17_default.toml")).unwrap(), "levers/speed_by_context.toml against levers/stop17_default.toml");
    // Session 18's default: stop 17's with the by-context dual, the same as the lever above.
    let mut c = Config::load(&dir.join("ball_throw.toml")).unwrap();
    assert_eq!(c.learner.model_dual, ModelDual::NewtonByContext);
    assert_eq!(format!("{c:?}"), format!("{:?}", Config::load(&dir.join("levers/speed_by_context.toml")).unwrap()), "ball_throw.toml against levers/speed_by_context.toml");
    c.learner.model_dual = ModelDual::Newton;
    same(&c, &Config::load(&dir.join("levers/stop17_default.toml")).unwrap(), "ball_throw.toml against levers/stop17_default.toml");
    let mut c = Config::load(&dir.join("levers/speed_newton.toml")).unwrap();
    assert_eq!((c.learner.model_dual, c.learner.model_reward), (ModelDual::Newton, ModelReward::Exact));
    c.learner.model_dual = ModelDual::Bracket;
    same(&c, &speed_exact, "levers/speed_newton.toml against levers/speed_exact.toml");
    let load = |name: &str| Config::load(&dir.join(if name == "ball_throw.toml" { "levers/speed_exact.toml" } else { name })).unwrap();
    let (default, previous) = (load("ball_throw.toml"), load("levers/previous_default.toml"));
    let mut c = load("levers/local_model.toml");
    assert_eq!(c.gating.forward_model_bandwidth, 0.5);
    c.gating.forward_model_bandwidth = previous.gating.forward_model_bandwidth;
    same(&c, &previous, "levers/local_model.toml");
    let mut c = load("levers/prior_count.toml");
    assert_eq!(c.gating.model_mean_prior_count, 2.0);
    c.gating.model_mean_prior_count = previous.gating.model_mean_prior_count;
    same(&c, &previous, "levers/prior_count.toml");
    let mut c = load("levers/prior_count_fast.toml");
    assert_eq!((c.gating.model_mean_prior_count, c.learner.model_iterations, c.learner.model_kl_tolerance, c.learner.model_inner_tolerance), (2.0, 10, 0.05, 1e-6));
    c.gating.model_mean_prior_count = previous.gating.model_mean_prior_count;
    (c.learner.model_iterations, c.learner.model_kl_tolerance, c.learner.model_inner_tolerance) =
        (previous.learner.model_iterations, previous.learner.model_kl_tolerance, previous.learner.model_inner_tolerance);
    same(&c, &previous, "levers/prior_count_fast.toml");
    // The default of stop 11 is prior_count_fast with the action spread 0.5.
    let stop11 = load("levers/stop11_default.toml");
    let mut c = stop11.clone();
    assert_eq!(c.gating.action_spread, 0.5);
    c.gating.action_spread = 1.0;
    same(&c, &load("levers/prior_count_fast.toml"), "levers/stop11_default.toml against levers/prior_count_fast.toml");
    let mut c = load("levers/spread_0.25.toml");
    assert_eq!(c.gating.action_spread, 0.25);
    c.gating.action_spread = stop11.gating.action_spread;
    same(&c, &stop11, "levers/spread_0.25.toml");
    let mut c = load("levers/spread_full.toml");
    assert_eq!((c.learner.model_iterations, c.learner.model_kl_tolerance, c.learner.model_inner_tolerance), (20, 1e-3, 1e-10));
    (c.learner.model_iterations, c.learner.model_kl_tolerance, c.learner.model_inner_tolerance) =
        (stop11.learner.model_iterations, stop11.learner.model_kl_tolerance, stop11.learner.model_inner_tolerance);
    same(&c, &stop11, "levers/spread_full.toml");
    // Stop 12: the linear kernel, then the informative pairs, then 20 tight model iterations.
    let mut c = load("levers/linear_kernel.toml");
    assert_eq!((c.orm.linear_kernel, c.orm.lengthscale_span_bounds), (true, [0.01, 1.0]));
    (c.orm.linear_kernel, c.orm.lengthscale_span_bounds) = (stop11.orm.linear_kernel, stop11.orm.lengthscale_span_bounds);
    same(&c, &stop11, "levers/linear_kernel.toml");
    let linear = load("levers/linear_kernel.toml");
    let mut c = load("levers/informative_pairs.toml");
    assert_eq!((c.orm.pair, c.orm.information), (QueryPair::MostInformative, QueryInformation::Predictive));
    (c.orm.pair, c.orm.information) = (linear.orm.pair, linear.orm.information);
    same(&c, &linear, "levers/informative_pairs.toml");
    let mut c = load("levers/informative_pairs_se.toml");
    assert_eq!((c.orm.pair, c.orm.information), (QueryPair::MostInformative, QueryInformation::Predictive));
    (c.orm.pair, c.orm.information) = (stop11.orm.pair, stop11.orm.information);
    same(&c, &stop11, "levers/informative_pairs_se.toml");
    let mut c = load("levers/stop12_default.toml");
    assert_eq!((c.learner.model_iterations, c.learner.model_kl_tolerance, c.learner.model_inner_tolerance), (20, 1e-3, 1e-10));
    (c.learner.model_iterations, c.learner.model_kl_tolerance, c.learner.model_inner_tolerance) = (10, 0.05, 1e-6);
    same(&c, &load("levers/informative_pairs.toml"), "levers/stop12_default.toml against levers/informative_pairs.toml");
    let stop13 = load("levers/stop13_default.toml");
    let mut c = stop13.clone();
    assert_eq!((c.orm.question_trend_std, c.orm.question_trend), (4.0, QuestionTrend::Floor));
    c.orm.question_trend_std = 0.0;
    same(&c, &load("levers/stop12_default.toml"), "levers/stop13_default.toml against levers/stop12_default.toml");
    // Stop 15: the default is stop 14's with the SE length-scales at least 0.2 × the outcome span
    // and the linear slopes' prior std at least 3 σ_h per span; each lever is stop 14's default
    // with what its header names.
    let stop14 = load("levers/stop14_default.toml");
    let mut c = default.clone();
    assert_eq!((c.orm.lengthscale_span_bounds, c.orm.linear_slope_floor), ([0.2, 1.0], 3.0));
    (c.orm.lengthscale_span_bounds, c.orm.linear_slope_floor) = (stop14.orm.lengthscale_span_bounds, stop14.orm.linear_slope_floor);
    same(&c, &stop14, "ball_throw.toml against levers/stop14_default.toml");
    for (lever, bounds, floor) in [
        ("levers/smooth_se.toml", [0.2, 1.0], None),
        ("levers/smooth_se_0.1.toml", [0.1, 1.0], None),
        ("levers/smooth_se_0.4.toml", [0.4, 1.0], None),
        ("levers/slope_floor3.toml", [0.01, 1.0], Some(3.0)),
        ("levers/smooth_se_slope_floor.toml", [0.2, 1.0], Some(0.3)),
        ("levers/smooth_se_slope_floor10.toml", [0.2, 1.0], Some(10.0)),
        ("levers/smooth_se1_slope_floor3.toml", [1.0, 1.0], Some(3.0)),
    ] {
        let mut c = load(lever);
        assert_eq!((c.orm.lengthscale_span_bounds, c.orm.linear_slope_floor), (bounds, floor.unwrap_or(stop14.orm.linear_slope_floor)), "{lever}");
        (c.orm.lengthscale_span_bounds, c.orm.linear_slope_floor) = (stop14.orm.lengthscale_span_bounds, stop14.orm.linear_slope_floor);
        same(&c, &stop14, &format!("{lever} against levers/stop14_default.toml"));
    }
    let mut c = load("levers/person_lambda_0.3.toml");
    assert_eq!((c.run.rollouts, c.orm.max_queries), (500, 40));
    let lambda03 = load("levers/stop15_lambda_0.3.toml");
    (c.run.rollouts, c.orm.max_queries) = (lambda03.run.rollouts, lambda03.orm.max_queries);
    same(&c, &lambda03, "levers/person_lambda_0.3.toml against levers/stop15_lambda_0.3.toml");
    let mut c = load("levers/person_paced.toml");
    assert_eq!((c.orm.max_queries, c.orm.pace_queries), (40, true));
    (c.orm.max_queries, c.orm.pace_queries) = (default.orm.max_queries, default.orm.pace_queries);
    same(&c, &default, "levers/person_paced.toml against ball_throw.toml");
    let mut c = load("levers/person_paced_bootstrap.toml");
    assert_eq!(c.orm.bootstrap_queries, 8);
    c.orm.bootstrap_queries = default.orm.bootstrap_queries;
    same(&c, &load("levers/person_paced.toml"), "levers/person_paced_bootstrap.toml against levers/person_paced.toml");
    let mut c = load("levers/ballistic_cap_person_bounds.toml");
    let person = load("levers/ballistic_cap_person.toml");
    assert_eq!((c.orm.lengthscale_span_bounds, c.orm.linear_slope_floor), ([0.2, 1.0], 3.0));
    (c.orm.lengthscale_span_bounds, c.orm.linear_slope_floor) = (person.orm.lengthscale_span_bounds, person.orm.linear_slope_floor);
    same(&c, &person, "levers/ballistic_cap_person_bounds.toml against levers/ballistic_cap_person.toml");
    // learner.model_outcomes levers: (lever, base, the lever's value, the base's value).
    use ModelOutcomes::{Answered, Any, Seen};
    for (lever, base, value, base_value) in [
        ("levers/seen.toml", "ball_throw.toml", Seen, Any),
        ("levers/person_paced_seen.toml", "levers/person_paced.toml", Seen, Any),
        ("levers/person_paced_bootstrap_seen.toml", "levers/person_paced_bootstrap.toml", Seen, Any),
        ("levers/lambda_0.3_answered.toml", "levers/stop15_lambda_0.3.toml", Answered, Seen),
        ("levers/lambda_0.5_answered.toml", "levers/stop15_lambda_0.5.toml", Answered, Seen),
        ("levers/lambda_0.9_answered.toml", "levers/stop15_lambda_0.9.toml", Answered, Seen),
        ("levers/person_lambda_0.3_answered.toml", "levers/person_lambda_0.3.toml", Answered, Seen),
        ("levers/person_paced_answered.toml", "levers/person_paced_seen.toml", Answered, Seen),
    ] {
        let mut c = load(lever);
        assert_eq!(c.learner.model_outcomes, value, "{lever}");
        c.learner.model_outcomes = base_value;
        same(&c, &load(base), &format!("{lever} against {base}"));
    }
    let mut c = load("levers/all_contexts.toml");
    assert_eq!(c.learner.model_contexts, ModelContexts::All);
    c.learner.model_contexts = ModelContexts::Own;
    same(&c, &default, "levers/all_contexts.toml against ball_throw.toml");
    // Stop 14: its default was stop 13's with the ballistic forward model and the variance
    // ceiling; each lever differs from its base in what its header names.
    let cap = vec![0.2, 0.2, 0.2, 0.5, 0.5, 0.5];
    let mut c = stop14.clone();
    assert_eq!((c.gating.forward_model, &c.learner.max_std_per_dim), (ForwardModelKind::Ballistic, &cap));
    (c.gating.forward_model, c.learner.max_std_per_dim) = (ForwardModelKind::Quadratic, Vec::new());
    same(&c, &stop13, "levers/stop14_default.toml against levers/stop13_default.toml");
    let mut c = load("levers/ballistic.toml");
    assert_eq!(c.gating.forward_model, ForwardModelKind::Ballistic);
    c.gating.forward_model = ForwardModelKind::Quadratic;
    same(&c, &stop13, "levers/ballistic.toml against levers/stop13_default.toml");
    let mut c = load("levers/cap.toml");
    assert_eq!(c.learner.max_std_per_dim, cap);
    c.learner.max_std_per_dim = Vec::new();
    same(&c, &stop13, "levers/cap.toml against levers/stop13_default.toml");
    let mut c = load("levers/cap_half.toml");
    assert_eq!(c.learner.max_std_per_dim, vec![0.1, 0.1, 0.1, 0.25, 0.25, 0.25]);
    c.learner.max_std_per_dim = cap.clone();
    same(&c, &stop14, "levers/cap_half.toml against levers/stop14_default.toml");
    let mut c = load("levers/trend8.toml");
    assert_eq!(c.orm.question_trend_std, 8.0);
    c.orm.question_trend_std = stop14.orm.question_trend_std;
    same(&c, &stop14, "levers/trend8.toml against levers/stop14_default.toml");
    let mut c = load("levers/slope_floor.toml");
    assert_eq!(c.orm.linear_slope_floor, 0.3);
    c.orm.linear_slope_floor = stop14.orm.linear_slope_floor;
    same(&c, &stop14, "levers/slope_floor.toml against levers/stop14_default.toml");
    let mut c = load("levers/ballistic_cap_sp0.toml");
    assert_eq!(c.orm.pool_spread, 0);
    c.orm.pool_spread = stop14.orm.pool_spread;
    same(&c, &stop14, "levers/ballistic_cap_sp0.toml against levers/stop14_default.toml");
    for (lever, base) in [("levers/ballistic_tp.toml", "levers/ballistic.toml"), ("levers/ballistic_true_reward_tp.toml", "levers/ballistic_true_reward.toml")] {
        let mut c = load(lever);
        assert_eq!(c.learner.model_entropy_bound, EntropyBound::TowardsPrevious);
        c.learner.model_entropy_bound = EntropyBound::Uniform;
        same(&c, &load(base), &format!("{lever} against {base}"));
    }
    for g in ["0.5", "1.0"] {
        for base in ["levers/ballistic_tp", "levers/ballistic_true_reward_tp"] {
            let lever = format!("{base}_g{g}.toml");
            let mut c = load(&lever);
            assert_eq!(c.learner.model_max_entropy_decrease, g.parse::<f64>().unwrap());
            c.learner.model_max_entropy_decrease = 0.2;
            same(&c, &load(&format!("{base}.toml")), &lever);
        }
    }
    let mut c = load("levers/ballistic_true_reward.toml");
    assert!(c.gating.true_reward_targets);
    c.gating.true_reward_targets = false;
    same(&c, &load("levers/ballistic.toml"), "levers/ballistic_true_reward.toml against levers/ballistic.toml");
    // Stop 14's λ configs are kept as levers/stop14_lambda_*; stop 15's are those with the
    // ballistic model, the ceiling and the default's reward-model bounds.
    for base in ["levers/stop14_lambda_0.3", "levers/stop14_lambda_0.5", "levers/stop14_lambda_0.9", "levers/stop15_person"] {
        let name = base.trim_start_matches("levers/stop14_").trim_start_matches("levers/stop15_");
        let lever = format!("levers/ballistic_cap_{name}.toml");
        let mut c = load(&lever);
        assert_eq!((c.gating.forward_model, &c.learner.max_std_per_dim), (ForwardModelKind::Ballistic, &cap));
        (c.gating.forward_model, c.learner.max_std_per_dim) = (ForwardModelKind::Quadratic, Vec::new());
        same(&c, &load(&format!("{base}.toml")), &lever);
        if name.starts_with("lambda") {
            let mut c = load(&format!("levers/stop15_{name}.toml"));
            assert_eq!((c.orm.lengthscale_span_bounds, c.orm.linear_slope_floor, c.learner.model_outcomes), ([0.2, 1.0], 3.0, ModelOutcomes::Seen));
            (c.orm.lengthscale_span_bounds, c.orm.linear_slope_floor, c.learner.model_outcomes) = ([0.05, 1.0], stop14.orm.linear_slope_floor, ModelOutcomes::Any);
            same(&c, &load(&lever), &format!("levers/stop15_{name}.toml against {lever}"));
        }
    }
    // Session 16's few-answer settings (issue 12): (config or lever, its base, and the lever's
    // orm.linear_slope_ceiling, orm.query_outside_answers, learner.model_outcomes,
    // learner.model_outcome_margin, learner.model_trend_penalty).
    let few: [(&str, &str, f64, f64, ModelOutcomes, f64, f64); 19] = [
        ("ball_throw_lambda_0.3", "levers/stop15_lambda_0.3", 30.0, 0.0, Seen, 0.0, 0.0),
        ("ball_throw_lambda_0.5", "levers/stop15_lambda_0.5", 30.0, 0.0, Seen, 0.0, 0.0),
        ("ball_throw_lambda_0.9", "levers/stop15_lambda_0.9", 30.0, 0.2, Answered, 0.25, 0.0),
        ("ball_throw_person", "levers/person_paced_answered", 30.0, 0.0, Answered, 0.0, 0.0),
        ("levers/lambda_0.3_ceiling10", "levers/stop15_lambda_0.3", 10.0, 0.0, Seen, 0.0, 0.0),
        ("levers/lambda_0.9_ceiling10", "levers/stop15_lambda_0.9", 10.0, 0.0, Seen, 0.0, 0.0),
        ("levers/lambda_0.9_ceiling30", "levers/stop15_lambda_0.9", 30.0, 0.0, Seen, 0.0, 0.0),
        ("levers/lambda_0.9_outside_seen", "levers/lambda_0.9_ceiling30", 30.0, 0.25, Seen, 0.0, 0.0),
        ("levers/lambda_0.9_margin_outside0.1", "ball_throw_lambda_0.9", 30.0, 0.1, Answered, 0.25, 0.0),
        ("levers/lambda_0.9_margin0.5_outside0.25", "ball_throw_lambda_0.9", 30.0, 0.25, Answered, 0.5, 0.0),
        ("levers/lambda_0.9_margin0.15_outside0.1", "ball_throw_lambda_0.9", 30.0, 0.1, Answered, 0.15, 0.0),
        ("levers/lambda_0.9_trend_penalty1", "levers/lambda_0.9_ceiling30", 30.0, 0.0, Seen, 0.0, 1.0),
        ("levers/lambda_0.9_trend_penalty2", "levers/lambda_0.9_ceiling30", 30.0, 0.0, Seen, 0.0, 2.0),
        ("levers/lambda_0.9_margin_trend_penalty1", "ball_throw_lambda_0.9", 30.0, 0.2, Answered, 0.25, 1.0),
        ("levers/lambda_0.3_margin", "ball_throw_lambda_0.3", 30.0, 0.2, Answered, 0.25, 0.0),
        ("levers/lambda_0.5_margin", "ball_throw_lambda_0.5", 30.0, 0.2, Answered, 0.25, 0.0),
        ("levers/person_seen_outside", "ball_throw_person", 30.0, 0.25, Seen, 0.0, 0.0),
        ("levers/person_margin", "ball_throw_person", 30.0, 0.0, Answered, 0.25, 0.0),
        ("levers/person_trend_penalty1", "ball_throw_person", 30.0, 0.0, Answered, 0.0, 1.0),
    ];
    for (name, base, ceiling, outside, outcomes, margin, penalty) in few {
        let (config, base_file) = (format!("{name}.toml"), format!("{base}.toml"));
        let mut c = load(&config);
        let b = load(&base_file);
        let fields = |c: &Config| (c.orm.linear_slope_ceiling, c.orm.query_outside_answers, c.learner.model_outcomes, c.learner.model_outcome_margin, c.learner.model_trend_penalty);
        assert_eq!(fields(&c), (ceiling, outside, outcomes, margin, penalty), "{config}");
        assert_ne!(fields(&c), fields(&b), "{config} and {base_file} do not differ");
        (c.orm.linear_slope_ceiling, c.orm.query_outside_answers, c.learner.model_outcomes, c.learner.model_outcome_margin, c.learner.model_trend_penalty) = fields(&b);
        same(&c, &b, &format!("{config} against {base_file}"));
    }
    let mut c = load("levers/warm_eta.toml");
    assert!(c.learner.model_warm_eta);
    c.learner.model_warm_eta = false;
    same(&c, &load("levers/stop12_default.toml"), "levers/warm_eta.toml against levers/stop12_default.toml");
    // Session 15's speed levers (the wall-time bar): stop 14's default with fewer model
    // iterations, fewer model samples and/or the warm-started temperature search.
    let speed: [(&str, u32, u32, bool); 8] = [
        ("levers/speed_10x500.toml", 10, 500, false),
        ("levers/speed_10x400.toml", 10, 400, false),
        ("levers/speed_8x500.toml", 8, 500, false),
        ("levers/speed_5x1000.toml", 5, 1000, false),
        ("levers/speed_5x500.toml", 5, 500, false),
        ("levers/speed_warm.toml", 20, 1000, true),
        ("levers/speed_warm_500.toml", 20, 500, true),
        ("levers/speed_warm_10x500.toml", 10, 500, true),
    ];
    for (lever, iterations, samples, warm) in speed {
        let mut c = load(lever);
        assert_eq!((c.learner.model_iterations, c.learner.model_samples, c.learner.model_warm_eta), (iterations, samples, warm), "{lever}");
        (c.learner.model_iterations, c.learner.model_samples, c.learner.model_warm_eta) = (stop14.learner.model_iterations, stop14.learner.model_samples, stop14.learner.model_warm_eta);
        same(&c, &stop14, &format!("{lever} against levers/stop14_default.toml"));
    }
    // Session 16's context levers (issue 11): the default with learner.model_contexts = "near".
    // Sessions 16-18's levers were measured on stop 17's default.
    let current = Config::load(&dir.join("levers/stop17_default.toml")).unwrap();
    for (lever, reach) in [("levers/near_contexts.toml", 0.5), ("levers/near_contexts_1.0.toml", 1.0)] {
        let mut c = load(lever);
        assert_eq!((c.learner.model_contexts, c.learner.model_context_reach), (ModelContexts::Near, reach), "{lever}");
        (c.learner.model_contexts, c.learner.model_context_reach) = (current.learner.model_contexts, current.learner.model_context_reach);
        same(&c, &current, &format!("{lever} against ball_throw.toml"));
    }
    // Session 17's option-choice levers (issue 11): the default with one gating field changed.
    for lever in ["option_count_all", "option_draws_executed", "option_mean_draws_100", "option_ucb_samples_100", "option_prior_count_0"] {
        let mut c = load(&format!("levers/{lever}.toml"));
        let g = &mut c.gating;
        let stated = match lever {
            "option_count_all" => std::mem::replace(&mut g.model_mean_count, current.gating.model_mean_count) == MeanCount::All,
            "option_draws_executed" => std::mem::replace(&mut g.ucb_draws, current.gating.ucb_draws) == UcbDraws::Executed,
            "option_mean_draws_100" => std::mem::replace(&mut g.model_mean_draws, current.gating.model_mean_draws) == 100,
            "option_ucb_samples_100" => std::mem::replace(&mut g.ucb_samples, current.gating.ucb_samples) == 100,
            _ => std::mem::replace(&mut g.model_mean_prior_count, current.gating.model_mean_prior_count) == 0.0,
        };
        assert!(stated, "{lever}: the lever's field does not hold the stated value");
        same(&c, &current, &format!("{lever} against ball_throw.toml"));
    }
    // Session 18's option-choice levers (issue 11): the reach of the model mean and the form of
    // its shrinkage; each lever's stated fields put back, the rest is the default.
    for (lever, draws, reach, spread, prior, shrinkage) in [
        ("option_reach3", 100, 3, 1.0, 2.0, MeanShrinkage::Count),
        ("option_reach3_wide", 100, 3, 2.0, 2.0, MeanShrinkage::Count),
        ("option_reach3_wide_n0", 100, 3, 2.0, 0.0, MeanShrinkage::Count),
        ("option_shrink_exp", 0, 0, 1.0, 2.0, MeanShrinkage::Exponential),
        ("option_shrink_exp4", 0, 0, 1.0, 4.0, MeanShrinkage::Exponential),
    ] {
        let mut c = load(&format!("levers/{lever}.toml"));
        let g = &mut c.gating;
        assert_eq!(
            (g.model_mean_draws, g.model_mean_reach, g.model_mean_reach_spread, g.model_mean_prior_count, g.model_mean_shrinkage),
            (draws, reach, spread, prior, shrinkage),
            "{lever}: the lever's fields do not hold the stated values"
        );
        let d = &current.gating;
        (g.model_mean_draws, g.model_mean_reach, g.model_mean_reach_spread, g.model_mean_prior_count, g.model_mean_shrinkage) =
            (d.model_mean_draws, d.model_mean_reach, d.model_mean_reach_spread, d.model_mean_prior_count, d.model_mean_shrinkage);
        same(&c, &current, &format!("{lever} against ball_throw.toml"));
    }
    for (lever, beta) in [("option_beta0.1", 0.1), ("option_beta0", 0.0)] {
        let mut c = load(&format!("levers/{lever}.toml"));
        assert_eq!(c.gating.beta, BetaConfig::Constant { value: beta }, "{lever}");
        c.gating.beta = current.gating.beta.clone();
        same(&c, &current, &format!("{lever} against ball_throw.toml"));
    }
    // Session 17's person levers (issue 12): the person config with orm.budget_quantile.
    let person = Config::load(&dir.join("ball_throw_person.toml")).unwrap();
    for (lever, q) in [("levers/person_budget_quantile_0.5.toml", 0.5), ("levers/person_budget_quantile_0.75.toml", 0.75)] {
        let mut c = load(lever);
        assert_eq!(c.orm.budget_quantile, q, "{lever}");
        c.orm.budget_quantile = person.orm.budget_quantile;
        same(&c, &person, &format!("{lever} against ball_throw_person.toml"));
    }
    // The true-reward reference follows the default itself (not speed_exact).
    let mut c = load("ball_throw_true_reward.toml");
    assert!(c.gating.true_reward_targets);
    c.gating.true_reward_targets = false;
    same(&c, &Config::load(&dir.join("ball_throw.toml")).unwrap(), "ball_throw_true_reward.toml against ball_throw.toml");
}
