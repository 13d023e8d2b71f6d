//! The object set: shapes, masses, friction, the correct grasp type, surface sampling.
//!
//! Nine objects, three per grasp type:
//!
//! | id | name           | type        | shape (full size)                 | mass   |
//! |----|----------------|-------------|-----------------------------------|--------|
//! | 0  | small box      | pinch       | box 2 × 2 × 6 cm (upright)        | 50 g   |
//! | 1  | small cylinder | pinch       | cylinder Ø 2.4 cm, 5 cm tall      | 40 g   |
//! | 2  | flat block     | pinch       | box 5 × 3 × 2 cm (lying flat)     | 40 g   |
//! | 3  | large box      | power       | box 7 × 7 × 10 cm (upright)       | 300 g  |
//! | 4  | large cylinder | power       | cylinder Ø 8 cm, 12 cm tall       | 350 g  |
//! | 5  | ball           | power       | sphere Ø 9 cm (convex hull)       | 250 g  |
//! | 6  | bottle         | medium wrap | cylinder Ø 6 cm, 18 cm tall       | 300 g  |
//! | 7  | slim bottle    | medium wrap | cylinder Ø 4.4 cm, 15 cm tall     | 200 g  |
//! | 8  | can            | medium wrap | cylinder Ø 6.6 cm, 10 cm tall     | 250 g  |
//!
//! The object frame has its origin at the shape's centre and z up; the object rests on the
//! table (z = 0) with its centre at height [`ObjectSpec::rest_height`]. The ball is the convex
//! hull of a UV sphere (10 rings, 8 × 16 + 2 × 4 vertices, all on the sphere of the nominal
//! radius) whose flat square polar caps let it rest on the table instead of rolling away
//! ([`sphere_hull_points`]).

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use parry3d::math::{Pose, Vector};
use parry3d::shape::SharedShape;
use rand::{Rng, RngExt};

use crate::error::GraspError;
use crate::hand::GraspType;

/// Number of latitude rings of the ball's hull.
pub const SPHERE_RINGS: usize = 10;
/// Number of vertices per ring of the ball's hull.
pub const SPHERE_SEGMENTS: usize = 16;

/// The geometry of an object, in its own frame (centre at the origin, z up).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ObjectShape {
    /// A box with the given half extents along x, y, z, m.
    Cuboid {
        /// Half extents, m.
        half_extents: [f64; 3],
    },
    /// A cylinder with its axis along z.
    Cylinder {
        /// Radius, m.
        radius: f64,
        /// Half height, m.
        half_height: f64,
    },
    /// A sphere, as the convex hull of a UV sphere with flat polar caps.
    Sphere {
        /// Radius of the circumscribed sphere, m.
        radius: f64,
    },
}

/// One object of the task.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObjectSpec {
    /// Index into [`objects()`].
    pub id: u32,
    /// Human-readable name.
    pub name: &'static str,
    /// The grasp type this object belongs to (the correct option).
    pub grasp_type: GraspType,
    /// Geometry.
    pub shape: ObjectShape,
    /// Mass, kg.
    pub mass: f64,
    /// Friction coefficient (combined with the partner's by the average rule).
    pub friction: f64,
}

const OBJECTS: [ObjectSpec; 9] = [
    ObjectSpec {
        id: 0,
        name: "small box",
        grasp_type: GraspType::Pinch,
        shape: ObjectShape::Cuboid { half_extents: [0.01, 0.01, 0.03] },
        mass: 0.05,
        friction: 0.8,
    },
    ObjectSpec {
        id: 1,
        name: "small cylinder",
        grasp_type: GraspType::Pinch,
        shape: ObjectShape::Cylinder { radius: 0.012, half_height: 0.025 },
        mass: 0.04,
        friction: 0.8,
    },
    ObjectSpec {
        id: 2,
        name: "flat block",
        grasp_type: GraspType::Pinch,
        shape: ObjectShape::Cuboid { half_extents: [0.025, 0.015, 0.01] },
        mass: 0.04,
        friction: 0.8,
    },
    ObjectSpec {
        id: 3,
        name: "large box",
        grasp_type: GraspType::Power,
        shape: ObjectShape::Cuboid { half_extents: [0.035, 0.035, 0.05] },
        mass: 0.3,
        friction: 0.8,
    },
    ObjectSpec {
        id: 4,
        name: "large cylinder",
        grasp_type: GraspType::Power,
        shape: ObjectShape::Cylinder { radius: 0.04, half_height: 0.06 },
        mass: 0.35,
        friction: 0.8,
    },
    ObjectSpec {
        id: 5,
        name: "ball",
        grasp_type: GraspType::Power,
        shape: ObjectShape::Sphere { radius: 0.045 },
        mass: 0.25,
        friction: 0.8,
    },
    ObjectSpec {
        id: 6,
        name: "bottle",
        grasp_type: GraspType::MediumWrap,
        shape: ObjectShape::Cylinder { radius: 0.03, half_height: 0.09 },
        mass: 0.3,
        friction: 0.8,
    },
    ObjectSpec {
        id: 7,
        name: "slim bottle",
        grasp_type: GraspType::MediumWrap,
        shape: ObjectShape::Cylinder { radius: 0.022, half_height: 0.075 },
        mass: 0.2,
        friction: 0.8,
    },
    ObjectSpec {
        id: 8,
        name: "can",
        grasp_type: GraspType::MediumWrap,
        shape: ObjectShape::Cylinder { radius: 0.033, half_height: 0.05 },
        mass: 0.25,
        friction: 0.8,
    },
];

