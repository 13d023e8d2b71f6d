//! How sensitive the pinches of a grasp run are to ω: re-executes every learning pinch of the
//! small box (0) and the flat block (2) of the runs (as `grasp_failures` does) and, for each,
//! K copies with the palm (p_pre and p_grasp together) shifted by N(0, σ²) per axis (m), and the
//! variants with the palm lowered by 1, 2, 3 mm or raised by 2 mm, or turned about world z by +2°,
//! −2° or +4° about the pinch line (which stays where it was). Prints, per object and recorded
//! outcome, how many of each variant lift.
//!
//!     cargo run --release -p prefhrl-physics --example pinch_probe -- CONFIG SIGMA K RUN_DIR [RUN_DIR…]
use anyhow::{Context, bail};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use prefhrl_config::Config;
use prefhrl_grasp::{depth_cloud, rollout, GraspType};
use prefhrl_physics::grasp::GraspSettings;
use prefhrl_protocol::{ProcessId, stream_seed};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.len() < 4 {
        bail!("usage: pinch_probe CONFIG SIGMA K RUN_DIR…");
    }
    let config = Config::load(std::path::Path::new(&args[0]))?;
    let sigma: f64 = args[1].parse()?;
    let k: usize = args[2].parse()?;
    let settings = GraspSettings::from_config(&config);
    let params = settings.grasp_params();
    let demos = settings.demonstrations();
    let mut noise = ChaCha8Rng::seed_from_u64(7);
    let variants: Vec<(&str, [f64; 3], f64)> = vec![
        ("z-1mm", [0.0, 0.0, -0.001], 0.0),
        ("z-2mm", [0.0, 0.0, -0.002], 0.0),
        ("z-3mm", [0.0, 0.0, -0.003], 0.0),
        ("z+2mm", [0.0, 0.0, 0.002], 0.0),
        ("yaw+2", [0.0; 3], 2f64.to_radians()),
        ("yaw-2", [0.0; 3], -2f64.to_radians()),
        ("yaw+4", [0.0; 3], 4f64.to_radians()),
    ];
    let mut tally = std::collections::BTreeMap::<(u32, bool, String), (usize, usize)>::new();
    for dir in &args[3..] {
        let dir = std::path::Path::new(dir);
        let seed: u64 = dir.file_name().and_then(|s| s.to_str()).and_then(|s| s.parse().ok()).context("RUN_DIR's name is not a seed")?;
        let text = std::fs::read_to_string(dir.join("episodes.csv"))?;
        let mut lines = text.lines();
        let header: Vec<&str> = lines.next().context("empty episodes.csv")?.split(',').collect();
        let col = |name: &str| header.iter().position(|h| *h == name).with_context(|| format!("no column {name}"));
        let (c_opt, c_exec) = (col("option")?, col("executed_0")?);
        let mut rng = ChaCha8Rng::seed_from_u64(stream_seed(seed, ProcessId::Physics));
        for (e, line) in lines.enumerate() {
            let f: Vec<&str> = line.split(',').collect();
            let demo = demos.get(e).copied();
            let (object_id, pose) = match demo {
                Some(d) => (d.object_id, d.pose),
                None => settings.draw_learning_scene(&mut rng),
            };
            let _ = depth_cloud(&params, object_id, &pose, &mut rng)?;
            let option: usize = f[c_opt].parse()?;
            if demo.is_some() || option != 0 || !(object_id == 0 || object_id == 2) {
                continue;
            }
            let mut omega = [0.0; 10];
            for j in 0..10 {
                omega[j] = f[c_exec + j].parse()?;
            }
            let base = rollout(&params, object_id, &pose, GraspType::Pinch, &omega)?.lifted;
            let mut entry = |name: String, ok: bool| {
                let t = tally.entry((object_id, base, name)).or_default();
                t.0 += 1;
                t.1 += ok as usize;
            };
            entry("as run".into(), base);
            for _ in 0..k {
                let mut w = omega;
                let d: [f64; 3] = std::array::from_fn(|_| sigma * gauss(&mut noise));
                for a in 0..3 {
                    w[a] += d[a];
                    w[3 + a] += d[a];
                }
                entry(format!("noise {sigma}"), rollout(&params, object_id, &pose, GraspType::Pinch, &w)?.lifted);
            }
            for (name, dz, yaw) in &variants {
                let mut w = omega;
                for a in 0..3 {
                    w[a] += dz[a];
                    w[3 + a] += dz[a];
                }
                if *yaw != 0.0 {
                    let r = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), *yaw);
                    let q = r * UnitQuaternion::from_quaternion(Quaternion::new(w[6], w[7], w[8], w[9]));
                    // Turn about the pinch line's point (palm y = +2.2 cm) so the pinch stays where it was.
                    let q0 = UnitQuaternion::from_quaternion(Quaternion::new(w[6], w[7], w[8], w[9]));
                    let pinch = Vector3::new(w[3], w[4], w[5]) + q0 * Vector3::new(0.0, 0.022, 0.0);
                    let g = pinch - q * Vector3::new(0.0, 0.022, 0.0);
                    let shift = g - Vector3::new(w[3], w[4], w[5]);
                    for a in 0..3 {
                        w[a] += shift[a];
                        w[3 + a] += shift[a];
                    }
                    let qq = q.quaternion();
                    w[6..].copy_from_slice(&[qq.w, qq.i, qq.j, qq.k]);
                }
                entry(name.to_string(), rollout(&params, object_id, &pose, GraspType::Pinch, &w)?.lifted);
            }
        }
    }
    for ((o, b, name), (n, ok)) in &tally {
        println!("object {o} {:5} {name:12} {ok:4}/{n:4} = {:.2}", if *b { "ok" } else { "FAIL" }, *ok as f64 / *n as f64);
    }
    Ok(())
}

fn gauss<R: rand::Rng>(r: &mut R) -> f64 {
    let u1: f64 = r.random_range(1e-12..1.0);
    let u2: f64 = r.random_range(0.0..1.0);
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}
