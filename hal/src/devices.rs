//! Device traits of the cell — [`Arm`] (UR5e) and [`Gripper`] (Robotiq 2F-85) — their
//! typed errors, and the **grasp primitive** ([`run_grasp_primitive`]) that the controller
//! runs on the real cell and the MuJoCo twin runs in simulation, line for line.
//!
//! # Why one set of traits
//!
//! The real drivers (RTDE/URScript, Modbus RTU) and the simulated devices in `hpsg-sim`
//! implement the same traits, so the grasp primitive, the cell state machine and the
//! hardware-in-the-loop tests never know which back end they drive (embassy style: the
//! mode lives in the type, the behaviour behind the trait).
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
//!
//! # The 2F-85's object flag
//!
//! [`ObjectDetection`] mirrors the gripper's `gOBJ` status register: `0` fingers moving
//! towards the requested position, `1` stopped by a contact while opening, `2` stopped by a
//! contact while closing (an object is held), `3` at the requested position (no object).
//! If a held object slips out, the fingers travel on to the requested position and the
//! flag changes from 2 to 3 — which is how "object still held after lift" is checked.
//!
//! # The grasp primitive
//!
//! [`run_grasp_primitive`]: open, pre-grasp above the target, guarded linear descent to
//! `(x, y, z)` with the yaw, close, linear lift, check the object flag, carry to the drop-off,
//! check again, open, return home (out of the camera's view). It reports what the devices
//! saw ([`GraspReport`]); a simulator adds ground truth on top ([`GraspAttemptRecord`]).

use crate::geometry::{Pose, UrPose, top_down, wrap_angle};
use crate::kinematics::{Joints, KinematicsError};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;
use std::fmt;

// ------------------------------------------------------------------------------------------
// Arm
// ------------------------------------------------------------------------------------------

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
        let max = Self::UR5E_MAX;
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

/// How the arm gets to a TCP target.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PathKind {
    /// IK at the target, then a synchronised joint-space move (URScript `movej(p[...])`).
    Joint,
    /// Straight line of the TCP with slerped orientation (URScript `movel`).
    Linear,
}

/// Options of one motion.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MoveOptions {
    pub limits: MotionLimits,
    /// Contact guard: stop (decelerate and hold, not a protective stop) as soon as the
    /// external force on the tool exceeds this many newtons. `None`: no guard. The real
    /// driver runs this on the controller (URScript force threshold), never in the PC loop.
    pub stop_on_contact_n: Option<f64>,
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
    /// The motion did not finish in the time the driver allows.
    #[error("motion did not finish within {timeout_s:.1} s")]
    Timeout { timeout_s: f64 },
    /// Communication with the controller failed (or the simulator is unusable).
    #[error("arm communication failed: {0}")]
    Communication(String),
}

/// A 6-axis arm that moves to joint or TCP targets with speed limits (UR5e, its twin).
pub trait Arm {
    /// Current state.
    fn state(&mut self) -> Result<ArmState, ArmError>;

    /// The active TCP, `flange_from_tcp`.
    fn flange_from_tcp(&self) -> Pose;

    /// Device clock in seconds (monotonic wall-clock on the real arm, simulated time in the
    /// twin). Durations in reports are differences of this clock.
    fn clock_s(&mut self) -> f64;

    /// Joint-space move to `target`; blocks until it ends.
    fn move_joints(&mut self, target: &Joints, options: &MoveOptions) -> Result<MoveReport, ArmError>;

    /// Move the TCP to `base_from_tcp` through the arm's own IK; blocks until it ends.
    fn move_tcp(&mut self, base_from_tcp: &Pose, path: PathKind, options: &MoveOptions)
    -> Result<MoveReport, ArmError>;

    /// The latched protective stop, if any.
    fn protective_stop(&mut self) -> Result<Option<ProtectiveStop>, ArmError>;

    /// Unlatch a protective stop (the pendant's "enable" after a stop). The arm stays where
    /// it is. The real driver may refuse while the cause persists.
    fn clear_protective_stop(&mut self) -> Result<(), ArmError>;
}

// ------------------------------------------------------------------------------------------
// Gripper
// ------------------------------------------------------------------------------------------

/// `gSTA`: activation status.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ActivationStatus {
    /// 0: in reset (or automatic release) state.
    Reset,
    /// 1: activation in progress.
    Activating,
    /// 3: activation complete; commands are accepted.
    Activated,
}

impl ActivationStatus {
    /// From the `gSTA` register value (2 is unused by the 2F-85).
    pub fn from_gsta(v: u8) -> Option<Self> {
        match v {
            0 => Some(Self::Reset),
            1 => Some(Self::Activating),
            3 => Some(Self::Activated),
            _ => None,
        }
    }
    /// The `gSTA` value.
    pub fn gsta(self) -> u8 {
        match self {
            Self::Reset => 0,
            Self::Activating => 1,
            Self::Activated => 3,
        }
    }
}

