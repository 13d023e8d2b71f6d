//! # prefhrl-icp — grasp-part estimation by ICP (Pinsler et al., ICRA 2018, Sec. IV-B)
//!
//! A pure library (no IPC). Units: metres and radians throughout; positions are f64 (the
//! pipeline's f32 buffers convert with [`PointCloud::from_xyz_f32`] / [`PointCloud::to_xyz_f32`]).
//!
//! | module | concept |
//! |---|---|
//! | [`cloud`] | [`PointCloud`], voxel downsampling, noise, random partial clouds |
//! | [`kdtree`] | [`KdIndex`]: nearest / k-NN / radius queries (kiddo) |
//! | [`grid`] | [`NearGrid`]: the nearest point within a radius (ICP's correspondences without trimming) |
//! | [`normals`] | PCA normals over k-NN, oriented to a viewpoint or outward |
//! | [`icp`] | point-to-point and point-to-plane ICP with trimming; [`IcpResult`] |
//! | [`parts`] | [`Contact`], [`ContactPart`], [`ContactPartDb`], grasp location vector |
//! | [`matching`] | [`match_candidates`] → [`Candidate`]s; the Eq. 18 prior [`icp_prior`] |
//! | [`shapes`] | synthetic box / cylinder / sphere surface samplers (tests, benchmarks) |
//!
//! ## Typical use
//! ```
//! use prefhrl_icp::*;
//! use nalgebra::{Isometry3, Point3, Vector3};
//! use rand::SeedableRng;
//! # fn main() -> Result<()> {
//! let mut rng = rand::rngs::StdRng::seed_from_u64(1);
//! // An object cloud (here synthetic, with exact normals) and one demonstrated pinch grasp.
//! let cloud = Shape::Box { half: Vector3::new(0.04, 0.015, 0.03) }.sample(1500, &mut rng)?;
//! let tree = KdIndex::build(cloud.points())?;
//! let thumb = Contact::new(Point3::new(0.0, 0.015, 0.0), Vector3::y())?;
//! let index = Contact::new(Point3::new(0.0, -0.015, 0.0), -Vector3::y())?;
//! let part = ContactPart::from_cloud(&cloud, &tree, thumb, index, 0.02, None, 10)?;
//! let mut db = ContactPartDb::for_task();
//! db.add(0, part)?; // grasp type 0 = pinch; call `add` again after every successful grasp
//! // A new scene: the object moved; candidates for every grasp type.
//! let scene = cloud.transformed(&Isometry3::translation(0.3, 0.1, 0.0));
//! let opts = MatchOptions { partial_radius: 0.03, ..MatchOptions::default() };
//! let cands = match_candidates(&db, &scene, 5, &mut rng, &opts)?;
//! for c in &cands {
//!     let _score_term = icp_prior(c.d_icp, 0.001); // higher for better matches
//! }
//! # Ok(()) }
//! ```
//!
//! ## Matching error
//! d (both in [`IcpResult::rmse`] and [`Candidate::d_icp`]) is the RMSE, in metres, of the
//! point-to-point distances ‖T s_i − q_{c(i)}‖ of the inlier correspondences, recomputed at the
//! final transform; inliers are within `max_correspondence_distance` and among the
//! ⌈`trim_fraction`·n⌉ closest (see [`icp`](mod@icp)). [`icp_prior`] = −d/d_scale turns it into
//! the Eq. 18 term so that a good match raises the score.

pub mod cloud;
pub mod error;
pub mod grid;
pub mod icp;
pub mod kdtree;
pub mod matching;
pub mod normals;
pub mod parts;
pub mod shapes;

pub use cloud::{PointCloud, centroid, random_partial_fraction, random_partial_radius};
pub use error::{IcpError, Result};
pub use icp::{IcpMethod, IcpOptions, IcpResult, IcpScratch, IcpTarget, icp, icp_clouds, pose_error};
pub use grid::NearGrid;
pub use kdtree::KdIndex;
pub use matching::{
    Candidate, MatchCache, MatchOptions, Partials, SceneMatcher, icp_prior, icp_prior_gaussian, match_candidates,
};
pub use normals::{NormalOrientation, estimate_cloud_normals, estimate_normals};
pub use parts::{
    Contact, ContactPart, ContactPartDb, NUM_GRASP_TYPES, contacts_from_location, location_vector,
    shape_descriptor, shape_distance,
};
pub use shapes::{Shape, sample_union};
