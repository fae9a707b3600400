//! The device link: [`Arm`] and [`Gripper`] of a device process, used from the controller
//! process over TCP.
//!
//! The MuJoCo twin runs in its own process (`hpsg sim serve`), like the real cell's
//! devices run on their own controllers. The controller's motion thread drives it through
//! [`RemoteDevices`], which implements the same traits as the real drivers, so the grasp
//! primitive and the cell state machine cannot tell the difference.
//!
//! # Wire protocol (version [`LINK_PROTOCOL_VERSION`])
//!
//! One TCP connection, newline-delimited JSON, strictly request → response:
//!
//! ```text
//! → {"op":"hello","version":1}
//! ← {"ok":{"hello":{"version":1,"device":"mujoco-twin"}}}
//! → {"op":"move_tcp","pose":[x,y,z,rx,ry,rz],"path":"linear","options":{...}}
//! ← {"ok":{"move":{...}}}          or  ← {"err":{"kind":"protective_stop","message":"…",…}}
//! ```
//!
//! Poses travel in the pendant's format (`[x, y, z, rx, ry, rz]`, metres and an axis-angle
//! rotation vector). Every request has a deadline on the client ([`LinkOptions`]); a device
//! that stops answering is a [`ArmError::Communication`] / [`GripperError::Communication`]
//! error, never a hang. A simulator adds its own requests (`sim_*`) through
//! [`RemoteDevices::call_extension`] and [`DeviceServer::handle_extension`].

use crate::devices::{
    Arm, ArmError, ArmState, GraspPhase, Gripper, GripperCommand, GripperError, GripperFault, GripperStatus, MoveEnd,
    MoveOptions, MoveReport, PathKind, ProtectiveStop,
};
use crate::geometry::pendant_array;
use crate::geometry::{Pose, UrPose};
use crate::kinematics::Joints;
use serde::{Deserialize, Serialize};
use std::io::{BufRead, BufReader, Write};
use std::net::{TcpListener, TcpStream, ToSocketAddrs};
use std::time::Duration;

/// Version of the wire protocol; both ends must agree.
pub const LINK_PROTOCOL_VERSION: u32 = 1;

/// A request on the link.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(tag = "op", rename_all = "snake_case", deny_unknown_fields)]
pub enum Request {
    Hello {
        version: u32,
    },
    ArmState,
    FlangeFromTcp,
    Clock,
    MoveJoints {
        target: Joints,
        options: MoveOptions,
    },
    MoveTcp {
        pose: [f64; 6],
        path: PathKind,
        options: MoveOptions,
    },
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
    /// Device-specific request (e.g. `sim_reset`), payload defined by the device.
    Extension {
        name: String,
        args: serde_json::Value,
    },
}

/// Arm state on the wire.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub struct WireArmState {
    pub joints: Joints,
    pub joint_velocities: Joints,
    pub base_from_flange: [f64; 6],
    pub base_from_tcp: [f64; 6],
    pub external_force_n: f64,
    pub protective_stop: Option<ProtectiveStop>,
}

/// Move report on the wire.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub struct WireMoveReport {
    pub end: MoveEnd,
    pub duration_s: f64,
    pub joints: Joints,
    pub base_from_tcp: [f64; 6],
    pub max_external_force_n: f64,
}

/// A successful response.
#[derive(Debug, Clone, Serialize, Deserialize)]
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
    Extension(serde_json::Value),
}

/// A failed request, as the device reported it.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct WireError {
    /// `protective_stop`, `timeout`, `bad_request`, `arm`, `gripper`, `extension`.
    pub kind: String,
    pub message: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub protective_stop: Option<ProtectiveStop>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub timeout_s: Option<f64>,
    /// `gFLT` of a gripper fault, so the client sees the same [`GripperError::Fault`].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gripper_fault: Option<u8>,
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
enum Response {
    Ok(Reply),
    Err(WireError),
}

fn pose_of(v: &[f64; 6]) -> Result<Pose, String> {
    UrPose::from_array(*v).to_isometry().map_err(|e| e.to_string())
}

