//! ICP accuracy: exact recovery without noise, graceful degradation with noise and partial
//! overlap, for point-to-point and point-to-plane.

mod common;

use common::*;
use nalgebra::{Isometry3, Point3};
use prefhrl_icp::*;

fn opts(method: IcpMethod, max_corr: f64, trim: f64) -> IcpOptions {
    IcpOptions {
        method,
        max_iterations: if method == IcpMethod::PointToPoint { 200 } else { 50 },
        max_correspondence_distance: max_corr,
        trim_fraction: trim,
        translation_tolerance: 1e-8,
        rotation_tolerance: 1e-8,
        point_weight: 0.01,
        coarse_stride: 1,
        min_inliers: 6,
    }
}

/// Cuts a contact-part-like patch (all points within `r` of a seed point) out of `cloud`.
fn patch(cloud: &PointCloud, seed: usize, r: f64) -> PointCloud {
    let tree = KdIndex::build(cloud.points()).unwrap();
    cloud.select(&tree.within(&cloud.points()[seed], r)).unwrap()
}

/// Smallest over largest eigenvalue of the point-to-plane information matrix Σ J Jᵀ of a
/// patch (rotations scaled by the patch radius): ≈ 0 for patches that let ICP slide (planes,
/// cylinders, spheres), larger for patches that pin all six degrees of freedom.
fn conditioning(part: &PointCloud) -> f64 {
    let c = part.centroid().unwrap();
    let rad = part.points().iter().map(|p| (p - c).norm()).fold(0.0, f64::max);
    let mut a = nalgebra::Matrix6::<f64>::zeros();
    for (p, n) in part.points().iter().zip(part.normals().unwrap()) {
        let cr = (p - c).cross(n) / rad;
        let j = nalgebra::Vector6::new(cr.x, cr.y, cr.z, n.x, n.y, n.z);
        a += j * j.transpose();
    }
    let e = a.symmetric_eigen().eigenvalues;
    e.min() / e.max()
}

/// Source: a 3 cm patch of the object (a part), with a random motion about its centroid of up
/// to 20° and 2 cm; target: the moved part itself (`whole = false`) or the whole moved object
/// (`whole = true`). Same samples, no noise. Patches that do not pin all six DoF (conditioning
/// < 1e-3: flat or cylindrical patches, on which any ICP slides) are skipped and counted.
/// Returns (recovered, well-conditioned trials).
fn recover_part(method: IcpMethod, whole: bool) -> (usize, usize) {
    let mut rng = rng(11);
    let obj = object(3000, &mut rng);
    let mut worst = (0.0f64, 0.0f64);
    let (mut ok, mut tried, mut skipped) = (0, 0, 0);
    for trial in 0..40 {
        let seed = (trial * 97) % obj.len();
        let part = patch(&obj, seed, 0.03);
        let c = part.centroid().unwrap();
        let truth = random_motion(&mut rng, c, 20f64.to_radians(), 0.02);
        if conditioning(&part) < 1e-3 {
            skipped += 1;
            continue;
        }
        tried += 1;
        let target = if whole { obj.transformed(&truth) } else { part.transformed(&truth) };
        let target = IcpTarget::new(&target).unwrap();
        let mut scratch = IcpScratch::default();
        let r = icp(part.points(), &target, &Isometry3::identity(), &opts(method, 0.05, 1.0), &mut scratch)
            .unwrap();
        let (er, et) = errors(&r.transform, &truth, c);
        if er < 1.0 && et < 1.0 {
            ok += 1;
            worst = (worst.0.max(er), worst.1.max(et));
        } else {
            eprintln!(
                "{method:?} trial {trial}: {er:.3}° {et:.3} mm, rmse {:.2e}, {} it, conditioning {:.2e}",
                r.rmse,
                r.iterations,
                conditioning(&part)
            );
        }
    }
    eprintln!(
        "{method:?} onto {}: {ok}/{tried} within 1°/1 mm ({skipped} degenerate patches skipped), worst recovered {:.2e}° {:.2e} mm",
        if whole { "whole object" } else { "moved part" },
        worst.0,
        worst.1
    );
    (ok, tried)
}

#[test]
fn point_to_point_recovers_part_motion() {
    let (ok, n) = recover_part(IcpMethod::PointToPoint, false);
    assert!(n >= 20 && ok == n, "{ok}/{n}");
    // Onto the whole object a neighbouring region can capture the part: a rate, not all.
    let (ok, n) = recover_part(IcpMethod::PointToPoint, true);
    assert!(ok as f64 >= 0.8 * n as f64, "{ok}/{n}");
}

