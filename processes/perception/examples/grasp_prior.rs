//! How well the ICP prior alone picks the grasp type: seeds the contact-part database with the
//! 36 demonstrations (executed in rapier), then for `N` random scenes of every object prints
//! the best d_icp per grasp type and whether the best of all is the object's own type.
//!
//! `cargo run --release -p prefhrl-perception --example grasp_prior [N [CONFIG]]` (CONFIG: a
//! grasp run configuration whose `[grasp]` section sets the matching and the demonstrations,
//! `grasp.pinch_demo_depth` and `grasp.pinch_demo_objects`; the defaults otherwise).

use prefhrl_config::{Config, Task};
use prefhrl_grasp::{GraspParams, ObjectPose};
use prefhrl_perception::GraspPerception;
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

fn main() -> anyhow::Result<()> {
    let n: usize = std::env::args().nth(1).map(|a| a.parse()).transpose()?.unwrap_or(5);
    let mut config = match std::env::args().nth(2) {
        Some(path) => Config::load(std::path::Path::new(&path))?,
        None => Config::default(),
    };
    config.run.task = Task::Grasp;
    let params = GraspParams::default();
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let mut p = GraspPerception::new(&config, 1)?;
    let mut out = SentLog::default();
    // The config's demonstrations (grasp.pinch_demo_depth, grasp.pinch_demo_objects), as the physics plays them.
    let plan = prefhrl_grasp::DemoPlan {
        pinch_depth: config.grasp.pinch_demo_depth,
        pinch_objects: config.grasp.pinch_demo_objects.clone(),
        parts_at_plan: config.grasp.pinch_demo_parts_at_plan,
    };
    for (e, d) in prefhrl_grasp::demonstration_schedule_with(12, &plan).iter().enumerate() {
        let e = e as u64;
        p.handle(Input::Scene(&scene(e, d.object_id, d.pose, d.grasp_type.index() as u32, &mut rng)), &mut out);
        let r = prefhrl_grasp::rollout(&params, d.object_id, &d.pose, d.grasp_type, &d.omega)?;
        let mut o = Outcome::boxed_zeroed();
        o.header.episode = e;
        o.option = d.grasp_type.index() as u32;
        o.omega[..10].copy_from_slice(&d.omega);
        o.lifted = r.lifted as u32;
        o.n_contacts = r.contacts_object_frame.len() as u32;
        o.contacts[..r.contacts_object_frame.len()].copy_from_slice(&r.contacts_object_frame);
        // As the physics reports them (grasp.pinch_demo_parts_at_plan: the planner's contacts).
        plan.report_contacts(d.grasp_type, &mut o.contacts[..r.contacts_object_frame.len()]);
        p.handle(Input::Outcome(&o), &mut out);
    }
    println!("parts per type: {:?}", (0..3).map(|k| p.db().len_of(k)).collect::<Vec<_>>());
    for k in 0..3 {
        let sizes: Vec<(usize, u32)> = p.db().parts(k)?.iter().map(|q| (q.points().len(), (q.radius() * 1000.0) as u32)).collect();
        println!("type {k}: part (points, radius mm) {sizes:?}");
    }
    let mut right = 0;
    let mut total = 0;
    for id in 0..9u32 {
        let own = prefhrl_grasp::object(id)?.grasp_type.index();
        for _ in 0..n {
            let pose = ObjectPose::new(rng.random_range(-0.1..0.1), rng.random_range(-0.1..0.1), rng.random_range(-std::f64::consts::PI..std::f64::consts::PI));
            let t = std::time::Instant::now();
            let cands = p.candidates_for(&scene(0, id, pose, u32::MAX, &mut rng));
            let ms = t.elapsed().as_secs_f64() * 1e3;
            let mut best = [f64::NEG_INFINITY; 3];
            let mut count = [0; 3];
            for c in &cands {
                best[c.option as usize] = best[c.option as usize].max(c.d_icp);
                count[c.option as usize] += 1;
            }
            let k = (0..3).max_by(|&a, &b| best[a].total_cmp(&best[b])).unwrap_or(0);
            right += (k == own) as usize;
            total += 1;
            println!("object {id} (type {own}): best d_icp {:>6.2} {:>6.2} {:>6.2}  counts {count:?}  pick {k} {}  {ms:.0} ms", best[0], best[1], best[2], if k == own { "ok" } else { "WRONG" });
        }
    }
    println!("ICP prior alone picks the object's type in {right}/{total} scenes");
    Ok(())
}