impl WireArmState {
    fn from_state(s: &ArmState) -> Self {
        Self {
            joints: s.joints,
            joint_velocities: s.joint_velocities,
            base_from_flange: pendant_array(&s.base_from_flange),
            base_from_tcp: pendant_array(&s.base_from_tcp),
            external_force_n: s.external_force_n,
            protective_stop: s.protective_stop,
        }
    }
    fn to_state(self) -> Result<ArmState, String> {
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
    fn from_report(m: &MoveReport) -> Self {
        Self {
            end: m.end,
            duration_s: m.duration_s,
            joints: m.joints,
            base_from_tcp: pendant_array(&m.base_from_tcp),
            max_external_force_n: m.max_external_force_n,
        }
    }
    fn to_report(self) -> Result<MoveReport, String> {
        Ok(MoveReport {
            end: self.end,
            duration_s: self.duration_s,
            joints: self.joints,
            base_from_tcp: pose_of(&self.base_from_tcp)?,
            max_external_force_n: self.max_external_force_n,
        })
    }
}

fn arm_wire_error(e: &ArmError) -> WireError {
    let (kind, protective_stop, timeout_s) = match e {
        ArmError::ProtectiveStop(s) => ("protective_stop", Some(*s), None),
        ArmError::Timeout { timeout_s } => ("timeout", None, Some(*timeout_s)),
        _ => ("arm", None, None),
    };
    WireError { kind: kind.into(), message: e.to_string(), protective_stop, timeout_s, gripper_fault: None }
}

fn arm_error_of(w: WireError) -> ArmError {
    match (w.kind.as_str(), w.protective_stop, w.timeout_s) {
        ("protective_stop", Some(stop), _) => ArmError::ProtectiveStop(stop),
        ("timeout", _, Some(timeout_s)) => ArmError::Timeout { timeout_s },
        _ => ArmError::Communication(format!("device refused: {}", w.message)),
    }
}

fn gripper_wire_error(e: &GripperError) -> WireError {
    let timeout_s = match e {
        GripperError::Timeout { timeout_s } => Some(*timeout_s),
        _ => None,
    };
    let gripper_fault = match e {
        GripperError::Fault(f) => Some(f.code()),
        _ => None,
    };
    WireError { kind: "gripper".into(), message: e.to_string(), protective_stop: None, timeout_s, gripper_fault }
}

fn gripper_error_of(w: WireError) -> GripperError {
    match (w.timeout_s, w.gripper_fault) {
        (Some(timeout_s), _) => GripperError::Timeout { timeout_s },
        (None, Some(code)) => GripperError::Fault(GripperFault::from_code(code)),
        (None, None) => GripperError::Communication(format!("device refused: {}", w.message)),
    }
}

/// Client-side settings.
#[derive(Debug, Clone, Copy)]
pub struct LinkOptions {
    /// Longest a motion request may take before the device counts as not answering (the
    /// slowest primitive move is a few seconds of device time).
    pub request_timeout: Duration,
    /// Connect timeout per attempt.
    pub connect_timeout: Duration,
}

impl Default for LinkOptions {
    fn default() -> Self {
        Self { request_timeout: Duration::from_secs(60), connect_timeout: Duration::from_secs(2) }
    }
}

/// Link failures below the device level (connection, protocol).
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    #[error("cannot connect to device at {addr}: {source}")]
    Connect { addr: String, source: std::io::Error },
    #[error("device link I/O failed: {0}")]
    Io(#[from] std::io::Error),
    #[error("device closed the link")]
    Closed,
    #[error("device link protocol error: {0}")]
    Protocol(String),
    #[error("device speaks link protocol {got}, this build {LINK_PROTOCOL_VERSION}")]
    Version { got: u32 },
    #[error("device refused the request: {}", .0.message)]
    Refused(Box<WireError>),
}

/// The controller's end of one connection. [`RemoteDevices::split`] turns it into an
/// [`Arm`], a [`Gripper`] and a phase observer that share the connection (the grasp
/// primitive needs the arm and the gripper as two separate `&mut`).
pub struct RemoteDevices {
    reader: BufReader<TcpStream>,
    writer: TcpStream,
    line: String,
    device: String,
    flange_from_tcp: Pose,
}

impl RemoteDevices {
    /// Connect, check the protocol version and read the arm's TCP offset.
    pub fn connect(addr: &str, options: LinkOptions) -> Result<Self, LinkError> {
        let connect_err = |source| LinkError::Connect { addr: addr.into(), source };
        let sock = addr
            .to_socket_addrs()
            .map_err(connect_err)?
            .next()
            .ok_or_else(|| connect_err(std::io::Error::other("address resolves to nothing")))?;
        let stream = TcpStream::connect_timeout(&sock, options.connect_timeout).map_err(connect_err)?;
        stream.set_nodelay(true)?;
        stream.set_read_timeout(Some(options.request_timeout))?;
        stream.set_write_timeout(Some(options.connect_timeout))?;
        let writer = stream.try_clone()?;
        let mut link = Self {
            reader: BufReader::new(stream),
            writer,
            line: String::new(),
            device: String::new(),
            flange_from_tcp: Pose::identity(),
        };
        match link.call(&Request::Hello { version: LINK_PROTOCOL_VERSION })? {
            Reply::Hello { version, device } if version == LINK_PROTOCOL_VERSION => link.device = device,
            Reply::Hello { version, .. } => return Err(LinkError::Version { got: version }),
            other => return Err(LinkError::Protocol(format!("expected hello, got {other:?}"))),
        }
        link.flange_from_tcp = match link.call(&Request::FlangeFromTcp)? {
            Reply::Pose(p) => pose_of(&p).map_err(LinkError::Protocol)?,
            other => return Err(LinkError::Protocol(format!("expected a pose, got {other:?}"))),
        };
        Ok(link)
    }

