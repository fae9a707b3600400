//! The arm side of the device layer: the [`Arm`] trait (UR5e, its twin), motion limits and
//! options, motion reports, protective stops and [`ArmError`].
//!
//! # Blocking semantics
//!
//! Every motion call **blocks until the motion has ended** (reached, stopped by a contact
//! guard, or failed) and returns what happened. "Time" is the device's clock
//! ([`Arm::clock_s`]): wall-clock on the real cell, simulated time in the twin. Calls take
//! `&mut self`: one owner commands a device; the motion side of the controller runs in its
//! own thread and owns both devices.
//!
//! # Frames and units
//!
//! As in [`crate::geometry`]: metres, radians, `base_from_tcp` poses in the UR base frame,
//! the TCP with z along the approach direction and x along the fingers' closing direction.
//! The TCP offset (`flange_from_tcp`) belongs to the arm ([`Arm::flange_from_tcp`]) just as
//! the UR controller holds the active TCP.

use crate::geometry::Pose;
use crate::kinematics::{Joints, KinematicsError};
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;
use std::fmt;
/// Speed and acceleration limits of one motion (UR `movej`'s `v, a` and `movel`'s `v, a`).
///
/// Joint limits apply to joint-space motions, TCP limits to linear ones (and the rotation
/// part of a linear motion is limited by `tcp_angular_speed_rad_s`, with the joint
/// acceleration as its angular acceleration).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotionLimits {
    /// Largest joint speed of a joint-space move (rad/s).
    pub joint_speed_rad_s: f64,
    /// Joint acceleration of a joint-space move (rad/s^2).
    pub joint_accel_rad_s2: f64,
    /// TCP translation speed of a linear move (m/s).
    pub tcp_speed_m_s: f64,
    /// TCP translation acceleration of a linear move (m/s^2).
    pub tcp_accel_m_s2: f64,
    /// TCP rotation speed of a linear move (rad/s).
    pub tcp_angular_speed_rad_s: f64,
}

impl MotionLimits {
    /// The UR5e's hardware maxima (180 deg/s per joint, 1 m/s TCP); no command may exceed
    /// them. Accelerations are what URScript accepts without complaint.
    pub const UR5E_MAX: MotionLimits = MotionLimits {
        joint_speed_rad_s: PI,
        joint_accel_rad_s2: 15.0,
        tcp_speed_m_s: 1.0,
        tcp_accel_m_s2: 5.0,
        tcp_angular_speed_rad_s: PI,
    };

    /// Lifting a grasped object: quicker than the descent, gentle enough to keep it.
    pub const LIFT: MotionLimits = MotionLimits {
        joint_speed_rad_s: 1.0,
        joint_accel_rad_s2: 3.0,
        tcp_speed_m_s: 0.3,
        tcp_accel_m_s2: 1.0,
        tcp_angular_speed_rad_s: 1.0,
    };

    /// Moves through free space (approach, carry, return): brisk but far below the maxima.
    pub const TRANSIT: MotionLimits = MotionLimits {
        joint_speed_rad_s: 1.5,
        joint_accel_rad_s2: 4.0,
        tcp_speed_m_s: 0.5,
        tcp_accel_m_s2: 1.5,
        tcp_angular_speed_rad_s: 1.5,
    };

    /// Guarded moves near objects (the descent): slow enough that a contact guard stops
    /// the tool within a few millimetres.
    pub const FINE: MotionLimits = MotionLimits {
        joint_speed_rad_s: 0.8,
        joint_accel_rad_s2: 2.0,
        tcp_speed_m_s: 0.12,
        tcp_accel_m_s2: 0.8,
        tcp_angular_speed_rad_s: 0.8,
    };

    /// Checks every value is finite, positive and within [`MotionLimits::UR5E_MAX`].
    pub fn validate(&self) -> Result<(), ArmError> {
        self.validate_within(&Self::UR5E_MAX)
    }

