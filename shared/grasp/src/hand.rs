//! The hand: palm, a thumb and two fingers with two links each, and the fixed closing motion of
//! every grasp type.
//!
//! Geometry (palm frame, see the crate docs): the palm is a 10 × 9 × 2 cm box whose contact face
//! is the plane z = 0. Each finger is mounted on the palm face at an edge, `(±b_x, y_f, 0)`, with
//! b_x = 4.5 cm: the thumb at −x, the index (y = +2.2 cm) and middle (y = −2.2 cm) fingers at
//! +x. A finger is a proximal link (5 cm) and a distal link (4 cm), each 1.6 cm thick and 2 cm
//! wide, split into two side-by-side pads so that a line contact on a cylinder still gives
//! several contact points. Joint angles θ₁ (palm → proximal) and θ₂ (proximal → distal) rotate
//! about the palm's ±y axis; θ = 0 points the link along the palm normal, θ > 0 closes it
//! towards the palm centre line x = 0, θ < 0 opens it.
//!
//! Forward kinematics (palm frame): proximal pose = T(base)·R(a, θ₁), distal pose =
//! proximal·T(0, 0, L₁)·R(a, θ₂), with a = +y for the thumb and −y for the fingers.
//!
//! Closing motion: during the closing phase each joint's motor target ramps linearly from the
//! grasp type's open preshape to its closed angles; the motors (torque-limited position
//! controllers, [`crate::MotorGains`]) stop where the links meet the object and keep pressing.
//! The grasp type also sets the preshape of the thumb: for a pinch it opposes the index finger
//! (y = +2.2 cm) and the middle finger stays open; for power and medium wrap it sits on the
//! centre line, opposes both fingers and gets twice their torque.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

/// Half extents of the palm box, m (x, y, thickness).
pub const PALM_HALF_EXTENTS: [f64; 3] = [0.05, 0.045, 0.01];
/// |x| of the finger bases on the palm face, m.
pub const FINGER_BASE_X: f64 = 0.045;
/// |y| of the index (+) and middle (−) finger bases, m.
pub const FINGER_BASE_Y: f64 = 0.022;
/// Proximal link length L₁, m.
pub const PROXIMAL_LENGTH: f64 = 0.05;
/// Distal link length L₂, m.
pub const DISTAL_LENGTH: f64 = 0.04;
/// Link thickness in the closing direction, m.
pub const LINK_THICKNESS: f64 = 0.016;
/// Link width along the joint axis, m.
pub const LINK_WIDTH: f64 = 0.02;
/// Number of side-by-side pads per link.
pub const PADS_PER_LINK: usize = 2;
/// Density of the finger links, kg/m³ (a proximal link weighs 48 g, a distal one 38 g).
pub const LINK_DENSITY: f64 = 3000.0;
/// Joint limits of θ₁ and θ₂, rad.
pub const JOINT_LIMITS: [[f64; 2]; 2] = [[-0.8, 1.7], [-1.0, 1.7]];

/// Inward tilt of the pinch's distal pads relative to the palm normal, rad.
pub const PINCH_TILT: f64 = 0.1;

/// Finger indices.
pub const THUMB: usize = 0;
/// Index finger.
pub const INDEX: usize = 1;
/// Middle finger.
pub const MIDDLE: usize = 2;
/// Finger names by index.
pub const FINGER_NAMES: [&str; 3] = ["thumb", "index", "middle"];

/// The options k of the upper-level policy: the three grasp types.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum GraspType {
    /// Thumb and index fingertips pinch a small part.
    Pinch,
    /// All fingers wrap a large object against the palm.
    Power,
    /// The fingers wrap a cylinder.
    MediumWrap,
}

impl GraspType {
    /// All grasp types in index order.
    pub const ALL: [GraspType; 3] = [GraspType::Pinch, GraspType::Power, GraspType::MediumWrap];

    /// Option index k ∈ {0, 1, 2}.
    pub fn index(self) -> usize {
        match self {
            GraspType::Pinch => 0,
            GraspType::Power => 1,
            GraspType::MediumWrap => 2,
        }
    }

    /// The grasp type of option index k.
    pub fn from_index(k: usize) -> Option<GraspType> {
        GraspType::ALL.get(k).copied()
    }

    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            GraspType::Pinch => "pinch",
            GraspType::Power => "power",
            GraspType::MediumWrap => "medium wrap",
        }
    }

    /// The fixed closing motion of this grasp type.
    pub fn closing_motion(self) -> ClosingMotion {
        match self {
            GraspType::Pinch => ClosingMotion {
                thumb_y: FINGER_BASE_Y,
                fingers: [
                    FingerMotion { open: [-0.3, 0.3], closed: [0.9, 0.3], torque_scale: 1.0, stiffness_scale: 1.0, distal_scale: 2.5, distal_tilt: Some(PINCH_TILT) },
                    FingerMotion { open: [-0.3, 0.3], closed: [0.9, 0.3], torque_scale: 1.0, stiffness_scale: 1.0, distal_scale: 2.5, distal_tilt: Some(PINCH_TILT) },
                    FingerMotion { open: [-0.5, 0.0], closed: [-0.5, 0.0], torque_scale: 1.0, stiffness_scale: 1.0, distal_scale: 1.0, distal_tilt: None },
                ],
            },
            GraspType::Power => ClosingMotion {
                thumb_y: 0.0,
                fingers: [
                    FingerMotion { open: [-0.45, 0.0], closed: [0.8, 0.8], torque_scale: 2.0, stiffness_scale: 4.0, distal_scale: 1.0, distal_tilt: None },
                    FingerMotion { open: [-0.45, 0.0], closed: [0.8, 0.8], torque_scale: 1.0, stiffness_scale: 4.0, distal_scale: 1.0, distal_tilt: None },
                    FingerMotion { open: [-0.45, 0.0], closed: [0.8, 0.8], torque_scale: 1.0, stiffness_scale: 4.0, distal_scale: 1.0, distal_tilt: None },
                ],
            },
            GraspType::MediumWrap => ClosingMotion {
                thumb_y: 0.0,
                fingers: [
                    FingerMotion { open: [-0.35, 0.0], closed: [1.1, 1.4], torque_scale: 2.0, stiffness_scale: 1.0, distal_scale: 1.0, distal_tilt: None },
                    FingerMotion { open: [-0.35, 0.0], closed: [1.1, 1.4], torque_scale: 1.0, stiffness_scale: 1.0, distal_scale: 1.0, distal_tilt: None },
                    FingerMotion { open: [-0.35, 0.0], closed: [1.1, 1.4], torque_scale: 1.0, stiffness_scale: 1.0, distal_scale: 1.0, distal_tilt: None },
                ],
            },
        }
    }
}

