//! Typed errors of the grasping crate.

/// Everything that can go wrong when setting up or running a grasp.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GraspError {
    /// An object id outside [`crate::objects()`].
    #[error("unknown object id {id} (there are {count} objects)")]
    UnknownObject {
        /// The id asked for.
        id: u32,
        /// Number of objects.
        count: usize,
    },
    /// A component of ω is NaN or infinite.
    #[error("omega[{index}] = {value} is not finite")]
    NonFiniteOmega {
        /// Index into ω.
        index: usize,
        /// The offending value.
        value: f64,
    },
    /// The quaternion part of ω has (near) zero norm and cannot be normalised.
    #[error("the grasp quaternion has norm {norm:e} and cannot be normalised")]
    DegenerateQuaternion {
        /// Its Euclidean norm.
        norm: f64,
    },
    /// The object pose has a non-finite component.
    #[error("the object pose ({x}, {y}, {yaw}) is not finite")]
    NonFinitePose {
        /// x, m.
        x: f64,
        /// y, m.
        y: f64,
        /// yaw, rad.
        yaw: f64,
    },
    /// A parameter outside its valid range.
    #[error("invalid parameter {name}: {reason}")]
    InvalidParams {
        /// The parameter's name.
        name: &'static str,
        /// What is wrong with it.
        reason: String,
    },
    /// The simulation produced a non-finite state.
    #[error("the simulation diverged: {0}")]
    Diverged(String),
}