    /// Checks every value is finite, positive and at most the same field of `max`.
    pub fn validate_within(&self, max: &MotionLimits) -> Result<(), ArmError> {
        let fields = [
            ("joint_speed_rad_s", self.joint_speed_rad_s, max.joint_speed_rad_s),
            ("joint_accel_rad_s2", self.joint_accel_rad_s2, max.joint_accel_rad_s2),
            ("tcp_speed_m_s", self.tcp_speed_m_s, max.tcp_speed_m_s),
            ("tcp_accel_m_s2", self.tcp_accel_m_s2, max.tcp_accel_m_s2),
            ("tcp_angular_speed_rad_s", self.tcp_angular_speed_rad_s, max.tcp_angular_speed_rad_s),
        ];
        for (what, value, limit) in fields {
            if !(value.is_finite() && value > 0.0 && value <= limit) {
                return Err(ArmError::InvalidLimits { what, value, max: limit });
            }
        }
        Ok(())
    }
}

impl Default for MotionLimits {
    fn default() -> Self {
        Self::TRANSIT
    }
}

/// Options of one motion. Decoding (the device link) goes through [`MoveOptions::validate`],
/// limits included: a decoded value is a valid one. (A cell file's `[motion]` profiles are
/// plain [`MotionLimits`], checked by the cell against its arm's limits, with the key named.)
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "MoveOptionsFields")]
pub struct MoveOptions {
    pub limits: MotionLimits,
    /// Contact guard: stop (decelerate and hold, not a protective stop) as soon as the
    /// external force on the tool exceeds this many newtons. `None`: no guard. The real
    /// driver runs this on the controller (URScript force threshold), never in the PC loop.
    pub stop_on_contact_n: Option<f64>,
}

/// [`MoveOptions`] as written, before it is checked.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct MoveOptionsFields {
    limits: MotionLimits,
    stop_on_contact_n: Option<f64>,
}

impl TryFrom<MoveOptionsFields> for MoveOptions {
    type Error = ArmError;
    fn try_from(f: MoveOptionsFields) -> Result<Self, ArmError> {
        let options = MoveOptions { limits: f.limits, stop_on_contact_n: f.stop_on_contact_n };
        options.validate()?;
        Ok(options)
    }
}

impl MoveOptions {
    /// Unguarded motion with these limits.
    pub const fn new(limits: MotionLimits) -> Self {
        Self { limits, stop_on_contact_n: None }
    }
    /// Guarded motion: stops when the external force exceeds `force_n`.
    pub const fn guarded(limits: MotionLimits, force_n: f64) -> Self {
        Self { limits, stop_on_contact_n: Some(force_n) }
    }

    /// Checks the limits and the guard threshold.
    pub fn validate(&self) -> Result<(), ArmError> {
        self.limits.validate()?;
        if let Some(f) = self.stop_on_contact_n
            && !(f.is_finite() && f > 0.0)
        {
            return Err(ArmError::InvalidLimits { what: "stop_on_contact_n", value: f, max: f64::INFINITY });
        }
        Ok(())
    }
}

/// How a motion ended.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum MoveEnd {
    /// At the target (within the controller's tolerance).
    Reached,
    /// The contact guard stopped it before the target.
    ContactStop {
        /// External force that tripped the guard (N).
        force_n: f64,
    },
}

/// Result of a completed motion.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MoveReport {
    pub end: MoveEnd,
    /// Device-clock duration of the motion including settling (s).
    pub duration_s: f64,
    /// Joints when it ended.
    pub joints: Joints,
    /// `base_from_tcp` when it ended.
    pub base_from_tcp: Pose,
    /// Largest external force on the tool seen during the motion (N).
    pub max_external_force_n: f64,
}

/// Why the arm entered a protective stop.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum ProtectiveStopCause {
    /// A joint would have crossed its limit during the motion.
    JointLimit { joint: usize, value_rad: f64 },
    /// The external force exceeded the safety limit (a hard collision).
    Collision { force_n: f64 },
    /// Reported by the controller without a finer reason.
    Other { code: i32 },
}

impl fmt::Display for ProtectiveStopCause {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            ProtectiveStopCause::JointLimit { joint, value_rad } => {
                write!(f, "joint {joint} would reach {:.1} deg, beyond its limit", value_rad.to_degrees())
            }
            ProtectiveStopCause::Collision { force_n } => write!(f, "collision: external force {force_n:.0} N"),
            ProtectiveStopCause::Other { code } => write!(f, "controller code {code}"),
        }
    }
}

/// A latched protective stop: the arm holds still until [`Arm::clear_protective_stop`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ProtectiveStop {
    pub cause: ProtectiveStopCause,
    /// Joints at the moment of the stop.
    pub joints: Joints,
    /// Device clock at the stop (s).
    pub time_s: f64,
}

