//! Object resting alone (hand far away) for 4 s: how much does it drift?
use prefhrl_grasp::*;
fn main() {
    let p = GraspParams::default();
    for spec in objects() {
        let pose = ObjectPose::new(0.02, 0.01, 0.4);
        let palm = PalmPose { position: [0.0, 0.0, 0.8], orientation: [1.0, 0.0, 0.0, 0.0] };
        let mut sim = GraspSim::new(&p, spec.id, &pose, spec.grasp_type, &palm).unwrap();
        sim.wait(0.05).unwrap();
        let b = sim.object_pose();
        sim.wait(4.0).unwrap();
        let a = sim.object_pose();
        println!("{:15} {:?}", spec.name, rollout::outcome_between(&b, &a));
    }
}