#[test]
fn point_to_plane_recovers_part_motion() {
    let (ok, n) = recover_part(IcpMethod::PointToPlane, false);
    assert!(n >= 20 && ok == n, "{ok}/{n}");
    let (ok, n) = recover_part(IcpMethod::PointToPlane, true);
    assert!(ok as f64 >= 0.8 * n as f64, "{ok}/{n}");
}

/// Whole object onto itself, every trial at up to 20° / 2 cm: both variants must be exact.
#[test]
fn whole_object_recovery_is_exact() {
    let mut rng = rng(3);
    let obj = object(2000, &mut rng);
    let c = obj.centroid().unwrap();
    for (method, stride) in [
        (IcpMethod::PointToPoint, 1),
        (IcpMethod::PointToPlane, 1),
        (IcpMethod::PointToPoint, 4),
        (IcpMethod::PointToPlane, 4),
    ] {
        for _ in 0..10 {
            let truth = random_motion(&mut rng, c, 20f64.to_radians(), 0.02);
            let o = IcpOptions { coarse_stride: stride, ..opts(method, 0.05, 1.0) };
            let r = icp_clouds(&obj, &obj.transformed(&truth), &Isometry3::identity(), &o).unwrap();
            let (er, et) = errors(&r.transform, &truth, c);
            assert!(er < 1e-3 && et < 1e-3, "{method:?}: {er}° {et} mm");
            assert!(r.rmse < 1e-6 && r.inlier_fraction == 1.0, "{r:?}");
        }
    }
}

/// Gaussian noise on the target (independent sampling of source and target): errors grow
/// smoothly with σ and stay bounded. Prints the table (`--nocapture`).
#[test]
fn noise_degrades_gracefully() {
    let sigmas_mm = [0.0, 0.25, 0.5, 1.0, 2.0];
    let trials = 12;
    eprintln!("| method | σ (mm) | mean rot (°) | max rot (°) | mean trans (mm) | max trans (mm) | mean d (mm) |");
    eprintln!("|---|---|---|---|---|---|---|");
    for method in [IcpMethod::PointToPoint, IcpMethod::PointToPlane] {
        let mut means = Vec::new();
        for &s in &sigmas_mm {
            let mut rng = rng(77);
            let (mut sr, mut st, mut mr, mut mt, mut sd) = (0.0, 0.0, 0.0f64, 0.0f64, 0.0);
            for _ in 0..trials {
                let src = object(2000, &mut rng);
                let mut tgt = object(2000, &mut rng);
                tgt.add_gaussian_noise(s * 1e-3, &mut rng).unwrap();
                let c = src.centroid().unwrap();
                let truth = random_motion(&mut rng, c, 15f64.to_radians(), 0.0175);
                let tgt = tgt.transformed(&truth);
                let r = icp_clouds(&src, &tgt, &Isometry3::identity(), &opts(method, 0.05, 1.0)).unwrap();
                let (er, et) = errors(&r.transform, &truth, c);
                sr += er;
                st += et;
                mr = mr.max(er);
                mt = mt.max(et);
                sd += r.rmse * 1e3;
            }
            let n = trials as f64;
            eprintln!(
                "| {method:?} | {s} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} |",
                sr / n, mr, st / n, mt, sd / n
            );
            means.push((sr / n, st / n, mr, mt, sd / n));
        }
        // Bounded: at σ = 1 mm still well within a degree and a couple of millimetres.
        let at1 = means[3];
        assert!(at1.2 < 1.5 && at1.3 < 2.0, "{method:?} at 1 mm: {at1:?}");
        // Smooth: the matching error grows with σ, and every mean pose error stays under a
        // line floor + slope·σ (floor = twice the noise-free error from resampling; slope
        // 0.5°/mm and 0.5 mm/mm): no breakdown anywhere on the range.
        let (r0, t0) = (means[0].0, means[0].1);
        for (w, &s) in means.windows(2).zip(&sigmas_mm[1..]) {
            assert!(w[1].4 >= w[0].4 * 0.98, "{method:?}: d not increasing {means:?}");
            assert!(w[1].0 <= 2.0 * r0 + 0.5 * s && w[1].1 <= 2.0 * t0 + 0.5 * s, "{method:?}: {means:?}");
        }
    }
}