/// All objects, indexed by id.
pub fn objects() -> &'static [ObjectSpec] {
    &OBJECTS
}

/// The object with the given id.
pub fn object(id: u32) -> Result<&'static ObjectSpec, GraspError> {
    OBJECTS
        .get(id as usize)
        .ok_or(GraspError::UnknownObject { id, count: OBJECTS.len() })
}

/// Ids of the objects of one grasp type, in id order.
pub fn objects_of_type(grasp_type: GraspType) -> Vec<u32> {
    OBJECTS.iter().filter(|o| o.grasp_type == grasp_type).map(|o| o.id).collect()
}

/// The global context s̃ without its object id: the object's position on the table and yaw.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ObjectPose {
    /// x of the object's centre, m.
    pub x: f64,
    /// y of the object's centre, m.
    pub y: f64,
    /// Rotation about the world z axis, rad.
    pub yaw: f64,
}

impl ObjectPose {
    /// Creates a pose.
    pub fn new(x: f64, y: f64, yaw: f64) -> Self {
        Self { x, y, yaw }
    }

    /// Rejects non-finite components.
    pub fn validate(&self) -> Result<(), GraspError> {
        if self.x.is_finite() && self.y.is_finite() && self.yaw.is_finite() {
            Ok(())
        } else {
            Err(GraspError::NonFinitePose { x: self.x, y: self.y, yaw: self.yaw })
        }
    }
}

/// Table region from which [`sample_context`] draws positions: |x|, |y| ≤ this, m.
pub const TABLE_REGION_HALF: f64 = 0.10;

/// Draws s̃ = (object id, x, y, yaw): a uniformly random object, a uniform position in
/// [−0.1, 0.1]² m and a uniform yaw in [−π, π).
pub fn sample_context<R: Rng + ?Sized>(rng: &mut R) -> (u32, ObjectPose) {
    let id = rng.random_range(0..OBJECTS.len() as u32);
    let x = rng.random_range(-TABLE_REGION_HALF..TABLE_REGION_HALF);
    let y = rng.random_range(-TABLE_REGION_HALF..TABLE_REGION_HALF);
    let yaw = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
    (id, ObjectPose { x, y, yaw })
}

impl ObjectSpec {
    /// Height of the object's centre above the table when it rests upright, m.
    pub fn rest_height(&self) -> f64 {
        match self.shape {
            ObjectShape::Cuboid { half_extents } => half_extents[2],
            ObjectShape::Cylinder { half_height, .. } => half_height,
            ObjectShape::Sphere { radius } => radius * sphere_cap_cos(),
        }
    }

    /// Half extents of the object's axis-aligned bounding box in its own frame, m.
    pub fn half_extents(&self) -> [f64; 3] {
        match self.shape {
            ObjectShape::Cuboid { half_extents } => half_extents,
            ObjectShape::Cylinder { radius, half_height } => [radius, radius, half_height],
            ObjectShape::Sphere { radius } => {
                [radius, radius, radius * sphere_cap_cos()]
            }
        }
    }

    /// Radius of a sphere about the object's centre containing it, m.
    pub fn bounding_radius(&self) -> f64 {
        let h = self.half_extents();
        match self.shape {
            ObjectShape::Cuboid { .. } => (h[0] * h[0] + h[1] * h[1] + h[2] * h[2]).sqrt(),
            ObjectShape::Cylinder { radius, half_height } => radius.hypot(half_height),
            ObjectShape::Sphere { radius } => radius,
        }
    }

