//! [`FakeRobotiq`]: a fake Robotiq 2F-85 that speaks Modbus RTU byte for byte on a
//! pseudo-terminal, so the real driver (or any Modbus client) opens its slave path exactly
//! as it would open `/dev/ttyUSB0`.
//!
//! What it simulates, in wall-clock time:
//! * activation: `rACT` 0 → reset (clears faults); 0 → 1 → `gSTA` 1 for
//!   [`FakeConfig::activation_time`], then 3;
//! * finger motion at the commanded speed (`rSP` 0..255 → 20..150 mm/s over the 85 mm
//!   stroke, i.e. 0..255 position counts), `gOBJ` 0 while moving, 3 at the target;
//! * an object: closing fingers stop at [`FakeConfig::object_at`] (a `gPO` value) with
//!   `gOBJ` 2 ([`FakeRobotiq::set_object`] changes it);
//! * the communication watchdog: after its first request, [`FakeConfig::comm_timeout`]
//!   (1 s) without a valid request faults with `gFLT` 0x09 and stops the fingers, until a
//!   reset (`rACT` 0);
//! * a go-to before activation completes reports `gFLT` 0x05 (0x07 without `rACT`);
//! * injected faults ([`FakeInjection`]): stop answering, answer with a bad CRC, or answer
//!   with a Modbus exception.
//!
//! Requests with a bad CRC or for another unit are dropped unanswered, as on a Modbus
//! line; reads outside 0x07D0..=0x07D2 and writes outside 0x03E8..=0x03EA get exception 02.

use super::frame::{ExceptionCode, FrameBuf, ReadFunction, Registers, Request, Response};
use super::registers::{
    REQUEST_ADDRESS, REQUEST_REGISTERS, RobotRequest, RobotStatus, STATUS_ADDRESS, STATUS_REGISTERS, UNIT_ID,
};
use crate::gripper::{ActivationStatus, GripperFault, ObjectDetection};
use serialport::{SerialPort, TTYPort};
use std::io::{self, Read, Write};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// The fake's behaviour.
#[derive(Debug, Clone, PartialEq)]
pub struct FakeConfig {
    /// Modbus unit id it answers (9).
    pub unit_id: u8,
    /// Time from `rACT` 0 → 1 to `gSTA` 3.
    pub activation_time: Duration,
    /// `gPO` at which closing fingers meet an object (`None`: nothing between the fingers).
    pub object_at: Option<u8>,
    /// Silence after which it faults with `gFLT` 0x09.
    pub comm_timeout: Duration,
}

impl Default for FakeConfig {
    fn default() -> Self {
        Self {
            unit_id: UNIT_ID,
            activation_time: Duration::from_millis(300),
            object_at: None,
            comm_timeout: Duration::from_secs(1),
        }
    }
}

/// Faults injected into the fake's answers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum FakeInjection {
    /// Answer normally.
    #[default]
    None,
    /// Receive, but never answer.
    Silent,
    /// Answer every request with a corrupted CRC.
    BadCrc,
    /// Corrupt the CRC of the next answer only.
    BadCrcOnce,
    /// Answer every request with this Modbus exception.
    Exception(ExceptionCode),
}

/// Finger travel speed in position counts per second for `rSP` (20..150 mm/s over the
/// 85 mm stroke = 255 counts).
fn counts_per_s(speed: u8) -> f64 {
    let mm_s = 20.0 + 130.0 * f64::from(speed) / 255.0;
    mm_s * 255.0 / 85.0
}

/// The simulated gripper.
#[derive(Debug)]
struct Device {
    config: FakeConfig,
    request: RobotRequest,
    activation: ActivationStatus,
    activation_done_at: Option<Instant>,
    fault: GripperFault,
    go_to: bool,
    /// gPR: the position request being executed.
    target: u8,
    speed: u8,
    force: u8,
    position: f64,
    object: ObjectDetection,
    last_request_at: Option<Instant>,
    last_update: Instant,
}

impl Device {
    fn new(config: FakeConfig) -> Self {
        Self {
            config,
            request: RobotRequest::clear(),
            activation: ActivationStatus::Reset,
            activation_done_at: None,
            fault: GripperFault::None,
            go_to: false,
            target: 0,
            speed: 0,
            force: 0,
            position: 0.0,
            object: ObjectDetection::Moving,
            last_request_at: None,
            last_update: Instant::now(),
        }
    }

