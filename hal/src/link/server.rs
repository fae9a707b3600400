//! The device's end of the link: the hello handshake, one loop per connection, and an
//! acceptor thread that hands command connections to the device's owner and serves status
//! connections on their own threads.

use super::LINK_PROTOCOL_VERSION;
use super::wire::{
    Channel, LinkError, Reply, Request, TwinReply, TwinRequest, WireArmState, WireError, WireErrorKind, WireMoveReport,
    arm_wire_error, decode_request_line, encode_response_line, gripper_wire_error,
};
use crate::arm::{Arm, ArmError, ArmState, ProtectiveStop};
use crate::geometry::{Pose, pendant_array};
use crate::grasp::GraspPhase;
use crate::gripper::{Gripper, GripperError, GripperStatus};
use std::io::{BufRead, BufReader, Write};
use std::net::{TcpListener, TcpStream};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::Sender;
use std::time::Duration;

/// What a device process provides on its command channel.
pub trait DeviceServer {
    type Arm: Arm + ?Sized;
    type Gripper: Gripper + ?Sized;
    fn arm(&mut self) -> &mut Self::Arm;
    fn gripper(&mut self) -> &mut Self::Gripper;
    /// A primitive phase started.
    fn phase(&mut self, _phase: GraspPhase) {}
    /// The twin's requests; a real device answers none.
    fn twin(&mut self, request: TwinRequest) -> Result<TwinReply, String> {
        Err(format!("this device is not a twin and cannot answer {request:?}"))
    }
    /// Called when no request arrived for `idle_interval`.
    fn idle(&mut self) {}
    /// Called after every request.
    fn after_request(&mut self) {}
}

/// What a device process provides on its status channel: quick reads and `stop`, from a
/// thread of its own (so they must not wait for a motion in progress).
pub trait StatusServer: Send {
    fn arm_state(&mut self) -> Result<ArmState, ArmError>;
    fn flange_from_tcp(&self) -> Pose;
    fn clock_s(&mut self) -> f64;
    fn protective_stop(&mut self) -> Result<Option<ProtectiveStop>, ArmError>;
    fn gripper_status(&mut self) -> Result<GripperStatus, GripperError>;
    fn stop(&mut self) -> Result<(), ArmError>;
}

/// An arm and a gripper handle that are safe to use beside the command channel's (the
/// twin's handles share one world behind a lock held per physics chunk).
impl<A: Arm + Send, G: Gripper + Send> StatusServer for (A, G) {
    fn arm_state(&mut self) -> Result<ArmState, ArmError> {
        self.0.state()
    }
    fn flange_from_tcp(&self) -> Pose {
        self.0.flange_from_tcp()
    }
    fn clock_s(&mut self) -> f64 {
        self.0.clock_s()
    }
    fn protective_stop(&mut self) -> Result<Option<ProtectiveStop>, ArmError> {
        self.0.protective_stop()
    }
    fn gripper_status(&mut self) -> Result<GripperStatus, GripperError> {
        self.1.status()
    }
    fn stop(&mut self) -> Result<(), ArmError> {
        self.0.stop()
    }
}

/// A connection that has said hello.
pub struct Accepted {
    reader: BufReader<TcpStream>,
    writer: TcpStream,
    /// The channel the client asked for.
    pub channel: Channel,
}

fn write_frame(writer: &mut TcpStream, id: u64, result: Result<Reply, WireError>) -> Result<(), LinkError> {
    let mut text = encode_response_line(id, result).map_err(|e| LinkError::Protocol(e.to_string()))?;
    text.push('\n');
    writer.write_all(text.as_bytes())?;
    Ok(())
}

