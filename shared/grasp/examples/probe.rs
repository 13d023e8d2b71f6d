//! Prints the outcome of the planned grasp of every object (a tuning aid).
use prefhrl_grasp::*;

fn main() {
    let params = GraspParams::default();
    let args: Vec<String> = std::env::args().collect();
    let only: Option<u32> = args.get(1).and_then(|s| s.parse().ok());
    for spec in objects() {
        if only.is_some_and(|o| o != spec.id) {
            continue;
        }
        for az in [0.0, 0.5] {
            let v = PlanVariant { azimuth: az, height: 0.0 };
            let omega = plan_grasp(spec.id, spec.grasp_type, &v).unwrap();
            let pose = ObjectPose::new(0.03, -0.02, 0.3);
            let r = rollout(&params, spec.id, &pose, spec.grasp_type, &omega).unwrap();
            println!(
                "{:2} {:15} {:11} az {:.1}: lifted {} o=({:.4},{:.4},{:.4}) γg {:3} γl {:3} R {:.3} angles {:?} wall {:.3}s",
                spec.id,
                spec.name,
                spec.grasp_type.name(),
                az,
                r.lifted,
                r.outcome[0],
                r.outcome[1],
                r.outcome[2],
                r.gamma_grasp,
                r.gamma_lift,
                r.true_reward,
                r.closed_angles.map(|a| [(a[0] * 100.0).round() / 100.0, (a[1] * 100.0).round() / 100.0]),
                r.wall_time
            );
        }
    }
}