/// The joint targets of one finger: open preshape and closed angles (θ₁, θ₂), rad.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FingerMotion {
    /// Preshape (θ₁, θ₂) during the approach, rad.
    pub open: [f64; 2],
    /// Target (θ₁, θ₂) at the end of the closing ramp, rad.
    pub closed: [f64; 2],
    /// Multiplier of the motor torque limits for this finger.
    pub torque_scale: f64,
    /// Multiplier of the proximal motor's stiffness and damping. A low stiffness keeps the
    /// motors below their torque limit at contact, so two opposing fingers centre the object
    /// (a displacement raises one finger's error and lowers the other's) instead of a neutral
    /// tug of war between two saturated motors.
    pub stiffness_scale: f64,
    /// Extra multiplier of the distal joint's stiffness, damping and torque limit (on top of
    /// `torque_scale`): a pinch needs a distal joint strong enough not to buckle under the
    /// fingertip force, τ₂/τ₁ ≥ ℓ/(L₁·cos θ₁ + ℓ) for a contact ℓ down the distal pad.
    pub distal_scale: f64,
    /// `Some(α)`: the distal joint is coupled to the measured proximal angle, θ₂* = α − θ₁, so
    /// the distal pad keeps the tilt α (rad, > 0 inwards) relative to the palm normal (a
    /// parallel fingertip pinch); `open[1]`/`closed[1]` are then unused. `None`: θ₂* ramps.
    pub distal_tilt: Option<f64>,
}

impl FingerMotion {
    /// Joint targets at closing fraction s ∈ [0, 1]: open + s·(closed − open).
    pub fn targets(&self, s: f64) -> [f64; 2] {
        let s = s.clamp(0.0, 1.0);
        [
            self.open[0] + s * (self.closed[0] - self.open[0]),
            self.open[1] + s * (self.closed[1] - self.open[1]),
        ]
    }
}

/// The closing motion of a grasp type: thumb placement and the three fingers' targets.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClosingMotion {
    /// y of the thumb's base on the palm face, m.
    pub thumb_y: f64,
    /// Thumb, index, middle.
    pub fingers: [FingerMotion; 3],
}

impl ClosingMotion {
    /// Base of finger `i` on the palm face (palm frame), m.
    pub fn finger_base(&self, i: usize) -> Vector3<f64> {
        match i {
            THUMB => Vector3::new(-FINGER_BASE_X, self.thumb_y, 0.0),
            INDEX => Vector3::new(FINGER_BASE_X, FINGER_BASE_Y, 0.0),
            _ => Vector3::new(FINGER_BASE_X, -FINGER_BASE_Y, 0.0),
        }
    }
}

/// Joint axis of finger `i` in the palm (and link) frame: a rotation by θ > 0 about it closes
/// the finger towards x = 0.
pub fn finger_axis(i: usize) -> Vector3<f64> {
    if i == THUMB { Vector3::y() } else { -Vector3::y() }
}

/// Forward kinematics: poses of the proximal and distal links of finger `i` in the palm frame
/// (link frame origin at its joint, the link extends along its local +z).
pub fn finger_link_poses(motion: &ClosingMotion, i: usize, theta: [f64; 2]) -> [Isometry3<f64>; 2] {
    let axis = nalgebra::Unit::new_normalize(finger_axis(i));
    let base = Isometry3::from_parts(
        Translation3::from(motion.finger_base(i)),
        UnitQuaternion::from_axis_angle(&axis, theta[0]),
    );
    let distal = base
        * Isometry3::from_parts(
            Translation3::new(0.0, 0.0, PROXIMAL_LENGTH),
            UnitQuaternion::from_axis_angle(&axis, theta[1]),
        );
    [base, distal]
}

/// Fingertip centre (end of the distal link, on its axis) of finger `i`, palm frame, m.
pub fn fingertip(motion: &ClosingMotion, i: usize, theta: [f64; 2]) -> Vector3<f64> {
    let [_, d] = finger_link_poses(motion, i, theta);
    (d * nalgebra::Point3::new(0.0, 0.0, DISTAL_LENGTH)).coords
}
