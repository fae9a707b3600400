//! [`Robotiq2f85`]: the Robotiq 2F-85 as a [`Gripper`], Modbus RTU over a serial port
//! (`serialport`, 115200 8N1, unit id 9, a path such as `/dev/ttyUSB0` — or a fake's
//! pseudo-terminal, opened the same way).
//!
//! # Requests
//!
//! Every request is one Modbus transaction: the input buffer is cleared, the frame is
//! written, and the answer is read within [`Robotiq2f85Config::request_timeout`] (its
//! length is known from its first bytes). A missing, short or corrupted answer is retried
//! up to [`Robotiq2f85Config::attempts`] times in all, then reported as
//! [`GripperError::Communication`] naming the port, the attempts and the last failure. A
//! Modbus exception is the device's own answer and is reported at once, without retry.
//!
//! # Keep-alive
//!
//! The 2F-85 faults (`gFLT` 0x09) after 1 s without traffic. While a driver is open a
//! background thread reads the status whenever the link has been quiet for
//! [`Robotiq2f85Config::keepalive_period`] (200 ms by default), so the device never sees a
//! second of silence, also between calls. The port is shared behind a `Mutex` and held for
//! one transaction at a time: the blocking waits poll in their own loop and the keep-alive
//! stays quiet while they do. Keep-alive failures are logged and counted
//! ([`Robotiq2f85::keepalive_failures`]); the next call reports the link's state itself.
//! The thread ends when the driver is dropped.
//!
//! # Waiting for a motion
//!
//! [`Gripper::move_to`] writes `rACT rGTO rPR rSP rFR` and polls until the status echoes
//! the requested position (`gPR = rPR`, which tells the status is the new command's) and
//! the fingers have stopped (`gOBJ != 0`), a fault appears ([`GripperError::Fault`]) or
//! [`Robotiq2f85Config::motion_timeout`] passes ([`GripperError::Timeout`]).

use super::frame::{FrameError, MAX_FRAME_LEN, ReadFunction, Request, Response};
use super::registers::{REQUEST_ADDRESS, RobotRequest, RobotStatus, STATUS_ADDRESS, STATUS_REGISTERS, UNIT_ID};
use crate::gripper::{ActivationStatus, Gripper, GripperCommand, GripperError, GripperFault, GripperStatus};
use serialport::{ClearBuffer, DataBits, FlowControl, Parity, SerialPort, StopBits};
use std::io::{self, Read, Write};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{self, RecvTimeoutError};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// The 2F-85's serial settings: 115200 baud, 8 data bits, no parity, 1 stop bit.
pub const BAUD_RATE: u32 = 115_200;

/// How the driver talks to one gripper.
#[derive(Debug, Clone, PartialEq)]
pub struct Robotiq2f85Config {
    /// Serial port path (`/dev/ttyUSB0`, a PTY slave path).
    pub port: String,
    /// Modbus unit id (9 on the 2F-85).
    pub unit_id: u8,
    /// Longest wait for one answer (a 2F-85 answers within a few ms at 115200 baud).
    pub request_timeout: Duration,
    /// Attempts per request before it is reported as failed (1 = no retry).
    pub attempts: u32,
    /// Longest quiet time on the link before the keep-alive reads the status.
    pub keepalive_period: Duration,
    /// Time between status reads while waiting for activation or a motion.
    pub poll_period: Duration,
    /// Longest activation (the 2F-85 travels its stroke to calibrate: a few seconds).
    pub activation_timeout: Duration,
    /// Longest motion (the slowest full stroke, 85 mm at 20 mm/s, is about 4.3 s).
    pub motion_timeout: Duration,
}

impl Robotiq2f85Config {
    /// Defaults for a 2F-85 on `port`.
    pub fn new(port: impl Into<String>) -> Self {
        Self {
            port: port.into(),
            unit_id: UNIT_ID,
            request_timeout: Duration::from_millis(100),
            attempts: 3,
            keepalive_period: Duration::from_millis(200),
            poll_period: Duration::from_millis(20),
            activation_timeout: Duration::from_secs(10),
            motion_timeout: Duration::from_secs(6),
        }
    }
}

