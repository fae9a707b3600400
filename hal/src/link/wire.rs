//! The link's messages: requests, replies and errors as typed values, and the framing that
//! pairs each answer with its request (`id`).

use super::LINK_PROTOCOL_VERSION;
use crate::arm::{ArmError, ArmState, MoveEnd, MoveOptions, MoveReport, ProtectiveStop};
use crate::geometry::{Pose, UrPose, pendant_array};
use crate::grasp::{GraspCommand, GraspPhase};
use crate::gripper::{GripperCommand, GripperError, GripperFault, GripperStatus};
use crate::kinematics::Joints;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// Which of the two connections a client opens (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, strum::Display)]
#[serde(rename_all = "snake_case")]
#[strum(serialize_all = "snake_case")]
pub enum Channel {
    /// Motions and everything else that may take long.
    Command,
    /// Quick reads and `stop`, never queued behind a motion.
    Status,
}

/// A request on the link.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "op", rename_all = "snake_case", deny_unknown_fields)]
pub enum Request {
    Hello {
        version: u32,
        channel: Channel,
    },
    ArmState,
    FlangeFromTcp,
    Clock,
    MoveJoints {
        target: Joints,
        options: MoveOptions,
    },
    MoveLinear {
        target: Joints,
        options: MoveOptions,
    },
    Stop,
    ProtectiveStop,
    ClearProtectiveStop,
    GripperActivate,
    GripperStatus,
    GripperMove {
        command: GripperCommand,
    },
    /// The grasp primitive entered a phase (the device side may record ground truth).
    Phase {
        phase: GraspPhase,
    },
    /// A request only the MuJoCo twin answers.
    Twin {
        request: TwinRequest,
    },
}

impl Request {
    /// The channel this request travels on.
    pub fn channel(&self) -> Channel {
        match self {
            Request::ArmState
            | Request::Clock
            | Request::Stop
            | Request::ProtectiveStop
            | Request::GripperStatus
            | Request::FlangeFromTcp => Channel::Status,
            _ => Channel::Command,
        }
    }
}

/// The twin's own requests (ground truth and scene control; a real cell has none).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "twin", rename_all = "snake_case", deny_unknown_fields)]
pub enum TwinRequest {
    /// New episode with the scene drawn from `seed`.
    Reset { seed: u64 },
    /// An attempt at `command` starts (snapshot the scene, watch the descent).
    BeginAttempt { command: GraspCommand },
    /// The attempt is over: judge it.
    EndAttempt,
    /// Objects still in the workspace.
    ObjectsRemaining,
    /// A scripted grasp from ground-truth poses.
    OracleGrasp,
    /// Save the front view for humans.
    FrontPng { path: PathBuf },
}

/// Ground truth of one attempt, as the twin judges it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AttemptTruth {
    /// An object was carried to the drop-off.
    pub success: bool,
    /// The gripper hit something during the descent.
    pub collision: bool,
    /// Something in the workspace moved.
    pub scene_changed: bool,
    /// Objects still in the workspace (not counting those pushed out).
    pub objects_remaining: usize,
    /// Objects that left the workspace other than by a grasp during this attempt (pushed
    /// off the table, dropped outside).
    #[serde(default)]
    pub objects_lost: usize,
}

/// The twin's answers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TwinReply {
    Reset { objects: usize },
    Truth(AttemptTruth),
    Objects(usize),
    Oracle(Option<GraspCommand>),
    Done,
}

/// Arm state on the wire.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WireArmState {
    pub joints: Joints,
    pub joint_velocities: Joints,
    pub base_from_flange: [f64; 6],
    pub base_from_tcp: [f64; 6],
    pub external_force_n: f64,
    pub protective_stop: Option<ProtectiveStop>,
}

/// Move report on the wire.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WireMoveReport {
    pub end: MoveEnd,
    pub duration_s: f64,
    pub joints: Joints,
    pub base_from_tcp: [f64; 6],
    pub max_external_force_n: f64,
}

