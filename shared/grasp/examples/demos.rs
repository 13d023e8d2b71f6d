//! Runs every demonstration (canonical form) and prints its outcome:
//! `demos [PINCH_DEPTH [PINCH_OBJECT…]]` (grasp.pinch_demo_depth, grasp.pinch_demo_objects).
use prefhrl_grasp::*;

fn main() {
    let params = GraspParams::default();
    let args: Vec<String> = std::env::args().skip(1).collect();
    let plan = DemoPlan {
        pinch_depth: args.first().and_then(|s| s.parse().ok()).unwrap_or(0.0),
        pinch_objects: args.iter().skip(1).filter_map(|s| s.parse().ok()).collect(),
        parts_at_plan: false,
    };
    let mut total = 0.0;
    let mut n = 0;
    for gt in GraspType::ALL {
        let mut lifted = 0;
        let demos = demonstrations_of_with(gt, 12, &plan);
        for d in &demos {
            let r = rollout(&params, d.object_id, &d.pose, gt, &d.omega).unwrap();
            total += r.wall_time;
            n += 1;
            if r.lifted {
                lifted += 1;
            }
            println!(
                "{:11} obj {} pose ({:+.3},{:+.3},{:+.2}) lifted {} o=({:.4},{:.4},{:.3}) γ=({},{}) R={:.2}",
                gt.name(), d.object_id, d.pose.x, d.pose.y, d.pose.yaw, r.lifted, r.outcome[0], r.outcome[1], r.outcome[2], r.gamma_grasp, r.gamma_lift, r.true_reward
            );
        }
        println!("== {}: {lifted}/{} lifted", gt.name(), demos.len());
    }
    println!("mean wall time {:.1} ms", 1000.0 * total / n as f64);
}