    /// What the device called itself in the handshake.
    pub fn device(&self) -> &str {
        &self.device
    }

    /// One request → response.
    pub fn call(&mut self, request: &Request) -> Result<Reply, LinkError> {
        let mut text = serde_json::to_string(request).map_err(|e| LinkError::Protocol(e.to_string()))?;
        text.push('\n');
        self.writer.write_all(text.as_bytes())?;
        self.line.clear();
        let n = self.reader.read_line(&mut self.line).map_err(|e| match e.kind() {
            std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut => {
                LinkError::Io(std::io::Error::new(std::io::ErrorKind::TimedOut, "device did not answer in time"))
            }
            _ => LinkError::Io(e),
        })?;
        if n == 0 {
            return Err(LinkError::Closed);
        }
        match serde_json::from_str::<Response>(&self.line) {
            Ok(Response::Ok(reply)) => Ok(reply),
            Ok(Response::Err(e)) => Err(LinkError::Refused(Box::new(e))),
            Err(e) => Err(LinkError::Protocol(format!("bad response {:?}: {e}", self.line.trim_end()))),
        }
    }

    /// A device-specific request.
    pub fn call_extension(&mut self, name: &str, args: serde_json::Value) -> Result<serde_json::Value, LinkError> {
        match self.call(&Request::Extension { name: name.into(), args })? {
            Reply::Extension(v) => Ok(v),
            other => Err(LinkError::Protocol(format!("expected an extension reply, got {other:?}"))),
        }
    }

    /// Tell the device which primitive phase starts (ground truth recording in the twin).
    pub fn phase(&mut self, phase: GraspPhase) -> Result<(), LinkError> {
        self.call(&Request::Phase { phase }).map(|_| ())
    }

    fn arm_call(&mut self, request: &Request) -> Result<Reply, ArmError> {
        self.call(request).map_err(|e| match e {
            LinkError::Refused(w) => arm_error_of(*w),
            other => ArmError::Communication(other.to_string()),
        })
    }

    fn gripper_call(&mut self, request: &Request) -> Result<GripperStatus, GripperError> {
        match self.call(request) {
            Ok(Reply::Gripper(s)) => Ok(s),
            Ok(other) => Err(GripperError::Communication(format!("expected gripper status, got {other:?}"))),
            Err(LinkError::Refused(w)) => Err(gripper_error_of(*w)),
            Err(other) => Err(GripperError::Communication(other.to_string())),
        }
    }

