//! The controller's end of the link: one [`Connection`] per channel, each with request ids
//! and a deadline per request, and the [`Arm`], [`Gripper`] and twin handles built on them.
//!
//! A request that misses its deadline drops its connection (the answer may still come, on a
//! socket nobody reads any more); the next request on that channel connects again and says
//! hello first. Status reads and `stop` go over their own connection, so they are answered
//! while a long motion runs on the command connection.

use super::LINK_PROTOCOL_VERSION;
use super::wire::{
    AttemptTruth, Channel, LinkError, Reply, Request, TwinReply, TwinRequest, arm_error_of, decode_response_line,
    encode_request_line, gripper_error_of, pose_of,
};
use crate::arm::{Arm, ArmError, ArmState, MoveOptions, MoveReport, ProtectiveStop};
use crate::geometry::Pose;
use crate::grasp::{GraspCommand, GraspObserver, GraspPhase};
use crate::gripper::{Gripper, GripperCommand, GripperError, GripperStatus};
use crate::kinematics::Joints;
use std::io::{BufRead, BufReader, Write};
use std::net::{SocketAddr, TcpStream, ToSocketAddrs};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

/// Client-side settings.
#[derive(Debug, Clone, Copy)]
pub struct LinkOptions {
    /// Longest a command (a motion) may take before the device counts as not answering
    /// (the slowest primitive move is a few seconds of device time).
    pub request_timeout: Duration,
    /// Longest a status read or a stop may take.
    pub status_timeout: Duration,
    /// Connect timeout per attempt.
    pub connect_timeout: Duration,
}

impl Default for LinkOptions {
    fn default() -> Self {
        Self {
            request_timeout: Duration::from_secs(60),
            status_timeout: Duration::from_secs(5),
            connect_timeout: Duration::from_secs(2),
        }
    }
}

/// One channel's TCP connection, strictly request → response.
struct Connection {
    addr: SocketAddr,
    channel: Channel,
    options: LinkOptions,
    /// `None`: broken (a deadline passed or I/O failed); the next call reconnects.
    stream: Option<(BufReader<TcpStream>, TcpStream)>,
    next_id: u64,
    line: String,
    device: String,
    reconnects: u64,
}

impl Connection {
    fn open(addr: SocketAddr, channel: Channel, options: LinkOptions) -> Result<Self, LinkError> {
        let mut c = Self {
            addr,
            channel,
            options,
            stream: None,
            next_id: 1,
            line: String::new(),
            device: String::new(),
            reconnects: 0,
        };
        c.connect()?;
        Ok(c)
    }

    fn connect(&mut self) -> Result<(), LinkError> {
        let connect_err = |source| LinkError::Connect { addr: self.addr.to_string(), source };
        let stream = TcpStream::connect_timeout(&self.addr, self.options.connect_timeout).map_err(connect_err)?;
        stream.set_nodelay(true)?;
        stream.set_write_timeout(Some(self.options.connect_timeout))?;
        let writer = stream.try_clone()?;
        self.stream = Some((BufReader::new(stream), writer));
        let hello = Request::Hello { version: LINK_PROTOCOL_VERSION, channel: self.channel };
        match self.exchange(&hello, self.options.status_timeout) {
            Ok(Reply::Hello { version, device }) if version == LINK_PROTOCOL_VERSION => {
                self.device = device;
                Ok(())
            }
            Ok(Reply::Hello { version, .. }) => {
                self.stream = None;
                Err(LinkError::Version { got: version })
            }
            Ok(other) => {
                self.stream = None;
                Err(LinkError::Protocol(format!("expected hello, got {other:?}")))
            }
            Err(e) => {
                self.stream = None;
                Err(e)
            }
        }
    }

    /// One request → response; reconnects first if the connection is broken.
    fn call(&mut self, request: &Request) -> Result<Reply, LinkError> {
        if self.stream.is_none() {
            self.reconnects += 1;
            tracing::warn!(channel = %self.channel, "device link broken earlier: reconnecting");
            self.connect()?;
        }
        let timeout = match self.channel {
            Channel::Command => self.options.request_timeout,
            Channel::Status => self.options.status_timeout,
        };
        self.exchange(request, timeout)
    }

    fn exchange(&mut self, request: &Request, timeout: Duration) -> Result<Reply, LinkError> {
        let id = self.next_id;
        self.next_id += 1;
        let result = self.exchange_inner(id, request, timeout);
        if let Err(e) = &result
            && !matches!(e, LinkError::Refused(_))
        {
            // Whatever arrives on this socket from now on belongs to a request nobody waits
            // for: drop it, never read it as the answer to the next one.
            self.stream = None;
        }
        result
    }