/// One failed attempt at a transaction.
#[derive(Debug, thiserror::Error)]
enum AttemptError {
    #[error("no answer within {ms} ms")]
    NoAnswer { ms: u128 },
    #[error("answer cut short after {got} bytes")]
    Partial { got: usize },
    #[error("{0}")]
    Frame(#[from] FrameError),
    #[error("serial I/O: {0}")]
    Io(#[from] io::Error),
}

/// The port and what one transaction needs; shared with the keep-alive thread.
struct Link {
    port: Box<dyn SerialPort>,
    path: String,
    unit: u8,
    request_timeout: Duration,
    attempts: u32,
    last_traffic: Instant,
}

impl Link {
    /// One request, retried on a missing or bad answer.
    fn transact(&mut self, request: &Request) -> Result<Response, GripperError> {
        let frame = request.encode();
        let attempts = self.attempts.max(1);
        let mut last: Option<AttemptError> = None;
        for attempt in 1..=attempts {
            match self.attempt(&frame, request) {
                Ok(response) => return Ok(response),
                Err(AttemptError::Frame(e @ FrameError::Exception { .. })) => {
                    return Err(GripperError::Communication(format!("{} (unit {}): {e}", self.path, self.unit)));
                }
                Err(e) => {
                    tracing::debug!(port = %self.path, attempt, error = %e, "Robotiq request failed");
                    last = Some(e);
                }
            }
        }
        let last = last.map(|e| e.to_string()).unwrap_or_default();
        Err(GripperError::Communication(format!(
            "{}: no valid answer from unit {} after {attempts} attempt(s) of {} ms: {last}",
            self.path,
            self.unit,
            self.request_timeout.as_millis()
        )))
    }

    fn attempt(&mut self, frame: &[u8], request: &Request) -> Result<Response, AttemptError> {
        // Stale bytes (a late answer to an earlier attempt) must not be read as this answer.
        self.port.clear(ClearBuffer::Input).map_err(io::Error::from)?;
        self.port.write_all(frame)?;
        self.port.flush()?;
        self.last_traffic = Instant::now();
        let deadline = Instant::now() + self.request_timeout;
        let mut buf = [0u8; MAX_FRAME_LEN];
        let mut len = 0;
        loop {
            let needed = match Response::frame_len(&buf[..len])? {
                Some(n) if n > MAX_FRAME_LEN => {
                    return Err(FrameError::LengthMismatch { expected: MAX_FRAME_LEN, got: n }.into());
                }
                Some(n) => n,
                None => len + 1,
            };
            if len >= needed {
                return Ok(Response::decode_for(&buf[..needed], request)?);
            }
            let now = Instant::now();
            if now >= deadline {
                return Err(if len == 0 {
                    AttemptError::NoAnswer { ms: self.request_timeout.as_millis() }
                } else {
                    AttemptError::Partial { got: len }
                });
            }
            self.port.set_timeout(deadline - now).map_err(io::Error::from)?;
            match self.port.read(&mut buf[len..needed]) {
                Ok(n) => len += n,
                Err(e) if e.kind() == io::ErrorKind::TimedOut || e.kind() == io::ErrorKind::Interrupted => {}
                Err(e) => return Err(e.into()),
            }
        }
    }

    fn read_status(&mut self) -> Result<RobotStatus, GripperError> {
        let request = Request::read(self.unit, ReadFunction::Input, STATUS_ADDRESS, STATUS_REGISTERS as u16)
            .map_err(|e| GripperError::Communication(e.to_string()))?;
        match self.transact(&request)? {
            Response::Read { values, .. } => RobotStatus::from_registers(&values)
                .map_err(|e| GripperError::Communication(format!("{}: {e}", self.path))),
            Response::WriteMultiple { .. } => {
                Err(GripperError::Communication(format!("{}: write echo in answer to a read", self.path)))
            }
        }
    }

    fn write_request(&mut self, r: &RobotRequest) -> Result<(), GripperError> {
        let request = Request::write_multiple(self.unit, REQUEST_ADDRESS, &r.to_registers())
            .map_err(|e| GripperError::Communication(e.to_string()))?;
        self.transact(&request).map(|_| ())
    }
}

/// The background status poll that keeps the device from its 1 s communication fault.
struct KeepAlive {
    stop: mpsc::Sender<()>,
    thread: JoinHandle<()>,
}

/// A Robotiq 2F-85 on a serial port. See the module documentation.
pub struct Robotiq2f85 {
    link: Arc<Mutex<Link>>,
    config: Robotiq2f85Config,
    keepalive: Option<KeepAlive>,
    keepalive_failures: Arc<AtomicU64>,
}

impl std::fmt::Debug for Robotiq2f85 {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Robotiq2f85").field("config", &self.config).finish_non_exhaustive()
    }
}

fn lock(link: &Mutex<Link>) -> MutexGuard<'_, Link> {
    // A poisoned lock only means a thread panicked mid-transaction; the next transaction
    // clears the input buffer, so the link is still usable.
    link.lock().unwrap_or_else(|p| p.into_inner())
}

impl Robotiq2f85 {
    /// Opens the port (115200 8N1, no flow control) and starts the keep-alive. Nothing is
    /// sent to the gripper until the first call or keep-alive poll.
    pub fn open(config: Robotiq2f85Config) -> Result<Self, GripperError> {
        let port = serialport::new(&config.port, BAUD_RATE)
            .data_bits(DataBits::Eight)
            .parity(Parity::None)
            .stop_bits(StopBits::One)
            .flow_control(FlowControl::None)
            .timeout(config.request_timeout)
            .open()
            .map_err(|e| GripperError::Communication(format!("cannot open serial port {}: {e}", config.port)))?;
        let link = Arc::new(Mutex::new(Link {
            port,
            path: config.port.clone(),
            unit: config.unit_id,
            request_timeout: config.request_timeout,
            attempts: config.attempts,
            last_traffic: Instant::now(),
        }));
        let keepalive_failures = Arc::new(AtomicU64::new(0));
        let keepalive = spawn_keepalive(link.clone(), config.keepalive_period, keepalive_failures.clone())?;
        Ok(Self { link, config, keepalive: Some(keepalive), keepalive_failures })
    }