    fn move_call(&mut self, request: &Request) -> Result<MoveReport, ArmError> {
        match self.arm_call(request)? {
            Reply::Move(m) => m.to_report().map_err(ArmError::Communication),
            other => Err(ArmError::Communication(format!("expected a move report, got {other:?}"))),
        }
    }
}

/// Shared handle to one device connection.
pub type SharedLink = std::sync::Arc<std::sync::Mutex<RemoteDevices>>;

impl RemoteDevices {
    /// Split into an arm, a gripper and a primitive observer sharing this connection.
    pub fn split(self) -> (RemoteArm, RemoteGripper, SharedLink) {
        let flange_from_tcp = self.flange_from_tcp;
        let link = std::sync::Arc::new(std::sync::Mutex::new(self));
        (
            RemoteArm { link: std::sync::Arc::clone(&link), flange_from_tcp },
            RemoteGripper { link: std::sync::Arc::clone(&link) },
            link,
        )
    }
}

fn lock(link: &SharedLink) -> std::sync::MutexGuard<'_, RemoteDevices> {
    // A panic while holding the lock leaves the connection mid-request; the next request
    // then fails with a protocol error, which is the right outcome, so poisoning is ignored.
    link.lock().unwrap_or_else(|p| p.into_inner())
}

/// The remote arm (see [`RemoteDevices::split`]).
pub struct RemoteArm {
    link: SharedLink,
    flange_from_tcp: Pose,
}

/// The remote gripper (see [`RemoteDevices::split`]).
pub struct RemoteGripper {
    link: SharedLink,
}

impl Arm for RemoteArm {
    fn state(&mut self) -> Result<ArmState, ArmError> {
        lock(&self.link).state()
    }
    fn flange_from_tcp(&self) -> Pose {
        self.flange_from_tcp
    }
    fn clock_s(&mut self) -> f64 {
        lock(&self.link).clock_s()
    }
    fn move_joints(&mut self, target: &Joints, options: &MoveOptions) -> Result<MoveReport, ArmError> {
        lock(&self.link).move_joints(target, options)
    }
    fn move_tcp(
        &mut self,
        base_from_tcp: &Pose,
        path: PathKind,
        options: &MoveOptions,
    ) -> Result<MoveReport, ArmError> {
        lock(&self.link).move_tcp(base_from_tcp, path, options)
    }
    fn protective_stop(&mut self) -> Result<Option<ProtectiveStop>, ArmError> {
        lock(&self.link).protective_stop()
    }
    fn clear_protective_stop(&mut self) -> Result<(), ArmError> {
        lock(&self.link).clear_protective_stop()
    }
}

impl Gripper for RemoteGripper {
    fn activate(&mut self) -> Result<GripperStatus, GripperError> {
        lock(&self.link).activate()
    }
    fn status(&mut self) -> Result<GripperStatus, GripperError> {
        lock(&self.link).status()
    }
    fn move_to(&mut self, command: &GripperCommand) -> Result<GripperStatus, GripperError> {
        lock(&self.link).move_to(command)
    }
}

/// Forwards primitive phases to the device (ground-truth recording in the twin). A lost
/// phase message is logged, not fatal: it only affects the twin's bookkeeping.
pub struct RemotePhaseObserver(pub SharedLink);

impl crate::devices::GraspObserver for RemotePhaseObserver {
    fn phase_started(&mut self, phase: GraspPhase) {
        if let Err(e) = lock(&self.0).phase(phase) {
            tracing::warn!(%phase, "could not forward the grasp phase to the device: {e}");
        }
    }
}

impl Arm for RemoteDevices {
    fn state(&mut self) -> Result<ArmState, ArmError> {
        match self.arm_call(&Request::ArmState)? {
            Reply::ArmState(s) => s.to_state().map_err(ArmError::Communication),
            other => Err(ArmError::Communication(format!("expected arm state, got {other:?}"))),
        }
    }

    fn flange_from_tcp(&self) -> Pose {
        self.flange_from_tcp
    }

    fn clock_s(&mut self) -> f64 {
        // The primitive only uses the clock for phase durations; NaN marks "unknown" rather
        // than failing a motion because a clock read failed.
        match self.arm_call(&Request::Clock) {
            Ok(Reply::Clock(t)) => t,
            _ => f64::NAN,
        }
    }

