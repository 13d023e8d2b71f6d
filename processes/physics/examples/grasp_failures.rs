//! Why grasps fail, and what the hand outcome sees of it: re-executes every episode of a grasp
//! run (its episodes.csv: option, executed ω, object) on the scenes the run's physics drew
//! (its seed's random stream, drawn as `GraspPhysics` draws them), checks that the rollout
//! reproduces the recorded success and contact counts, and prints per class — success, lifted
//! but held with ≤ 5 contacts after the hold ("held, few contacts": Δp_z > 0.1 m), not lifted —
//! and per object the mean table motion (Δp_xy, Δp_z, Δq) and hand motion (slip, tilt).
//!
//!     cargo run --release -p prefhrl-physics --example grasp_failures -- CONFIG RUN_DIR [RUN_DIR…]
//!
//! Each RUN_DIR is a run of CONFIG named by its seed (`supervisor sweep`'s `OUT/<config>/<seed>`).
//! With `ROWS_CSV=FILE` every re-executed episode is also written to FILE.

use std::collections::BTreeMap;

use anyhow::{Context, bail};
use prefhrl_config::Config;
use prefhrl_grasp::{depth_cloud, rollout, GraspType};
use prefhrl_physics::grasp::GraspSettings;
use prefhrl_protocol::{ProcessId, stream_seed};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

#[derive(Default)]
struct Acc {
    n: usize,
    sum: [f64; 5],
    sq: [f64; 5],
}

impl Acc {
    fn add(&mut self, v: [f64; 5]) {
        self.n += 1;
        for ((sum, sq), x) in self.sum.iter_mut().zip(&mut self.sq).zip(v) {
            *sum += x;
            *sq += x * x;
        }
    }
    fn line(&self) -> String {
        let n = self.n.max(1) as f64;
        let f = |i: usize| {
            let m = self.sum[i] / n;
            format!("{:.4} ± {:.4}", m, (self.sq[i] / n - m * m).max(0.0).sqrt())
        };
        format!("n {:4}  Δp_xy {}  Δp_z {}  Δq {}  slip {}  tilt {}", self.n, f(0), f(1), f(2), f(3), f(4))
    }
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.len() < 2 {
        bail!("usage: grasp_failures CONFIG RUN_DIR [RUN_DIR…] (RUN_DIR named by its seed)");
    }
    let config = Config::load(std::path::Path::new(&args[0]))?;
    let settings = GraspSettings::from_config(&config);
    let params = settings.grasp_params();
    let demos = settings.demonstrations();
    let mut classes: BTreeMap<String, Acc> = BTreeMap::new();
    let mut per_object: BTreeMap<(u32, String), Acc> = BTreeMap::new();
    let (mut checked, mut mismatched) = (0usize, 0usize);
    let mut rows_out = Vec::new();
    for dir in &args[1..] {
        let dir = std::path::Path::new(dir);
        let seed: u64 = dir.file_name().and_then(|s| s.to_str()).and_then(|s| s.parse().ok()).context("RUN_DIR's name is not a seed")?;
        let text = std::fs::read_to_string(dir.join("episodes.csv"))?;
        let mut lines = text.lines();
        let header: Vec<&str> = lines.next().context("empty episodes.csv")?.split(',').collect();
        let col = |name: &str| header.iter().position(|h| *h == name).with_context(|| format!("no column {name}"));
        let (c_opt, c_exec, c_succ, c_gg, c_gl, c_obj) = (col("option")?, col("executed_0")?, col("success")?, col("gamma_grasp")?, col("gamma_lift")?, col("object")?);
        let mut rng = ChaCha8Rng::seed_from_u64(stream_seed(seed, ProcessId::Physics));
        for (e, line) in lines.enumerate() {
            let f: Vec<&str> = line.split(',').collect();
            let demo = demos.get(e).copied();
            let (object_id, pose) = match demo {
                Some(d) => (d.object_id, d.pose),
                None => settings.draw_learning_scene(&mut rng),
            };
            let _ = depth_cloud(&params, object_id, &pose, &mut rng)?;
            let recorded_obj: u32 = f[c_obj].parse()?;
            if recorded_obj != object_id {
                bail!("seed {seed} episode {e}: object {object_id} drawn, {recorded_obj} recorded");
            }
            let option: usize = f[c_opt].parse()?;
            let mut omega = [0.0; 10];
            for j in 0..10 {
                omega[j] = f[c_exec + j].parse()?;
            }
            let (t, omega) = match demo {
                Some(d) => (d.grasp_type, d.omega),
                None => (GraspType::from_index(option).context("option")?, omega),
            };
            let r = rollout(&params, object_id, &pose, t, &omega)?;
            let (succ, gg, gl): (u32, u32, u32) = (f[c_succ].parse()?, f[c_gg].parse()?, f[c_gl].parse()?);
            checked += 1;
            if (r.lifted as u32, r.gamma_grasp, r.gamma_lift) != (succ, gg, gl) {
                mismatched += 1;
            }
            let class = if r.lifted {
                "success"
            } else if r.table_motion[1] > 0.1 {
                "held, few contacts"
            } else {
                "not lifted"
            };
            let v = [r.table_motion[0], r.table_motion[1], r.table_motion[2], r.hand_motion[0], r.hand_motion[1]];
            classes.entry(class.to_string()).or_default().add(v);
            per_object.entry((object_id, class.to_string())).or_default().add(v);
            rows_out.push(format!("{seed},{e},{object_id},{option},{},{},{},{},{},{},{},{}", r.lifted as u8, r.gamma_grasp, r.gamma_lift, v[0], v[1], v[2], v[3], v[4]));
        }
    }
    println!("episodes re-executed: {checked}, recorded success / γ reproduced in {} ({mismatched} differ)", checked - mismatched);
    for (c, a) in &classes {
        println!("{c:20} {}", a.line());
    }
    for ((o, c), a) in &per_object {
        let name = prefhrl_grasp::object(*o).map(|s| s.name).unwrap_or("?");
        println!("{name:14} {c:20} {}", a.line());
    }
    if let Ok(path) = std::env::var("ROWS_CSV") {
        std::fs::write(&path, format!("seed,episode,object,option,lifted,gamma_grasp,gamma_lift,dp_xy,dp_z,dq,slip,tilt\n{}\n", rows_out.join("\n")))?;
    }
    Ok(())
}
