//! Registers a source cloud onto a target cloud read from CSV files and reports the time and
//! the error against a known motion (the ICP side of `scripts/icp_compare.sh`, issue 18):
//!
//! ```text
//! cargo run --release -p prefhrl-icp --example icp_match -- SOURCE.csv TARGET.csv TRUTH.csv [STRIDE]
//! ```
//!
//! Clouds: header `x,y,z`, metres; `TRUTH.csv`: header and one row of the 4 × 4 matrix T
//! (row-major) with target = T · source (`tests/data`, written by the `icp_clouds` example).
//! The target's normals are estimated from its 20 nearest neighbours (unoriented, as
//! small_gicp's `estimate_normals`) and its KD-tree is built before the clock starts; the time
//! is the best of 5 calls of [`icp`] from the identity: point-to-plane, the `benches/icp.rs`
//! options (2 cm → 5 cm correspondence distance, 100 iterations, 1e-6 m / 1e-6 rad) with
//! `coarse_stride = STRIDE` (default 1). Output `key = value` lines: `seconds`, `rot_err_deg`,
//! `trans_err_mm` (at the source centroid), `rmse_m`, `iterations`, `converged`.

use std::process::ExitCode;
use std::time::Instant;

use nalgebra::{Isometry3, Matrix4, Point3};
use prefhrl_icp::{IcpMethod, IcpOptions, IcpScratch, IcpTarget, KdIndex, NormalOrientation, centroid, estimate_normals, icp};

fn read_rows(path: &str, cols: usize) -> Result<Vec<Vec<f64>>, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{path}: {e}"))?;
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate().skip(1) {
        if line.trim().is_empty() {
            continue;
        }
        let row: Vec<f64> = line
            .split(',')
            .map(|f| f.trim().parse::<f64>().map_err(|e| format!("{path}:{}: {f:?}: {e}", i + 1)))
            .collect::<Result<_, _>>()?;
        if row.len() != cols {
            return Err(format!("{path}:{}: {} columns, expected {cols}", i + 1, row.len()));
        }
        out.push(row);
    }
    Ok(out)
}

fn read_points(path: &str) -> Result<Vec<Point3<f64>>, String> {
    Ok(read_rows(path, 3)?.into_iter().map(|r| Point3::new(r[0], r[1], r[2])).collect())
}

fn run(args: &[String]) -> Result<(), String> {
    let (src_path, tgt_path, truth_path, stride) = match args {
        [a, b, c] => (a, b, c, 1),
        [a, b, c, s] => (a, b, c, s.parse::<usize>().map_err(|e| format!("STRIDE {s:?}: {e}"))?),
        _ => return Err("usage: icp_match SOURCE.csv TARGET.csv TRUTH.csv [STRIDE]".into()),
    };
    let source = read_points(src_path)?;
    let target_points = read_points(tgt_path)?;
    let t = read_rows(truth_path, 16)?;
    let t = t.first().ok_or_else(|| format!("{truth_path}: no matrix row"))?;
    let m = Matrix4::from_row_slice(t);
    let truth: Isometry3<f64> =
        nalgebra::try_convert(m).ok_or_else(|| format!("{truth_path}: not a rigid transform"))?;
    let tree = KdIndex::build(&target_points).map_err(|e| format!("{tgt_path}: {e}"))?;
    let normals = estimate_normals(&target_points, &tree, 20, NormalOrientation::Unoriented).map_err(|e| e.to_string())?;
    let target = IcpTarget::from_points(target_points, Some(normals)).map_err(|e| e.to_string())?;
    let opts = IcpOptions {
        method: IcpMethod::PointToPlane,
        max_correspondence_distance: 0.05,
        max_iterations: 100,
        coarse_stride: stride,
        ..IcpOptions::default()
    };
    let mut scratch = IcpScratch::with_capacity(source.len());
    let init = Isometry3::identity();
    let mut best = f64::INFINITY;
    let mut result = None;
    for _ in 0..5 {
        let t0 = Instant::now();
        let r = icp(&source, &target, &init, &opts, &mut scratch).map_err(|e| e.to_string())?;
        best = best.min(t0.elapsed().as_secs_f64());
        result = Some(r);
    }
    let r = result.ok_or("no run")?;
    let c = centroid(&source).ok_or("empty source")?;
    let rot_err = (r.transform.rotation * truth.rotation.inverse()).angle().to_degrees();
    let trans_err = (r.transform * c - truth * c).norm() * 1e3;
    println!("seconds = {best:.6}");
    println!("rot_err_deg = {rot_err:.6e}");
    println!("trans_err_mm = {trans_err:.6e}");
    println!("rmse_m = {:.6e}", r.rmse);
    println!("iterations = {}", r.iterations);
    println!("converged = {}", r.converged);
    Ok(())
}

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    match run(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