/// `gOBJ`: object detection, valid while `gGTO = 1`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ObjectDetection {
    /// 0: fingers moving to the requested position, no object detected.
    Moving,
    /// 1: fingers stopped by a contact while opening.
    ContactOpening,
    /// 2: fingers stopped by a contact while closing: an object is held.
    ContactClosing,
    /// 3: fingers at the requested position; no object (or it was lost).
    AtPosition,
}

impl ObjectDetection {
    /// From the `gOBJ` register value (0..=3).
    pub fn from_gobj(v: u8) -> Option<Self> {
        match v {
            0 => Some(Self::Moving),
            1 => Some(Self::ContactOpening),
            2 => Some(Self::ContactClosing),
            3 => Some(Self::AtPosition),
            _ => None,
        }
    }
    /// The `gOBJ` value.
    pub fn gobj(self) -> u8 {
        match self {
            Self::Moving => 0,
            Self::ContactOpening => 1,
            Self::ContactClosing => 2,
            Self::AtPosition => 3,
        }
    }
}

/// `gFLT`: fault status.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GripperFault {
    /// 0x00
    None,
    /// 0x05: action delayed, activation (or re-activation) must complete first.
    ActionDelayed,
    /// 0x07: the activation bit must be set before an action.
    ActivationBitNotSet,
    /// 0x08: maximum operating temperature exceeded.
    Overtemperature,
    /// 0x09: no communication for at least 1 s.
    CommunicationTimeout,
    /// 0x0A: under minimum operating voltage.
    UnderVoltage,
    /// 0x0B: automatic release in progress.
    AutomaticReleaseInProgress,
    /// 0x0C: internal fault.
    Internal,
    /// 0x0D: activation fault.
    ActivationFault,
    /// 0x0E: overcurrent triggered.
    Overcurrent,
    /// 0x0F: automatic release completed.
    AutomaticReleaseCompleted,
    /// Any other code.
    Other(u8),
}

impl GripperFault {
    /// From the `gFLT` nibble.
    pub fn from_code(code: u8) -> Self {
        match code {
            0x00 => Self::None,
            0x05 => Self::ActionDelayed,
            0x07 => Self::ActivationBitNotSet,
            0x08 => Self::Overtemperature,
            0x09 => Self::CommunicationTimeout,
            0x0A => Self::UnderVoltage,
            0x0B => Self::AutomaticReleaseInProgress,
            0x0C => Self::Internal,
            0x0D => Self::ActivationFault,
            0x0E => Self::Overcurrent,
            0x0F => Self::AutomaticReleaseCompleted,
            other => Self::Other(other),
        }
    }
    /// The `gFLT` code.
    pub fn code(self) -> u8 {
        match self {
            Self::None => 0x00,
            Self::ActionDelayed => 0x05,
            Self::ActivationBitNotSet => 0x07,
            Self::Overtemperature => 0x08,
            Self::CommunicationTimeout => 0x09,
            Self::UnderVoltage => 0x0A,
            Self::AutomaticReleaseInProgress => 0x0B,
            Self::Internal => 0x0C,
            Self::ActivationFault => 0x0D,
            Self::Overcurrent => 0x0E,
            Self::AutomaticReleaseCompleted => 0x0F,
            Self::Other(c) => c,
        }
    }
    /// True unless [`GripperFault::None`].
    pub fn is_fault(self) -> bool {
        self != Self::None
    }
}

impl fmt::Display for GripperFault {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "gFLT 0x{:02X} ({self:?})", self.code())
    }
}

/// One gripper command (`rPR`, `rSP`, `rFR`) as fractions of the gripper's range.
///
/// `position`: 0 = fully open, 1 = fully closed. `speed` and `force`: 0 = the gripper's
/// minimum (2F-85: 20 mm/s, 20 N), 1 = its maximum (150 mm/s, 235 N).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GripperCommand {
    pub position: f64,
    pub speed: f64,
    pub force: f64,
}

impl GripperCommand {
    /// A checked command: every field finite and within `[0, 1]`.
    pub fn new(position: f64, speed: f64, force: f64) -> Result<Self, GripperError> {
        let c = Self { position, speed, force };
        c.validate()?;
        Ok(c)
    }

    /// Checks every field is finite and within `[0, 1]`.
    pub fn validate(&self) -> Result<(), GripperError> {
        for (field, value) in [("position", self.position), ("speed", self.speed), ("force", self.force)] {
            if !(value.is_finite() && (0.0..=1.0).contains(&value)) {
                return Err(GripperError::InvalidCommand { field, value });
            }
        }
        Ok(())
    }

    /// The 2F-85's `(rPR, rSP, rFR)` register bytes.
    pub fn registers(&self) -> (u8, u8, u8) {
        let byte = |v: f64| (v.clamp(0.0, 1.0) * 255.0).round() as u8;
        (byte(self.position), byte(self.speed), byte(self.force))
    }
}

/// Gripper status (`gACT`/`gSTA`, `gOBJ`, `gFLT`, `gPR`, `gPO`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GripperStatus {
    pub activation: ActivationStatus,
    pub object: ObjectDetection,
    pub fault: GripperFault,
    /// Echo of the requested position, 0 open .. 1 closed (`gPR` / 255).
    pub requested_position: f64,
    /// Actual finger position, 0 open .. 1 closed (`gPO` / 255).
    pub position: f64,
}