/// Read the client's hello (within `timeout`) and answer it as device `name`.
pub fn accept_hello(stream: TcpStream, name: &str, timeout: Duration) -> Result<Accepted, LinkError> {
    stream.set_nodelay(true)?;
    stream.set_read_timeout(Some(timeout))?;
    let mut writer = stream.try_clone()?;
    let mut reader = BufReader::new(stream);
    let mut line = String::new();
    if reader.read_line(&mut line)? == 0 {
        return Err(LinkError::Closed);
    }
    let (id, request) =
        decode_request_line(&line).map_err(|e| LinkError::Protocol(format!("bad hello {:?}: {e}", line.trim_end())))?;
    match request {
        Request::Hello { version, channel } if version == LINK_PROTOCOL_VERSION => {
            let reply = Reply::Hello { version: LINK_PROTOCOL_VERSION, device: name.to_string() };
            write_frame(&mut writer, id, Ok(reply))?;
            Ok(Accepted { reader, writer, channel })
        }
        Request::Hello { version, .. } => {
            let e = WireError::new(
                WireErrorKind::BadRequest,
                format!("client speaks link protocol {version}, device {LINK_PROTOCOL_VERSION}"),
            );
            write_frame(&mut writer, id, Err(e))?;
            Err(LinkError::Version { got: version })
        }
        other => Err(LinkError::Protocol(format!("expected hello, got {other:?}"))),
    }
}

fn bad(message: String) -> Box<WireError> {
    Box::new(WireError::new(WireErrorKind::BadRequest, message))
}

/// Handle one command-channel request on `server`.
fn dispatch<S: DeviceServer>(server: &mut S, request: Request) -> Result<Reply, Box<WireError>> {
    let arm_err = |e: ArmError| Box::new(arm_wire_error(&e));
    let grip_err = |e: GripperError| Box::new(gripper_wire_error(&e));
    let moved = |m: crate::arm::MoveReport| Reply::Move(WireMoveReport::from_report(&m));
    match request {
        Request::Hello { .. } => Err(bad("hello twice on one connection".into())),
        Request::ArmState => {
            server.arm().state().map(|s| Reply::ArmState(WireArmState::from_state(&s))).map_err(arm_err)
        }
        Request::FlangeFromTcp => Ok(Reply::Pose(pendant_array(&server.arm().flange_from_tcp()))),
        Request::Clock => Ok(Reply::Clock(server.arm().clock_s())),
        Request::MoveJoints { target, options } => {
            server.arm().move_joints(&target, &options).map(moved).map_err(arm_err)
        }
        Request::MoveLinear { target, options } => {
            server.arm().move_linear(&target, &options).map(moved).map_err(arm_err)
        }
        Request::Stop => server.arm().stop().map(|_| Reply::Done).map_err(arm_err),
        Request::ProtectiveStop => server.arm().protective_stop().map(Reply::ProtectiveStop).map_err(arm_err),
        Request::ClearProtectiveStop => server.arm().clear_protective_stop().map(|_| Reply::Done).map_err(arm_err),
        Request::GripperActivate => server.gripper().activate().map(Reply::Gripper).map_err(grip_err),
        Request::GripperStatus => server.gripper().status().map(Reply::Gripper).map_err(grip_err),
        Request::GripperMove { command } => server.gripper().move_to(&command).map(Reply::Gripper).map_err(grip_err),
        Request::Phase { phase } => {
            server.phase(phase);
            Ok(Reply::Done)
        }
        Request::Twin { request } => {
            server.twin(request).map(Reply::Twin).map_err(|m| Box::new(WireError::new(WireErrorKind::Twin, m)))
        }
    }
}

/// Handle one status-channel request.
fn dispatch_status(status: &mut dyn StatusServer, request: Request) -> Result<Reply, Box<WireError>> {
    let arm_err = |e: ArmError| Box::new(arm_wire_error(&e));
    match request {
        Request::ArmState => status.arm_state().map(|s| Reply::ArmState(WireArmState::from_state(&s))).map_err(arm_err),
        Request::FlangeFromTcp => Ok(Reply::Pose(pendant_array(&status.flange_from_tcp()))),
        Request::Clock => Ok(Reply::Clock(status.clock_s())),
        Request::ProtectiveStop => status.protective_stop().map(Reply::ProtectiveStop).map_err(arm_err),
        Request::GripperStatus => {
            status.gripper_status().map(Reply::Gripper).map_err(|e| Box::new(gripper_wire_error(&e)))
        }
        Request::Stop => status.stop().map(|_| Reply::Done).map_err(arm_err),
        other => Err(bad(format!("{other:?} is not a status request (send it on the command channel)"))),
    }
}

