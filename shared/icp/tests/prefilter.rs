//! The shape prefilter (`MatchOptions::part_prefilter`): the shape descriptor's invariance, the
//! cap and the rule of [`ContactPartDb::nearest_by_shape`], and that the prefiltered search is
//! the exact search when the cap is at or above the database size and otherwise only visits
//! the kept parts.

mod common;

use common::*;
use nalgebra::{Isometry3, Point3, Vector3};
use prefhrl_icp::*;

/// A pinch across a box's y faces at x = `x` (cut with radius 2 cm).
fn box_part(half: Vector3<f64>, x: f64, rng: &mut rand_chacha::ChaCha8Rng) -> ContactPart {
    let cloud = Shape::Box { half }.sample(1500, rng).unwrap();
    let tree = KdIndex::build(cloud.points()).unwrap();
    let thumb = Contact::new(Point3::new(x, half.y, 0.0), Vector3::y()).unwrap();
    let index = Contact::new(Point3::new(x, -half.y, 0.0), -Vector3::y()).unwrap();
    ContactPart::from_cloud(&cloud, &tree, thumb, index, 0.02, None, 10).unwrap()
}

/// Parts from boxes of many sizes on two grasp types: a database with a spread of source shapes.
fn database(rng: &mut rand_chacha::ChaCha8Rng) -> ContactPartDb {
    let mut db = ContactPartDb::for_task();
    for i in 0..9 {
        let s = i as f64;
        let half = Vector3::new(0.03 + 0.004 * s, 0.012 + 0.002 * (s % 4.0), 0.02 + 0.003 * (s % 3.0));
        db.add(i % 2, box_part(half, 0.01 * (s % 3.0 - 1.0), rng)).unwrap();
    }
    db
}

#[test]
fn shape_descriptor_is_sorted_and_invariant_under_rigid_motion() {
    let mut r = rng(1);
    let cloud = object(1500, &mut r);
    let d = shape_descriptor(cloud.points()).unwrap();
    assert!(d[0] >= d[1] && d[1] >= d[2] && d[2] > 0.0, "{d:?}");
    for _ in 0..5 {
        let g = Isometry3::from_parts(
            nalgebra::Translation3::new(0.3, -0.2, 0.1),
            nalgebra::UnitQuaternion::from_axis_angle(&random_axis(&mut r), 1.3),
        );
        let e = shape_descriptor(cloud.transformed(&g).points()).unwrap();
        assert!(shape_distance(&d, &e) < 1e-9, "{d:?} vs {e:?}");
    }
    // A larger box has a larger spread along its long axis.
    let small = shape_descriptor(Shape::Box { half: Vector3::new(0.02, 0.01, 0.01) }.sample(800, &mut r).unwrap().points()).unwrap();
    let large = shape_descriptor(Shape::Box { half: Vector3::new(0.06, 0.01, 0.01) }.sample(800, &mut r).unwrap().points()).unwrap();
    assert!(large[0] > 2.0 * small[0], "{small:?} {large:?}");
    assert!(shape_descriptor(&[]).is_none());
}

/// The kept set holds at most Q indices, ascending, and is exactly the Q nearest source shapes
/// (checked against a full sort); with Q at or above the type's size it is every index.
#[test]
fn nearest_by_shape_keeps_the_q_nearest_and_at_most_q() {
    let mut r = rng(2);
    let db = database(&mut r);
    let scene = shape_descriptor(Shape::Box { half: Vector3::new(0.04, 0.014, 0.025) }.sample(1200, &mut r).unwrap().points()).unwrap();
    for k in 0..db.num_types() {
        let n = db.len_of(k);
        for q in 0..n + 3 {
            let kept = db.nearest_by_shape(k, &scene, q).unwrap();
            assert_eq!(kept.len(), q.min(n), "type {k}, q {q}");
            assert!(kept.windows(2).all(|w| w[0] < w[1]), "ascending, no repeats: {kept:?}");
            let mut all: Vec<(f64, usize)> =
                db.parts(k).unwrap().iter().enumerate().map(|(j, p)| (shape_distance(p.source_shape(), &scene), j)).collect();
            all.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
            let mut want: Vec<usize> = all[..q.min(n)].iter().map(|a| a.1).collect();
            want.sort_unstable();
            assert_eq!(kept, want, "type {k}, q {q}");
        }
    }
    // The source shape is that of the cloud a part was cut from, not of the part's own points.
    let half = Vector3::new(0.05, 0.015, 0.02);
    let mut r2 = rng(3);
    let part = box_part(half, 0.0, &mut r2);
    let mut r3 = rng(3);
    let cloud = Shape::Box { half }.sample(1500, &mut r3).unwrap();
    assert_eq!(part.source_shape(), &shape_descriptor(cloud.points()).unwrap());
    assert!(db.nearest_by_shape(7, &scene, 2).is_err());
}

