//! Candidate generation for one grasp scene: the perception machine's work per episode.
//!
//! A database seeded as in a run (the 36 demonstrations executed in rapier, each successful one
//! adding its contact part), then `Scene → Candidates` for a fresh scene of each grasp type.
//!
//! `cargo bench -p prefhrl-perception --bench candidates`

use criterion::{Criterion, criterion_group, criterion_main};
use prefhrl_config::{Config, Task};
use prefhrl_perception::GraspPerception;
use prefhrl_protocol::SentLog;
use prefhrl_protocol::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn scene(e: u64, object_id: u32, pose: prefhrl_grasp::ObjectPose, forced: u32, rng: &mut ChaCha8Rng) -> Box<Scene> {
    let params = prefhrl_grasp::GraspParams::default();
    let cloud = prefhrl_grasp::depth_cloud(&params, object_id, &pose, rng).expect("cloud");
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

fn bench(c: &mut Criterion) {
    let mut config = Config::default();
    config.run.task = Task::Grasp;
    let params = prefhrl_grasp::GraspParams::default();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let demos = prefhrl_grasp::demonstration_schedule(12);
    let mut p = GraspPerception::new(&config, 1).expect("perception");
    let mut out = SentLog::default();
    for (e, d) in demos.iter().enumerate() {
        let e = e as u64;
        p.handle(Input::Scene(&scene(e, d.object_id, d.pose, d.grasp_type.index() as u32, &mut rng)), &mut out);
        let r = prefhrl_grasp::rollout(&params, d.object_id, &d.pose, d.grasp_type, &d.omega).expect("rollout");
        let mut o = Outcome::boxed_zeroed();
        o.header.episode = e;
        o.option = d.grasp_type.index() as u32;
        o.omega[..10].copy_from_slice(&d.omega);
        o.lifted = r.lifted as u32;
        o.n_contacts = r.contacts_object_frame.len() as u32;
        o.contacts[..r.contacts_object_frame.len()].copy_from_slice(&r.contacts_object_frame);
        p.handle(Input::Outcome(&o), &mut out);
    }
    eprintln!("[db] parts per type: {:?}", (0..3).map(|k| p.db().len_of(k)).collect::<Vec<_>>());
    let mut group = c.benchmark_group("perception");
    group.sample_size(10);
    for (name, id) in [("pinch_small_box", 0u32), ("power_ball", 5), ("wrap_can", 8)] {
        let s = scene(100, id, prefhrl_grasp::ObjectPose::new(0.03, -0.02, 0.7), u32::MAX, &mut rng);
        group.bench_function(format!("candidates_one_scene/{name}"), |b| b.iter(|| p.candidates_for(&s).len()));
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
