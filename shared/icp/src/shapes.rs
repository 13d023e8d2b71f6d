//! Synthetic surface samplers for tests and benchmarks: area-uniform random points on boxes,
//! cylinders and spheres, each with its exact outward unit normal, and unions of them.
//!
//! All shapes are centred at the origin; dimensions are in metres.

use std::f64::consts::TAU;

use nalgebra::{Isometry3, Point3, Vector3};
use rand::{Rng, RngExt};

use crate::cloud::PointCloud;
use crate::error::{Result, check_positive};

/// A primitive surface.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Shape {
    /// Axis-aligned box with the given half extents (m).
    Box {
        /// Half extents along x, y, z (m).
        half: Vector3<f64>,
    },
    /// Cylinder along z with the given radius and half height (m), caps included.
    Cylinder {
        /// Radius (m).
        radius: f64,
        /// Half height (m).
        half_height: f64,
    },
    /// Sphere of the given radius (m).
    Sphere {
        /// Radius (m).
        radius: f64,
    },
}

impl Shape {
    /// Surface area (m²).
    pub fn area(&self) -> f64 {
        match *self {
            Shape::Box { half } => {
                8.0 * (half.x * half.y + half.y * half.z + half.x * half.z)
            }
            Shape::Cylinder { radius, half_height } => {
                TAU * radius * 2.0 * half_height + 2.0 * std::f64::consts::PI * radius * radius
            }
            Shape::Sphere { radius } => 4.0 * std::f64::consts::PI * radius * radius,
        }
    }

    fn check(&self) -> Result<()> {
        match *self {
            Shape::Box { half } => {
                check_positive("half.x", half.x, false)?;
                check_positive("half.y", half.y, false)?;
                check_positive("half.z", half.z, false)
            }
            Shape::Cylinder { radius, half_height } => {
                check_positive("radius", radius, false)?;
                check_positive("half_height", half_height, false)
            }
            Shape::Sphere { radius } => check_positive("radius", radius, false),
        }
    }

    /// One area-uniform sample: (point, outward unit normal).
    pub fn sample_one<R: Rng + ?Sized>(&self, rng: &mut R) -> (Point3<f64>, Vector3<f64>) {
        match *self {
            Shape::Box { half } => {
                let areas = [half.y * half.z, half.x * half.z, half.x * half.y];
                let total = areas[0] + areas[1] + areas[2];
                let u: f64 = rng.random::<f64>() * total;
                let axis = if u < areas[0] {
                    0
                } else if u < areas[0] + areas[1] {
                    1
                } else {
                    2
                };
                let sign = if rng.random::<bool>() { 1.0 } else { -1.0 };
                let mut p = Vector3::zeros();
                for a in 0..3 {
                    p[a] = if a == axis { sign * half[a] } else { rng.random_range(-half[a]..half[a]) };
                }
                let mut n = Vector3::zeros();
                n[axis] = sign;
                (Point3::from(p), n)
            }
            Shape::Cylinder { radius, half_height } => {
                let side = TAU * radius * 2.0 * half_height;
                let cap = std::f64::consts::PI * radius * radius;
                let u: f64 = rng.random::<f64>() * (side + 2.0 * cap);
                if u < side {
                    let phi = rng.random::<f64>() * TAU;
                    let z = rng.random_range(-half_height..half_height);
                    let (s, c) = phi.sin_cos();
                    (Point3::new(radius * c, radius * s, z), Vector3::new(c, s, 0.0))
                } else {
                    let sign = if u < side + cap { 1.0 } else { -1.0 };
                    let r = radius * rng.random::<f64>().sqrt();
                    let phi = rng.random::<f64>() * TAU;
                    let (s, c) = phi.sin_cos();
                    (Point3::new(r * c, r * s, sign * half_height), Vector3::new(0.0, 0.0, sign))
                }
            }
            Shape::Sphere { radius } => {
                let z: f64 = rng.random_range(-1.0..1.0);
                let phi = rng.random::<f64>() * TAU;
                let r = (1.0 - z * z).max(0.0).sqrt();
                let n = Vector3::new(r * phi.cos(), r * phi.sin(), z);
                (Point3::from(n * radius), n)
            }
        }
    }

    /// `n` area-uniform samples as a cloud with exact normals.
    pub fn sample<R: Rng + ?Sized>(&self, n: usize, rng: &mut R) -> Result<PointCloud> {
        sample_union(&[(*self, Isometry3::identity())], n, rng)
    }
}

/// Samples `n` points from the union of posed shapes, area-weighted across shapes (interior
/// overlaps are not removed). Each element is `(shape, pose of the shape in the cloud frame)`.
pub fn sample_union<R: Rng + ?Sized>(
    shapes: &[(Shape, Isometry3<f64>)],
    n: usize,
    rng: &mut R,
) -> Result<PointCloud> {
    for (s, _) in shapes {
        s.check()?;
    }
    let total: f64 = shapes.iter().map(|(s, _)| s.area()).sum();
    let mut pts = Vec::with_capacity(n);
    let mut nrm = Vec::with_capacity(n);
    for _ in 0..n {
        let mut u = rng.random::<f64>() * total;
        let mut pick = shapes.len().saturating_sub(1);
        for (i, (s, _)) in shapes.iter().enumerate() {
            if u < s.area() {
                pick = i;
                break;
            }
            u -= s.area();
        }
        let Some((shape, pose)) = shapes.get(pick) else { break };
        let (p, nn) = shape.sample_one(rng);
        pts.push(pose * p);
        nrm.push(pose.rotation * nn);
    }
    PointCloud::with_normals(pts, nrm)
}
