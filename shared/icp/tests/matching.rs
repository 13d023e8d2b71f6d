//! Contact parts, the database, candidate matching, the grasp location vector and the prior.

mod common;

use common::*;
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use prefhrl_icp::*;

/// A distinctive pinch: thumb on top of the sphere bump, index under the box below it.
fn bump_contacts() -> (Contact, Contact) {
    (
        Contact::new(Point3::new(0.03, 0.018, 0.028), Vector3::z()).unwrap(),
        Contact::new(Point3::new(0.03, 0.018, -0.015), -Vector3::z()).unwrap(),
    )
}

fn part_of(cloud: &PointCloud, thumb: Contact, index: Contact, r: f64) -> ContactPart {
    let tree = KdIndex::build(cloud.points()).unwrap();
    ContactPart::from_cloud(cloud, &tree, thumb, index, r, None, 10).unwrap()
}

fn yaw_pose(yaw_deg: f64, t: Vector3<f64>) -> Isometry3<f64> {
    Isometry3::from_parts(Translation3::from(t), UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw_deg.to_radians()))
}

fn apply_s(g: &Isometry3<f64>, s: &[f64; 12]) -> [f64; 12] {
    let (a, b) = contacts_from_location(s).unwrap();
    location_vector(&a.transformed(g), &b.transformed(g))
}

fn s_dist(a: &[f64; 12], b: &[f64; 12]) -> (f64, f64) {
    let c = ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
        .max(((a[6] - b[6]).powi(2) + (a[7] - b[7]).powi(2) + (a[8] - b[8]).powi(2)).sqrt());
    let na = Vector3::new(a[3], a[4], a[5]).angle(&Vector3::new(b[3], b[4], b[5]));
    let nb = Vector3::new(a[9], a[10], a[11]).angle(&Vector3::new(b[9], b[10], b[11]));
    (c, na.max(nb).to_degrees())
}

#[test]
fn database_grows_on_add_only() {
    let mut rng = rng(1);
    let obj = object(1500, &mut rng);
    let (t, i) = bump_contacts();
    let mut db = ContactPartDb::for_task();
    assert_eq!((db.num_types(), db.len()), (NUM_GRASP_TYPES, 0));
    assert_eq!(db.add(1, part_of(&obj, t, i, 0.02)).unwrap(), 0);
    assert_eq!(db.add(1, part_of(&obj, t, i, 0.025)).unwrap(), 1);
    assert_eq!((db.len(), db.len_of(0), db.len_of(1), db.len_of(2)), (2, 0, 2, 0));
    // A bad grasp type is an error and changes nothing.
    assert_eq!(
        db.add(3, part_of(&obj, t, i, 0.02)).unwrap_err(),
        IcpError::BadGraspType { grasp_type: 3, num_types: 3 }
    );
    assert_eq!(db.len(), 2);
    // Matching reads the database and leaves it as it was.
    let before = db.clone();
    let _ = match_candidates(&db, &obj, 5, &mut rng, &MatchOptions::default()).unwrap();
    assert_eq!(db, before);
    assert!(db.parts(5).is_err());
}

#[test]
fn part_frame_and_location_vector() {
    let mut rng = rng(2);
    let obj = object(2000, &mut rng);
    let (t, i) = bump_contacts();
    let part = part_of(&obj, t, i, 0.02);
    // Part frame: centred points; contacts expressed in it; frame maps back exactly.
    let c = centroid(part.points()).unwrap();
    assert!(c.coords.norm() < 1e-12);
    let s_orig = part.location_vector(part.frame());
    assert!(s_dist(&s_orig, &location_vector(&t, &i)).0 < 1e-12);
    // Every part point lies within the radius of a contact, every such cloud point is kept.
    let back: Vec<_> = part.points().iter().map(|p| part.frame() * p).collect();
    let near = |p: &Point3<f64>| (p - t.centre).norm() <= 0.02 || (p - i.centre).norm() <= 0.02;
    assert!(back.iter().all(near));
    assert_eq!(back.len(), obj.points().iter().filter(|p| near(p)).count());
    // Equivariance of s: s(G·H) = G ⊙ s(H).
    for _ in 0..20 {
        let h = random_motion(&mut rng, Point3::origin(), 1.0, 0.3);
        let g = random_motion(&mut rng, Point3::new(0.1, 0.2, 0.0), 2.0, 0.5);
        let (dc, dn) = s_dist(&part.location_vector(&(g * h)), &apply_s(&g, &part.location_vector(&h)));
        assert!(dc < 1e-12 && dn < 1e-9);
    }
}