    fn move_joints(&mut self, target: &Joints, options: &MoveOptions) -> Result<MoveReport, ArmError> {
        self.move_call(&Request::MoveJoints { target: *target, options: *options })
    }

    fn move_tcp(
        &mut self,
        base_from_tcp: &Pose,
        path: PathKind,
        options: &MoveOptions,
    ) -> Result<MoveReport, ArmError> {
        self.move_call(&Request::MoveTcp { pose: pendant_array(base_from_tcp), path, options: *options })
    }

    fn protective_stop(&mut self) -> Result<Option<ProtectiveStop>, ArmError> {
        match self.arm_call(&Request::ProtectiveStop)? {
            Reply::ProtectiveStop(s) => Ok(s),
            other => Err(ArmError::Communication(format!("expected protective stop status, got {other:?}"))),
        }
    }

    fn clear_protective_stop(&mut self) -> Result<(), ArmError> {
        self.arm_call(&Request::ClearProtectiveStop).map(|_| ())
    }
}

impl Gripper for RemoteDevices {
    fn activate(&mut self) -> Result<GripperStatus, GripperError> {
        self.gripper_call(&Request::GripperActivate)
    }
    fn status(&mut self) -> Result<GripperStatus, GripperError> {
        self.gripper_call(&Request::GripperStatus)
    }
    fn move_to(&mut self, command: &GripperCommand) -> Result<GripperStatus, GripperError> {
        self.gripper_call(&Request::GripperMove { command: *command })
    }
}

/// The device's end: what a device process provides to [`serve_connection`].
pub trait DeviceServer {
    type Arm: Arm + ?Sized;
    type Gripper: Gripper + ?Sized;
    fn name(&self) -> String;
    fn arm(&mut self) -> &mut Self::Arm;
    fn gripper(&mut self) -> &mut Self::Gripper;
    /// A primitive phase started.
    fn phase(&mut self, _phase: GraspPhase) {}
    /// Device-specific requests; unknown names should be an `Err`.
    fn handle_extension(&mut self, name: &str, _args: serde_json::Value) -> Result<serde_json::Value, String> {
        Err(format!("unknown extension request '{name}'"))
    }
    /// Called when no request arrived for `idle_interval` (a twin renders camera frames).
    fn idle(&mut self) {}
    /// Called after every request (a twin may publish a frame if one is due).
    fn after_request(&mut self) {}
}

fn bad(message: String) -> WireError {
    WireError { kind: "bad_request".into(), message, protective_stop: None, timeout_s: None, gripper_fault: None }
}

/// Handle one request on `server`.
fn dispatch<S: DeviceServer>(server: &mut S, request: Request) -> Result<Reply, Box<WireError>> {
    let arm_err = |e: ArmError| Box::new(arm_wire_error(&e));
    let grip_err = |e: GripperError| Box::new(gripper_wire_error(&e));
    let bad = |m: String| Box::new(bad(m));
    match request {
        Request::Hello { version } => {
            if version != LINK_PROTOCOL_VERSION {
                return Err(bad(format!("client speaks link protocol {version}, device {LINK_PROTOCOL_VERSION}")));
            }
            Ok(Reply::Hello { version: LINK_PROTOCOL_VERSION, device: server.name() })
        }
        Request::ArmState => {
            server.arm().state().map(|s| Reply::ArmState(WireArmState::from_state(&s))).map_err(arm_err)
        }
        Request::FlangeFromTcp => Ok(Reply::Pose(pendant_array(&server.arm().flange_from_tcp()))),
        Request::Clock => Ok(Reply::Clock(server.arm().clock_s())),
        Request::MoveJoints { target, options } => server
            .arm()
            .move_joints(&target, &options)
            .map(|m| Reply::Move(WireMoveReport::from_report(&m)))
            .map_err(arm_err),
        Request::MoveTcp { pose, path, options } => {
            let pose = pose_of(&pose).map_err(bad)?;
            server
                .arm()
                .move_tcp(&pose, path, &options)
                .map(|m| Reply::Move(WireMoveReport::from_report(&m)))
                .map_err(arm_err)
        }
        Request::ProtectiveStop => server.arm().protective_stop().map(Reply::ProtectiveStop).map_err(arm_err),
        Request::ClearProtectiveStop => server.arm().clear_protective_stop().map(|_| Reply::Done).map_err(arm_err),
        Request::GripperActivate => server.gripper().activate().map(Reply::Gripper).map_err(grip_err),
        Request::GripperStatus => server.gripper().status().map(Reply::Gripper).map_err(grip_err),
        Request::GripperMove { command } => server.gripper().move_to(&command).map(Reply::Gripper).map_err(grip_err),
        Request::Phase { phase } => {
            server.phase(phase);
            Ok(Reply::Done)
        }
        Request::Extension { name, args } => server.handle_extension(&name, args).map(Reply::Extension).map_err(|m| {
            Box::new(WireError {
                kind: "extension".into(),
                message: m,
                protective_stop: None,
                timeout_s: None,
                gripper_fault: None,
            })
        }),
    }
}

