//! The gripper side of the device layer: the [`Gripper`] trait (Robotiq 2F-85, its twin),
//! its status registers as typed values, commands and [`GripperError`].
//!
//! # The 2F-85's object flag
//!
//! [`ObjectDetection`] mirrors the gripper's `gOBJ` status register: `0` fingers moving
//! towards the requested position, `1` stopped by a contact while opening, `2` stopped by a
//! contact while closing (an object is held), `3` at the requested position (no object).
//! If a held object slips out, the fingers travel on to the requested position and the
//! flag changes from 2 to 3 — which is how "object still held after lift" is checked.

use serde::{Deserialize, Serialize};
use std::fmt;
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
///
/// Decoding (the device link) goes through [`GripperCommand::validate`]: a decoded command
/// is a valid one.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "GripperCommandFields")]
pub struct GripperCommand {
    pub position: f64,
    pub speed: f64,
    pub force: f64,
}

/// [`GripperCommand`] as written, before it is checked.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct GripperCommandFields {
    position: f64,
    speed: f64,
    force: f64,
}

impl TryFrom<GripperCommandFields> for GripperCommand {
    type Error = GripperError;
    fn try_from(f: GripperCommandFields) -> Result<Self, GripperError> {
        GripperCommand::new(f.position, f.speed, f.force)
    }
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