/// The scene holds the same object, moved (yaw 20°, translated) and resampled: the candidate
/// with the lowest d puts the contacts where the moved demonstration's contacts are.
#[test]
fn matching_finds_the_demonstrated_location() {
    let mut rng = rng(3);
    let demo = object(2500, &mut rng);
    let (t, i) = bump_contacts();
    let mut db = ContactPartDb::for_task();
    db.add(0, part_of(&demo, t, i, 0.025)).unwrap();
    let g = yaw_pose(20.0, Vector3::new(0.5, 0.2, 0.1));
    let scene = object(2500, &mut rng).transformed(&g);
    let truth = location_vector(&t.transformed(&g), &i.transformed(&g));
    let opts = MatchOptions::default();
    let mut m = SceneMatcher::new(&scene, &opts).unwrap();
    let cands = m.candidates(&db, 40, &mut rng, &opts).unwrap();
    assert!(!cands.is_empty());
    let best = cands.iter().min_by(|a, b| a.d_icp.total_cmp(&b.d_icp)).unwrap();
    let (dc, dn) = s_dist(&best.s, &truth);
    eprintln!(
        "{} candidates; best d = {:.2} mm, inliers {:.2}; s off by {:.2} mm / {:.2}°",
        cands.len(),
        best.d_icp * 1e3,
        best.inlier_fraction,
        dc * 1e3,
        dn
    );
    assert!(dc < 0.005 && dn < 10.0, "{dc} m {dn}°");
    assert!(cands.iter().all(|c| c.grasp_type == 0 && c.part == 0 && c.d_icp.is_finite()));
    // The grasp part on the scene lies around the true contacts.
    let gp = m.grasp_part(&db.parts(0).unwrap()[0], &best.transform, 0.003);
    assert!(!gp.is_empty());
}

/// A DB holding a part of a thin box (pinch across its 2 cm thickness): a box scene matches
/// with a lower d than a sphere or a thick cylinder scene.
#[test]
fn same_shape_matches_better_than_different_shape() {
    let mut rng = rng(4);
    let bx = Shape::Box { half: Vector3::new(0.05, 0.04, 0.01) };
    let demo = bx.sample(2500, &mut rng).unwrap();
    let thumb = Contact::new(Point3::new(0.03, 0.0, 0.01), Vector3::z()).unwrap();
    let index = Contact::new(Point3::new(0.03, 0.0, -0.01), -Vector3::z()).unwrap();
    let mut db = ContactPartDb::for_task();
    db.add(0, part_of(&demo, thumb, index, 0.02)).unwrap();
    let g = yaw_pose(35.0, Vector3::new(0.4, -0.1, 0.05));
    let opts = MatchOptions { partial_radius: 0.03, ..MatchOptions::default() };
    let best_d = |cloud: PointCloud, rng: &mut rand_chacha::ChaCha8Rng| {
        let c = match_candidates(&db, &cloud.transformed(&g), 20, rng, &opts).unwrap();
        (c.iter().map(|c| c.d_icp).fold(f64::INFINITY, f64::min), c.len())
    };
    // Same density (points per m²) for all three scenes.
    let density = 2500.0 / bx.area();
    let n = |s: Shape| (density * s.area()) as usize;
    let sphere = Shape::Sphere { radius: 0.04 };
    let cyl = Shape::Cylinder { radius: 0.03, half_height: 0.05 };
    let (d_box, n_box) = best_d(bx.sample(2500, &mut rng).unwrap(), &mut rng);
    let (d_sph, n_sph) = best_d(sphere.sample(n(sphere), &mut rng).unwrap(), &mut rng);
    let (d_cyl, n_cyl) = best_d(cyl.sample(n(cyl), &mut rng).unwrap(), &mut rng);
    eprintln!(
        "best d: box {:.3} mm ({n_box}), sphere {:.3} mm ({n_sph}), cylinder {:.3} mm ({n_cyl})",
        d_box * 1e3,
        d_sph * 1e3,
        d_cyl * 1e3
    );
    assert!(n_box > 0);
    assert!(d_box < d_sph && d_box < d_cyl);
    assert!(icp_prior(d_box, 1e-3) > icp_prior(d_sph, 1e-3));
}