/// Serve one client until it disconnects or `stop()` says so. Between requests, every
/// `idle_interval` without traffic, [`DeviceServer::idle`] runs.
pub fn serve_connection<S: DeviceServer>(
    server: &mut S,
    stream: TcpStream,
    idle_interval: Duration,
    stop: &dyn Fn() -> bool,
) -> Result<(), LinkError> {
    stream.set_nodelay(true)?;
    stream.set_read_timeout(Some(idle_interval))?;
    let mut writer = stream.try_clone()?;
    let mut reader = BufReader::new(stream);
    let mut line = String::new();
    while !stop() {
        match reader.read_line(&mut line) {
            Ok(0) => return Ok(()),
            Ok(_) => {}
            Err(e) if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) => {
                // A partial line stays in `line` and is completed by the next read.
                server.idle();
                continue;
            }
            Err(e) => return Err(LinkError::Io(e)),
        }
        let response = match serde_json::from_str::<Request>(&line) {
            Ok(request) => match dispatch(server, request) {
                Ok(reply) => Response::Ok(reply),
                Err(e) => Response::Err(*e),
            },
            Err(e) => Response::Err(bad(format!("unparsable request {:?}: {e}", line.trim_end()))),
        };
        line.clear();
        let mut text = serde_json::to_string(&response).map_err(|e| LinkError::Protocol(e.to_string()))?;
        text.push('\n');
        writer.write_all(text.as_bytes())?;
        server.after_request();
    }
    Ok(())
}