/// Read requests, answer each, until the client leaves or `stop()` says so.
fn serve_loop(
    conn: Accepted,
    idle_interval: Duration,
    stop: &dyn Fn() -> bool,
    mut handle: impl FnMut(Request) -> Result<Reply, Box<WireError>>,
    mut idle: impl FnMut(),
) -> Result<(), LinkError> {
    let Accepted { mut reader, mut writer, .. } = conn;
    reader.get_ref().set_read_timeout(Some(idle_interval))?;
    let mut line = String::new();
    while !stop() {
        match reader.read_line(&mut line) {
            Ok(0) => return Ok(()),
            Ok(_) => {}
            Err(e) if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) => {
                // A partial line stays in `line` and is completed by the next read.
                idle();
                continue;
            }
            Err(e) => return Err(LinkError::Io(e)),
        }
        let (id, response) = match decode_request_line(&line) {
            Ok((id, request)) => (id, handle(request).map_err(|e| *e)),
            Err(e) => (0, Err(*bad(format!("unparsable request {:?}: {e}", line.trim_end())))),
        };
        line.clear();
        write_frame(&mut writer, id, response)?;
    }
    Ok(())
}

/// Serve one command connection on `server` until the client leaves or `stop()` says so.
/// Between requests, every `idle_interval` without traffic, [`DeviceServer::idle`] runs.
pub fn serve_connection<S: DeviceServer>(
    server: &mut S,
    conn: Accepted,
    idle_interval: Duration,
    stop: &dyn Fn() -> bool,
) -> Result<(), LinkError> {
    let server = std::cell::RefCell::new(server);
    serve_loop(
        conn,
        idle_interval,
        stop,
        |r| {
            let mut s = server.borrow_mut();
            let reply = dispatch(&mut **s, r);
            s.after_request();
            reply
        },
        || server.borrow_mut().idle(),
    )
}

/// Serve one status connection until the client leaves or `stop()` says so.
pub fn serve_status(status: &mut dyn StatusServer, conn: Accepted, stop: &dyn Fn() -> bool) -> Result<(), LinkError> {
    serve_loop(conn, Duration::from_millis(100), stop, |r| dispatch_status(status, r), || {})
}

/// Accept connections on `listener` in a thread of its own until `stop` is set: status
/// connections are served right there, each on its own thread with a handle from
/// `status_server`; command connections are handed to `commands` (the device's owner
/// serves them one at a time with [`serve_connection`]).
pub fn spawn_acceptor(
    listener: TcpListener,
    name: String,
    stop: Arc<AtomicBool>,
    status_server: impl Fn() -> Box<dyn StatusServer> + Send + 'static,
    commands: Sender<Accepted>,
) -> std::io::Result<std::thread::JoinHandle<()>> {
    listener.set_nonblocking(true)?;
    std::thread::Builder::new().name("link-accept".into()).spawn(move || {
        while !stop.load(Ordering::Relaxed) {
            let stream = match listener.accept() {
                Ok((stream, _)) => stream,
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                    std::thread::sleep(Duration::from_millis(10));
                    continue;
                }
                Err(e) => {
                    tracing::error!("device link: accepting failed: {e}");
                    std::thread::sleep(Duration::from_millis(100));
                    continue;
                }
            };
            let conn = match stream
                .set_nonblocking(false)
                .map_err(LinkError::Io)
                .and_then(|()| accept_hello(stream, &name, Duration::from_secs(5)))
            {
                Ok(c) => c,
                Err(e) => {
                    tracing::warn!("device link: handshake failed: {e}");
                    continue;
                }
            };
            match conn.channel {
                Channel::Command => {
                    if commands.send(conn).is_err() {
                        return; // the device's owner is gone
                    }
                }
                Channel::Status => {
                    let mut status = status_server();
                    let stop = Arc::clone(&stop);
                    let spawned = std::thread::Builder::new().name("link-status".into()).spawn(move || {
                        if let Err(e) = serve_status(status.as_mut(), conn, &|| stop.load(Ordering::Relaxed)) {
                            tracing::warn!("device link: status connection ended: {e}");
                        }
                    });
                    if let Err(e) = spawned {
                        tracing::error!("device link: cannot start a status thread: {e}");
                    }
                }
            }
        }
    })
}

/// Bind the device's listening socket (`127.0.0.1:0` picks a free port).
pub fn bind(addr: &str) -> Result<TcpListener, LinkError> {
    TcpListener::bind(addr).map_err(|source| LinkError::Connect { addr: addr.into(), source })
}