/// The arm's current state (RTDE's `actual_q`, `actual_qd`, `actual_TCP_pose`, ...).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmState {
    pub joints: Joints,
    pub joint_velocities: Joints,
    pub base_from_flange: Pose,
    pub base_from_tcp: Pose,
    /// Magnitude of the external force on the tool (N), as the controller estimates it.
    pub external_force_n: f64,
    pub protective_stop: Option<ProtectiveStop>,
}

/// Arm failures. A protective stop is latched in the arm as well as returned here.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ArmError {
    /// A target or pose value is NaN or infinite.
    #[error("{what} is not finite")]
    NotFinite { what: &'static str },
    /// A speed, acceleration or force limit is out of range.
    #[error("motion limit {what} = {value} is invalid (must be > 0 and <= {max})")]
    InvalidLimits { what: &'static str, value: f64, max: f64 },
    /// The joint target lies outside the joint limits (nothing moved).
    #[error("joint target outside the limits: {0}")]
    OutsideJointLimits(KinematicsError),
    /// No IK solution for the TCP target, or a linear path leaves the reachable space
    /// (nothing moved, or the arm holds where the path became unreachable).
    #[error("TCP target unreachable: {0}")]
    Unreachable(KinematicsError),
    /// A linear path would need a joint to jump (IK branch change near a singularity).
    #[error("linear path needs a joint jump of {jump_rad:.3} rad on joint {joint}: the path crosses a singularity")]
    PathDiscontinuity { joint: usize, jump_rad: f64 },
    /// The arm is in (or just entered) a protective stop.
    #[error("protective stop: {}", .0.cause)]
    ProtectiveStop(ProtectiveStop),
    /// The motion was halted by [`Arm::stop`] before it ended.
    #[error("motion halted by a stop request")]
    Halted,
    /// The motion did not finish in the time the driver allows.
    #[error("motion did not finish within {timeout_s:.1} s")]
    Timeout { timeout_s: f64 },
    /// The safety layer refused the motion before it was sent (nothing moved).
    #[error("refused by the safety envelope: {reason}")]
    SafetyRefused { reason: String },
    /// Communication with the controller failed (or the simulator is unusable).
    #[error("arm communication failed: {0}")]
    Communication(String),
}

/// A 6-axis arm that moves to joint targets with speed limits (UR5e, its twin).
///
/// Every motion target is a **joint** vector: the planner ([`crate::grasp::GraspPlan`])
/// solves IK once, picks the branch and the yaw, and the arm executes exactly those joints.
/// No implementation solves IK for a target on its own (a linear move interpolates the TCP
/// between the forward kinematics of its end points, as URScript's `movel(q)` does, and
/// must arrive at the commanded joints).
pub trait Arm {
    /// Current state.
    fn state(&mut self) -> Result<ArmState, ArmError>;

    /// The active TCP, `flange_from_tcp`.
    fn flange_from_tcp(&self) -> Pose;

    /// Device clock in seconds (monotonic wall-clock on the real arm, simulated time in the
    /// twin). Durations in reports are differences of this clock.
    fn clock_s(&mut self) -> f64;

    /// Joint-space move to `target` (URScript `movej(q)`); blocks until it ends.
    fn move_joints(&mut self, target: &Joints, options: &MoveOptions) -> Result<MoveReport, ArmError>;

    /// Straight-line TCP move from the current pose to the pose of `target` (URScript
    /// `movel(q)`), ending at exactly those joints; blocks until it ends. A path whose IK
    /// branch would change on the way is [`ArmError::PathDiscontinuity`].
    fn move_linear(&mut self, target: &Joints, options: &MoveOptions) -> Result<MoveReport, ArmError>;

    /// Halt now (URScript `stopj`): decelerate to standstill and hold. Used on faults and at
    /// shutdown; harmless when the arm is already still.
    fn stop(&mut self) -> Result<(), ArmError>;

    /// The latched protective stop, if any.
    fn protective_stop(&mut self) -> Result<Option<ProtectiveStop>, ArmError>;

    /// Unlatch a protective stop (the pendant's "enable" after a stop). The arm stays where
    /// it is. The real driver may refuse while the cause persists.
    fn clear_protective_stop(&mut self) -> Result<(), ArmError>;
}
