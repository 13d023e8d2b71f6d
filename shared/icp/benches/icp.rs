//! Benchmarks of prefhrl-icp against the docs/TARGETS.md figures (2000 points, 15° / 17.5 mm):
//! one ICP match per variant (same-sample and resampled target), KD-tree build, and candidate
//! generation for one scene. Accuracy of each benchmarked match is printed once.
//!
//! `cargo bench -p prefhrl-icp --bench icp`

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::{Isometry3, Point3, Translation3, Unit, UnitQuaternion, Vector3};
use prefhrl_icp::*;
use rand::RngExt;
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

/// Exactly 15° about a fixed oblique axis and 17.5 mm along a fixed direction, about the
/// object's centroid.
fn motion(c: Point3<f64>) -> Isometry3<f64> {
    let rot = UnitQuaternion::from_axis_angle(&Unit::new_normalize(Vector3::new(1.0, 2.0, 0.5)), 15f64.to_radians());
    let t = Vector3::new(1.0, -1.0, 0.7).normalize() * 0.0175;
    Isometry3::from_parts(Translation3::from(c.coords + t), rot) * Isometry3::translation(-c.x, -c.y, -c.z)
}

fn report(name: &str, r: &IcpResult, truth: &Isometry3<f64>, c: Point3<f64>) {
    let dr = (r.transform.rotation * truth.rotation.inverse()).angle().to_degrees();
    let dt = (r.transform * c - truth * c).norm() * 1e3;
    eprintln!(
        "[accuracy] {name}: rot err {dr:.2e}°, trans err (at centroid) {dt:.2e} mm, d = {:.3e} m, {} iterations, converged {}",
        r.rmse, r.iterations, r.converged
    );
}

fn bench_icp(c: &mut Criterion) {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let src = sample_union(&object_shapes(), 2000, &mut rng).unwrap();
    let cen = src.centroid().unwrap();
    let truth = motion(cen);
    let same = src.transformed(&truth);
    let resampled = sample_union(&object_shapes(), 2000, &mut rng).unwrap().transformed(&truth);
    let init = Isometry3::identity();
    let base = IcpOptions {
        max_correspondence_distance: 0.05,
        max_iterations: 100,
        coarse_stride: 1,
        ..IcpOptions::default()
    };
    let variants = [
        ("point_to_point", IcpOptions { method: IcpMethod::PointToPoint, ..base.clone() }),
        ("point_to_plane", IcpOptions { method: IcpMethod::PointToPlane, ..base.clone() }),
        ("point_to_point_stride4", IcpOptions { method: IcpMethod::PointToPoint, coarse_stride: 4, ..base.clone() }),
        ("point_to_plane_stride4", IcpOptions { method: IcpMethod::PointToPlane, coarse_stride: 4, ..base.clone() }),
    ];
    let mut g = c.benchmark_group("icp_2000pts_15deg_17.5mm");
    for (tname, tgt) in [("same_samples", &same), ("resampled", &resampled)] {
        let target = IcpTarget::new(tgt).unwrap();
        for (vname, o) in &variants {
            let mut scratch = IcpScratch::with_capacity(src.len());
            let r = icp(src.points(), &target, &init, o, &mut scratch).unwrap();
            report(&format!("{vname}/{tname}"), &r, &truth, cen);
            g.bench_function(format!("{vname}/{tname}"), |b| {
                b.iter(|| black_box(icp(black_box(src.points()), &target, &init, o, &mut scratch).unwrap()))
            });
        }
        // Including the target's KD-tree build (what a one-shot call costs).
        let o = &variants[3].1;
        g.bench_function(format!("point_to_plane_stride4_with_tree_build/{tname}"), |b| {
            b.iter(|| black_box(icp_clouds(&src, tgt, &init, o).unwrap()))
        });
    }
    g.finish();

    let mut g = c.benchmark_group("kdtree");
    g.bench_function("build_2000", |b| b.iter(|| black_box(KdIndex::build(black_box(same.points())).unwrap())));
    let tree = KdIndex::build(same.points()).unwrap();
    g.bench_function("2000_nearest_queries", |b| {
        b.iter(|| {
            let mut s = 0.0;
            for p in src.points() {
                s += tree.nearest(p).1;
            }
            black_box(s)
        })
    });
    g.bench_function("normals_k12_2000", |b| {
        b.iter(|| black_box(estimate_normals(same.points(), &tree, 12, NormalOrientation::AwayFromCentroid).unwrap()))
    });
    g.finish();
}