    fn update(&mut self, now: Instant) {
        let dt = now.saturating_duration_since(self.last_update).as_secs_f64();
        self.last_update = now;
        if let Some(t) = self.last_request_at
            && now.saturating_duration_since(t) > self.config.comm_timeout
            && !self.fault.is_fault()
        {
            self.fault = GripperFault::CommunicationTimeout;
        }
        if self.activation == ActivationStatus::Activating && self.activation_done_at.is_some_and(|t| now >= t) {
            self.activation = ActivationStatus::Activated;
            self.activation_done_at = None;
            if self.fault == GripperFault::ActionDelayed {
                self.fault = GripperFault::None;
                if self.request.go_to {
                    self.start_motion(self.request);
                }
            }
        }
        if self.fault.is_fault() || !self.go_to || self.object != ObjectDetection::Moving {
            return;
        }
        let step = counts_per_s(self.speed) * dt;
        let target = f64::from(self.target);
        if target > self.position {
            let stop = match self.config.object_at {
                Some(p) if f64::from(p) < target && f64::from(p) >= self.position => Some(f64::from(p)),
                _ => None,
            };
            self.position = (self.position + step).min(stop.unwrap_or(target));
            if stop.is_some_and(|p| self.position >= p) {
                self.object = ObjectDetection::ContactClosing;
            } else if self.position >= target {
                self.object = ObjectDetection::AtPosition;
            }
        } else {
            self.position = (self.position - step).max(target);
            if self.position <= target {
                self.object = ObjectDetection::AtPosition;
            }
        }
    }

    fn start_motion(&mut self, r: RobotRequest) {
        let changed = !self.go_to || r.position != self.target || r.speed != self.speed || r.force != self.force;
        self.go_to = true;
        if changed {
            self.target = r.position;
            self.speed = r.speed;
            self.force = r.force;
            self.object = ObjectDetection::Moving;
        }
    }

    fn write(&mut self, r: RobotRequest, now: Instant) {
        self.request = r;
        if !r.activate {
            // Reset: clears faults and stops; the fingers stay where they are.
            self.activation = ActivationStatus::Reset;
            self.activation_done_at = None;
            self.fault = GripperFault::None;
            self.go_to = false;
            self.object = ObjectDetection::Moving;
            return;
        }
        if self.activation == ActivationStatus::Reset {
            self.activation = ActivationStatus::Activating;
            self.activation_done_at = Some(now + self.config.activation_time);
        }
        if r.go_to {
            match self.activation {
                ActivationStatus::Activated if !self.fault.is_fault() => self.start_motion(r),
                ActivationStatus::Activated => {}
                _ if !self.fault.is_fault() => self.fault = GripperFault::ActionDelayed,
                _ => {}
            }
        } else {
            self.go_to = false;
            self.object = ObjectDetection::Moving;
        }
    }

    fn status(&self) -> RobotStatus {
        RobotStatus {
            activated: self.request.activate,
            go_to: self.go_to,
            activation: self.activation,
            object: if self.go_to { self.object } else { ObjectDetection::Moving },
            fault: self.fault,
            controller_fault: 0,
            requested_position: self.target,
            position: self.position.round().clamp(0.0, 255.0) as u8,
            current: if self.go_to && self.object == ObjectDetection::Moving { 0x10 } else { 0 },
        }
    }

    /// The answer to one request for this unit.
    fn answer(&mut self, request: &Request, now: Instant) -> FrameBuf {
        let unit = self.config.unit_id;
        match request {
            Request::Read { function, address, count, .. } => {
                let first = usize::from(address.wrapping_sub(STATUS_ADDRESS));
                let n = usize::from(*count);
                if *address < STATUS_ADDRESS || first + n > STATUS_REGISTERS {
                    let fc = if *function == ReadFunction::Holding { 0x03 } else { 0x04 };
                    return Response::encode_exception(unit, fc, ExceptionCode::IllegalDataAddress);
                }
                let regs = self.status().to_registers();
                let values = Registers::from_slice(&regs[first..first + n]).unwrap_or_default();
                Response::Read { unit, function: *function, values }.encode()
            }
            Request::WriteMultiple { address, values, .. } => {
                if *address != REQUEST_ADDRESS || values.len() > REQUEST_REGISTERS {
                    return Response::encode_exception(unit, 0x10, ExceptionCode::IllegalDataAddress);
                }
                self.write(RobotRequest::from_registers(values), now);
                Response::WriteMultiple { unit, address: *address, count: values.len() as u16 }.encode()
            }
        }
    }
}

#[derive(Debug)]
struct Shared {
    device: Device,
    injection: FakeInjection,
    requests: u64,
    answers: u64,
    /// Request-register writes (FC16 to 0x03E8) received since the last mark (a fault
    /// injection, or [`FakeRobotiq::mark_writes`]); `None` before any mark.
    writes_since_mark: Option<Vec<RobotRequest>>,
}

/// A fake 2F-85 serving on a pseudo-terminal until dropped. See the module documentation.
pub struct FakeRobotiq {
    path: String,
    shared: Arc<Mutex<Shared>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl std::fmt::Debug for FakeRobotiq {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FakeRobotiq").field("path", &self.path).finish_non_exhaustive()
    }
}

fn lock(shared: &Mutex<Shared>) -> MutexGuard<'_, Shared> {
    shared.lock().unwrap_or_else(|p| p.into_inner())
}

/// Bytes of a partial frame are dropped after this much silence (RTU's t3.5 is 0.3 ms at
/// 115200 baud; a PTY and a loaded test machine need far more slack).
const INTER_FRAME_GAP: Duration = Duration::from_millis(50);

