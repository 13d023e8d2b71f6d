//! The shape prefilter against the exact search on the test scenes of the `grasp_prior`
//! example (the database of the 36 demonstrations, executed in rapier; two random poses of each
//! of the nine objects, camera seed 11), with configs/grasp_paper.toml's Q = 6: the best match has the
//! exact search's grasp type in every scene (the ICP prior's pick is unchanged), and on the
//! objects the demonstrations were made on it is the exact search's best match itself (type,
//! matching error and location, bit for bit): their own parts are the nearest in shape. On other
//! objects it need not be (measured: the flat block, whose type's 12 parts come from two other
//! objects, 6 each, and Q = 6 keeps only one object's; docs/RESULTS.md). Run with `--release`.

use prefhrl_config::{Config, Task};
use prefhrl_grasp::{GraspParams, ObjectPose};
use prefhrl_perception::GraspPerception;
use prefhrl_perception::grasp::GraspCandidate;
use prefhrl_protocol::*;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn scene(e: u64, id: u32, pose: ObjectPose, forced: u32, rng: &mut ChaCha8Rng) -> Box<Scene> {
    let cloud = prefhrl_grasp::depth_cloud(&GraspParams::default(), id, &pose, rng).expect("cloud");
    let mut s = Scene::boxed_zeroed();
    s.header.episode = e;
    s.forced_option = forced;
    s.global_context_len = 4;
    s.global_context[..4].copy_from_slice(&[id as f64, pose.x, pose.y, pose.yaw]);
    s.n_points = cloud.len() as u32;
    s.cloud[..cloud.len()].copy_from_slice(&cloud);
    s
}

/// The candidate with the best (highest) ICP prior; ties: the first.
fn best(cands: &[GraspCandidate]) -> Option<GraspCandidate> {
    cands.iter().filter(|c| !c.fallback).fold(None, |b: Option<GraspCandidate>, c| match b {
        Some(b) if b.d_icp >= c.d_icp => Some(b),
        _ => Some(*c),
    })
}

