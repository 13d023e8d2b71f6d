//! The crate map of docs/ARCHITECTURE.md, checked against the real dependency graph
//! (`cargo metadata`): a process crate never depends on another process crate (only the
//! in-process runner and the end-to-end tests, the top of the graph, depend on them); the maths crates reach
//! neither iceoryx2 nor the protocol; the protocol needs only iceoryx2's derive crate, not its
//! runtime; the supervisor links no simulator, no ICP and no GP.

use std::collections::{BTreeMap, BTreeSet};
use std::process::Command;

use serde_json::Value;

/// The process crates (one OS process each).
const PROCESSES: &[&str] =
    &["prefhrl-physics", "prefhrl-perception", "prefhrl-gating", "prefhrl-orm", "prefhrl-learner", "prefhrl-oracle", "prefhrl-supervisor"];
/// The in-process runner and the end-to-end tests: the crates above the process crates, the
/// only ones allowed to depend on them.
const TOP: &[&str] = &["prefhrl-inproc", "prefhrl-tests"];
/// The maths crates: no IPC types, no messages.
const MATHS: &[&str] = &["prefhrl-gp", "prefhrl-prefgp", "prefhrl-reps", "prefhrl-icp"];

/// Package name → (normal and build dependencies, dev dependencies), from the resolved graph.
struct Graph {
    names: BTreeMap<String, String>,
    normal: BTreeMap<String, BTreeSet<String>>,
    dev: BTreeMap<String, BTreeSet<String>>,
    workspace: BTreeSet<String>,
    /// Workspace packages whose manifest lies under `processes/`.
    under_processes: BTreeSet<String>,
}

impl Graph {
    fn load() -> Graph {
        let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
        let manifest = concat!(env!("CARGO_MANIFEST_DIR"), "/../Cargo.toml");
        // The host's graph only: what builds here (and no download of other platforms' crates).
        let host = Command::new("rustc").arg("-vV").output().expect("rustc -vV runs");
        let host = String::from_utf8_lossy(&host.stdout).lines().find_map(|l| l.strip_prefix("host: ").map(str::to_string)).expect("rustc names its host");
        let out = Command::new(cargo)
            .args(["metadata", "--format-version", "1", "--offline", "--filter-platform", &host, "--manifest-path", manifest])
            .output()
            .expect("cargo metadata runs");
        assert!(out.status.success(), "cargo metadata failed: {}", String::from_utf8_lossy(&out.stderr));
        let meta: Value = serde_json::from_slice(&out.stdout).expect("cargo metadata prints JSON");
        let mut names = BTreeMap::new();
        let processes_dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("repository root").join("processes");
        let mut under_processes = BTreeSet::new();
        for p in meta["packages"].as_array().expect("packages") {
            let name = p["name"].as_str().unwrap().to_string();
            if p["manifest_path"].as_str().is_some_and(|m| std::path::Path::new(m).starts_with(&processes_dir)) {
                under_processes.insert(name.clone());
            }
            names.insert(p["id"].as_str().unwrap().to_string(), name);
        }
        let workspace = meta["workspace_members"].as_array().unwrap().iter().map(|id| names[id.as_str().unwrap()].clone()).collect();
        let (mut normal, mut dev) = (BTreeMap::new(), BTreeMap::new());
        for node in meta["resolve"]["nodes"].as_array().expect("resolve nodes") {
            let from = names[node["id"].as_str().unwrap()].clone();
            let (n, d): (&mut BTreeSet<String>, &mut BTreeSet<String>) =
                (normal.entry(from.clone()).or_default(), dev.entry(from).or_default());
            for dep in node["deps"].as_array().unwrap() {
                let to = names[dep["pkg"].as_str().unwrap()].clone();
                for kind in dep["dep_kinds"].as_array().unwrap() {
                    if kind["kind"].as_str() == Some("dev") {
                        d.insert(to.clone());
                    } else {
                        n.insert(to.clone());
                    }
                }
            }
        }
        Graph { names, normal, dev, workspace, under_processes }
    }

    /// Every package `root` links (normal and build dependencies, transitively).
    fn closure(&self, root: &str) -> BTreeSet<String> {
        let mut seen = BTreeSet::new();
        let mut stack = vec![root.to_string()];
        while let Some(p) = stack.pop() {
            for d in self.normal.get(&p).into_iter().flatten() {
                if seen.insert(d.clone()) {
                    stack.push(d.clone());
                }
            }
        }
        seen
    }

    /// Direct dependencies of every kind.
    fn direct(&self, p: &str) -> BTreeSet<String> {
        self.normal.get(p).into_iter().chain(self.dev.get(p)).flatten().cloned().collect()
    }
}

#[test]
fn the_crate_map_holds() {
    let g = Graph::load();
    assert!(g.names.len() > 50, "cargo metadata listed only {} packages", g.names.len());
    for p in PROCESSES.iter().chain(MATHS).chain(TOP).chain([&"prefhrl-protocol"]) {
        assert!(g.workspace.contains(*p), "{p} is not a workspace member: update this test and the crate map");
    }
    let mut offences = Vec::new();
    // processes/ holds the process crates and nothing else (the runner lives in tests/inproc).
    for p in &g.under_processes {
        if !PROCESSES.contains(&p.as_str()) {
            offences.push(format!("{p} lies under processes/ but is not a process crate"));
        }
    }
    for p in &g.workspace {
        if TOP.contains(&p.as_str()) {
            continue;
        }
        for d in g.direct(p) {
            if PROCESSES.contains(&d.as_str()) {
                offences.push(format!("{p} depends on the process crate {d}"));
            }
        }
    }
    for m in MATHS {
        for d in g.closure(m).iter().chain(&g.direct(m)) {
            if d.starts_with("iceoryx2") || d == "prefhrl-protocol" || d == "prefhrl-runtime" {
                offences.push(format!("maths crate {m} depends on {d}"));
            }
        }
    }
    let protocol = g.closure("prefhrl-protocol");
    if protocol.contains("iceoryx2") {
        offences.push("prefhrl-protocol links the iceoryx2 runtime crate (it needs only iceoryx2-bb-derive-macros)".into());
    }
    let supervisor = g.closure("prefhrl-supervisor");
    for heavy in ["rapier3d", "parry3d", "prefhrl-icp", "prefhrl-gp", "prefhrl-prefgp", "prefhrl-reps", "prefhrl-grasp", "faer"] {
        if supervisor.contains(heavy) || g.direct("prefhrl-supervisor").contains(heavy) {
            offences.push(format!("the supervisor depends on {heavy}"));
        }
    }
    assert!(offences.is_empty(), "the crate graph breaks docs/ARCHITECTURE.md's crate map:\n{}", offences.join("\n"));
}