impl FakeRobotiq {
    /// Opens a PTY pair and serves on its master; clients open [`FakeRobotiq::path`].
    pub fn spawn(config: FakeConfig) -> io::Result<Self> {
        let (mut master, slave) = TTYPort::pair().map_err(io::Error::from)?;
        let path = slave.name().ok_or_else(|| io::Error::other("the pseudo-terminal has no slave path"))?;
        master.set_timeout(Duration::from_millis(5)).map_err(io::Error::from)?;
        let shared = Arc::new(Mutex::new(Shared {
            device: Device::new(config),
            injection: FakeInjection::None,
            requests: 0,
            answers: 0,
            writes_since_mark: None,
        }));
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let (shared, stop) = (shared.clone(), stop.clone());
            std::thread::Builder::new().name("fake-robotiq".into()).spawn(move || {
                // Holding the slave open keeps the master readable (no EIO) between clients.
                let _slave = slave;
                serve(&mut master, &shared, &stop);
            })?
        };
        Ok(Self { path, shared, stop, thread: Some(thread) })
    }

    /// The slave path to open (`/dev/pts/N`).
    pub fn path(&self) -> &str {
        &self.path
    }

    /// Inject (or, with [`FakeInjection::None`], stop injecting) a fault in the answers.
    /// Injecting a fault marks the write log ([`FakeRobotiq::writes_since_mark`]).
    pub fn set_injection(&self, injection: FakeInjection) {
        let mut s = lock(&self.shared);
        s.injection = injection;
        if injection != FakeInjection::None {
            s.writes_since_mark = Some(Vec::new());
        }
    }

    /// Starts a new log of request-register writes.
    pub fn mark_writes(&self) {
        lock(&self.shared).writes_since_mark = Some(Vec::new());
    }

    /// The request-register writes (the robot's commands: activation, go-to) received
    /// since the last mark, answered or not; `None` before any mark.
    pub fn writes_since_mark(&self) -> Option<Vec<RobotRequest>> {
        lock(&self.shared).writes_since_mark.clone()
    }

    /// Put an object at `gPO` = `at` (or take it away with `None`).
    pub fn set_object(&self, at: Option<u8>) {
        lock(&self.shared).device.config.object_at = at;
    }

    /// The status registers as they are now.
    pub fn status(&self) -> RobotStatus {
        let mut s = lock(&self.shared);
        s.device.update(Instant::now());
        s.device.status()
    }

    /// Valid requests for this unit received so far (answered or not).
    pub fn requests(&self) -> u64 {
        lock(&self.shared).requests
    }

    /// Answers sent so far (corrupted ones included).
    pub fn answers(&self) -> u64 {
        lock(&self.shared).answers
    }
}

impl Drop for FakeRobotiq {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn serve(master: &mut TTYPort, shared: &Mutex<Shared>, stop: &AtomicBool) {
    let mut pending: Vec<u8> = Vec::with_capacity(64);
    let mut last_byte = Instant::now();
    let mut chunk = [0u8; 64];
    while !stop.load(Ordering::Relaxed) {
        match master.read(&mut chunk) {
            Ok(n) if n > 0 => {
                pending.extend_from_slice(&chunk[..n]);
                last_byte = Instant::now();
            }
            Ok(_) => {}
            Err(e) if matches!(e.kind(), io::ErrorKind::TimedOut | io::ErrorKind::Interrupted) => {}
            Err(_) => std::thread::sleep(Duration::from_millis(5)),
        }
        let now = Instant::now();
        let mut s = lock(shared);
        s.device.update(now);
        loop {
            let len = match Request::frame_len(&pending) {
                Ok(Some(len)) if pending.len() >= len => len,
                Ok(_) => break,
                // Not a function this device knows: resynchronise on the next silence.
                Err(_) => {
                    pending.clear();
                    break;
                }
            };
            let frame: Vec<u8> = pending.drain(..len).collect();
            let Ok(request) = Request::decode(&frame) else { continue };
            if request.unit() != s.device.config.unit_id {
                continue;
            }
            s.requests += 1;
            s.device.last_request_at = Some(now);
            if let (Request::WriteMultiple { address: REQUEST_ADDRESS, values, .. }, Some(log)) =
                (&request, s.writes_since_mark.as_mut())
            {
                log.push(RobotRequest::from_registers(values));
            }
            let mut answer = match s.injection {
                FakeInjection::Exception(code) => {
                    Response::encode_exception(s.device.config.unit_id, request.function().code(), code)
                }
                _ => s.device.answer(&request, now),
            };
            match s.injection {
                FakeInjection::Silent => continue,
                FakeInjection::BadCrc => corrupt(&mut answer),
                FakeInjection::BadCrcOnce => {
                    corrupt(&mut answer);
                    s.injection = FakeInjection::None;
                }
                FakeInjection::None | FakeInjection::Exception(_) => {}
            }
            s.answers += 1;
            if master.write_all(&answer).and_then(|()| master.flush()).is_err() {
                tracing::debug!("fake Robotiq: answer not written");
            }
        }
        drop(s);
        if !pending.is_empty() && now.duration_since(last_byte) > INTER_FRAME_GAP {
            pending.clear();
        }
    }
}

fn corrupt(frame: &mut FrameBuf) {
    if let Some(b) = frame.last_mut() {
        *b ^= 0xFF;
    }
}