    /// The configuration it was opened with.
    pub fn config(&self) -> &Robotiq2f85Config {
        &self.config
    }

    /// The status registers as the device reports them (with `gCU`, the `kFLT` nibble).
    pub fn registers(&mut self) -> Result<RobotStatus, GripperError> {
        lock(&self.link).read_status()
    }

    /// Keep-alive polls that failed since the driver was opened.
    pub fn keepalive_failures(&self) -> u64 {
        self.keepalive_failures.load(Ordering::Relaxed)
    }

    fn write(&self, r: &RobotRequest) -> Result<(), GripperError> {
        lock(&self.link).write_request(r)
    }

    /// Polls the status until `done` says the wait is over, with the lock released between
    /// polls; `Ok(false)` from `done` keeps waiting.
    fn wait<F>(&self, timeout: Duration, mut done: F) -> Result<RobotStatus, GripperError>
    where
        F: FnMut(&RobotStatus) -> Result<bool, GripperError>,
    {
        let deadline = Instant::now() + timeout;
        loop {
            let status = lock(&self.link).read_status()?;
            if done(&status)? {
                return Ok(status);
            }
            if Instant::now() >= deadline {
                return Err(GripperError::Timeout { timeout_s: timeout.as_secs_f64() });
            }
            std::thread::sleep(self.config.poll_period);
        }
    }
}

fn spawn_keepalive(
    link: Arc<Mutex<Link>>,
    period: Duration,
    failures: Arc<AtomicU64>,
) -> Result<KeepAlive, GripperError> {
    let (stop, stopped) = mpsc::channel::<()>();
    let check = (period / 4).max(Duration::from_millis(5));
    let thread = std::thread::Builder::new()
        .name("robotiq-keepalive".into())
        .spawn(move || {
            loop {
                match stopped.recv_timeout(check) {
                    Err(RecvTimeoutError::Timeout) => {}
                    Ok(()) | Err(RecvTimeoutError::Disconnected) => return,
                }
                let mut l = lock(&link);
                if l.last_traffic.elapsed() < period {
                    continue;
                }
                if let Err(e) = l.read_status() {
                    // Whatever happened, the attempt was traffic; wait a period before the next.
                    failures.fetch_add(1, Ordering::Relaxed);
                    tracing::warn!(port = %l.path, error = %e, "Robotiq keep-alive poll failed");
                }
            }
        })
        .map_err(|e| GripperError::Communication(format!("cannot start the keep-alive thread: {e}")))?;
    Ok(KeepAlive { stop, thread })
}

impl Drop for Robotiq2f85 {
    fn drop(&mut self) {
        if let Some(k) = self.keepalive.take() {
            let _ = k.stop.send(());
            let _ = k.thread.join();
        }
    }
}

/// Faults that end an activation: the minor and major ones. `0x05` (action delayed) and
/// `0x07` (activation bit not set) are about command order and clear as activation proceeds.
fn ends_activation(fault: GripperFault) -> bool {
    fault.is_fault() && !matches!(fault, GripperFault::ActionDelayed | GripperFault::ActivationBitNotSet)
}

impl Gripper for Robotiq2f85 {
    fn activate(&mut self) -> Result<GripperStatus, GripperError> {
        let now = self.registers()?;
        if now.activated && now.activation == ActivationStatus::Activated && !now.fault.is_fault() {
            return Ok(now.to_gripper_status());
        }
        // The manual's sequence: clear rACT (which also clears a fault), then set it.
        self.write(&RobotRequest::clear())?;
        self.write(&RobotRequest::activate())?;
        let status = self.wait(self.config.activation_timeout, |s| {
            if ends_activation(s.fault) {
                return Err(GripperError::Fault(s.fault));
            }
            Ok(s.activated && s.activation == ActivationStatus::Activated)
        })?;
        Ok(status.to_gripper_status())
    }

    fn status(&mut self) -> Result<GripperStatus, GripperError> {
        Ok(self.registers()?.to_gripper_status())
    }

    fn move_to(&mut self, command: &GripperCommand) -> Result<GripperStatus, GripperError> {
        command.validate()?;
        let now = self.registers()?;
        if now.fault.is_fault() {
            return Err(GripperError::Fault(now.fault));
        }
        if now.activation != ActivationStatus::Activated {
            return Err(GripperError::NotActivated);
        }
        let request = RobotRequest::go_to(command);
        self.write(&request)?;
        let status = self.wait(self.config.motion_timeout, |s| {
            if s.fault.is_fault() {
                return Err(GripperError::Fault(s.fault));
            }
            Ok(s.go_to && s.requested_position == request.position && s.object.gobj() != 0)
        })?;
        Ok(status.to_gripper_status())
    }
}