    fn exchange_inner(&mut self, id: u64, request: &Request, timeout: Duration) -> Result<Reply, LinkError> {
        let (reader, writer) = self.stream.as_mut().ok_or(LinkError::Closed)?;
        let mut text = encode_request_line(id, request).map_err(|e| LinkError::Protocol(e.to_string()))?;
        text.push('\n');
        writer.write_all(text.as_bytes())?;
        reader.get_ref().set_read_timeout(Some(timeout))?;
        self.line.clear();
        let n = reader.read_line(&mut self.line).map_err(|e| match e.kind() {
            std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut => {
                LinkError::Timeout { id, timeout_ms: timeout.as_millis() as u64 }
            }
            _ => LinkError::Io(e),
        })?;
        if n == 0 {
            return Err(LinkError::Closed);
        }
        let (answered, result) = decode_response_line(&self.line)
            .map_err(|e| LinkError::Protocol(format!("bad response {:?}: {e}", self.line.trim_end())))?;
        if answered != id {
            return Err(LinkError::Protocol(format!("answer to request {answered} while waiting for {id}")));
        }
        result.map_err(|e| LinkError::Refused(Box::new(e)))
    }
}

/// Both connections to one device process.
pub struct RemoteDevices {
    command: Connection,
    status: Connection,
    flange_from_tcp: Pose,
}

impl RemoteDevices {
    /// Connect both channels, check the protocol version and read the arm's TCP offset.
    pub fn connect(addr: &str, options: LinkOptions) -> Result<Self, LinkError> {
        let connect_err = |source| LinkError::Connect { addr: addr.into(), source };
        let sock = addr
            .to_socket_addrs()
            .map_err(connect_err)?
            .next()
            .ok_or_else(|| connect_err(std::io::Error::other("address resolves to nothing")))?;
        let command = Connection::open(sock, Channel::Command, options)?;
        let mut status = Connection::open(sock, Channel::Status, options)?;
        let flange_from_tcp = match status.call(&Request::FlangeFromTcp)? {
            Reply::Pose(p) => pose_of(&p).map_err(LinkError::Protocol)?,
            other => return Err(LinkError::Protocol(format!("expected a pose, got {other:?}"))),
        };
        Ok(Self { command, status, flange_from_tcp })
    }

    /// What the device called itself in the handshake.
    pub fn device(&self) -> &str {
        &self.command.device
    }

    /// How often a channel had to reconnect after a broken request.
    pub fn reconnects(&self) -> u64 {
        self.command.reconnects + self.status.reconnects
    }

    /// One request → response, on the request's channel.
    pub fn call(&mut self, request: &Request) -> Result<Reply, LinkError> {
        match request.channel() {
            Channel::Command => self.command.call(request),
            Channel::Status => self.status.call(request),
        }
    }

    /// Split into an arm, a gripper, a primitive observer and the twin's handle, all
    /// sharing these connections (the grasp primitive needs the arm and the gripper as two
    /// separate `&mut`).
    pub fn split(self) -> (RemoteArm, RemoteGripper, RemoteTwin) {
        let flange_from_tcp = self.flange_from_tcp;
        let link =
            SharedLink(Arc::new(Channels { command: Mutex::new(self.command), status: Mutex::new(self.status) }));
        (RemoteArm { link: link.clone(), flange_from_tcp }, RemoteGripper { link: link.clone() }, RemoteTwin { link })
    }
}

struct Channels {
    command: Mutex<Connection>,
    status: Mutex<Connection>,
}

/// A shared handle to both channels (each behind its own lock, so a status read never
/// waits for a motion).
#[derive(Clone)]
struct SharedLink(Arc<Channels>);

fn lock(m: &Mutex<Connection>) -> MutexGuard<'_, Connection> {
    // A panic while holding the lock leaves the connection mid-request; the next request
    // then fails with a protocol error or reconnects, which is the right outcome.
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl SharedLink {
    fn call(&self, request: &Request) -> Result<Reply, LinkError> {
        match request.channel() {
            Channel::Command => lock(&self.0.command).call(request),
            Channel::Status => lock(&self.0.status).call(request),
        }
    }

    fn arm_call(&self, request: &Request) -> Result<Reply, ArmError> {
        self.call(request).map_err(|e| match e {
            LinkError::Refused(w) => arm_error_of(*w),
            other => ArmError::Communication(other.to_string()),
        })
    }

    fn gripper_call(&self, request: &Request) -> Result<GripperStatus, GripperError> {
        match self.call(request) {
            Ok(Reply::Gripper(s)) => Ok(s),
            Ok(other) => Err(GripperError::Communication(format!("expected gripper status, got {other:?}"))),
            Err(LinkError::Refused(w)) => Err(gripper_error_of(*w)),
            Err(other) => Err(GripperError::Communication(other.to_string())),
        }
    }

    fn move_call(&self, request: &Request) -> Result<MoveReport, ArmError> {
        match self.arm_call(request)? {
            Reply::Move(m) => m.to_report().map_err(ArmError::Communication),
            other => Err(ArmError::Communication(format!("expected a move report, got {other:?}"))),
        }
    }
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
        match self.link.arm_call(&Request::ArmState)? {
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
        match self.link.arm_call(&Request::Clock) {
            Ok(Reply::Clock(t)) => t,
            _ => f64::NAN,
        }
    }
    fn move_joints(&mut self, target: &Joints, options: &MoveOptions) -> Result<MoveReport, ArmError> {
        self.link.move_call(&Request::MoveJoints { target: *target, options: *options })
    }
    fn move_linear(&mut self, target: &Joints, options: &MoveOptions) -> Result<MoveReport, ArmError> {
        self.link.move_call(&Request::MoveLinear { target: *target, options: *options })
    }
    fn stop(&mut self) -> Result<(), ArmError> {
        self.link.arm_call(&Request::Stop).map(|_| ())
    }
    fn protective_stop(&mut self) -> Result<Option<ProtectiveStop>, ArmError> {
        match self.link.arm_call(&Request::ProtectiveStop)? {
            Reply::ProtectiveStop(s) => Ok(s),
            other => Err(ArmError::Communication(format!("expected protective stop status, got {other:?}"))),
        }
    }
    fn clear_protective_stop(&mut self) -> Result<(), ArmError> {
        self.link.arm_call(&Request::ClearProtectiveStop).map(|_| ())
    }
}