/// Bind the device's listening socket (`127.0.0.1:0` picks a free port).
pub fn bind(addr: &str) -> Result<TcpListener, LinkError> {
    TcpListener::bind(addr).map_err(|source| LinkError::Connect { addr: addr.into(), source })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::devices::{ActivationStatus, MotionLimits, ObjectDetection, ProtectiveStopCause};
    use std::sync::Arc;
    use std::sync::atomic::{AtomicBool, Ordering};

    /// A kinematic stand-in: moves instantly, stops protectively when joint 0 exceeds 3 rad.
    struct TestDevice {
        joints: Joints,
        gripper: GripperStatus,
        phases: Vec<GraspPhase>,
    }

    impl Arm for TestDevice {
        fn state(&mut self) -> Result<ArmState, ArmError> {
            Ok(ArmState {
                joints: self.joints,
                joint_velocities: [0.0; 6],
                base_from_flange: Pose::identity(),
                base_from_tcp: Pose::translation(0.0, 0.0, 0.15),
                external_force_n: 0.0,
                protective_stop: None,
            })
        }
        fn flange_from_tcp(&self) -> Pose {
            Pose::translation(0.0, 0.0, 0.15)
        }
        fn clock_s(&mut self) -> f64 {
            1.5
        }
        fn move_joints(&mut self, target: &Joints, _o: &MoveOptions) -> Result<MoveReport, ArmError> {
            if target[0] > 3.0 {
                return Err(ArmError::ProtectiveStop(ProtectiveStop {
                    cause: ProtectiveStopCause::JointLimit { joint: 0, value_rad: target[0] },
                    joints: self.joints,
                    time_s: 1.5,
                }));
            }
            self.joints = *target;
            Ok(MoveReport {
                end: MoveEnd::Reached,
                duration_s: 0.5,
                joints: *target,
                base_from_tcp: Pose::translation(0.4, 0.1, 0.2),
                max_external_force_n: 2.0,
            })
        }
        fn move_tcp(&mut self, p: &Pose, _k: PathKind, _o: &MoveOptions) -> Result<MoveReport, ArmError> {
            Ok(MoveReport {
                end: MoveEnd::ContactStop { force_n: 12.0 },
                duration_s: 0.25,
                joints: self.joints,
                base_from_tcp: *p,
                max_external_force_n: 12.0,
            })
        }
        fn protective_stop(&mut self) -> Result<Option<ProtectiveStop>, ArmError> {
            Ok(None)
        }
        fn clear_protective_stop(&mut self) -> Result<(), ArmError> {
            Ok(())
        }
    }

    impl Gripper for TestDevice {
        fn activate(&mut self) -> Result<GripperStatus, GripperError> {
            self.gripper.activation = ActivationStatus::Activated;
            Ok(self.gripper)
        }
        fn status(&mut self) -> Result<GripperStatus, GripperError> {
            Ok(self.gripper)
        }
        fn move_to(&mut self, c: &GripperCommand) -> Result<GripperStatus, GripperError> {
            if self.gripper.activation != ActivationStatus::Activated {
                return Err(GripperError::NotActivated);
            }
            self.gripper.requested_position = c.position;
            Ok(self.gripper)
        }
    }

    impl DeviceServer for TestDevice {
        type Arm = Self;
        type Gripper = Self;
        fn name(&self) -> String {
            "test-device".into()
        }
        fn arm(&mut self) -> &mut Self {
            self
        }
        fn gripper(&mut self) -> &mut Self {
            self
        }
        fn phase(&mut self, phase: GraspPhase) {
            self.phases.push(phase);
        }
        fn handle_extension(&mut self, name: &str, args: serde_json::Value) -> Result<serde_json::Value, String> {
            match name {
                "phases" => Ok(serde_json::json!(self.phases.len())),
                "echo" => Ok(args),
                _ => Err(format!("unknown extension request '{name}'")),
            }
        }
    }

    fn start_server() -> (String, Arc<AtomicBool>, std::thread::JoinHandle<()>) {
        let listener = bind("127.0.0.1:0").unwrap();
        let addr = listener.local_addr().unwrap().to_string();
        let stop = Arc::new(AtomicBool::new(false));
        let stop2 = Arc::clone(&stop);
        let handle = std::thread::spawn(move || {
            let (stream, _) = listener.accept().unwrap();
            let mut dev = TestDevice {
                joints: [0.0; 6],
                gripper: GripperStatus {
                    activation: ActivationStatus::Reset,
                    object: ObjectDetection::AtPosition,
                    fault: GripperFault::None,
                    requested_position: 0.0,
                    position: 0.0,
                },
                phases: vec![],
            };
            serve_connection(&mut dev, stream, Duration::from_millis(20), &|| stop2.load(Ordering::Relaxed)).unwrap();
        });
        (addr, stop, handle)
    }

    #[test]
    fn gripper_faults_cross_the_wire_as_faults() {
        for e in [
            GripperError::Fault(GripperFault::Overcurrent),
            GripperError::Fault(GripperFault::Other(0x42)),
            GripperError::Timeout { timeout_s: 6.0 },
        ] {
            let json = serde_json::to_string(&gripper_wire_error(&e)).unwrap();
            assert_eq!(gripper_error_of(serde_json::from_str(&json).unwrap()), e, "{json}");
        }
        let other = gripper_error_of(gripper_wire_error(&GripperError::NotActivated));
        assert!(matches!(other, GripperError::Communication(m) if m.contains("not activated")));
    }

    #[test]
    fn remote_devices_forward_every_call_and_keep_error_kinds() {
        let (addr, stop, handle) = start_server();
        let mut dev = RemoteDevices::connect(&addr, LinkOptions::default()).unwrap();
        assert_eq!(dev.device(), "test-device");
        assert!((dev.flange_from_tcp().translation.z - 0.15).abs() < 1e-12);
        let opts = MoveOptions::new(MotionLimits::TRANSIT);
        let r = dev.move_joints(&[0.5, -1.0, 1.0, 0.0, 0.1, 0.2], &opts).unwrap();
        assert_eq!(r.joints, [0.5, -1.0, 1.0, 0.0, 0.1, 0.2]);
        assert!((r.base_from_tcp.translation.x - 0.4).abs() < 1e-12);
        assert_eq!(dev.state().unwrap().joints, [0.5, -1.0, 1.0, 0.0, 0.1, 0.2]);
        // A protective stop arrives as a protective stop, with its cause.
        match dev.move_joints(&[3.5, 0.0, 0.0, 0.0, 0.0, 0.0], &opts) {
            Err(ArmError::ProtectiveStop(s)) => {
                assert!(matches!(s.cause, ProtectiveStopCause::JointLimit { joint: 0, .. }))
            }
            other => panic!("expected a protective stop, got {other:?}"),
        }
        let target = Pose::translation(0.5, -0.1, 0.05) * Pose::rotation(nalgebra::Vector3::new(3.0, 0.2, 0.0));
        let m = dev.move_tcp(&target, PathKind::Linear, &MoveOptions::guarded(MotionLimits::FINE, 20.0)).unwrap();
        assert!(matches!(m.end, MoveEnd::ContactStop { .. }));
        assert!((m.base_from_tcp.rotation.angle_to(&target.rotation)) < 1e-9);
        // The gripper refuses commands before activation, with the device's reason.
        let err = dev.close(0.5, 0.5).unwrap_err().to_string();
        assert!(err.contains("not activated"), "{err}");
        dev.activate().unwrap();
        assert_eq!(dev.close(0.5, 0.5).unwrap().requested_position, 1.0);
        dev.phase(GraspPhase::Descend).unwrap();
        assert_eq!(dev.call_extension("phases", serde_json::Value::Null).unwrap(), 1);
        assert_eq!(dev.call_extension("echo", serde_json::json!({"a": 1})).unwrap()["a"], 1);
        assert!(dev.call_extension("nope", serde_json::Value::Null).unwrap_err().to_string().contains("unknown"));
        stop.store(true, Ordering::Relaxed);
        drop(dev);
        handle.join().unwrap();
    }

    #[test]
    fn a_device_that_stops_answering_is_an_error_not_a_hang() {
        let listener = bind("127.0.0.1:0").unwrap();
        let addr = listener.local_addr().unwrap().to_string();
        // Accepts, answers the handshake, then goes silent.
        let handle = std::thread::spawn(move || {
            let (stream, _) = listener.accept().unwrap();
            let mut w = stream.try_clone().unwrap();
            let mut r = BufReader::new(stream);
            let mut line = String::new();
            r.read_line(&mut line).unwrap();
            w.write_all(b"{\"ok\":{\"hello\":{\"version\":1,\"device\":\"mute\"}}}\n").unwrap();
            line.clear();
            r.read_line(&mut line).unwrap();
            w.write_all(b"{\"ok\":{\"pose\":[0,0,0.15,0,0,0]}}\n").unwrap();
            std::thread::sleep(Duration::from_millis(1500));
        });
        let opts = LinkOptions { request_timeout: Duration::from_millis(300), ..Default::default() };
        let mut dev = RemoteDevices::connect(&addr, opts).unwrap();
        let err = dev.move_joints(&[0.0; 6], &MoveOptions::new(MotionLimits::TRANSIT)).unwrap_err();
        assert!(matches!(err, ArmError::Communication(ref m) if m.contains("did not answer")), "{err}");
        handle.join().unwrap();
    }

    #[test]
    fn garbage_requests_get_a_bad_request_answer() {
        let (addr, stop, handle) = start_server();
        let mut s = TcpStream::connect(&addr).unwrap();
        s.write_all(b"{\"op\":\"move_joints\",\"target\":[1,2]}\nnot json\n").unwrap();
        let mut r = BufReader::new(s.try_clone().unwrap());
        for _ in 0..2 {
            let mut line = String::new();
            r.read_line(&mut line).unwrap();
            let v: serde_json::Value = serde_json::from_str(&line).unwrap();
            assert_eq!(v["err"]["kind"], "bad_request", "{line}");
        }
        stop.store(true, Ordering::Relaxed);
        drop(s);
        handle.join().unwrap();
    }
}