/// Partial overlap 50–80 %: source a patch holding 45 % of the object; the target lacks a
/// compact blob of the patch so that only a fraction f of the source has a counterpart.
/// Trimming at 0.95·f, moderate initial error (5°, 5 mm).
#[test]
fn partial_overlap_converges() {
    let mut rng = rng(5);
    let obj = object(3000, &mut rng);
    let tree = KdIndex::build(obj.points()).unwrap();
    for method in [IcpMethod::PointToPoint, IcpMethod::PointToPlane] {
        for &f in &[0.5, 0.65, 0.8] {
            let mut ok = 0;
            let trials = 10;
            let mut worst = (0.0f64, 0.0f64);
            for _ in 0..trials {
                let (_, src_idx) = random_partial_fraction(&obj, &tree, 0.45, &mut rng).unwrap();
                let src = obj.select(&src_idx).unwrap();
                // Remove the (1−f)|S| source points nearest to a random source point.
                let src_tree = KdIndex::build(src.points()).unwrap();
                let (_, bite) = random_partial_fraction(&src, &src_tree, 1.0 - f, &mut rng).unwrap();
                let mut removed = vec![false; obj.len()];
                for &b in &bite {
                    removed[src_idx[b]] = true;
                }
                let keep: Vec<usize> = (0..obj.len()).filter(|&i| !removed[i]).collect();
                let c = src.centroid().unwrap();
                let truth = exact_motion(&mut rng, c, 5f64.to_radians(), 0.005);
                let tgt = obj.select(&keep).unwrap().transformed(&truth);
                let r = icp_clouds(&src, &tgt, &Isometry3::identity(), &opts(method, 0.02, 0.95 * f)).unwrap();
                let (er, et) = errors(&r.transform, &truth, c);
                worst = (worst.0.max(er), worst.1.max(et));
                if er < 1.0 && et < 1.0 {
                    ok += 1;
                }
            }
            eprintln!("{method:?} overlap {f}: {ok}/{trials} within 1°/1 mm, worst {:.3}° {:.3} mm", worst.0, worst.1);
            assert!(ok >= trials - 1, "{method:?} overlap {f}: {ok}/{trials}");
        }
    }
}

/// Exactness of the closed-form step and of the error definitions on tiny inputs.
#[test]
fn kabsch_single_step_and_rmse_definition() {
    let src = vec![
        Point3::new(0.0, 0.0, 0.0),
        Point3::new(0.1, 0.0, 0.0),
        Point3::new(0.0, 0.1, 0.0),
        Point3::new(0.0, 0.0, 0.1),
    ];
    let truth = Isometry3::new(nalgebra::Vector3::new(0.001, -0.002, 0.003), nalgebra::Vector3::new(0.05, 0.02, -0.03));
    let tgt: Vec<_> = src.iter().map(|p| truth * p).collect();
    let target = IcpTarget::from_points(tgt, None).unwrap();
    let mut scratch = IcpScratch::default();
    let o = IcpOptions { max_correspondence_distance: 1.0, min_inliers: 3, ..IcpOptions::point_to_point() };
    let r = icp(&src, &target, &Isometry3::identity(), &o, &mut scratch).unwrap();
    let (er, et) = pose_error(&r.transform, &truth);
    assert!(er < 1e-12 && et < 1e-12, "{er} {et}");
    assert!(r.iterations <= 2 && r.converged);
    // Point-to-plane without normals is an error, not a panic.
    let e = icp(&src, &target, &Isometry3::identity(), &IcpOptions::point_to_plane(), &mut scratch);
    assert_eq!(e.unwrap_err(), IcpError::MissingNormals);
    // d is the inlier RMSE: one point 3 mm off, max distance 1 cm → sqrt(9e-6 / 4).
    let mut moved = src.clone();
    moved[3].z += 0.003;
    let o = IcpOptions { max_iterations: 1, max_correspondence_distance: 0.01, min_inliers: 3, ..IcpOptions::point_to_point() };
    let target = IcpTarget::from_points(src.clone(), None).unwrap();
    // Evaluate at the identity: 1 iteration of Kabsch moves it, so check with a tolerance instead.
    let r = icp(&moved, &target, &Isometry3::identity(), &o, &mut scratch).unwrap();
    assert!(r.rmse <= (9e-6f64 / 4.0).sqrt() + 1e-12 && r.inliers == 4, "{r:?}");
}
