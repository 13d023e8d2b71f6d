//! Simulation, timing, reward and camera parameters of the grasping task.

use crate::camera::CameraParams;
use crate::error::GraspError;
use crate::rollout::OutcomeKind;

/// Joint-motor gains of the fingers (rapier force-based position motors).
///
/// The motor of a joint applies the torque τ = k·(θ* − θ) − d·θ̇, clamped to |τ| ≤ τ_max,
/// where θ* is the closing motion's target angle. A finger stops where it meets the object and
/// keeps pressing with up to τ_max: the grip force comes from the motors, not from a script.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotorGains {
    /// Proximal joint stiffness k, N·m/rad.
    pub proximal_stiffness: f64,
    /// Proximal joint damping d, N·m·s/rad.
    pub proximal_damping: f64,
    /// Proximal joint torque limit τ_max, N·m.
    pub proximal_max_torque: f64,
    /// Distal joint stiffness, N·m/rad. Low: the distal links comply and lie flat on the object.
    pub distal_stiffness: f64,
    /// Distal joint damping, N·m·s/rad.
    pub distal_damping: f64,
    /// Distal joint torque limit, N·m.
    pub distal_max_torque: f64,
}

impl Default for MotorGains {
    fn default() -> Self {
        Self {
            proximal_stiffness: 1.0,
            proximal_damping: 0.08,
            proximal_max_torque: 0.5,
            distal_stiffness: 1.0,
            distal_damping: 0.02,
            distal_max_torque: 0.15,
        }
    }
}

/// All parameters of a grasp rollout. `Default` is the task of docs/TASKS.md.
#[derive(Debug, Clone, PartialEq)]
pub struct GraspParams {
    /// Physics time step, s (1/240).
    pub dt: f64,
    /// Solver iterations per step.
    pub solver_iterations: usize,
    /// Natural frequency of rapier's soft contact constraints between dynamic bodies, Hz
    /// (rapier's default of 30 Hz lets the light finger links sink centimetres into objects).
    pub contact_frequency: f64,
    /// Damping ratio of the contact constraints.
    pub contact_damping_ratio: f64,
    /// Gravitational acceleration, m/s² (acts along −z).
    pub gravity: f64,
    /// Object settling time before the "before" pose is taken, s.
    pub settle_time: f64,
    /// Height of the start pose above p_pre (world z), m.
    pub start_clearance: f64,
    /// Duration of the move start → p_pre, s.
    pub pre_time: f64,
    /// Duration of the move p_pre → p_grasp, s.
    pub approach_time: f64,
    /// Duration of the finger closing ramp, s.
    pub close_time: f64,
    /// Time the closed hand rests before γ_grasp is counted, s.
    pub close_settle_time: f64,
    /// Lift height of the hand, m (0.2).
    pub lift_height: f64,
    /// Duration of the lift, s.
    pub lift_time: f64,
    /// Hold time after the lift, s (1.0).
    pub hold_time: f64,
    /// Reward weight c1 of δ_lift (2.0).
    pub c1: f64,
    /// Reward weight c2 of Δq (1.0).
    pub c2: f64,
    /// δ_lift = 1 iff γ_lift > this (5).
    pub lift_contact_threshold: u32,
    /// Friction coefficient of the hand's links and palm (combined with the object's by the
    /// average rule).
    pub hand_friction: f64,
    /// Friction coefficient of the table.
    pub table_friction: f64,
    /// Finger motor gains.
    pub motors: MotorGains,
    /// Depth camera.
    pub camera: CameraParams,
    /// Which outcome o a rollout reports (docs/TASKS.md's by default; [`crate::rollout`]).
    pub outcome: OutcomeKind,
}

impl Default for GraspParams {
    fn default() -> Self {
        Self {
            dt: 1.0 / 240.0,
            solver_iterations: 8,
            contact_frequency: 120.0,
            contact_damping_ratio: 2.0,
            gravity: 9.81,
            settle_time: 0.05,
            start_clearance: 0.10,
            pre_time: 0.4,
            approach_time: 0.6,
            close_time: 0.5,
            close_settle_time: 0.25,
            lift_height: 0.2,
            lift_time: 1.0,
            hold_time: 1.0,
            c1: 2.0,
            c2: 1.0,
            lift_contact_threshold: 5,
            hand_friction: 1.0,
            table_friction: 0.5,
            motors: MotorGains::default(),
            camera: CameraParams::default(),
            outcome: OutcomeKind::Tasks,
        }
    }
}

impl GraspParams {
    /// Checks ranges: positive finite step and durations, finite weights.
    pub fn validate(&self) -> Result<(), GraspError> {
        let pos = |name: &'static str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(GraspError::InvalidParams { name, reason: format!("{v} must be finite and > 0") })
            }
        };
        let nonneg = |name: &'static str, v: f64| {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(GraspError::InvalidParams { name, reason: format!("{v} must be finite and ≥ 0") })
            }
        };
        pos("dt", self.dt)?;
        if self.dt > 0.05 {
            return Err(GraspError::InvalidParams { name: "dt", reason: format!("{} s is too coarse", self.dt) });
        }
        if self.solver_iterations == 0 {
            return Err(GraspError::InvalidParams { name: "solver_iterations", reason: "must be ≥ 1".into() });
        }
        nonneg("gravity", self.gravity)?;
        pos("contact_frequency", self.contact_frequency)?;
        pos("contact_damping_ratio", self.contact_damping_ratio)?;
        for (n, v) in [
            ("settle_time", self.settle_time),
            ("start_clearance", self.start_clearance),
            ("pre_time", self.pre_time),
            ("approach_time", self.approach_time),
            ("close_time", self.close_time),
            ("close_settle_time", self.close_settle_time),
            ("lift_height", self.lift_height),
            ("lift_time", self.lift_time),
            ("hold_time", self.hold_time),
            ("c1", self.c1),
            ("c2", self.c2),
            ("hand_friction", self.hand_friction),
            ("table_friction", self.table_friction),
        ] {
            nonneg(n, v)?;
        }
        let m = &self.motors;
        for (n, v) in [
            ("motors.proximal_stiffness", m.proximal_stiffness),
            ("motors.proximal_damping", m.proximal_damping),
            ("motors.proximal_max_torque", m.proximal_max_torque),
            ("motors.distal_stiffness", m.distal_stiffness),
            ("motors.distal_damping", m.distal_damping),
            ("motors.distal_max_torque", m.distal_max_torque),
        ] {
            nonneg(n, v)?;
        }
        self.camera.validate()
    }
}