/// A successful response.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Reply {
    Hello { version: u32, device: String },
    ArmState(WireArmState),
    Pose([f64; 6]),
    Clock(f64),
    Move(WireMoveReport),
    ProtectiveStop(Option<ProtectiveStop>),
    Done,
    Gripper(GripperStatus),
    Twin(TwinReply),
}

/// What kind of failure a device reported.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, strum::Display)]
#[serde(rename_all = "snake_case")]
#[strum(serialize_all = "snake_case")]
pub enum WireErrorKind {
    /// The arm is (or just went) into a protective stop.
    ProtectiveStop,
    /// The device did not finish in its own time limit.
    Timeout,
    /// The request could not be parsed or is not allowed on this channel.
    BadRequest,
    /// The safety layer on the device side refused the motion.
    SafetyRefused,
    /// Any other arm refusal.
    Arm,
    /// A gripper refusal or fault.
    Gripper,
    /// The twin could not do what was asked.
    Twin,
}

/// A failed request, as the device reported it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WireError {
    pub kind: WireErrorKind,
    pub message: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub protective_stop: Option<ProtectiveStop>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub timeout_s: Option<f64>,
    /// `gFLT` of a gripper fault, so the client sees the same [`GripperError::Fault`].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gripper_fault: Option<u8>,
}

impl WireError {
    /// An error of `kind` with only a message.
    pub fn new(kind: WireErrorKind, message: impl Into<String>) -> Self {
        Self { kind, message: message.into(), protective_stop: None, timeout_s: None, gripper_fault: None }
    }
}

/// A request with its id.
#[derive(Debug, Serialize, Deserialize)]
pub(crate) struct RequestFrame {
    pub id: u64,
    pub request: Request,
}

