//! The bounded grid search of the correspondences (`prefhrl_icp::grid`) against the KD-tree's:
//! registrations and scene candidates are the same, bit for bit, where it applies (no trimming,
//! a finite correspondence limit), and the KD-tree is used where it does not.

mod common;

use common::*;
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use prefhrl_icp::*;

/// Every field of a registration's result, floats by their bits.
fn bits(r: &IcpResult) -> Vec<u64> {
    let t = r.transform.to_homogeneous();
    let mut v: Vec<u64> = t.iter().map(|x| x.to_bits()).collect();
    v.extend([r.rmse.to_bits(), r.inlier_fraction.to_bits(), r.inliers as u64, r.iterations as u64, r.converged as u64]);
    v
}

/// Point-to-plane registrations of parts of the test object onto a resampled, moved copy, from
/// near and far starts (many outliers at first): with the grid the result equals the KD-tree's
/// bit for bit; with trimming or another limit the grid is not used (the same, trivially).
#[test]
fn registrations_with_the_grid_equal_the_kd_tree_s() {
    let mut rng = rng(5);
    let source_cloud = object(1500, &mut rng);
    let truth = random_motion(&mut rng, Point3::origin(), 0.4, 0.03);
    let mut target_cloud = object(2500, &mut rng).transformed(&truth);
    estimate_cloud_normals(&mut target_cloud, 12, NormalOrientation::AwayFromCentroid).unwrap();
    let plain = IcpTarget::new(&target_cloud).unwrap();
    let gridded = IcpTarget::new(&target_cloud).unwrap().with_near_grid(0.01).unwrap();
    let (mut same, mut failed) = (0, 0);
    for trial in 0..60 {
        // A part: the source points within 3 cm of a random source point.
        let centre = source_cloud.points()[trial * 23 % source_cloud.len()];
        let part: Vec<Point3<f64>> = source_cloud.points().iter().copied().filter(|p| (p - centre).norm() < 0.03).collect();
        let init = random_motion(&mut rng, Point3::origin(), 0.3, 0.02) * truth;
        for opts in [
            IcpOptions { max_correspondence_distance: 0.01, trim_fraction: 1.0, ..IcpOptions::point_to_plane() },
            IcpOptions { max_correspondence_distance: 0.01, trim_fraction: 1.0, max_iterations: 6, ..IcpOptions::point_to_plane() },
            IcpOptions { max_correspondence_distance: 0.01, trim_fraction: 0.9, ..IcpOptions::point_to_plane() },
            IcpOptions { max_correspondence_distance: 0.02, trim_fraction: 1.0, ..IcpOptions::point_to_plane() },
            IcpOptions { max_correspondence_distance: 0.01, trim_fraction: 1.0, ..IcpOptions::point_to_point() },
        ] {
            let mut s1 = IcpScratch::default();
            let mut s2 = IcpScratch::default();
            match (icp(&part, &plain, &init, &opts, &mut s1), icp(&part, &gridded, &init, &opts, &mut s2)) {
                (Ok(a), Ok(b)) => {
                    assert_eq!(bits(&a), bits(&b), "trial {trial}, {opts:?}");
                    same += 1;
                }
                (Err(a), Err(b)) => {
                    assert_eq!(format!("{a:?}"), format!("{b:?}"), "trial {trial}");
                    failed += 1;
                }
                (a, b) => panic!("trial {trial}: {a:?} against {b:?}"),
            }
        }
    }
    assert!(same > 200, "{same} registrations compared ({failed} failed both ways)");
}

/// The scene candidates of a database of parts (three per grasp type, from the test object and
/// a flat box) on moved copies of the test object, without trimming: with the grid search
/// (the default) they equal the KD-tree's (`near_grid = false`) bit for bit, for one and for
/// two threads.
#[test]
fn scene_candidates_with_the_grid_equal_the_kd_tree_s() {
    use rand::RngExt;
    let mut rng = rng(31);
    let (db, _) = two_object_database(&mut rng, |_| 0.03, 0.003);
    let mut compared = 0;
    for scene_no in 0..4 {
        let yaw = rng.random_range(-3.1..3.1);
        let pose = Isometry3::from_parts(Translation3::new(0.1, -0.05, 0.02), UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw));
        let scene = object(2000, &mut rng).transformed(&pose).voxel_downsample(0.003).unwrap();
        for threads in [1, 2] {
            let grid = MatchOptions {
                partial_radius: 0.08,
                icp: IcpOptions { max_correspondence_distance: 0.01, trim_fraction: 1.0, ..IcpOptions::point_to_plane() },
                min_inlier_fraction: 0.3,
                threads,
                ..MatchOptions::default()
            };
            let kd = MatchOptions { near_grid: false, ..grid.clone() };
            let run = |opts: &MatchOptions| {
                let mut r = common::rng(100 + scene_no);
                SceneMatcher::new(&scene, opts).unwrap().candidates(&db, 6, &mut r, opts).unwrap()
            };
            let (a, b) = (run(&grid), run(&kd));
            assert!(!a.is_empty(), "scene {scene_no}: no candidates");
            assert_eq!(format!("{a:?}"), format!("{b:?}"), "scene {scene_no}, {threads} threads");
            compared += a.len();
        }
    }
    assert!(compared >= 24, "{compared} candidates compared");
}