impl GripperStatus {
    /// `gOBJ = 2`: the fingers were stopped by an object while closing.
    pub fn object_held(&self) -> bool {
        self.object == ObjectDetection::ContactClosing
    }
    /// Activated and without a fault: commands will be executed.
    pub fn ready(&self) -> bool {
        self.activation == ActivationStatus::Activated && !self.fault.is_fault()
    }
}

/// Gripper failures.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GripperError {
    /// A command was sent before activation completed.
    #[error("gripper is not activated (activate it first)")]
    NotActivated,
    /// A command field is NaN or outside `[0, 1]`.
    #[error("gripper command {field} = {value} is invalid (must be within [0, 1])")]
    InvalidCommand { field: &'static str, value: f64 },
    /// The gripper reports a fault.
    #[error("gripper fault: {0}")]
    Fault(GripperFault),
    /// Activation or a motion did not finish in time.
    #[error("gripper did not finish within {timeout_s:.1} s")]
    Timeout { timeout_s: f64 },
    /// Communication failed (serial/Modbus error, or the simulator is unusable).
    #[error("gripper communication failed: {0}")]
    Communication(String),
}

/// A parallel gripper with an object-detection flag (Robotiq 2F-85, its twin).
pub trait Gripper {
    /// Activate (clear then set `rACT`, wait for `gSTA = 3`). Idempotent.
    fn activate(&mut self) -> Result<GripperStatus, GripperError>;

    /// Current status.
    fn status(&mut self) -> Result<GripperStatus, GripperError>;

    /// Go to `command.position`; blocks until the fingers stop (`gOBJ != 0`).
    fn move_to(&mut self, command: &GripperCommand) -> Result<GripperStatus, GripperError>;

    /// Fully open with `speed` and `force` fractions.
    fn open(&mut self, speed: f64, force: f64) -> Result<GripperStatus, GripperError> {
        self.move_to(&GripperCommand::new(0.0, speed, force)?)
    }

    /// Fully close with `speed` and `force` fractions; `object_held()` on the result tells
    /// whether something is between the fingers.
    fn close(&mut self, speed: f64, force: f64) -> Result<GripperStatus, GripperError> {
        self.move_to(&GripperCommand::new(1.0, speed, force)?)
    }
}

// ------------------------------------------------------------------------------------------
// Grasp primitive
// ------------------------------------------------------------------------------------------

/// A top-down grasp in the base frame: TCP position `(x, y, z)` where the fingers close,
/// and `yaw` of the closing direction (tool x) about base +z. The policy's action.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GraspCommand {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub yaw: f64,
}

impl GraspCommand {
    /// A checked command (all values finite).
    pub fn new(x: f64, y: f64, z: f64, yaw: f64) -> Result<Self, GraspError> {
        let c = Self { x, y, z, yaw };
        c.validate()?;
        Ok(c)
    }

    /// Checks every value is finite.
    pub fn validate(&self) -> Result<(), GraspError> {
        for (what, v) in [("x", self.x), ("y", self.y), ("z", self.z), ("yaw", self.yaw)] {
            if !v.is_finite() {
                return Err(GraspError::InvalidCommand { what, value: v });
            }
        }
        Ok(())
    }

    /// The same grasp with yaw in `(-pi/2, pi/2]`: a two-finger gripper is symmetric under a
    /// half turn, and the smaller wrist rotation is faster and stays clear of wrist 3's
    /// limits.
    pub fn canonical(&self) -> Self {
        let mut yaw = wrap_angle(self.yaw);
        if yaw > PI / 2.0 {
            yaw -= PI;
        } else if yaw <= -PI / 2.0 {
            yaw += PI;
        }
        Self { yaw, ..*self }
    }

    /// `base_from_tcp` at the grasp point (tool z down, tool x at `yaw`).
    pub fn base_from_tcp(&self) -> Pose {
        top_down(Vector3::new(self.x, self.y, self.z), self.yaw)
    }

    /// `base_from_tcp` `height_m` above the grasp point, same orientation.
    pub fn above(&self, height_m: f64) -> Pose {
        top_down(Vector3::new(self.x, self.y, self.z + height_m), self.yaw)
    }
}

/// Everything about how the primitive moves, except the target.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GraspPrimitiveConfig {
    /// Joints of the home pose, out of the camera's view.
    pub home: Joints,
    /// TCP pose above the drop-off area where the object is released (pendant format).
    pub dropoff: UrPose,
    /// Pre-grasp height above the grasp point (m): approach ends there, descent starts.
    pub pre_grasp_height_m: f64,
    /// The lift goes up to at least this TCP z (m, base frame) before the object check.
    pub lift_z_m: f64,
    /// Limits of the free-space moves (approach, carry, return).
    pub transit: MotionLimits,
    /// Limits of the guarded descent.
    pub fine: MotionLimits,
    /// Limits of the lift (linear, with the object in the fingers).
    pub lift: MotionLimits,
    /// Contact guard of the descent (N); `None` descends blindly to z.
    pub descent_stop_force_n: Option<f64>,
    /// Closing speed and force fractions (see [`GripperCommand`]).
    pub close_speed: f64,
    pub close_force: f64,
    /// Opening speed and force fractions.
    pub open_speed: f64,
    pub open_force: f64,
}

