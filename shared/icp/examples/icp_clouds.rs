//! Writes the clouds of the comparison with small_gicp (`tests/data`, issue 18), once:
//!
//! ```text
//! cargo run --release -p prefhrl-icp --example icp_clouds -- shared/icp/tests/data
//! ```
//!
//! The scene and motion of `benches/icp.rs`: 2000 area-uniform samples (ChaCha8, seed 1) of a
//! box, a sphere and a cylinder; the target is the source moved by exactly 15° about the axis
//! (1, 2, 0.5) and 17.5 mm along (1, −1, 0.7), about the source's centroid — once the same
//! samples (`target_same_2000.csv`), once 2000 fresh samples of the same surfaces
//! (`target_resampled_2000.csv`). Files: header `x,y,z`, metres, 17 significant digits (no
//! normals: each side estimates its own); `truth.csv`: the 4 × 4 matrix T (row-major, header
//! `t00,…,t33`) with target = T · source.

use std::fmt::Write as _;
use std::process::ExitCode;

use nalgebra::{Isometry3, Point3, Translation3, Unit, UnitQuaternion, Vector3};
use prefhrl_icp::{PointCloud, Shape, sample_union};
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;

fn object_shapes() -> Vec<(Shape, Isometry3<f64>)> {
    vec![
        (Shape::Box { half: Vector3::new(0.04, 0.025, 0.015) }, Isometry3::identity()),
        (Shape::Sphere { radius: 0.018 }, Isometry3::translation(0.03, 0.018, 0.01)),
        (
            Shape::Cylinder { radius: 0.008, half_height: 0.03 },
            Isometry3::new(Vector3::new(-0.035, -0.01, 0.02), Vector3::new(0.6, 0.4, 0.0)),
        ),
    ]
}

fn motion(c: Point3<f64>) -> Isometry3<f64> {
    let rot = UnitQuaternion::from_axis_angle(&Unit::new_normalize(Vector3::new(1.0, 2.0, 0.5)), 15f64.to_radians());
    let t = Vector3::new(1.0, -1.0, 0.7).normalize() * 0.0175;
    Isometry3::from_parts(Translation3::from(c.coords + t), rot) * Isometry3::translation(-c.x, -c.y, -c.z)
}

fn write_cloud(path: &str, cloud: &PointCloud) -> std::io::Result<()> {
    let mut s = String::from("x,y,z\n");
    for p in cloud.points() {
        let _ = writeln!(s, "{:.16e},{:.16e},{:.16e}", p.x, p.y, p.z);
    }
    std::fs::write(path, s)
}

fn run(dir: &str) -> Result<(), String> {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let src = sample_union(&object_shapes(), 2000, &mut rng).map_err(|e| e.to_string())?;
    let cen = src.centroid().ok_or("empty source")?;
    let truth = motion(cen);
    let same = src.transformed(&truth);
    let resampled = sample_union(&object_shapes(), 2000, &mut rng).map_err(|e| e.to_string())?.transformed(&truth);
    for (name, c) in [("source_2000.csv", &src), ("target_same_2000.csv", &same), ("target_resampled_2000.csv", &resampled)] {
        write_cloud(&format!("{dir}/{name}"), c).map_err(|e| format!("{dir}/{name}: {e}"))?;
    }
    let m = truth.to_homogeneous();
    let header: Vec<String> = (0..16).map(|k| format!("t{}{}", k / 4, k % 4)).collect();
    let values: Vec<String> = (0..16).map(|k| format!("{:.16e}", m[(k / 4, k % 4)])).collect();
    std::fs::write(format!("{dir}/truth.csv"), format!("{}\n{}\n", header.join(","), values.join(",")))
        .map_err(|e| format!("{dir}/truth.csv: {e}"))
}

fn main() -> ExitCode {
    let Some(dir) = std::env::args().nth(1) else {
        eprintln!("usage: icp_clouds DIR");
        return ExitCode::FAILURE;
    };
    match run(&dir) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