/// Transforming the cloud transforms every candidate's s (same seeds). A yaw of 90° about the
/// up axis maps the set of yaw hypotheses onto itself, so the ICP runs are the same up to
/// rounding and s must transform exactly.
#[test]
fn candidates_are_equivariant() {
    let mut rng = rng(5);
    let demo = object(2000, &mut rng);
    let (t, i) = bump_contacts();
    let mut db = ContactPartDb::for_task();
    db.add(0, part_of(&demo, t, i, 0.025)).unwrap();
    db.add(2, part_of(&demo, Contact::new(Point3::new(0.0, 0.0, 0.015), Vector3::z()).unwrap(),
        Contact::new(Point3::new(0.0, 0.0, -0.015), -Vector3::z()).unwrap(), 0.02)).unwrap();
    let scene = object(2000, &mut rng);
    let opts = MatchOptions::default();
    for g in [yaw_pose(90.0, Vector3::new(0.3, -0.2, 0.05)), yaw_pose(-180.0, Vector3::new(-0.1, 0.0, 0.0))] {
        let mut a = SceneMatcher::new(&scene, &opts).unwrap();
        let mut b = SceneMatcher::new(&scene.transformed(&g), &opts).unwrap();
        let mut n = 0;
        for seed in (0..scene.len()).step_by(97) {
            let ca = a.match_partial(&db, seed, &opts).unwrap();
            let cb = b.match_partial(&db, seed, &opts).unwrap();
            assert_eq!(ca.len(), cb.len());
            for (x, y) in ca.iter().zip(&cb) {
                assert_eq!((x.grasp_type, x.part), (y.grasp_type, y.part));
                let (dc, dn) = s_dist(&apply_s(&g, &x.s), &y.s);
                assert!(dc < 1e-6 && dn < 1e-4, "seed {seed}: {dc} m, {dn}°");
                assert!((x.d_icp - y.d_icp).abs() < 1e-9);
                n += 1;
            }
        }
        assert!(n > 10, "only {n} candidates compared");
    }
}

#[test]
fn prior_rises_as_the_match_improves() {
    assert_eq!(icp_prior(0.0, 1e-3), 0.0);
    assert!(icp_prior(0.5e-3, 1e-3) > icp_prior(2e-3, 1e-3));
    assert!((icp_prior(2e-3, 1e-3) + 2.0).abs() < 1e-12);
    assert_eq!(icp_prior(f64::NAN, 1e-3), f64::NEG_INFINITY);
    assert_eq!(icp_prior_gaussian(0.0, 1e-3), 1.0);
    assert!(icp_prior_gaussian(0.5e-3, 1e-3) > icp_prior_gaussian(2e-3, 1e-3));
    assert_eq!(icp_prior_gaussian(f64::INFINITY, 1e-3), 0.0);
}

#[test]
fn options_are_validated() {
    let db = ContactPartDb::for_task();
    let cloud = object(200, &mut rng(6));
    let mut r = rng(7);
    for bad in [
        MatchOptions { partial_radius: 0.0, ..MatchOptions::default() },
        MatchOptions { yaw_hypotheses: 0, ..MatchOptions::default() },
        MatchOptions { min_inlier_fraction: 1.5, ..MatchOptions::default() },
        MatchOptions { icp: IcpOptions { trim_fraction: 0.0, ..IcpOptions::default() }, ..MatchOptions::default() },
    ] {
        assert!(matches!(match_candidates(&db, &cloud, 3, &mut r, &bad), Err(IcpError::InvalidParameter { .. })));
    }
    assert_eq!(match_candidates(&db, &PointCloud::default(), 3, &mut r, &MatchOptions::default()).unwrap_err(), IcpError::EmptyCloud);
}