impl GraspPrimitiveConfig {
    /// Checks limits, heights and gripper fractions.
    pub fn validate(&self) -> Result<(), GraspError> {
        self.transit.validate().map_err(GraspError::InvalidConfig)?;
        self.fine.validate().map_err(GraspError::InvalidConfig)?;
        self.lift.validate().map_err(GraspError::InvalidConfig)?;
        if self.home.iter().any(|v| !v.is_finite()) {
            return Err(GraspError::InvalidConfig(ArmError::NotFinite { what: "home joints" }));
        }
        if self.dropoff.to_isometry().is_err() {
            return Err(GraspError::InvalidConfig(ArmError::NotFinite { what: "drop-off pose" }));
        }
        for (what, v) in [("pre_grasp_height_m", self.pre_grasp_height_m), ("lift_z_m", self.lift_z_m)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(GraspError::InvalidCommand { what, value: v });
            }
        }
        if let Some(f) = self.descent_stop_force_n
            && !(f.is_finite() && f > 0.0)
        {
            return Err(GraspError::InvalidCommand { what: "descent_stop_force_n", value: f });
        }
        GripperCommand::new(1.0, self.close_speed, self.close_force).map_err(GraspError::Gripper)?;
        GripperCommand::new(0.0, self.open_speed, self.open_force).map_err(GraspError::Gripper)?;
        Ok(())
    }
}

/// The steps of the primitive, in order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GraspPhase {
    /// Open the gripper (at home).
    Prepare,
    /// Joint move to the pre-grasp pose above the target.
    Approach,
    /// Guarded linear descent to the grasp point.
    Descend,
    /// Close the fingers.
    Close,
    /// Linear lift.
    Lift,
    /// Read the object flag.
    Check,
    /// Joint move to the drop-off.
    Carry,
    /// Open over the drop-off (or at the lift height after a miss).
    Release,
    /// Joint move home, out of the camera's view.
    Return,
}

impl GraspPhase {
    /// All phases in execution order.
    pub const ALL: [GraspPhase; 9] = [
        GraspPhase::Prepare,
        GraspPhase::Approach,
        GraspPhase::Descend,
        GraspPhase::Close,
        GraspPhase::Lift,
        GraspPhase::Check,
        GraspPhase::Carry,
        GraspPhase::Release,
        GraspPhase::Return,
    ];
    /// snake_case name.
    pub fn name(self) -> &'static str {
        match self {
            GraspPhase::Prepare => "prepare",
            GraspPhase::Approach => "approach",
            GraspPhase::Descend => "descend",
            GraspPhase::Close => "close",
            GraspPhase::Lift => "lift",
            GraspPhase::Check => "check",
            GraspPhase::Carry => "carry",
            GraspPhase::Release => "release",
            GraspPhase::Return => "return",
        }
    }
}

impl fmt::Display for GraspPhase {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Told when each phase starts and when the primitive ends (a simulator records ground
/// truth per phase; the controller timestamps phases for telemetry).
pub trait GraspObserver {
    /// `phase` is about to start.
    fn phase_started(&mut self, _phase: GraspPhase) {}
    /// The primitive is done (normally or after a fault).
    fn finished(&mut self) {}
}

/// An observer that ignores everything.
#[derive(Debug, Default, Clone, Copy)]
pub struct NoObserver;
impl GraspObserver for NoObserver {}

/// Device-clock duration of each phase (s), 0 for phases that did not run.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct PhaseDurations(pub [f64; 9]);

impl PhaseDurations {
    /// Duration of `phase`.
    pub fn get(&self, phase: GraspPhase) -> f64 {
        self.0[phase as usize]
    }
    /// Sum of all phases.
    pub fn total(&self) -> f64 {
        self.0.iter().sum()
    }
}

/// The descent as the arm saw it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DescentReport {
    pub end: MoveEnd,
    /// TCP z where the descent ended (m).
    pub reached_z_m: f64,
    /// Largest external force during the descent (N).
    pub max_force_n: f64,
}

/// Where and why the primitive stopped early.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GraspFault {
    pub phase: GraspPhase,
    pub message: String,
    /// The arm is latched in a protective stop (needs clearing before the next attempt).
    pub protective_stop: bool,
}

/// What the devices saw during one grasp primitive.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GraspReport {
    /// The command as executed (yaw made canonical).
    pub command: GraspCommand,
    pub descent: Option<DescentReport>,
    /// `gOBJ = 2` right after closing.
    pub object_detected_after_close: bool,
    /// `gOBJ = 2` after the lift (the primitive's success check).
    pub object_detected_after_lift: bool,
    /// `gOBJ = 2` on arrival over the drop-off, just before opening.
    pub object_held_at_dropoff: bool,
    pub durations: PhaseDurations,
    pub fault: Option<GraspFault>,
}

