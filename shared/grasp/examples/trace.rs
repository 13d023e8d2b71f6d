//! Traces one planned grasp phase by phase (a tuning aid): `trace <object> [azimuth] [grasp type index]`.
use prefhrl_grasp::*;

fn show(sim: &GraspSim, label: &str) {
    let (p, q) = sim.object_pose();
    let a = sim.finger_angles();
    let c = sim.hand_contacts();
    println!(
        "t={:.3} {:10} obj=({:.4},{:.4},{:.4}) q=({:.3},{:.3},{:.3},{:.3}) angles=[{:.2},{:.2}] [{:.2},{:.2}] [{:.2},{:.2}] contacts={} palm={:?}",
        sim.time(), label, p[0], p[1], p[2], q[0], q[1], q[2], q[3],
        a[0][0], a[0][1], a[1][0], a[1][1], a[2][0], a[2][1], c.len(),
        sim.palm_pose().position.map(|v| (v * 1000.0).round() / 1000.0)
    );
    if std::env::var("LINKS").is_ok() {
        let inv = sim.object_isometry().inverse();
        for (i, f) in sim.link_poses().iter().enumerate() {
            for (l, iso) in f.iter().enumerate() {
                let o = inv * iso;
                let tip = o * nalgebra::Point3::new(0.0, 0.0, if l == 0 { 0.05 } else { 0.04 });
                println!("   finger {i} link {l}: base_obj=({:.4},{:.4},{:.4}) tip_obj=({:.4},{:.4},{:.4})",
                    o.translation.x, o.translation.y, o.translation.z, tip.x, tip.y, tip.z);
            }
        }
    }
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let id: u32 = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(0);
    let az: f64 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(0.0);
    let spec = object(id).unwrap();
    let gt = args.get(3).and_then(|s| s.parse().ok()).and_then(GraspType::from_index).unwrap_or(spec.grasp_type);
    let params = GraspParams::default();
    let pose = ObjectPose::new(0.03, -0.02, 0.3);
    let omega = plan_grasp(id, gt, &PlanVariant { azimuth: az, height: 0.0 }).unwrap();
    println!("omega(object) = {:?}", omega.map(|v| (v * 1000.0).round() / 1000.0));
    let w = omega_object_to_world(spec, &pose, &omega);
    let q = [w[6], w[7], w[8], w[9]];
    let pre = PalmPose { position: [w[0], w[1], w[2]], orientation: q };
    let grasp = PalmPose { position: [w[3], w[4], w[5]], orientation: q };
    let start = PalmPose { position: [w[0], w[1], w[2] + params.start_clearance], orientation: q };
    let mut sim = GraspSim::new(&params, id, &pose, gt, &start).unwrap();
    sim.wait(params.settle_time).unwrap();
    show(&sim, "settled");
    sim.move_palm(&pre, params.pre_time).unwrap();
    show(&sim, "pre");
    for k in 0..6 {
        let cur = sim.palm_pose();
        let f = 1.0 / (6 - k) as f64;
        let target = PalmPose {
            position: [0, 1, 2].map(|i| cur.position[i] + f * (grasp.position[i] - cur.position[i])),
            orientation: q,
        };
        sim.move_palm(&target, params.approach_time / 6.0).unwrap();
        show(&sim, "approach");
    }
    for k in 1..=10 {
        sim.close_to(k as f64 / 10.0, params.close_time / 10.0).unwrap();
        show(&sim, "closing");
    }
    show(&sim, "closed");
    sim.wait(params.close_settle_time).unwrap();
    show(&sim, "settle");
    for _ in 0..5 {
        sim.translate_palm([0.0, 0.0, params.lift_height / 5.0], params.lift_time / 5.0).unwrap();
        show(&sim, "lift");
    }
    for _ in 0..4 {
        sim.wait(params.hold_time / 4.0).unwrap();
        show(&sim, "hold");
    }
}
