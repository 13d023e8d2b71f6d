//! The virtual depth camera: ray casts (parry3d) onto the object only, with Gaussian range noise.
//!
//! A pinhole camera at `eye` (world frame) looks at the object's centre c. Its image is a
//! `resolution × resolution` grid of rays from the eye through a square window perpendicular to
//! the viewing direction f = (c − eye)/|c − eye| at the object, of half size
//! `margin · r_bound` (r_bound: the object's bounding radius), so the object fills the image
//! whatever its pose (a region of interest of a fixed camera). Each ray is cast against the
//! object's shape alone (the table and the hand are not in the scene); a hit at range t becomes
//! the point eye + (t + ε)·d with ε ~ N(0, σ²) along the unit ray direction d. Rays that miss
//! give no point, so the cloud has at most resolution² ≤ 4096 points, all on the camera-facing
//! side of the object. Deterministic for a given RNG state.

use nalgebra::Vector3;
use parry3d::math::Vector;
use parry3d::query::Ray;
use rand::Rng;
use rand_distr::{Distribution, Normal};

use crate::error::GraspError;
use crate::objects::{object, ObjectPose};
use crate::params::GraspParams;
use crate::world::to_pose;

/// Largest number of points in a cloud.
pub const MAX_CLOUD_POINTS: usize = 4096;

/// Depth-camera parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraParams {
    /// Camera position, world frame, m.
    pub eye: [f64; 3],
    /// Rays per image side (resolution² ≤ 4096).
    pub resolution: usize,
    /// Standard deviation σ of the range noise, m.
    pub noise_std: f64,
    /// Half size of the image window in units of the object's bounding radius.
    pub margin: f64,
}

impl Default for CameraParams {
    fn default() -> Self {
        Self { eye: [0.45, -0.30, 0.45], resolution: 64, noise_std: 0.0015, margin: 1.1 }
    }
}

impl CameraParams {
    /// Checks ranges.
    pub fn validate(&self) -> Result<(), GraspError> {
        let bad = |name, reason: String| Err(GraspError::InvalidParams { name, reason });
        if !self.eye.iter().all(|v| v.is_finite()) {
            return bad("camera.eye", "non-finite".into());
        }
        if self.resolution == 0 || self.resolution * self.resolution > MAX_CLOUD_POINTS {
            return bad("camera.resolution", format!("{}² must be in 1..=4096", self.resolution));
        }
        if !(self.noise_std.is_finite() && self.noise_std >= 0.0) {
            return bad("camera.noise_std", format!("{} must be finite and ≥ 0", self.noise_std));
        }
        if !(self.margin.is_finite() && self.margin > 0.0) {
            return bad("camera.margin", format!("{} must be finite and > 0", self.margin));
        }
        Ok(())
    }
}

/// A cloud point with the surface normal of the ray hit (world frame).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CloudPoint {
    /// Noisy point, m.
    pub point: [f32; 3],
    /// Outward unit normal of the surface where the (noise-free) ray hit.
    pub normal: [f32; 3],
}

/// The partial point cloud (world frame, m) of object `object_id` resting at `pose`.
pub fn depth_cloud<R: Rng + ?Sized>(
    params: &GraspParams,
    object_id: u32,
    pose: &ObjectPose,
    rng: &mut R,
) -> Result<Vec<[f32; 3]>, GraspError> {
    Ok(depth_cloud_with_normals(params, object_id, pose, rng)?.into_iter().map(|p| p.point).collect())
}

/// [`depth_cloud`] with the surface normal of every hit.
pub fn depth_cloud_with_normals<R: Rng + ?Sized>(
    params: &GraspParams,
    object_id: u32,
    pose: &ObjectPose,
    rng: &mut R,
) -> Result<Vec<CloudPoint>, GraspError> {
    let cam = &params.camera;
    cam.validate()?;
    pose.validate()?;
    let spec = object(object_id)?;
    let noise = Normal::new(0.0, cam.noise_std).map_err(|e| GraspError::InvalidParams {
        name: "camera.noise_std",
        reason: e.to_string(),
    })?;
    let iso = spec.isometry(pose);
    let shape_pose = to_pose(&iso) * spec.collider_local_pose();
    let shape = spec.shared_shape();
    let eye = Vector3::new(cam.eye[0], cam.eye[1], cam.eye[2]);
    let centre = iso.translation.vector;
    let to_obj = centre - eye;
    let dist = to_obj.norm();
    if !(dist > spec.bounding_radius()) {
        return Err(GraspError::InvalidParams { name: "camera.eye", reason: "the camera is inside the object".into() });
    }
    let f = to_obj / dist;
    let mut right = f.cross(&Vector3::z());
    if right.norm() < 1e-9 {
        right = Vector3::x();
    }
    let right = right.normalize();
    let up = right.cross(&f);
    let half = cam.margin * spec.bounding_radius();
    let n = cam.resolution;
    let eye_f = Vector::new(eye.x as f32, eye.y as f32, eye.z as f32);
    let mut out = Vec::with_capacity(n * n);
    for i in 0..n {
        for j in 0..n {
            let u = (i as f64 + 0.5) / n as f64 * 2.0 - 1.0;
            let v = (j as f64 + 0.5) / n as f64 * 2.0 - 1.0;
            let target = centre + right * (u * half) + up * (v * half);
            let d = (target - eye).normalize();
            let ray = Ray::new(eye_f, Vector::new(d.x as f32, d.y as f32, d.z as f32));
            if let Some(hit) = shape.cast_ray_and_get_normal(&shape_pose, &ray, (2.0 * dist) as f32, true) {
                let t = hit.time_of_impact as f64 + noise.sample(rng);
                let p = eye + d * t;
                out.push(CloudPoint {
                    point: [p.x as f32, p.y as f32, p.z as f32],
                    normal: [hit.normal.x, hit.normal.y, hit.normal.z],
                });
            }
        }
    }
    Ok(out)
}