impl GraspReport {
    /// The report of a primitive that never ran (homing jobs, attempts judged without the
    /// devices' view): nothing detected, no phase durations, no fault.
    pub fn not_run(command: GraspCommand) -> Self {
        Self {
            command,
            descent: None,
            object_detected_after_close: false,
            object_detected_after_lift: false,
            object_held_at_dropoff: false,
            durations: PhaseDurations::default(),
            fault: None,
        }
    }

    /// The devices' verdict: an object stayed in the fingers all the way to the drop-off.
    pub fn device_success(&self) -> bool {
        self.object_held_at_dropoff && self.fault.is_none()
    }
}

/// Where a [`GraspAttemptRecord`]'s verdicts come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OutcomeSource {
    /// Simulator ground truth (object poses, exact contacts).
    GroundTruth,
    /// The devices' own sensing (object flag, contact guard, frame differencing).
    Devices,
}

/// The per-attempt outcome record: what the metrics (success, collision, completion) and
/// the rewards (binary, collision penalty, push bonus) are computed from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GraspAttemptRecord {
    /// 1-based attempt number within the episode.
    pub attempt: u32,
    pub command: GraspCommand,
    /// The object was lifted and carried to the drop-off.
    pub success: bool,
    /// The gripper touched an object or the table during the descent, before the target
    /// height.
    pub collision: bool,
    /// The attempt moved something in the workspace (stuck rule, push reward); `None` when
    /// unknown.
    pub scene_changed: Option<bool>,
    pub source: OutcomeSource,
    pub report: GraspReport,
}

/// Refusals of the primitive before any motion.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GraspError {
    #[error("grasp {what} = {value} is invalid")]
    InvalidCommand { what: &'static str, value: f64 },
    #[error("invalid grasp motion config: {0}")]
    InvalidConfig(ArmError),
    #[error("arm not ready: {0}")]
    Arm(ArmError),
    #[error("gripper not ready: {0}")]
    Gripper(GripperError),
}

/// Run the grasp primitive: prepare (open) → approach (joint move to the pre-grasp pose) →
/// descend (guarded linear move) → close → lift (linear) → check `gOBJ` → carry (joint move
/// to the drop-off) → release → return home.
///
/// After a miss (no object after the lift) it opens in place and returns home without
/// carrying. Errors are returned only for refusals before anything moves (bad command or
/// config, protective stop latched, gripper not ready); a device failure mid-way ends the
/// primitive with [`GraspReport::fault`] set. After an arm failure it does not move the arm
/// again (a protective stop needs a human or the supervisor's decision); after a gripper
/// failure it still returns home.
pub fn run_grasp_primitive<A: Arm + ?Sized, G: Gripper + ?Sized>(
    arm: &mut A,
    gripper: &mut G,
    command: &GraspCommand,
    config: &GraspPrimitiveConfig,
    observer: &mut dyn GraspObserver,
) -> Result<GraspReport, GraspError> {
    command.validate()?;
    config.validate()?;
    if let Some(stop) = arm.protective_stop().map_err(GraspError::Arm)? {
        return Err(GraspError::Arm(ArmError::ProtectiveStop(stop)));
    }
    let status = gripper.status().map_err(GraspError::Gripper)?;
    if status.fault.is_fault() {
        return Err(GraspError::Gripper(GripperError::Fault(status.fault)));
    }
    if status.activation != ActivationStatus::Activated {
        return Err(GraspError::Gripper(GripperError::NotActivated));
    }

    let command = command.canonical();
    let mut run = PrimitiveRun {
        arm,
        gripper,
        observer,
        // Filled in phase by phase from here.
        report: GraspReport::not_run(command),
    };
    run.execute(&command, config);
    run.observer.finished();
    Ok(run.report)
}

/// One execution of the primitive; each step records its own duration and fault.
struct PrimitiveRun<'a, A: Arm + ?Sized, G: Gripper + ?Sized> {
    arm: &'a mut A,
    gripper: &'a mut G,
    observer: &'a mut dyn GraspObserver,
    report: GraspReport,
}

/// Marker: the step failed and its fault is recorded.
struct Failed;

