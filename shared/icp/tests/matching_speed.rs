//! The speed-ups of [`SceneMatcher::candidates`]: threads and the reuse of repeated partial
//! clouds change nothing (bit for bit); the stage-0 pruning cascade changes nothing when it
//! keeps every pair and still finds a part placed with a known pose when it keeps few.

mod common;

use common::*;
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use prefhrl_icp::*;

/// A database of several parts per grasp type cut from two objects (the test object and a flat
/// box), contacts on opposite faces.
fn database(rng: &mut rand_chacha::ChaCha8Rng) -> (ContactPartDb, PointCloud) {
    two_object_database(rng, |k| 0.02 + 0.003 * k as f64, 0.004)
}

fn yaw_pose(yaw_deg: f64, t: Vector3<f64>) -> Isometry3<f64> {
    Isometry3::from_parts(Translation3::from(t), UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw_deg.to_radians()))
}

/// Candidates of `scene` with `opts`, from a fixed RNG stream; also returns the RNG's next draw
/// (the stream must be consumed the same way).
fn run(db: &ContactPartDb, scene: &PointCloud, n: usize, opts: &MatchOptions) -> (Vec<Candidate>, u64) {
    use rand::RngExt;
    let mut r = rng(77);
    let mut m = SceneMatcher::new(scene, opts).unwrap();
    let c = m.candidates(db, n, &mut r, opts).unwrap();
    (c, r.random::<u64>())
}

/// Threads 1, 2, 3, 5 and 16 (more threads than partial clouds) give the same candidates, bit
/// for bit, as N serial `match_partial` calls with the seeds drawn in order; partial clouds
/// of large radius (every seed's partial is the whole cloud) are reused, with their own seeds.
#[test]
fn threaded_candidates_equal_serial_ones_exactly() {
    use rand::RngExt;
    let mut rng = rng(21);
    let (db, _) = database(&mut rng);
    let scene = object(1800, &mut rng).transformed(&yaw_pose(25.0, Vector3::new(0.2, -0.1, 0.05)));
    for radius in [0.03, 0.5] {
        let base = MatchOptions { partial_radius: radius, ..MatchOptions::default() };
        // The reference: one match_partial per seed, seeds drawn as candidates draws them.
        let mut r = common::rng(77);
        let mut m = SceneMatcher::new(&scene, &base).unwrap();
        let seeds: Vec<usize> = (0..7).map(|_| r.random_range(0..scene.len())).collect();
        let next = r.random::<u64>();
        let mut reference = Vec::new();
        for &s in &seeds {
            reference.extend(m.match_partial(&db, s, &base).unwrap());
        }
        assert!(reference.len() >= 7, "radius {radius}: only {} candidates", reference.len());
        assert_eq!(reference.iter().map(|c| c.seed).collect::<std::collections::BTreeSet<_>>().len(), 7.min(seeds.iter().collect::<std::collections::BTreeSet<_>>().len()));
        for threads in [1, 2, 3, 5, 16] {
            let opts = MatchOptions { threads, ..base.clone() };
            let (c, after) = run(&db, &scene, 7, &opts);
            assert_eq!(after, next, "threads {threads}: the RNG stream changed");
            assert_eq!(c, reference, "radius {radius}, threads {threads}");
        }
    }
}

/// With `prune_keep` ≥ parts × hypotheses every pair goes on to the coarse pass: the result is
/// that of no stage 0, exactly (also in resume mode, where the coarse pass continues stage 0's
/// registrations); with the coarse pass off, too.
#[test]
fn cascade_keeping_every_pair_equals_the_uncut_result() {
    let mut rng = rng(22);
    let (db, _) = database(&mut rng);
    let scene = object(1800, &mut rng).transformed(&yaw_pose(-40.0, Vector3::new(0.1, 0.3, 0.0)));
    let pairs = 3 * MatchOptions::default().yaw_hypotheses;
    for coarse in [Some(6), None] {
        let base = MatchOptions { partial_radius: 0.03, coarse_iterations: coarse, ..MatchOptions::default() };
        let (uncut, _) = run(&db, &scene, 6, &base);
        assert!(!uncut.is_empty());
        // 16 points, and 64 = coarse_max_points (resume mode: the kept pairs continue stage 0).
        for (keep, points) in [(pairs, 16), (pairs + 1, 16), (1000, 16), (pairs, 64), (1000, 64)] {
            let opts = MatchOptions { prune_keep: Some(keep), prune_points: points, ..base.clone() };
            assert_eq!(run(&db, &scene, 6, &opts).0, uncut, "coarse {coarse:?}, keep {keep}, {points} points");
        }
        // Keeping fewer pairs runs (and is allowed to differ).
        let opts = MatchOptions { prune_keep: Some(2), threads: 2, ..base.clone() };
        assert!(!run(&db, &scene, 6, &opts).0.is_empty());
    }
}

