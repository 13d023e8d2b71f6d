//! Planned grasp of one object at 8 poses × 2 azimuths: `sweep <object>`.
use prefhrl_grasp::*;
fn main() {
    let id: u32 = std::env::args().nth(1).and_then(|s| s.parse().ok()).unwrap_or(2);
    let p = GraspParams::default();
    let spec = object(id).unwrap();
    let mut ok = 0;
    for k in 0..8 {
        for az in [0.0, std::f64::consts::PI] {
            let kf = k as f64;
            let pose = ObjectPose::new(0.09 * (1.7 * kf).sin(), 0.09 * (2.3 * kf + 1.0).cos(), 3.0 * (0.9 * kf).sin());
            let omega = plan_grasp(id, spec.grasp_type, &PlanVariant { azimuth: az, height: 0.0 }).unwrap();
            let r = rollout(&p, id, &pose, spec.grasp_type, &omega).unwrap();
            if r.lifted && (r.outcome[1] - 0.2).abs() < 0.07 { ok += 1; }
            println!("{k} az {az:.1}: lifted {} o=({:.4},{:.4},{:.3}) γ=({},{})", r.lifted, r.outcome[0], r.outcome[1], r.outcome[2], r.gamma_grasp, r.gamma_lift);
        }
    }
    println!("{}: {ok}/16", spec.name);
}
