//! Shared fixtures of the integration tests: an asymmetric test object and random poses.
#![allow(dead_code)]

use nalgebra::{Isometry3, Point3, Translation3, Unit, UnitQuaternion, Vector3};
use prefhrl_icp::{Contact, ContactPart, ContactPartDb, KdIndex, NUM_GRASP_TYPES, PointCloud, Shape, sample_union};
use rand::{Rng, RngExt};
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;

pub fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

/// An asymmetric object about 10 cm across: a box, a sphere bulging out of one corner and a
/// tilted cylindrical handle. No rotational symmetry, all six DoF constrained locally.
pub fn object_shapes() -> Vec<(Shape, Isometry3<f64>)> {
    vec![
        (Shape::Box { half: Vector3::new(0.04, 0.025, 0.015) }, Isometry3::identity()),
        (Shape::Sphere { radius: 0.018 }, Isometry3::translation(0.03, 0.018, 0.01)),
        (
            Shape::Cylinder { radius: 0.008, half_height: 0.03 },
            Isometry3::new(Vector3::new(-0.035, -0.01, 0.02), Vector3::new(0.6, 0.4, 0.0)),
        ),
    ]
}

pub fn object(n: usize, rng: &mut impl Rng) -> PointCloud {
    sample_union(&object_shapes(), n, rng).expect("valid shapes")
}

/// Uniformly random unit axis.
pub fn random_axis(rng: &mut impl Rng) -> Unit<Vector3<f64>> {
    loop {
        let v = Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        );
        let n: f64 = v.norm();
        if n > 0.1 && n <= 1.0 {
            return Unit::new_normalize(v);
        }
    }
}

/// A random rigid motion about `centre`: rotation of `max_angle` · U(0,1]… uniformly in
/// [0, max_angle] about a random axis, translation uniformly in a ball of `max_trans`.
pub fn random_motion(rng: &mut impl Rng, centre: Point3<f64>, max_angle: f64, max_trans: f64) -> Isometry3<f64> {
    let rot = UnitQuaternion::from_axis_angle(&random_axis(rng), rng.random_range(0.0..=max_angle));
    let t = random_axis(rng).into_inner() * max_trans * rng.random::<f64>().cbrt();
    about(centre, rot, t)
}

/// A motion of exactly `angle` about a random axis and exactly `trans` along a random direction.
pub fn exact_motion(rng: &mut impl Rng, centre: Point3<f64>, angle: f64, trans: f64) -> Isometry3<f64> {
    let rot = UnitQuaternion::from_axis_angle(&random_axis(rng), angle);
    about(centre, rot, random_axis(rng).into_inner() * trans)
}

/// p ↦ R (p − c) + c + t.
pub fn about(c: Point3<f64>, rot: UnitQuaternion<f64>, t: Vector3<f64>) -> Isometry3<f64> {
    Isometry3::from_parts(Translation3::from(c.coords + t), rot) * Isometry3::translation(-c.x, -c.y, -c.z)
}

/// (rotation error in degrees, error of the motion evaluated at `centre` in mm).
pub fn errors(est: &Isometry3<f64>, truth: &Isometry3<f64>, centre: Point3<f64>) -> (f64, f64) {
    let dr = (est.rotation * truth.rotation.inverse()).angle().to_degrees();
    let dt = (est * centre - truth * centre).norm() * 1e3;
    (dr, dt)
}

/// A database of three parts per grasp type cut from two objects (the test object and a flat
/// box, 2 500 points each, drawn from `rng` in that order), contacts on opposite faces; type k's
/// parts have radius `radius(k)` and normals from `normal_radius`. Returns it and the object.
pub fn two_object_database(rng: &mut impl Rng, radius: impl Fn(usize) -> f64, normal_radius: f64) -> (ContactPartDb, PointCloud) {
    let obj = object(2500, rng);
    let bx = Shape::Box { half: Vector3::new(0.05, 0.04, 0.01) }.sample(2500, rng).unwrap();
    let mut db = ContactPartDb::for_task();
    let contacts = [
        (Point3::new(0.03, 0.018, 0.028), Vector3::z(), Point3::new(0.03, 0.018, -0.015), -Vector3::z()),
        (Point3::new(0.0, 0.0, 0.015), Vector3::z(), Point3::new(0.0, 0.0, -0.015), -Vector3::z()),
        (Point3::new(-0.02, 0.025, 0.0), Vector3::y(), Point3::new(-0.02, -0.025, 0.0), -Vector3::y()),
    ];
    for k in 0..NUM_GRASP_TYPES {
        for (j, (tc, tn, ic, inn)) in contacts.iter().enumerate() {
            let cloud = if (j + k) % 2 == 0 { &obj } else { &bx };
            let tree = KdIndex::build(cloud.points()).unwrap();
            let part = ContactPart::from_cloud(cloud, &tree, Contact::new(*tc, *tn).unwrap(), Contact::new(*ic, *inn).unwrap(), radius(k), Some(normal_radius), 10).unwrap();
            db.add(k, part).unwrap();
        }
    }
    (db, obj)
}