impl RemoteArm {
    /// A second handle that can halt the arm from another thread while this one is blocked
    /// in a motion (the stop travels on the status channel).
    pub fn stopper(&self) -> RemoteArm {
        RemoteArm { link: self.link.clone(), flange_from_tcp: self.flange_from_tcp }
    }
}

impl Gripper for RemoteGripper {
    fn activate(&mut self) -> Result<GripperStatus, GripperError> {
        self.link.gripper_call(&Request::GripperActivate)
    }
    fn status(&mut self) -> Result<GripperStatus, GripperError> {
        self.link.gripper_call(&Request::GripperStatus)
    }
    fn move_to(&mut self, command: &GripperCommand) -> Result<GripperStatus, GripperError> {
        self.link.gripper_call(&Request::GripperMove { command: *command })
    }
}

/// The twin's requests over the link, and the primitive's phases (see
/// [`RemoteDevices::split`]).
#[derive(Clone)]
pub struct RemoteTwin {
    link: SharedLink,
}

impl RemoteTwin {
    fn twin(&self, request: TwinRequest) -> Result<TwinReply, LinkError> {
        match self.link.call(&Request::Twin { request })? {
            Reply::Twin(r) => Ok(r),
            other => Err(LinkError::Protocol(format!("expected a twin reply, got {other:?}"))),
        }
    }

    fn unexpected(what: &str, got: TwinReply) -> LinkError {
        LinkError::Protocol(format!("expected {what}, got {got:?}"))
    }

    /// New episode from `seed`; returns the number of objects.
    pub fn reset(&self, seed: u64) -> Result<usize, LinkError> {
        match self.twin(TwinRequest::Reset { seed })? {
            TwinReply::Reset { objects } => Ok(objects),
            other => Err(Self::unexpected("a reset answer", other)),
        }
    }
    /// An attempt at `command` starts.
    pub fn begin_attempt(&self, command: &GraspCommand) -> Result<(), LinkError> {
        self.twin(TwinRequest::BeginAttempt { command: *command }).map(|_| ())
    }
    /// The attempt is over: the twin's verdict.
    pub fn end_attempt(&self) -> Result<AttemptTruth, LinkError> {
        match self.twin(TwinRequest::EndAttempt)? {
            TwinReply::Truth(t) => Ok(t),
            other => Err(Self::unexpected("ground truth", other)),
        }
    }
    /// Objects still in the workspace.
    pub fn objects_remaining(&self) -> Result<usize, LinkError> {
        match self.twin(TwinRequest::ObjectsRemaining)? {
            TwinReply::Objects(n) => Ok(n),
            other => Err(Self::unexpected("an object count", other)),
        }
    }
    /// A scripted grasp from ground-truth poses (`None`: nothing left).
    pub fn oracle_grasp(&self) -> Result<Option<GraspCommand>, LinkError> {
        match self.twin(TwinRequest::OracleGrasp)? {
            TwinReply::Oracle(c) => Ok(c),
            other => Err(Self::unexpected("a scripted grasp", other)),
        }
    }
    /// Save the twin's front view to `path` (on the twin's machine).
    pub fn save_front_png(&self, path: &std::path::Path) -> Result<(), LinkError> {
        self.twin(TwinRequest::FrontPng { path: path.to_path_buf() }).map(|_| ())
    }
    /// Tell the device which primitive phase starts (ground truth recording in the twin).
    pub fn phase(&self, phase: GraspPhase) -> Result<(), LinkError> {
        self.link.call(&Request::Phase { phase }).map(|_| ())
    }
    /// A grasp observer that forwards phases to the device.
    pub fn phase_observer(&self) -> RemotePhaseObserver {
        RemotePhaseObserver(self.clone())
    }
}

/// Forwards primitive phases to the device (ground-truth recording in the twin). A lost
/// phase message is logged, not fatal: it only affects the twin's bookkeeping.
pub struct RemotePhaseObserver(RemoteTwin);

impl GraspObserver for RemotePhaseObserver {
    fn phase_started(&mut self, phase: GraspPhase) {
        if let Err(e) = self.0.phase(phase) {
            tracing::warn!(%phase, "could not forward the grasp phase to the device: {e}");
        }
    }
}