/// One scene: a 2000-point partial view (the half of the object facing a camera), 10 partial
/// samples, a DB of 3 grasp types × 8 parts (2 cm contact radius, 4 mm voxels) cut from
/// demonstrations on the object and on a box.
fn bench_candidates(c: &mut Criterion) {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let obj = sample_union(&object_shapes(), 4000, &mut rng).unwrap();
    let other = Shape::Box { half: Vector3::new(0.05, 0.04, 0.01) }.sample(3000, &mut rng).unwrap();
    let mut db = ContactPartDb::for_task();
    for k in 0..NUM_GRASP_TYPES {
        for j in 0..8 {
            let cloud = if (k + j) % 2 == 0 { &obj } else { &other };
            let tree = KdIndex::build(cloud.points()).unwrap();
            // Contacts: a random surface point and the point across the object from it.
            let a = rng.random_range(0..cloud.len());
            let pa = cloud.points()[a];
            let na = cloud.normals().unwrap()[a];
            let (b, _) = tree.nearest(&(pa - na * 0.025));
            let pb = cloud.points()[b];
            let thumb = Contact::new(pa, na).unwrap();
            let index = Contact::new(pb, cloud.normals().unwrap()[b]).unwrap();
            let part = ContactPart::from_cloud(cloud, &tree, thumb, index, 0.02, Some(0.004), 10).unwrap();
            db.add(k, part).unwrap();
        }
    }
    // The scene: the object at a new pose, the half facing a camera at +x kept, 2000 points.
    let pose = Isometry3::from_parts(
        Translation3::new(0.5, 0.1, 0.05),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.4),
    );
    let full = sample_union(&object_shapes(), 4000, &mut rng).unwrap().transformed(&pose);
    let cam = Point3::new(1.5, 0.1, 0.3);
    let vis: Vec<usize> = (0..full.len())
        .filter(|&i| full.normals().unwrap()[i].dot(&(cam - full.points()[i])) > 0.0)
        .take(2000)
        .collect();
    let scene = full.select(&vis).unwrap();
    let mut scene_no_normals = scene.clone();
    scene_no_normals.clear_normals();
    let opts = MatchOptions::default();
    let part_sizes: Vec<usize> = (0..3).flat_map(|k| db.parts(k).unwrap().iter().map(|p| p.points().len())).collect();
    let n = match_candidates(&db, &scene, 10, &mut ChaCha8Rng::seed_from_u64(9), &opts).unwrap();
    eprintln!(
        "[scene] {} scene points, parts of {}–{} points ({} parts), {} candidates, best d {:.3} mm",
        scene.len(),
        part_sizes.iter().min().unwrap(),
        part_sizes.iter().max().unwrap(),
        db.len(),
        n.len(),
        n.iter().map(|c| c.d_icp).fold(f64::INFINITY, f64::min) * 1e3
    );
    let mut g = c.benchmark_group("candidates_one_scene");
    g.sample_size(10);
    g.bench_function("2000pts_10partials_3x8parts_4yaw", |b| {
        let mut r = ChaCha8Rng::seed_from_u64(9);
        b.iter(|| black_box(match_candidates(&db, &scene, 10, &mut r, &opts).unwrap()))
    });
    g.bench_function("same_incl_normal_estimation", |b| {
        let mut r = ChaCha8Rng::seed_from_u64(9);
        b.iter(|| black_box(match_candidates(&db, &scene_no_normals, 10, &mut r, &opts).unwrap()))
    });
    let full_opts = MatchOptions { coarse_iterations: None, ..MatchOptions::default() };
    g.bench_function("2000pts_10partials_3x8parts_4yaw_no_pruning", |b| {
        let mut r = ChaCha8Rng::seed_from_u64(9);
        b.iter(|| black_box(match_candidates(&db, &scene, 10, &mut r, &full_opts).unwrap()))
    });
    // The speed options: threads (same result), the stage-0 cascade (keeps 8 pairs of 32 per
    // type), both. The scene matcher is built once, as perception does per scene.
    for (name, o) in [
        ("threads_2", MatchOptions { threads: 2, ..opts.clone() }),
        ("cascade_keep8_16pts_2it", MatchOptions { prune_keep: Some(8), ..opts.clone() }),
        ("cascade_keep8_16pts_2it_threads_2", MatchOptions { prune_keep: Some(8), threads: 2, ..opts.clone() }),
    ] {
        let mut m = SceneMatcher::new(&scene, &o).unwrap();
        g.bench_function(format!("2000pts_10partials_3x8parts_4yaw_{name}"), |b| {
            let mut r = ChaCha8Rng::seed_from_u64(9);
            b.iter(|| black_box(m.candidates(&db, 10, &mut r, &o).unwrap()))
        });
    }
    g.finish();
}

criterion_group!(benches, bench_icp, bench_candidates);
criterion_main!(benches);