    /// The parry shape of the object, in the *collider* frame (see [`Self::collider_local_pose`]).
    pub fn shared_shape(&self) -> SharedShape {
        match self.shape {
            ObjectShape::Cuboid { half_extents: h } => {
                SharedShape::cuboid(h[0] as f32, h[1] as f32, h[2] as f32)
            }
            ObjectShape::Cylinder { radius, half_height } => {
                SharedShape::cylinder(half_height as f32, radius as f32)
            }
            ObjectShape::Sphere { radius } => SharedShape::convex_hull(&sphere_hull_points(radius))
                .expect("the UV-sphere vertices span a volume"),
        }
    }

    /// Pose of the collider in the object frame: parry's cylinders have their axis along y, so
    /// they are turned by +90° about x; the other shapes are at the identity.
    pub fn collider_local_pose(&self) -> Pose {
        match self.shape {
            ObjectShape::Cylinder { .. } => {
                Pose::from_rotation(parry3d::math::Rotation::from_rotation_x(std::f32::consts::FRAC_PI_2))
            }
            _ => Pose::IDENTITY,
        }
    }

    /// Object frame → world for the object resting at `pose`.
    pub fn isometry(&self, pose: &ObjectPose) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(pose.x, pose.y, self.rest_height()),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), pose.yaw),
        )
    }

    /// Signed distance of a point (object frame, m) to the object's surface: negative inside.
    /// For the ball's hull it is the radial distance |p| − t(p̂), t the distance from the centre
    /// to the hull along p̂ (exact on the surface, within cos of the face tilt elsewhere):
    /// parry's point projection onto convex polyhedra is iterative and off by up to ~2 mm here.
    pub fn signed_distance(&self, p: [f64; 3]) -> f64 {
        let shape = self.shared_shape();
        if let ObjectShape::Sphere { .. } = self.shape {
            let v = Vector::new(p[0] as f32, p[1] as f32, p[2] as f32);
            let n = v.length() as f64;
            if n < 1e-9 {
                return -self.rest_height();
            }
            return n - hull_radius_along(&shape, v / n as f32);
        }
        let local = self.collider_local_pose();
        let q = local.inverse_transform_point(Vector::new(p[0] as f32, p[1] as f32, p[2] as f32));
        let proj = shape.project_local_point(q, false);
        let d = (proj.point - q).length() as f64;
        if proj.is_inside { -d } else { d }
    }
}

/// Polar angle of the ball hull's first and last rings, rad: the flat square caps sit at
/// ±r·cos(SPHERE_CAP_ANGLE).
pub const SPHERE_CAP_ANGLE: f64 = std::f64::consts::PI / 12.0;

fn sphere_cap_cos() -> f64 {
    SPHERE_CAP_ANGLE.cos()
}

/// The vertices of the ball's hull: `SPHERE_RINGS` rings evenly spaced in polar angle from
/// θ = π/12 to 11π/12, all on the sphere of the given radius. The two polar rings are squares
/// (4 vertices), so the ball rests on a flat square face (rapier's polygonal contact features
/// hold at most four vertices: a 16-gon face on the table gives no support polygon and the ball
/// rolls off); the other rings have `SPHERE_SEGMENTS` vertices, every other one turned by half
/// a segment.
pub fn sphere_hull_points(radius: f64) -> Vec<Vector> {
    let mut pts = Vec::with_capacity(SPHERE_RINGS * SPHERE_SEGMENTS);
    for j in 0..SPHERE_RINGS {
        let theta = SPHERE_CAP_ANGLE
            + (std::f64::consts::PI - 2.0 * SPHERE_CAP_ANGLE) * j as f64 / (SPHERE_RINGS - 1) as f64;
        let polar = j == 0 || j == SPHERE_RINGS - 1;
        let segments = if polar { 4 } else { SPHERE_SEGMENTS };
        let offset = if polar || j % 2 == 0 { 0.0 } else { 0.5 };
        for i in 0..segments {
            let phi = std::f64::consts::TAU * (i as f64 + offset) / segments as f64;
            pts.push(Vector::new(
                (radius * theta.sin() * phi.cos()) as f32,
                (radius * theta.sin() * phi.sin()) as f32,
                (radius * theta.cos()) as f32,
            ));
        }
    }
    pts
}

/// The R2 low-discrepancy sequence in [0, 1)² (Roberts' generalised golden ratio).
fn r2(n: usize) -> (f64, f64) {
    const G: f64 = 1.324_717_957_244_746;
    let a1 = 1.0 / G;
    let a2 = 1.0 / (G * G);
    ((0.5 + a1 * n as f64).fract(), (0.5 + a2 * n as f64).fract())
}