/// configs/grasp_paper.toml (task grasp), whose shape prefilter is on (Q = 6; configs/grasp.toml
/// has the exact search since its database stays at the demonstrations' parts).
fn grasp_config() -> Config {
    let mut config = Config::load(std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/grasp_paper.toml"))).expect("config");
    config.run.task = Task::Grasp;
    config
}

/// The perception machines of `configs`, each fed the 36 demonstrations (scene and outcome, as
/// in a run), and the random generator of the test scenes after them.
fn after_demonstrations(configs: &[Config]) -> (Vec<GraspPerception>, ChaCha8Rng) {
    let params = GraspParams::default();
    let mut machines: Vec<GraspPerception> = configs.iter().map(|c| GraspPerception::new(c, 1).expect("perception")).collect();
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let mut out = SentLog::default();
    for (e, d) in prefhrl_grasp::demonstration_schedule(12).iter().enumerate() {
        let e = e as u64;
        let s = scene(e, d.object_id, d.pose, d.grasp_type.index() as u32, &mut rng);
        let r = prefhrl_grasp::rollout(&params, d.object_id, &d.pose, d.grasp_type, &d.omega).expect("rollout");
        let mut o = Outcome::boxed_zeroed();
        o.header.episode = e;
        o.option = d.grasp_type.index() as u32;
        o.omega[..10].copy_from_slice(&d.omega);
        o.lifted = r.lifted as u32;
        o.n_contacts = r.contacts_object_frame.len() as u32;
        o.contacts[..r.contacts_object_frame.len()].copy_from_slice(&r.contacts_object_frame);
        for m in &mut machines {
            m.handle(Input::Scene(&s), &mut out);
            m.handle(Input::Outcome(&o), &mut out);
        }
    }
    (machines, rng)
}

/// The 18 test scenes: two random poses of each of the nine objects (object id, scene).
fn test_scenes(rng: &mut ChaCha8Rng) -> Vec<(u32, Box<Scene>)> {
    let mut scenes = Vec::new();
    for id in 0..9u32 {
        for _ in 0..2 {
            let pose = ObjectPose::new(rng.random_range(-0.1..0.1), rng.random_range(-0.1..0.1), rng.random_range(-std::f64::consts::PI..std::f64::consts::PI));
            scenes.push((id, scene(0, id, pose, u32::MAX, rng)));
        }
    }
    scenes
}

#[test]
fn the_prefiltered_search_keeps_the_exact_type_and_on_demonstrated_objects_the_exact_best_match() {
    let config = grasp_config();
    let q = config.grasp.icp_part_prefilter;
    assert!(q > 0, "configs/grasp_paper.toml has the prefilter on");
    let mut exact_config = config.clone();
    exact_config.grasp.icp_part_prefilter = 0;
    // The per-part rule (this test's subject), whatever configs/grasp.toml chooses.
    let mut config = config;
    config.grasp.icp_prefilter_source_radius = 0.0;
    let (mut machines, mut rng) = after_demonstrations(&[exact_config, config]);
    let sizes: Vec<usize> = (0..3).map(|k| machines[0].db().len_of(k)).collect();
    assert_eq!(sizes, (0..3).map(|k| machines[1].db().len_of(k)).collect::<Vec<_>>());
    assert!(sizes.iter().any(|&n| n > q as usize), "some type holds more than Q parts: {sizes:?}");
    let demo_objects: Vec<u32> = prefhrl_grasp::demonstration_schedule(12).iter().map(|d| d.object_id).collect();
    let mut differ = Vec::new();
    let mut type_differs = Vec::new();
    let mut scenes = 0;
    for (id, s) in test_scenes(&mut rng) {
        {
            let exact = best(&machines[0].candidates_for(&s));
            let pre = best(&machines[1].candidates_for(&s));
            scenes += 1;
            assert!(exact.is_some(), "object {id}: no ICP match");
            println!("object {id}: exact {:?} prefilter {:?}", exact.map(|c| (c.option, c.d_icp)), pre.map(|c| (c.option, c.d_icp)));
            if exact.map(|c| c.option) != pre.map(|c| c.option) {
                type_differs.push((id, exact.map(|c| (c.option, c.d_icp)), pre.map(|c| (c.option, c.d_icp))));
            }
            if demo_objects.contains(&id) && exact != pre {
                differ.push((id, exact.map(|c| (c.option, c.d_icp)), pre.map(|c| (c.option, c.d_icp))));
            }
        }
    }
    assert_eq!(scenes, 18);
    assert!(type_differs.is_empty(), "Q = {q}, parts per type {sizes:?}: best type differs in {type_differs:?}");
    assert!(differ.is_empty(), "Q = {q}, parts per type {sizes:?}: best match on a demonstrated object differs in {differ:?}");
}

/// The per-source rule (`grasp.icp_prefilter_source_radius` = r): with configs/grasp_paper.toml's Q the
/// prefiltered best match is the exact search's, bit for bit (type, matching error, location),
/// in every one of the 18 test scenes, the flat block's included (the per-part rule misses it
/// in both of its scenes, the test above).
#[test]
fn the_per_source_prefilter_returns_the_exact_best_match_on_every_stored_scene() {
    let config = grasp_config();
    let q = config.grasp.icp_part_prefilter;
    let mut exact_config = config.clone();
    exact_config.grasp.icp_part_prefilter = 0;
    let radii = [0.001, 0.002, 0.005];
    let mut configs = vec![exact_config];
    for r in radii {
        let mut c = config.clone();
        c.grasp.icp_prefilter_source_radius = r;
        configs.push(c);
    }
    let (mut machines, mut rng) = after_demonstrations(&configs);
    let sources: Vec<usize> = radii.iter().map(|&r| (0..3).map(|k| machines[0].db().sources(k, r).expect("sources").len()).sum()).collect();
    println!("sources over the three types for r = {radii:?}: {sources:?}");
    let mut differ = vec![Vec::new(); radii.len()];
    for (id, s) in test_scenes(&mut rng) {
        let exact = best(&machines[0].candidates_for(&s));
        for (i, m) in machines[1..].iter_mut().enumerate() {
            let pre = best(&m.candidates_for(&s));
            println!("r = {}: object {id}: exact {:?} per source {:?}", radii[i], exact.map(|c| (c.option, c.d_icp)), pre.map(|c| (c.option, c.d_icp)));
            if exact != pre {
                differ[i].push((id, exact.map(|c| (c.option, c.d_icp)), pre.map(|c| (c.option, c.d_icp))));
            }
        }
    }
    for (r, d) in radii.iter().zip(&differ) {
        println!("r = {r}: {} of 18 scenes differ: {d:?}", d.len());
    }
    let visited: Vec<Vec<usize>> = radii.iter().map(|&r| (0..3).map(|k| machines[0].db().sources(k, r).expect("sources").len().min(machines[0].db().len_of(k))).collect()).collect();
    println!("sources per type: {visited:?}, parts per type {:?}", (0..3).map(|k| machines[0].db().len_of(k)).collect::<Vec<_>>());
    // r = 2 mm: every scene's best match is the exact search's.
    assert!(differ[1].is_empty(), "Q = {q}, r = {}: the best match differs in {:?}", radii[1], differ[1]);
}