/// With Q ≥ every type's part count the candidates are the exact search's, bit for bit (same
/// seeds, on 1 and 2 threads); with a smaller Q every candidate's part is among the kept ones
/// and the cap holds per type.
#[test]
fn prefilter_at_the_database_size_is_the_exact_search_and_below_it_visits_only_kept_parts() {
    let mut r = rng(4);
    let db = database(&mut r);
    let scene = Shape::Box { half: Vector3::new(0.045, 0.016, 0.024) }
        .sample(1500, &mut r)
        .unwrap()
        .transformed(&Isometry3::translation(0.2, 0.1, 0.0));
    let base = MatchOptions { partial_radius: 0.03, ..MatchOptions::default() };
    let largest = (0..db.num_types()).map(|k| db.len_of(k)).max().unwrap();
    for threads in [1, 2] {
        let exact_opts = MatchOptions { threads, ..base.clone() };
        let exact = match_candidates(&db, &scene, 12, &mut rng(9), &exact_opts).unwrap();
        assert!(!exact.is_empty());
        for q in [largest, largest + 5] {
            let opts = MatchOptions { part_prefilter: Some(q), ..exact_opts.clone() };
            assert_eq!(match_candidates(&db, &scene, 12, &mut rng(9), &opts).unwrap(), exact, "q {q}, {threads} threads");
        }
        // The cascade's stage 0 on top of a prefilter at the database size: also unchanged.
        let pruned = MatchOptions { prune_keep: Some(6), ..exact_opts.clone() };
        let pruned_exact = match_candidates(&db, &scene, 12, &mut rng(9), &pruned).unwrap();
        let both = MatchOptions { part_prefilter: Some(largest), ..pruned.clone() };
        assert_eq!(match_candidates(&db, &scene, 12, &mut rng(9), &both).unwrap(), pruned_exact);
        for q in [1, 2] {
            let opts = MatchOptions { part_prefilter: Some(q), ..exact_opts.clone() };
            let m = SceneMatcher::new(&scene, &opts).unwrap();
            let kept = m.selected_parts(&db, &opts).unwrap();
            for (k, ks) in kept.iter().enumerate() {
                assert_eq!(ks.len(), q.min(db.len_of(k)));
                assert_eq!(ks, &db.nearest_by_shape(k, m.shape(), q).unwrap());
            }
            let cands = match_candidates(&db, &scene, 12, &mut rng(9), &opts).unwrap();
            assert!(!cands.is_empty());
            for c in &cands {
                assert!(kept[c.grasp_type].contains(&c.part), "q {q}: part {} of type {} not kept {:?}", c.part, c.grasp_type, kept);
            }
        }
    }
    let bad = MatchOptions { part_prefilter: Some(0), ..base };
    assert!(matches!(bad.validate(), Err(IcpError::InvalidParameter { name: "part_prefilter", .. })));
}

/// Matching ahead: a scene matched against a database that then grows part by part (the
/// registrations kept in one [`MatchCache`]) gives after every addition the candidates of a
/// fresh [`SceneMatcher::candidates`] call on the grown database with the same draws, bit for
/// bit — exact search and prefilter, 1 and 2 threads — and registers each part only once.
#[test]
fn matching_ahead_on_a_growing_database_equals_matching_from_scratch() {
    let mut r = rng(5);
    let full = database(&mut r);
    let scene = Shape::Box { half: Vector3::new(0.045, 0.016, 0.024) }
        .sample(1500, &mut r)
        .unwrap()
        .transformed(&Isometry3::translation(0.2, 0.1, 0.0));
    for (threads, prefilter) in [(1, None), (2, None), (1, Some(2)), (2, Some(3))] {
        let opts = MatchOptions { partial_radius: 0.03, threads, part_prefilter: prefilter, ..MatchOptions::default() };
        let mut db = ContactPartDb::for_task();
        let mut ahead = SceneMatcher::new(&scene, &opts).unwrap();
        let partials = ahead.draw_partials(12, &mut rng(9), &opts);
        let mut cache = MatchCache::default();
        let mut added = 0;
        for k in 0..full.num_types() {
            for part in full.parts(k).unwrap() {
                db.add(k, part.clone()).unwrap();
                added += 1;
                let cached = ahead.candidates_cached(&db, &partials, &opts, &mut cache).unwrap();
                let fresh = SceneMatcher::new(&scene, &opts).unwrap().candidates(&db, 12, &mut rng(9), &opts).unwrap();
                assert_eq!(cached, fresh, "{threads} threads, prefilter {prefilter:?}, {added} parts");
                assert!(!fresh.is_empty());
            }
        }
        // Each (distinct partial, type, part) registered at most once, whatever the calls.
        let distinct = partials.seeds().len();
        assert!(cache.registered() <= distinct * added, "{} > {distinct}·{added}", cache.registered());
    }
}

/// A part whose source shape is `shape` (a small fixed patch; only the descriptor matters to the
/// prefilter).
fn part_with_shape(shape: [f64; 3]) -> ContactPart {
    let points: Vec<Point3<f64>> = (0..16).map(|i| Point3::new(0.001 * (i % 4) as f64, 0.001 * (i / 4) as f64, 0.0)).collect();
    let thumb = Contact::new(Point3::new(0.0, 0.0, 0.0), Vector3::z()).unwrap();
    let index = Contact::new(Point3::new(0.003, 0.003, 0.0), -Vector3::z()).unwrap();
    ContactPart::from_points(points, thumb, index, 3).unwrap().with_source_shape(shape)
}