/// An answer with the id of its request.
#[derive(Debug, Serialize, Deserialize)]
pub(crate) struct ResponseFrame {
    pub id: u64,
    #[serde(flatten)]
    pub result: Response,
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub(crate) enum Response {
    Ok(Reply),
    Err(WireError),
}

/// One request line as the device side reads it: its id and the typed request. The only
/// place a request is parsed (the server's hello and its request loop both come here).
pub fn decode_request_line(line: &str) -> Result<(u64, Request), serde_json::Error> {
    serde_json::from_str::<RequestFrame>(line).map(|f| (f.id, f.request))
}

/// One request line as the client writes it (without the newline).
pub fn encode_request_line(id: u64, request: &Request) -> Result<String, serde_json::Error> {
    serde_json::to_string(&RequestFrame { id, request: request.clone() })
}

/// One response line as the client reads it: the id it echoes and the device's answer
/// (a reply, or the error it reported). The only place a response is parsed.
pub fn decode_response_line(line: &str) -> Result<(u64, Result<Reply, WireError>), serde_json::Error> {
    serde_json::from_str::<ResponseFrame>(line).map(|f| {
        let result = match f.result {
            Response::Ok(reply) => Ok(reply),
            Response::Err(e) => Err(e),
        };
        (f.id, result)
    })
}

/// One response line as the device writes it (without the newline).
pub fn encode_response_line(id: u64, result: Result<Reply, WireError>) -> Result<String, serde_json::Error> {
    let result = match result {
        Ok(reply) => Response::Ok(reply),
        Err(e) => Response::Err(e),
    };
    serde_json::to_string(&ResponseFrame { id, result })
}

/// Link failures below the device level (connection, protocol).
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    #[error("cannot connect to device at {addr}: {source}")]
    Connect { addr: String, source: std::io::Error },
    #[error("device link I/O failed: {0}")]
    Io(#[from] std::io::Error),
    #[error("device did not answer request {id} within {timeout_ms} ms; the connection is dropped")]
    Timeout { id: u64, timeout_ms: u64 },
    #[error("device closed the link")]
    Closed,
    #[error("device link protocol error: {0}")]
    Protocol(String),
    #[error("device speaks link protocol {got}, this build {LINK_PROTOCOL_VERSION}")]
    Version { got: u32 },
    #[error("device refused the request: {} ({})", .0.message, .0.kind)]
    Refused(Box<WireError>),
}

pub(crate) fn pose_of(v: &[f64; 6]) -> Result<Pose, String> {
    UrPose::from_array(*v).to_isometry().map_err(|e| e.to_string())
}

impl WireArmState {
    pub(crate) fn from_state(s: &ArmState) -> Self {
        Self {
            joints: s.joints,
            joint_velocities: s.joint_velocities,
            base_from_flange: pendant_array(&s.base_from_flange),
            base_from_tcp: pendant_array(&s.base_from_tcp),
            external_force_n: s.external_force_n,
            protective_stop: s.protective_stop,
        }
    }
    pub(crate) fn to_state(self) -> Result<ArmState, String> {
        Ok(ArmState {
            joints: self.joints,
            joint_velocities: self.joint_velocities,
            base_from_flange: pose_of(&self.base_from_flange)?,
            base_from_tcp: pose_of(&self.base_from_tcp)?,
            external_force_n: self.external_force_n,
            protective_stop: self.protective_stop,
        })
    }
}

impl WireMoveReport {
    pub(crate) fn from_report(m: &MoveReport) -> Self {
        Self {
            end: m.end,
            duration_s: m.duration_s,
            joints: m.joints,
            base_from_tcp: pendant_array(&m.base_from_tcp),
            max_external_force_n: m.max_external_force_n,
        }
    }
    pub(crate) fn to_report(self) -> Result<MoveReport, String> {
        Ok(MoveReport {
            end: self.end,
            duration_s: self.duration_s,
            joints: self.joints,
            base_from_tcp: pose_of(&self.base_from_tcp)?,
            max_external_force_n: self.max_external_force_n,
        })
    }
}

pub(crate) fn arm_wire_error(e: &ArmError) -> WireError {
    let mut w = WireError::new(WireErrorKind::Arm, e.to_string());
    match e {
        ArmError::ProtectiveStop(s) => {
            w.kind = WireErrorKind::ProtectiveStop;
            w.protective_stop = Some(*s);
        }
        ArmError::Timeout { timeout_s } => {
            w.kind = WireErrorKind::Timeout;
            w.timeout_s = Some(*timeout_s);
        }
        ArmError::SafetyRefused { reason } => {
            w.kind = WireErrorKind::SafetyRefused;
            w.message = reason.clone();
        }
        _ => {}
    }
    w
}

pub(crate) fn arm_error_of(w: WireError) -> ArmError {
    match (w.kind, w.protective_stop, w.timeout_s) {
        (WireErrorKind::ProtectiveStop, Some(stop), _) => ArmError::ProtectiveStop(stop),
        (WireErrorKind::Timeout, _, Some(timeout_s)) => ArmError::Timeout { timeout_s },
        (WireErrorKind::SafetyRefused, _, _) => ArmError::SafetyRefused { reason: w.message },
        _ => ArmError::Communication(format!("device refused: {}", w.message)),
    }
}

pub(crate) fn gripper_wire_error(e: &GripperError) -> WireError {
    let mut w = WireError::new(WireErrorKind::Gripper, e.to_string());
    match e {
        GripperError::Timeout { timeout_s } => w.timeout_s = Some(*timeout_s),
        GripperError::Fault(f) => w.gripper_fault = Some(f.code()),
        _ => {}
    }
    w
}

pub(crate) fn gripper_error_of(w: WireError) -> GripperError {
    match (w.timeout_s, w.gripper_fault) {
        (Some(timeout_s), _) => GripperError::Timeout { timeout_s },
        (None, Some(code)) => GripperError::Fault(GripperFault::from_code(code)),
        (None, None) => GripperError::Communication(format!("device refused: {}", w.message)),
    }
}
