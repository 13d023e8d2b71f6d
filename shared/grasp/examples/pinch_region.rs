//! Success of the planned pinch of one object against the palm height: `pinch_region <object> DZ…`
//! (DZ: offsets of the planned grasp height, m).
//! For each height offset (m) the planned pinch (azimuth 0 and π) at 12 poses, each with the palm
//! shifted by N(0, (0.3 mm)²) per axis: the fraction lifted and the mean contact counts.
use prefhrl_grasp::*;
use rand::{RngExt, SeedableRng};
fn main() {
    let id: u32 = std::env::args().nth(1).and_then(|s| s.parse().ok()).unwrap_or(2);
    let p = GraspParams::default();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let dzs: Vec<f64> = std::env::args().skip(2).filter_map(|s| s.parse().ok()).collect();
    for dz in dzs {
        let (mut ok, mut n, mut gg, mut gl) = (0, 0, 0, 0);
        for k in 0..12 {
            let kf = k as f64;
            let pose = ObjectPose::new(0.09 * (1.7 * kf).sin(), 0.09 * (2.3 * kf + 1.0).cos(), 3.0 * (0.9 * kf).sin());
            for az in [0.0, std::f64::consts::PI] {
                let mut omega = plan_grasp(id, GraspType::Pinch, &PlanVariant { azimuth: az, height: dz }).unwrap();
                for a in 0..3 {
                    let d = 0.0003 * (rng.random_range(-1.0f64..1.0) * 1.732);
                    omega[a] += d;
                    omega[3 + a] += d;
                }
                let r = rollout(&p, id, &pose, GraspType::Pinch, &omega).unwrap();
                n += 1;
                ok += r.lifted as usize;
                gg += r.gamma_grasp;
                gl += r.gamma_lift;
            }
        }
        let o = plan_grasp(id, GraspType::Pinch, &PlanVariant { azimuth: 0.0, height: dz }).unwrap();
        println!("{} dz {dz:+.3} (palm z {:.4}): {ok}/{n}  γ_grasp {:.1} γ_lift {:.1}", object(id).unwrap().name, o[5], gg as f64 / n as f64, gl as f64 / n as f64);
    }
}