/// Splits `n` into parts proportional to `weights` (largest remainder).
fn apportion(n: usize, weights: &[f64]) -> Vec<usize> {
    let total: f64 = weights.iter().sum();
    let raw: Vec<f64> = weights.iter().map(|w| n as f64 * w / total).collect();
    let mut counts: Vec<usize> = raw.iter().map(|r| r.floor() as usize).collect();
    let mut rest = n - counts.iter().sum::<usize>();
    let mut order: Vec<usize> = (0..weights.len()).collect();
    order.sort_by(|&a, &b| (raw[b] - raw[b].floor()).total_cmp(&(raw[a] - raw[a].floor())));
    for &i in order.iter().cycle() {
        if rest == 0 {
            break;
        }
        counts[i] += 1;
        rest -= 1;
    }
    counts
}

/// `n` points spread evenly (area-proportional, low-discrepancy) over the object's surface, in
/// the object frame, m. Deterministic: the same `n` gives the same points. For the ball the
/// points of a Fibonacci sphere are projected onto the hull.
pub fn object_surface_points(id: u32, n: usize) -> Result<Vec<[f32; 3]>, GraspError> {
    let spec = object(id)?;
    let mut out = Vec::with_capacity(n);
    match spec.shape {
        ObjectShape::Cuboid { half_extents: h } => {
            // Faces ±x, ±y, ±z with areas 4·h_j·h_k.
            let areas = [
                4.0 * h[1] * h[2],
                4.0 * h[1] * h[2],
                4.0 * h[0] * h[2],
                4.0 * h[0] * h[2],
                4.0 * h[0] * h[1],
                4.0 * h[0] * h[1],
            ];
            for (face, &count) in apportion(n, &areas).iter().enumerate() {
                let axis = face / 2;
                let sign = if face % 2 == 0 { 1.0 } else { -1.0 };
                let (a, b) = ((axis + 1) % 3, (axis + 2) % 3);
                for k in 0..count {
                    let (u, v) = r2(k);
                    let mut p = [0.0; 3];
                    p[axis] = sign * h[axis];
                    p[a] = (2.0 * u - 1.0) * h[a];
                    p[b] = (2.0 * v - 1.0) * h[b];
                    out.push([p[0] as f32, p[1] as f32, p[2] as f32]);
                }
            }
        }
        ObjectShape::Cylinder { radius: r, half_height: hh } => {
            let areas = [
                std::f64::consts::TAU * r * 2.0 * hh,
                std::f64::consts::PI * r * r,
                std::f64::consts::PI * r * r,
            ];
            let counts = apportion(n, &areas);
            for k in 0..counts[0] {
                let (u, v) = r2(k);
                let phi = std::f64::consts::TAU * u;
                out.push([(r * phi.cos()) as f32, (r * phi.sin()) as f32, (-hh + 2.0 * hh * v) as f32]);
            }
            for (cap, &count) in counts[1..].iter().enumerate() {
                let z = if cap == 0 { hh } else { -hh };
                for k in 0..count {
                    let (u, v) = r2(k);
                    let rho = r * u.sqrt();
                    let phi = std::f64::consts::TAU * v;
                    out.push([(rho * phi.cos()) as f32, (rho * phi.sin()) as f32, z as f32]);
                }
            }
        }
        ObjectShape::Sphere { radius } => {
            let shape = spec.shared_shape();
            let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
            for k in 0..n {
                let z = 1.0 - 2.0 * (k as f64 + 0.5) / n as f64;
                let rho = (1.0 - z * z).sqrt();
                let phi = golden * k as f64;
                let p = Vector::new(
                    (radius * rho * phi.cos()) as f32,
                    (radius * rho * phi.sin()) as f32,
                    (radius * z) as f32,
                );
                let dir = p.normalize();
                let q = dir * hull_radius_along(&shape, dir) as f32;
                out.push([q.x, q.y, q.z]);
            }
        }
    }
    Ok(out)
}

/// Distance from the centre of a convex shape containing it to its surface along unit `dir`.
fn hull_radius_along(shape: &SharedShape, dir: Vector) -> f64 {
    let ray = parry3d::query::Ray::new(Vector::ZERO, dir);
    // From inside, a non-solid cast returns the exit point.
    shape.cast_local_ray(&ray, 1.0, false).map(|t| t as f64).unwrap_or(0.0)
}

/// Maps a point from the object frame to the world for the object resting at `pose`.
pub fn object_to_world(spec: &ObjectSpec, pose: &ObjectPose, p: [f64; 3]) -> [f64; 3] {
    let w = spec.isometry(pose) * Point3::new(p[0], p[1], p[2]);
    [w.x, w.y, w.z]
}