/// Sources: parts within r of a group's first member's shape share its group (in index order);
/// the per-source rule keeps every source's Q nearest members. Two sources of six (A, nearest
/// the scene, and B, 1 cm further): the per-part rule keeps A's six, the per-source rule A's
/// and B's nearest Q each; it always contains the per-part rule's set (checked on random
/// databases); one source: the per-part rule.
#[test]
fn the_per_source_rule_keeps_the_nearest_parts_of_every_source() {
    let mut db = ContactPartDb::for_task();
    // Type 0, interleaved: A members at 0, 2, …, 10 (0.1 mm·i from the scene), B at 1, 3, ….
    let scene = [0.05, 0.02, 0.01];
    for i in 0..6 {
        db.add(0, part_with_shape([0.05 + 1e-4 * i as f64, 0.02, 0.01])).unwrap();
        db.add(0, part_with_shape([0.05, 0.02 + 0.01 + 1e-4 * (5 - i) as f64, 0.01])).unwrap();
    }
    let r = 0.002;
    assert_eq!(db.sources(0, r).unwrap(), vec![vec![0, 2, 4, 6, 8, 10], vec![1, 3, 5, 7, 9, 11]]);
    assert_eq!(db.nearest_by_shape(0, &scene, 3).unwrap(), vec![0, 2, 4]);
    // B's nearest are its last members (their shapes approach the scene's with the index).
    assert_eq!(db.nearest_by_shape_per_source(0, &scene, 3, r).unwrap(), vec![0, 2, 4, 7, 9, 11]);
    // A radius that joins both sources: one source, the per-part rule.
    assert_eq!(db.sources(0, 0.05).unwrap().len(), 1);
    assert_eq!(db.nearest_by_shape_per_source(0, &scene, 3, 0.05).unwrap(), db.nearest_by_shape(0, &scene, 3).unwrap());
    // Q at or above the type's part count: every part.
    assert_eq!(db.nearest_by_shape_per_source(0, &scene, 12, r).unwrap(), (0..12).collect::<Vec<_>>());
    assert!(db.nearest_by_shape_per_source(7, &scene, 2, r).is_err());
    // Random databases: a superset of the per-part set, at most Q per source.
    let mut rr = rng(5);
    for _ in 0..50 {
        let mut db = ContactPartDb::new(1);
        let n = rand::RngExt::random_range(&mut rr, 1..30);
        for _ in 0..n {
            let centre = [0.02, 0.04, 0.06][rand::RngExt::random_range(&mut rr, 0..3)];
            db.add(0, part_with_shape([centre + rand::RngExt::random_range(&mut rr, 0.0..0.003), 0.02, 0.01])).unwrap();
        }
        let scene = [rand::RngExt::random_range(&mut rr, 0.0..0.08), 0.02, 0.01];
        for q in 1..8 {
            let per_part = db.nearest_by_shape(0, &scene, q).unwrap();
            let per_source = db.nearest_by_shape_per_source(0, &scene, q, 0.005).unwrap();
            assert!(per_part.iter().all(|j| per_source.contains(j)), "q {q}: {per_part:?} ⊄ {per_source:?}");
            let sources = db.sources(0, 0.005).unwrap();
            assert!(per_source.len() <= (q * sources.len()).min(n), "q {q}: {} parts", per_source.len());
            for s in &sources {
                let expected = if q >= n { s.len() } else { s.len().min(q) };
                assert_eq!(s.iter().filter(|j| per_source.contains(j)).count(), expected, "q {q}: every source gives its q nearest");
            }
        }
    }
}

/// The matcher follows the per-source rule: with `prefilter_source_radius` the parts it visits
/// are [`ContactPartDb::nearest_by_shape_per_source`]'s, and a non-positive radius is rejected.
#[test]
fn the_matcher_selects_parts_per_source_when_asked() {
    let mut r = rng(4);
    let db = database(&mut r);
    let scene = Shape::Box { half: Vector3::new(0.04, 0.014, 0.025) }.sample(1200, &mut r).unwrap();
    let m = SceneMatcher::new(&scene, &MatchOptions::default()).unwrap();
    let opts = MatchOptions { part_prefilter: Some(2), prefilter_source_radius: Some(0.003), ..MatchOptions::default() };
    let sel = m.selected_parts(&db, &opts).unwrap();
    for (k, ks) in sel.iter().enumerate() {
        assert_eq!(ks, &db.nearest_by_shape_per_source(k, m.shape(), 2, 0.003).unwrap());
    }
    for bad in [0.0, -1.0, f64::NAN] {
        assert!(MatchOptions { prefilter_source_radius: Some(bad), ..opts.clone() }.validate().is_err(), "radius {bad}");
    }
}