impl<A: Arm + ?Sized, G: Gripper + ?Sized> PrimitiveRun<'_, A, G> {
    fn execute(&mut self, c: &GraspCommand, cfg: &GraspPrimitiveConfig) {
        let transit = MoveOptions::new(cfg.transit);
        let lift_options = MoveOptions::new(cfg.lift);
        if self.gripper_step(GraspPhase::Prepare, |g| g.open(cfg.open_speed, cfg.open_force)).is_err() {
            return;
        }
        let pre = c.above(cfg.pre_grasp_height_m);
        if self.arm_step(GraspPhase::Approach, |a| a.move_tcp(&pre, PathKind::Joint, &transit)).is_err() {
            return;
        }
        let descent_options = MoveOptions { limits: cfg.fine, stop_on_contact_n: cfg.descent_stop_force_n };
        let target = c.base_from_tcp();
        match self.arm_step(GraspPhase::Descend, |a| a.move_tcp(&target, PathKind::Linear, &descent_options)) {
            Ok(m) => {
                self.report.descent = Some(DescentReport {
                    end: m.end,
                    reached_z_m: m.base_from_tcp.translation.z,
                    max_force_n: m.max_external_force_n,
                })
            }
            Err(Failed) => return,
        }
        match self.gripper_step(GraspPhase::Close, |g| g.close(cfg.close_speed, cfg.close_force)) {
            Ok(s) => self.report.object_detected_after_close = s.object_held(),
            Err(Failed) => return self.go_home(cfg),
        }
        let lift = c.above((cfg.lift_z_m - c.z).max(cfg.pre_grasp_height_m));
        if self.arm_step(GraspPhase::Lift, |a| a.move_tcp(&lift, PathKind::Linear, &lift_options)).is_err() {
            return;
        }
        match self.gripper_step(GraspPhase::Check, |g| g.status()) {
            Ok(s) => self.report.object_detected_after_lift = s.object_held(),
            Err(Failed) => return self.go_home(cfg),
        }
        if self.report.object_detected_after_lift {
            // Validated by `GraspPrimitiveConfig::validate`.
            let dropoff = cfg.dropoff.to_isometry().unwrap_or_else(|_| Pose::identity());
            if self.arm_step(GraspPhase::Carry, |a| a.move_tcp(&dropoff, PathKind::Joint, &transit)).is_err() {
                return;
            }
            // Read the flag before opening: the object may have slipped out on the way.
            match self.gripper.status() {
                Ok(s) => self.report.object_held_at_dropoff = s.object_held(),
                Err(e) => self.record_fault(GraspPhase::Carry, e.to_string(), false),
            }
        }
        if self.gripper_step(GraspPhase::Release, |g| g.open(cfg.open_speed, cfg.open_force)).is_err() {
            return self.go_home(cfg);
        }
        let _ = self.arm_step(GraspPhase::Return, |a| a.move_joints(&cfg.home, &transit));
    }

    /// Return home after a gripper failure (the arm itself is fine).
    fn go_home(&mut self, cfg: &GraspPrimitiveConfig) {
        let transit = MoveOptions::new(cfg.transit);
        let _ = self.arm_step(GraspPhase::Return, |a| a.move_joints(&cfg.home, &transit));
    }

    fn arm_step(
        &mut self,
        phase: GraspPhase,
        f: impl FnOnce(&mut A) -> Result<MoveReport, ArmError>,
    ) -> Result<MoveReport, Failed> {
        self.observer.phase_started(phase);
        let t0 = self.arm.clock_s();
        let result = f(self.arm);
        self.report.durations.0[phase as usize] += self.arm.clock_s() - t0;
        result.map_err(|e| {
            let stop = matches!(e, ArmError::ProtectiveStop(_));
            self.record_fault(phase, e.to_string(), stop);
            Failed
        })
    }

    fn gripper_step(
        &mut self,
        phase: GraspPhase,
        f: impl FnOnce(&mut G) -> Result<GripperStatus, GripperError>,
    ) -> Result<GripperStatus, Failed> {
        self.observer.phase_started(phase);
        let t0 = self.arm.clock_s();
        let result = f(self.gripper);
        self.report.durations.0[phase as usize] += self.arm.clock_s() - t0;
        result.map_err(|e| {
            self.record_fault(phase, e.to_string(), false);
            Failed
        })
    }

    fn record_fault(&mut self, phase: GraspPhase, message: String, protective_stop: bool) {
        // The first fault is the cause; later ones (e.g. failing to go home) are symptoms.
        if self.report.fault.is_none() {
            self.report.fault = Some(GraspFault { phase, message, protective_stop });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Devices that succeed instantly and log what they were asked to do.
    struct MockArm {
        clock: f64,
        log: Vec<String>,
        fail_on_descent: bool,
        stop: Option<ProtectiveStop>,
    }
    struct MockGripper {
        object_present: bool,
        lost_after_lift: bool,
        closed: bool,
        activation: ActivationStatus,
    }
    struct Phases(Vec<GraspPhase>, bool);
    impl GraspObserver for Phases {
        fn phase_started(&mut self, phase: GraspPhase) {
            self.0.push(phase);
        }
        fn finished(&mut self) {
            self.1 = true;
        }
    }

    fn report(p: &Pose) -> MoveReport {
        MoveReport {
            end: MoveEnd::Reached,
            duration_s: 1.0,
            joints: [0.0; 6],
            base_from_tcp: *p,
            max_external_force_n: 0.0,
        }
    }

    impl Arm for MockArm {
        fn state(&mut self) -> Result<ArmState, ArmError> {
            Err(ArmError::Communication("unused".into()))
        }
        fn flange_from_tcp(&self) -> Pose {
            Pose::identity()
        }
        fn clock_s(&mut self) -> f64 {
            self.clock
        }
        fn move_joints(&mut self, _: &Joints, o: &MoveOptions) -> Result<MoveReport, ArmError> {
            o.validate()?;
            self.clock += 1.0;
            self.log.push("joints".into());
            Ok(report(&Pose::identity()))
        }
        fn move_tcp(&mut self, p: &Pose, path: PathKind, o: &MoveOptions) -> Result<MoveReport, ArmError> {
            o.validate()?;
            self.clock += 1.0;
            self.log.push(format!("{path:?} z={:.2} guard={}", p.translation.z, o.stop_on_contact_n.is_some()));
            if self.fail_on_descent && o.stop_on_contact_n.is_some() {
                let stop = ProtectiveStop {
                    cause: ProtectiveStopCause::Collision { force_n: 200.0 },
                    joints: [0.0; 6],
                    time_s: self.clock,
                };
                self.stop = Some(stop);
                return Err(ArmError::ProtectiveStop(stop));
            }
            Ok(report(p))
        }
        fn protective_stop(&mut self) -> Result<Option<ProtectiveStop>, ArmError> {
            Ok(self.stop)
        }
        fn clear_protective_stop(&mut self) -> Result<(), ArmError> {
            self.stop = None;
            Ok(())
        }
    }

    impl Gripper for MockGripper {
        fn activate(&mut self) -> Result<GripperStatus, GripperError> {
            self.activation = ActivationStatus::Activated;
            self.status()
        }
        fn status(&mut self) -> Result<GripperStatus, GripperError> {
            // A status read after closing happens after the lift: a "lost" object is gone.
            let held = self.closed && self.object_present && !self.lost_after_lift;
            Ok(self.status_with(held))
        }
        fn move_to(&mut self, c: &GripperCommand) -> Result<GripperStatus, GripperError> {
            c.validate()?;
            if self.activation != ActivationStatus::Activated {
                return Err(GripperError::NotActivated);
            }
            self.closed = c.position > 0.5;
            Ok(self.status_with(self.closed && self.object_present))
        }
    }

    impl MockGripper {
        fn status_with(&self, held: bool) -> GripperStatus {
            GripperStatus {
                activation: self.activation,
                object: if held { ObjectDetection::ContactClosing } else { ObjectDetection::AtPosition },
                fault: GripperFault::None,
                requested_position: if self.closed { 1.0 } else { 0.0 },
                position: if held {
                    0.5
                } else if self.closed {
                    1.0
                } else {
                    0.0
                },
            }
        }
    }

    fn config() -> GraspPrimitiveConfig {
        GraspPrimitiveConfig {
            home: [0.0; 6],
            dropoff: UrPose::from_array([0.4, -0.5, 0.2, PI, 0.0, 0.0]),
            pre_grasp_height_m: 0.1,
            lift_z_m: 0.25,
            transit: MotionLimits::TRANSIT,
            fine: MotionLimits::FINE,
            lift: MotionLimits::LIFT,
            descent_stop_force_n: Some(20.0),
            close_speed: 1.0,
            close_force: 1.0,
            open_speed: 1.0,
            open_force: 0.5,
        }
    }

    fn devices(object_present: bool) -> (MockArm, MockGripper) {
        (
            MockArm { clock: 0.0, log: Vec::new(), fail_on_descent: false, stop: None },
            MockGripper {
                object_present,
                lost_after_lift: false,
                closed: false,
                activation: ActivationStatus::Activated,
            },
        )
    }

    #[test]
    fn primitive_runs_every_phase_in_order_on_success() {
        let (mut arm, mut gripper) = devices(true);
        let mut phases = Phases(Vec::new(), false);
        let cmd = GraspCommand::new(0.5, 0.0, 0.02, PI).unwrap();
        let r = run_grasp_primitive(&mut arm, &mut gripper, &cmd, &config(), &mut phases).unwrap();
        assert_eq!(phases.0, GraspPhase::ALL.to_vec());
        assert!(phases.1);
        assert!(r.device_success(), "{r:?}");
        assert_eq!(r.command.yaw, 0.0, "yaw made canonical");
        assert_eq!(
            arm.log,
            [
                "Joint z=0.12 guard=false",
                "Linear z=0.02 guard=true",
                "Linear z=0.25 guard=false",
                "Joint z=0.20 guard=false",
                "joints"
            ]
        );
        assert_eq!(r.durations.get(GraspPhase::Approach), 1.0);
        assert_eq!(r.durations.total(), 5.0);
    }

    #[test]
    fn primitive_skips_the_carry_after_a_miss() {
        let (mut arm, mut gripper) = devices(false);
        let mut phases = Phases(Vec::new(), false);
        let cmd = GraspCommand::new(0.5, 0.0, 0.02, 0.0).unwrap();
        let r = run_grasp_primitive(&mut arm, &mut gripper, &cmd, &config(), &mut phases).unwrap();
        assert!(!phases.0.contains(&GraspPhase::Carry));
        assert!(phases.0.ends_with(&[GraspPhase::Release, GraspPhase::Return]));
        assert!(!r.object_detected_after_close && !r.device_success() && r.fault.is_none());
    }

    #[test]
    fn primitive_reports_a_lost_object_and_stops_after_an_arm_fault() {
        let (mut arm, mut gripper) = devices(true);
        gripper.lost_after_lift = true;
        let cmd = GraspCommand::new(0.5, 0.0, 0.02, 0.0).unwrap();
        let r = run_grasp_primitive(&mut arm, &mut gripper, &cmd, &config(), &mut NoObserver).unwrap();
        assert!(r.object_detected_after_close && !r.object_detected_after_lift && !r.device_success());

        let (mut arm, mut gripper) = devices(true);
        arm.fail_on_descent = true;
        let r = run_grasp_primitive(&mut arm, &mut gripper, &cmd, &config(), &mut NoObserver).unwrap();
        let fault = r.fault.unwrap();
        assert_eq!(fault.phase, GraspPhase::Descend);
        assert!(fault.protective_stop);
        assert_eq!(arm.log.len(), 2, "no motion after the stop: {:?}", arm.log);
        // The next attempt is refused until the stop is cleared.
        assert!(matches!(
            run_grasp_primitive(&mut arm, &mut gripper, &cmd, &config(), &mut NoObserver),
            Err(GraspError::Arm(ArmError::ProtectiveStop(_)))
        ));
    }

    #[test]
    fn primitive_refuses_bad_input_before_moving() {
        let (mut arm, mut gripper) = devices(true);
        let cmd = GraspCommand { x: f64::NAN, y: 0.0, z: 0.0, yaw: 0.0 };
        assert!(run_grasp_primitive(&mut arm, &mut gripper, &cmd, &config(), &mut NoObserver).is_err());
        let mut bad = config();
        bad.close_force = 3.0;
        let cmd = GraspCommand::new(0.5, 0.0, 0.02, 0.0).unwrap();
        assert!(run_grasp_primitive(&mut arm, &mut gripper, &cmd, &bad, &mut NoObserver).is_err());
        gripper.activation = ActivationStatus::Reset;
        assert!(matches!(
            run_grasp_primitive(&mut arm, &mut gripper, &cmd, &config(), &mut NoObserver),
            Err(GraspError::Gripper(GripperError::NotActivated))
        ));
        assert!(arm.log.is_empty());
    }

    #[test]
    fn register_codes_round_trip() {
        for v in 0..=3u8 {
            assert_eq!(ObjectDetection::from_gobj(v).unwrap().gobj(), v);
        }
        assert_eq!(ObjectDetection::from_gobj(4), None);
        for v in [0u8, 1, 3] {
            assert_eq!(ActivationStatus::from_gsta(v).unwrap().gsta(), v);
        }
        assert_eq!(ActivationStatus::from_gsta(2), None);
        for code in 0..=0x0Fu8 {
            assert_eq!(GripperFault::from_code(code).code(), code);
        }
        assert!(!GripperFault::None.is_fault());
        assert!(GripperFault::CommunicationTimeout.is_fault());
    }

    #[test]
    fn gripper_commands_are_checked_and_quantised() {
        assert!(GripperCommand::new(0.5, 1.0, 0.0).is_ok());
        assert!(matches!(
            GripperCommand::new(1.5, 1.0, 0.0),
            Err(GripperError::InvalidCommand { field: "position", .. })
        ));
        assert!(GripperCommand::new(0.5, f64::NAN, 0.0).is_err());
        assert_eq!(GripperCommand::new(1.0, 0.5, 0.0).unwrap().registers(), (255, 128, 0));
    }

    #[test]
    fn motion_limits_are_checked() {
        MotionLimits::TRANSIT.validate().unwrap();
        MotionLimits::FINE.validate().unwrap();
        let mut l = MotionLimits::TRANSIT;
        l.tcp_speed_m_s = 2.0;
        assert!(matches!(l.validate(), Err(ArmError::InvalidLimits { what: "tcp_speed_m_s", .. })));
        l.tcp_speed_m_s = -1.0;
        assert!(l.validate().is_err());
        assert!(MoveOptions::guarded(MotionLimits::FINE, f64::NAN).validate().is_err());
    }

    #[test]
    fn grasp_yaw_is_made_canonical() {
        let c = GraspCommand::new(0.5, 0.0, 0.02, 3.0 * PI / 4.0).unwrap().canonical();
        assert!((c.yaw - (-PI / 4.0)).abs() < 1e-12);
        let c = GraspCommand::new(0.5, 0.0, 0.02, -PI / 2.0).unwrap().canonical();
        assert!((c.yaw - PI / 2.0).abs() < 1e-12);
        let c = GraspCommand::new(0.5, 0.0, 0.02, 7.0).unwrap().canonical();
        assert!(c.yaw > -PI / 2.0 && c.yaw <= PI / 2.0);
        assert!(GraspCommand::new(f64::INFINITY, 0.0, 0.0, 0.0).is_err());
        let p = c.above(0.1);
        assert!((p.translation.z - 0.12).abs() < 1e-12);
    }
}
