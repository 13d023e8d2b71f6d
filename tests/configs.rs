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
    ("negative model-mean prior count", "[gating]\nmodel_mean_prior_count = -2.0\n", "gating.model_mean_prior_count"),
    ("unknown option mean", "[gating]\noption_mean = \"oracle\"\n", "gating.option_mean"),
    ("model option mean on grasp", "[run]\ntask = \"grasp\"\n[gating]\noption_mean = \"model\"\n", "gating.option_mean"),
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
/// grasp variants differ from configs/grasp.toml only in the settings their header names.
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
    // configs/grasp_fast.toml: grasp.toml with 4 episodes in flight and the ICP cascade.
    let base = prefhrl_config::Config::load(&dir.join("grasp.toml")).unwrap();
    let mut fast = prefhrl_config::Config::load(&dir.join("grasp_fast.toml")).unwrap();
    assert_eq!((fast.run.episodes_in_flight, fast.grasp.icp_prune_keep), (4, 16));
    fast.run.episodes_in_flight = base.run.episodes_in_flight;
    (fast.grasp.icp_prune_keep, fast.grasp.icp_prune_points, fast.grasp.icp_prune_iterations) =
        (base.grasp.icp_prune_keep, base.grasp.icp_prune_points, base.grasp.icp_prune_iterations);
    assert_eq!(format!("{fast:?}"), format!("{base:?}"), "grasp_fast.toml differs from grasp.toml elsewhere");
    levers_differ_from_their_base_only_where_they_say(&dir);
}

/// configs/levers/*.toml (issue 11's rows in docs/RESULTS.md): each differs from its base only
/// in the settings its header names.
fn levers_differ_from_their_base_only_where_they_say(dir: &std::path::Path) {
    use prefhrl_config::{Config, QueryInformation, QueryPair};
    let load = |name: &str| Config::load(&dir.join(name)).unwrap();
    let same = |a: &Config, b: &Config, what: &str| assert_eq!(format!("{a:?}"), format!("{b:?}"), "{what}");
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
    let mut c = default.clone();
    assert_eq!((c.learner.model_iterations, c.learner.model_kl_tolerance, c.learner.model_inner_tolerance), (20, 1e-3, 1e-10));
    (c.learner.model_iterations, c.learner.model_kl_tolerance, c.learner.model_inner_tolerance) = (10, 0.05, 1e-6);
    same(&c, &load("levers/informative_pairs.toml"), "ball_throw.toml against levers/informative_pairs.toml");
}