/// A part cut from the object, the object placed with a known pose G (yaw 70° and a shift) in
/// the scene, among four distractor parts of the same type (cut from a flat box): with a tight
/// cascade (2 pairs kept of 5 parts × 4 hypotheses) the best candidate is the part itself at
/// the pose G (closed form: the part frame F maps to G·F, within 2° / 2 mm), its thumb contact
/// where G puts the demonstrated one (within 4 mm, after the refinement on the scene).
#[test]
fn cascade_still_finds_a_part_placed_with_known_pose() {
    let mut rng = rng(23);
    let demo = object(3000, &mut rng);
    let tree = KdIndex::build(demo.points()).unwrap();
    let thumb = Contact::new(Point3::new(0.03, 0.018, 0.028), Vector3::z()).unwrap();
    let index = Contact::new(Point3::new(0.03, 0.018, -0.015), -Vector3::z()).unwrap();
    let part = ContactPart::from_cloud(&demo, &tree, thumb, index, 0.025, None, 10).unwrap();
    let frame = *part.frame();
    let (distractors, _) = database(&mut rng);
    let mut db = ContactPartDb::for_task();
    // The four parts of the flat box (cut where j + k is odd).
    for k in 0..NUM_GRASP_TYPES {
        for (j, p) in distractors.parts(k).unwrap().iter().enumerate() {
            if (j + k) % 2 == 1 {
                db.add(0, p.clone()).unwrap();
            }
        }
    }
    let j_true = db.add(0, part).unwrap();
    let g = yaw_pose(70.0, Vector3::new(0.4, -0.2, 0.02));
    let scene = object(3000, &mut rng).transformed(&g);
    // A seed near the demonstrated contacts: the partial cloud contains the part. Stage 0 on
    // 16 points, and stage 0 as the start of the coarse pass itself (resume mode, 64 points).
    let truth = g * frame;
    let s_truth = location_vector(&thumb.transformed(&g), &index.transformed(&g));
    for (points, iterations) in [(16, 2), (64, 2)] {
        let opts = MatchOptions {
            partial_radius: 0.05,
            prune_keep: Some(2),
            prune_points: points,
            prune_iterations: iterations,
            ..MatchOptions::default()
        };
        let mut m = SceneMatcher::new(&scene, &opts).unwrap();
        let (seed, _) = m.tree().nearest(&(g * Point3::new(0.03, 0.018, 0.0)));
        let cands = m.match_partial(&db, seed, &opts).unwrap();
        let best = cands.iter().find(|c| c.grasp_type == 0).expect("a type-0 candidate");
        assert_eq!(best.part, j_true, "{points} points: the cascade chose a distractor (d = {:.2} mm)", best.d_icp * 1e3);
        let (dr, dt) = pose_error(&best.transform, &truth);
        eprintln!("cascade ({points} points): d = {:.3} mm, pose error {:.3}° / {:.3} mm", best.d_icp * 1e3, dr.to_degrees(), dt * 1e3);
        assert!(dr.to_degrees() < 2.0 && dt < 0.002, "pose off by {:.2}° / {:.2} mm", dr.to_degrees(), dt * 1e3);
        let off = (Point3::new(best.s[0], best.s[1], best.s[2]) - Point3::new(s_truth[0], s_truth[1], s_truth[2])).norm();
        assert!(off < 0.004, "thumb off by {:.2} mm", off * 1e3);
    }
}

#[test]
fn speed_options_are_validated() {
    let db = ContactPartDb::for_task();
    let cloud = object(200, &mut rng(6));
    let mut r = rng(7);
    for (bad, name) in [
        (MatchOptions { threads: 0, ..MatchOptions::default() }, "threads"),
        (MatchOptions { prune_keep: Some(0), ..MatchOptions::default() }, "prune_keep"),
        (MatchOptions { prune_points: 5, ..MatchOptions::default() }, "prune_points"),
        (MatchOptions { prune_iterations: 0, ..MatchOptions::default() }, "prune_iterations"),
    ] {
        match match_candidates(&db, &cloud, 3, &mut r, &bad) {
            Err(IcpError::InvalidParameter { name: n, .. }) => assert_eq!(n, name),
            other => panic!("{name}: {other:?}"),
        }
    }
}
