//! Normals (plane, sphere, orientation), voxel downsampling, partial clouds, f32 conversion.

mod common;

use common::*;
use nalgebra::{Point3, Vector3};
use prefhrl_icp::*;
use rand::RngExt;

#[test]
fn plane_normals_are_exact_and_face_the_viewpoint() {
    let mut rng = rng(1);
    let pts: Vec<_> = (0..500)
        .map(|_| Point3::new(rng.random_range(-0.05..0.05), rng.random_range(-0.05..0.05), 0.2))
        .collect();
    let tree = KdIndex::build(&pts).unwrap();
    let up = estimate_normals(&pts, &tree, 10, NormalOrientation::Viewpoint(Point3::new(0.0, 0.0, 1.0))).unwrap();
    let down = estimate_normals(&pts, &tree, 10, NormalOrientation::Viewpoint(Point3::new(0.3, 0.0, -1.0))).unwrap();
    for (u, d) in up.iter().zip(&down) {
        assert!((u - Vector3::z()).norm() < 1e-9, "{u}");
        assert!((d + Vector3::z()).norm() < 1e-9, "{d}");
    }
}

#[test]
fn sphere_normals_are_radial_and_outward() {
    let mut rng = rng(2);
    let r = 0.05;
    let cloud = Shape::Sphere { radius: r }.sample(2000, &mut rng).unwrap();
    let tree = KdIndex::build(cloud.points()).unwrap();
    let n = estimate_normals(cloud.points(), &tree, 12, NormalOrientation::AwayFromCentroid).unwrap();
    let mut sum = 0.0f64;
    let mut worst = 0.0f64;
    for (p, n) in cloud.points().iter().zip(&n) {
        let truth = p.coords / r;
        assert!(n.dot(&truth) > 0.0, "inward normal at {p}");
        let ang = n.dot(&truth).clamp(-1.0, 1.0).acos().to_degrees();
        sum += ang;
        worst = worst.max(ang);
    }
    let mean = sum / n.len() as f64;
    eprintln!("sphere normals: mean error {mean:.3}°, worst {worst:.3}°");
    assert!(mean < 2.0 && worst < 10.0, "mean {mean}° worst {worst}°");
    // Viewpoint orientation at the camera at +x: the visible side (x > 0) faces the camera.
    let v = Point3::new(1.0, 0.0, 0.0);
    let nv = estimate_normals(cloud.points(), &tree, 12, NormalOrientation::Viewpoint(v)).unwrap();
    for (p, n) in cloud.points().iter().zip(&nv) {
        assert!(n.dot(&(v - p)) >= 0.0);
    }
}

#[test]
fn normal_estimation_rejects_bad_k() {
    let pts = vec![Point3::origin(), Point3::new(1.0, 0.0, 0.0), Point3::new(0.0, 1.0, 0.0)];
    let tree = KdIndex::build(&pts).unwrap();
    assert!(matches!(
        estimate_normals(&pts, &tree, 2, NormalOrientation::Unoriented),
        Err(IcpError::InvalidParameter { .. })
    ));
}

#[test]
fn voxel_downsampling_bounds_density_and_keeps_shape() {
    let mut rng = rng(3);
    let cloud = Shape::Box { half: Vector3::new(0.05, 0.03, 0.02) }.sample(5000, &mut rng).unwrap();
    let v = 0.01;
    let down = cloud.voxel_downsample(v).unwrap();
    assert!(down.len() < cloud.len() && down.len() > 50, "{}", down.len());
    // One point per occupied voxel: no two outputs share a cube.
    let mut keys: Vec<[i64; 3]> = down
        .points()
        .iter()
        .map(|p| [(p.x / v).floor() as i64, (p.y / v).floor() as i64, (p.z / v).floor() as i64])
        .collect();
    // The mean of a cube's points lies in the cube (convexity).
    keys.sort_unstable();
    keys.dedup();
    assert_eq!(keys.len(), down.len());
    // Every output is within half a cube diagonal of some input; normals survive, unit length.
    let tree = KdIndex::build(cloud.points()).unwrap();
    for p in down.points() {
        assert!(tree.nearest(p).1.sqrt() < v * 3f64.sqrt());
    }
    assert!(down.normals().unwrap().iter().all(|n| (n.norm() - 1.0).abs() < 1e-12));
    assert!(cloud.voxel_downsample(0.0).is_err());
}

#[test]
fn partial_clouds_are_compact_and_sized() {
    let mut rng = rng(4);
    let cloud = object(2000, &mut rng);
    let tree = KdIndex::build(cloud.points()).unwrap();
    for _ in 0..10 {
        let (seed, idx) = random_partial_radius(&cloud, &tree, 0.03, &mut rng).unwrap();
        assert!(idx.contains(&seed));
        let s = cloud.points()[seed];
        for (i, p) in cloud.points().iter().enumerate() {
            assert_eq!(idx.binary_search(&i).is_ok(), (p - s).norm() <= 0.03, "point {i}");
        }
        let (seed, idx) = random_partial_fraction(&cloud, &tree, 0.3, &mut rng).unwrap();
        assert_eq!(idx.len(), 600);
        assert!(idx.contains(&seed));
    }
    assert!(random_partial_fraction(&cloud, &tree, 1.5, &mut rng).is_err());
}

#[test]
fn f32_round_trip_and_validation() {
    let xyz = [[0.1f32, 0.2, 0.3], [1.0, -2.0, 0.5]];
    let c = PointCloud::from_xyz_f32(&xyz).unwrap();
    assert_eq!(c.to_xyz_f32(), xyz.to_vec());
    assert_eq!(PointCloud::from_flat_f32(&[0.0, 1.0]).unwrap_err(), IcpError::BadFlatLength(2));
    assert_eq!(PointCloud::from_xyz_f32(&[[0.0, f32::NAN, 0.0]]).unwrap_err(), IcpError::NonFinite(0));
    assert!(matches!(
        PointCloud::with_normals(vec![Point3::origin()], vec![]),
        Err(IcpError::LengthMismatch { .. })
    ));
    assert_eq!(KdIndex::build(&[]).unwrap_err(), IcpError::EmptyCloud);
}
