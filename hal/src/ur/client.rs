//! [`RtdeClient`]: the RTDE client of the cell (TCP 30004, protocol version 2).
//!
//! # Handshake (on [`RtdeClient::connect`], blocking, every answer within
//! [`RtdeConfig::io_timeout`])
//!
//! 1. `V` request protocol version 2 → refused is [`RtdeError::ProtocolVersionRefused`];
//! 2. `v` get the URControl version → picks the frequency: 500 Hz on e-Series, 125 Hz on
//!    CB-series (major < 5), unless [`RtdeConfig::frequency_hz`] says otherwise;
//! 3. `O` setup outputs: [`OUTPUT_NAMES`] → `NOT_FOUND` is [`RecipeError::NotFound`] naming
//!    the variables; answered types other than [`OUTPUT_TYPES`] are refused;
//! 4. `I` setup inputs: [`INPUT_NAMES`] (if [`RtdeConfig::inputs`]) → `IN_USE` is
//!    [`RecipeError::InUse`] naming the registers;
//! 5. `S` start.
//!
//! Text messages (`M`) the controller sends meanwhile are logged and skipped.
//!
//! # Streaming
//!
//! A dedicated receive thread reads into one fixed [`Framer`] buffer (no allocation per
//! package), decodes each data package into a [`Sample`] stamped with its receive time and
//! publishes it in a [`SeqLock`]: [`RtdeClient::latest`] reads it without a lock. Inter-arrival
//! statistics ([`ReceiveStats`]) are kept in atomics for latency and jitter reports.
//!
//! # Faults and the stop
//!
//! The watchdog fires when no data package arrives within [`RtdeConfig::watchdog_periods`]
//! periods (3). That, a closed or failed connection, a protocol error, or a safety mode
//! that stops motion latch a [`UrFault`]. On the fault the thread sends one stop command
//! (`stopj`, through the input recipe, if there is one and the socket still takes it);
//! from then on [`RtdeClient::send_command`] refuses every command with
//! [`RtdeError::Faulted`]. Link faults end the receive thread; a safety fault does not (the
//! state keeps streaming so the cell can see the controller recover).

use super::command::{Command, INPUT_NAMES, INPUT_TYPES};
use super::fault::UrFault;
use super::rtde::package::{ControllerVersion, Direction, Framer, Header, MAX_PACKAGE_LEN, Package, PackageError};
use super::rtde::package::{HEADER_LEN, PROTOCOL_VERSION, Writer};
use super::rtde::recipe::{DataError, Recipe, RecipeError, RecipeKind};
use super::rtde::types::VariableType;
use super::seqlock::SeqLock;
use super::state::{OUTPUT_NAMES, OUTPUT_TYPES, SAMPLE_WORDS, Sample, UrState};
use crate::frame::monotonic_now_ns;
use std::io::{self, Read, Write};
use std::net::{Shutdown, SocketAddr, TcpStream, ToSocketAddrs};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// The RTDE port of a UR controller.
pub const RTDE_PORT: u16 = 30004;

/// How to reach and run the RTDE link.
#[derive(Debug, Clone, PartialEq)]
pub struct RtdeConfig {
    pub host: String,
    pub port: u16,
    pub connect_timeout: Duration,
    /// Longest wait for each handshake answer.
    pub io_timeout: Duration,
    /// `None`: the controller's maximum (500 Hz e-Series, 125 Hz CB-series).
    pub frequency_hz: Option<f64>,
    /// Periods without a data package before the watchdog fires.
    pub watchdog_periods: u32,
    /// Set up the input recipe (the motion script's command registers).
    pub inputs: bool,
}

impl RtdeConfig {
    /// Defaults for `host`: port 30004, 2 s connect, 1 s answers, automatic frequency,
    /// watchdog 3 periods, inputs set up.
    pub fn new(host: impl Into<String>) -> Self {
        Self {
            host: host.into(),
            port: RTDE_PORT,
            connect_timeout: Duration::from_secs(2),
            io_timeout: Duration::from_secs(1),
            frequency_hz: None,
            watchdog_periods: 3,
            inputs: true,
        }
    }
}

/// Why the RTDE link could not be set up or used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RtdeError {
    #[error("cannot resolve RTDE address {addr}: {reason}")]
    Resolve { addr: String, reason: String },
    #[error("cannot connect to RTDE at {addr} within {timeout:?}: {reason}")]
    Connect { addr: SocketAddr, timeout: Duration, reason: String },
    #[error("RTDE I/O error during {stage}: {reason}")]
    Io { stage: &'static str, reason: String },
    #[error("no RTDE answer to {stage} within {timeout:?}")]
    Timeout { stage: &'static str, timeout: Duration },
    #[error("controller closed the RTDE connection during {stage}")]
    Closed { stage: &'static str },
    #[error("RTDE protocol error during {stage}: {source}")]
    Package { stage: &'static str, source: PackageError },
    #[error("RTDE {stage}: expected a '{expected}' answer, got '{got}'")]
    UnexpectedPackage { stage: &'static str, expected: char, got: char },
    #[error("controller refused RTDE protocol version {PROTOCOL_VERSION}")]
    ProtocolVersionRefused,
    #[error("RTDE frequency {frequency_hz} Hz is outside (0, {max_hz}] for controller {version}")]
    Frequency { frequency_hz: f64, max_hz: f64, version: ControllerVersion },
    #[error(transparent)]
    Recipe(#[from] RecipeError),
    #[error("RTDE {kind} variable '{name}' has type {got}, the cell expects {expected}")]
    UnexpectedType { kind: RecipeKind, name: &'static str, expected: VariableType, got: VariableType },
    #[error("controller refused to start RTDE synchronisation")]
    StartRefused,
    #[error("RTDE link is faulted: {0}")]
    Faulted(UrFault),
    #[error("no RTDE input recipe was set up (RtdeConfig::inputs is false)")]
    NoInputRecipe,
    #[error("RTDE data: {0}")]
    Data(#[from] DataError),
    #[error("no RTDE state within {0:?}")]
    NoState(Duration),
}

/// Inter-arrival statistics of data packages (written by the receive thread only; the
/// fields are read one by one, so a snapshot may mix two consecutive packages).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ReceiveStats {
    /// Data packages received.
    pub packages: u64,
    /// Intervals measured (packages - 1).
    pub intervals: u64,
    pub min_interval_s: f64,
    pub max_interval_s: f64,
    pub mean_interval_s: f64,
    /// Standard deviation of the interval: the receive jitter.
    pub jitter_s: f64,
}

#[derive(Debug, Default)]
struct Stats {
    packages: AtomicU64,
    min_ns: AtomicU64,
    max_ns: AtomicU64,
    sum_ns: AtomicU64,
    sum_sq_ns2: AtomicU64, // f64 bits
}

impl Stats {
    fn record(&self, interval_ns: Option<u64>) {
        self.packages.fetch_add(1, Ordering::Relaxed);
        let Some(dt) = interval_ns else { return };
        let first = self.packages.load(Ordering::Relaxed) == 2;
        if first || dt < self.min_ns.load(Ordering::Relaxed) {
            self.min_ns.store(dt, Ordering::Relaxed);
        }
        if dt > self.max_ns.load(Ordering::Relaxed) {
            self.max_ns.store(dt, Ordering::Relaxed);
        }
        self.sum_ns.fetch_add(dt, Ordering::Relaxed);
        let sq = f64::from_bits(self.sum_sq_ns2.load(Ordering::Relaxed)) + (dt as f64) * (dt as f64);
        self.sum_sq_ns2.store(sq.to_bits(), Ordering::Relaxed);
    }

    fn snapshot(&self) -> ReceiveStats {
        let packages = self.packages.load(Ordering::Relaxed);
        let intervals = packages.saturating_sub(1);
        if intervals == 0 {
            return ReceiveStats { packages, ..ReceiveStats::default() };
        }
        let n = intervals as f64;
        let mean = self.sum_ns.load(Ordering::Relaxed) as f64 / n;
        let var = (f64::from_bits(self.sum_sq_ns2.load(Ordering::Relaxed)) / n - mean * mean).max(0.0);
        ReceiveStats {
            packages,
            intervals,
            min_interval_s: self.min_ns.load(Ordering::Relaxed) as f64 * 1e-9,
            max_interval_s: self.max_ns.load(Ordering::Relaxed) as f64 * 1e-9,
            mean_interval_s: mean * 1e-9,
            jitter_s: var.sqrt() * 1e-9,
        }
    }
}

/// The sending side: the socket, the input recipe and one fixed buffer.
struct Sender {
    stream: TcpStream,
    input: Option<Recipe>,
    buf: [u8; 512],
    last_sequence: i32,
}

impl Sender {
    fn send(&mut self, command: &Command) -> Result<(), RtdeError> {
        let recipe = self.input.as_ref().ok_or(RtdeError::NoInputRecipe)?;
        let mut w = Writer::new(&mut self.buf, super::rtde::package::PackageType::Data)
            .map_err(|source| RtdeError::Package { stage: "command", source })?;
        w.put(&[recipe.id()]).map_err(|source| RtdeError::Package { stage: "command", source })?;
        let n = recipe.pack(&command.values(), w.rest())?;
        w.advance(n).map_err(|source| RtdeError::Package { stage: "command", source })?;
        let len = w.finish().map_err(|source| RtdeError::Package { stage: "command", source })?;
        self.stream
            .write_all(&self.buf[..len])
            .map_err(|e| RtdeError::Io { stage: "command", reason: e.to_string() })?;
        self.last_sequence = command.sequence;
        Ok(())
    }

    fn send_raw(&mut self, package: Package<'_>) {
        if let Ok(n) = package.encode(&mut self.buf) {
            let _ = self.stream.write_all(&self.buf[..n]);
        }
    }
}

struct Shared {
    latest: SeqLock<SAMPLE_WORDS>,
    stats: Stats,
    faulted: AtomicBool,
    fault: Mutex<Option<UrFault>>,
    stopping: AtomicBool,
    /// The controller answered the pause sent on drop.
    paused: AtomicBool,
    /// A thread in [`RtdeClient::wait_sample`], woken on each published package.
    waiter: Mutex<Option<std::thread::Thread>>,
    has_waiter: AtomicBool,
    sender: Mutex<Sender>,
    /// Deceleration of the stop sent on a fault (rad/s²).
    stop_deceleration_rad_s2: f64,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

impl Shared {
    /// Latches the first fault and sends one stop.
    fn raise(&self, fault: UrFault) {
        {
            let mut slot = lock(&self.fault);
            // The first fault stays, except that a link fault replaces a safety fault (the
            // state stream itself is then gone).
            match &*slot {
                None => {}
                Some(UrFault::Safety { .. }) if fault.is_link_fault() => {}
                Some(_) => return,
            }
            tracing::error!(%fault, "UR link fault: stopping");
            *slot = Some(fault);
            self.faulted.store(true, Ordering::Release);
        }
        let mut sender = lock(&self.sender);
        if sender.input.is_some() {
            let stop = Command::stop_j(sender.last_sequence.wrapping_add(1), self.stop_deceleration_rad_s2);
            if let Err(e) = sender.send(&stop) {
                tracing::warn!(error = %e, "could not send the stop after the fault");
            }
        }
    }
}

/// The RTDE link: handshake done, state streaming in a receive thread.
pub struct RtdeClient {
    shared: Arc<Shared>,
    thread: Option<JoinHandle<()>>,
    stream: TcpStream,
    version: ControllerVersion,
    frequency_hz: f64,
    output: Recipe,
    input: Option<Recipe>,
    peer: SocketAddr,
}

/// Reads one whole package into `buf` (blocking, with the stream's read timeout).
fn read_package(
    stream: &mut TcpStream,
    buf: &mut [u8],
    stage: &'static str,
    timeout: Duration,
) -> Result<usize, RtdeError> {
    let io = |e: io::Error| match e.kind() {
        io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut => RtdeError::Timeout { stage, timeout },
        io::ErrorKind::UnexpectedEof => RtdeError::Closed { stage },
        _ => RtdeError::Io { stage, reason: e.to_string() },
    };
    stream.read_exact(&mut buf[..HEADER_LEN]).map_err(io)?;
    let header = Header::parse(&buf[..HEADER_LEN]).map_err(|source| RtdeError::Package { stage, source })?;
    stream.read_exact(&mut buf[HEADER_LEN..header.size]).map_err(io)?;
    Ok(header.size)
}

struct Handshake {
    stream: TcpStream,
    buf: Box<[u8; MAX_PACKAGE_LEN]>,
    timeout: Duration,
}

impl Handshake {
    fn send(&mut self, stage: &'static str, package: Package<'_>) -> Result<(), RtdeError> {
        let n = package.encode(&mut self.buf[..]).map_err(|source| RtdeError::Package { stage, source })?;
        self.stream.write_all(&self.buf[..n]).map_err(|e| RtdeError::Io { stage, reason: e.to_string() })
    }

    /// The next package that is not a text message; `f` turns it into the stage's result.
    fn answer<T>(
        &mut self,
        stage: &'static str,
        expected: char,
        f: impl Fn(Package<'_>) -> Option<T>,
    ) -> Result<T, RtdeError> {
        loop {
            let n = read_package(&mut self.stream, &mut self.buf[..], stage, self.timeout)?;
            let package = Package::decode(&self.buf[..n], Direction::ControllerToClient)
                .map_err(|source| RtdeError::Package { stage, source })?;
            if let Package::TextMessage { message, source, level } = package {
                tracing::warn!(stage, message, source, ?level, "RTDE text message from the controller");
                continue;
            }
            let got = char::from(package.kind().byte());
            return f(package).ok_or(RtdeError::UnexpectedPackage { stage, expected, got });
        }
    }
}

fn check_types(
    kind: RecipeKind,
    recipe: &Recipe,
    names: &[&'static str],
    types: &[VariableType],
) -> Result<(), RtdeError> {
    for ((field, name), expected) in recipe.fields().iter().zip(names).zip(types) {
        if field.ty != *expected {
            return Err(RtdeError::UnexpectedType { kind, name, expected: *expected, got: field.ty });
        }
    }
    Ok(())
}

impl RtdeClient {
    /// Connects, runs the handshake and starts the receive thread.
    pub fn connect(config: &RtdeConfig) -> Result<Self, RtdeError> {
        let addr_text = format!("{}:{}", config.host, config.port);
        let addr = addr_text
            .to_socket_addrs()
            .map_err(|e| RtdeError::Resolve { addr: addr_text.clone(), reason: e.to_string() })?
            .next()
            .ok_or_else(|| RtdeError::Resolve { addr: addr_text.clone(), reason: "no address".into() })?;
        let stream = TcpStream::connect_timeout(&addr, config.connect_timeout).map_err(|e| RtdeError::Connect {
            addr,
            timeout: config.connect_timeout,
            reason: e.to_string(),
        })?;
        let setup = |e: io::Error| RtdeError::Io { stage: "socket setup", reason: e.to_string() };
        stream.set_nodelay(true).map_err(setup)?;
        stream.set_read_timeout(Some(config.io_timeout)).map_err(setup)?;
        stream.set_write_timeout(Some(config.io_timeout)).map_err(setup)?;
        let mut hs = Handshake {
            stream: stream.try_clone().map_err(setup)?,
            buf: Box::new([0u8; MAX_PACKAGE_LEN]),
            timeout: config.io_timeout,
        };

        hs.send("protocol version", Package::RequestProtocolVersion { version: PROTOCOL_VERSION })?;
        let accepted = hs.answer("protocol version", 'V', |p| match p {
            Package::ProtocolVersionAnswer { accepted } => Some(accepted),
            _ => None,
        })?;
        if !accepted {
            return Err(RtdeError::ProtocolVersionRefused);
        }

        hs.send("URControl version", Package::GetUrControlVersion)?;
        let version = hs.answer("URControl version", 'v', |p| match p {
            Package::UrControlVersion(v) => Some(v),
            _ => None,
        })?;
        let max_hz = version.max_frequency_hz();
        let frequency_hz = config.frequency_hz.unwrap_or(max_hz);
        if !(frequency_hz > 0.0 && frequency_hz <= max_hz) {
            return Err(RtdeError::Frequency { frequency_hz, max_hz, version });
        }

        let names = OUTPUT_NAMES.join(",");
        hs.send("output setup", Package::SetupOutputs { frequency_hz, names: &names })?;
        let output = hs.answer("output setup", 'O', |p| match p {
            Package::SetupOutputsAnswer { recipe_id, types } => {
                Some(Recipe::from_answer(RecipeKind::Output, &OUTPUT_NAMES, recipe_id, types))
            }
            _ => None,
        })??;
        check_types(RecipeKind::Output, &output, &OUTPUT_NAMES, &OUTPUT_TYPES)?;

        let input = if config.inputs {
            let names = INPUT_NAMES.join(",");
            hs.send("input setup", Package::SetupInputs { names: &names })?;
            let input = hs.answer("input setup", 'I', |p| match p {
                Package::SetupInputsAnswer { recipe_id, types } => {
                    Some(Recipe::from_answer(RecipeKind::Input, &INPUT_NAMES, recipe_id, types))
                }
                _ => None,
            })??;
            check_types(RecipeKind::Input, &input, &INPUT_NAMES, &INPUT_TYPES)?;
            Some(input)
        } else {
            None
        };

        hs.send("start", Package::Start)?;
        let started = hs.answer("start", 'S', |p| match p {
            Package::StartAnswer { accepted } => Some(accepted),
            _ => None,
        })?;
        if !started {
            return Err(RtdeError::StartRefused);
        }
        tracing::info!(%addr, %version, frequency_hz, "RTDE synchronisation started");

        let period = Duration::from_secs_f64(1.0 / frequency_hz);
        let watchdog = period * config.watchdog_periods.max(1);
        let shared = Arc::new(Shared {
            latest: SeqLock::new(),
            stats: Stats::default(),
            faulted: AtomicBool::new(false),
            fault: Mutex::new(None),
            stopping: AtomicBool::new(false),
            paused: AtomicBool::new(false),
            waiter: Mutex::new(None),
            has_waiter: AtomicBool::new(false),
            sender: Mutex::new(Sender {
                stream: stream.try_clone().map_err(setup)?,
                input: input.clone(),
                buf: [0; 512],
                last_sequence: 0,
            }),
            stop_deceleration_rad_s2: 4.0,
        });
        let reader = ReceiveLoop {
            stream: hs.stream,
            shared: shared.clone(),
            recipe: output.clone(),
            watchdog,
            periods: config.watchdog_periods.max(1),
        };
        let thread = std::thread::Builder::new()
            .name("rtde-receive".into())
            .spawn(move || reader.run())
            .map_err(|e| RtdeError::Io { stage: "spawning the receive thread", reason: e.to_string() })?;
        Ok(Self { shared, thread: Some(thread), stream, version, frequency_hz, output, input, peer: addr })
    }

    /// The latest state, without a lock; `None` before the first data package.
    pub fn latest(&self) -> Option<Sample> {
        Sample::from_words(&self.shared.latest.read().0)
    }

    /// Waits for a sample with an index after `after` (`None`: any). The waiting thread is
    /// parked and woken by the receive thread when a package is published (one waiter at a
    /// time is woken; others, and a missed wake-up, fall back to a 1 ms park timeout).
    pub fn wait_sample(&self, after: Option<u64>, timeout: Duration) -> Result<Sample, RtdeError> {
        let deadline = Instant::now() + timeout;
        *lock(&self.shared.waiter) = Some(std::thread::current());
        self.shared.has_waiter.store(true, Ordering::Release);
        let result = self.wait_parked(after, deadline, timeout);
        self.shared.has_waiter.store(false, Ordering::Release);
        *lock(&self.shared.waiter) = None;
        result
    }

    fn wait_parked(&self, after: Option<u64>, deadline: Instant, timeout: Duration) -> Result<Sample, RtdeError> {
        loop {
            if let Some(s) = self.latest()
                && after.is_none_or(|a| s.index > a)
            {
                return Ok(s);
            }
            if let Some(f) = self.fault()
                && f.is_link_fault()
            {
                return Err(RtdeError::Faulted(f));
            }
            let now = Instant::now();
            if now >= deadline {
                return Err(RtdeError::NoState(timeout));
            }
            std::thread::park_timeout((deadline - now).min(Duration::from_millis(1)));
        }
    }

    /// The latest state, or the fault that makes it unusable.
    pub fn state(&self) -> Result<UrState, RtdeError> {
        if let Some(f) = self.fault() {
            return Err(RtdeError::Faulted(f));
        }
        self.latest().map(|s| s.state).ok_or(RtdeError::NoState(Duration::ZERO))
    }

    /// Whether a fault is latched (one atomic load).
    pub fn is_faulted(&self) -> bool {
        self.shared.faulted.load(Ordering::Acquire)
    }

    /// The latched fault.
    pub fn fault(&self) -> Option<UrFault> {
        if !self.is_faulted() {
            return None;
        }
        lock(&self.shared.fault).clone()
    }

    /// Clears a latched safety fault once the latest state shows a safety mode that allows
    /// motion again (after someone unlocked the protective stop). Link faults never clear.
    pub fn clear_safety_fault(&self) -> Result<(), RtdeError> {
        let mut slot = lock(&self.shared.fault);
        match &*slot {
            None => Ok(()),
            Some(UrFault::Safety { .. }) => {
                let now = self.latest().map(|s| s.state.safety_mode);
                match now {
                    Some(mode) if !mode.stops_motion() => {
                        *slot = None;
                        self.shared.faulted.store(false, Ordering::Release);
                        Ok(())
                    }
                    Some(mode) => Err(RtdeError::Faulted(UrFault::Safety { mode })),
                    None => Err(RtdeError::NoState(Duration::ZERO)),
                }
            }
            Some(link) => Err(RtdeError::Faulted(link.clone())),
        }
    }

    /// Sends a command through the input recipe; refused once a fault is latched.
    pub fn send_command(&self, command: &Command) -> Result<(), RtdeError> {
        let mut sender = lock(&self.shared.sender);
        // Checked under the sender lock: a fault raised meanwhile has sent its stop first.
        if let Some(f) = self.fault() {
            return Err(RtdeError::Faulted(f));
        }
        sender.send(command)
    }

    /// The sequence of the last command sent (by [`RtdeClient::send_command`] or the stop).
    pub fn last_sequence(&self) -> i32 {
        lock(&self.shared.sender).last_sequence
    }

    /// Inter-arrival statistics so far.
    pub fn stats(&self) -> ReceiveStats {
        self.shared.stats.snapshot()
    }

    /// The controller's URControl version.
    pub fn controller_version(&self) -> ControllerVersion {
        self.version
    }
    /// The output frequency in use.
    pub fn frequency_hz(&self) -> f64 {
        self.frequency_hz
    }
    /// The accepted output recipe.
    pub fn output_recipe(&self) -> &Recipe {
        &self.output
    }
    /// The accepted input recipe.
    pub fn input_recipe(&self) -> Option<&Recipe> {
        self.input.as_ref()
    }
    /// The controller's address.
    pub fn peer(&self) -> SocketAddr {
        self.peer
    }
}

impl Drop for RtdeClient {
    fn drop(&mut self) {
        self.shared.stopping.store(true, Ordering::Release);
        // Pause politely (the controller answers `P`), then close; never wait long.
        if !self.is_faulted() || self.fault().is_some_and(|f| !f.is_link_fault()) {
            lock(&self.shared.sender).send_raw(Package::Pause);
            let deadline = Instant::now() + Duration::from_millis(200);
            while !self.shared.paused.load(Ordering::Acquire) && Instant::now() < deadline {
                if self.thread.as_ref().is_some_and(|t| t.is_finished()) {
                    break;
                }
                std::thread::sleep(Duration::from_millis(1));
            }
        }
        let _ = self.stream.shutdown(Shutdown::Both);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Waits until `stream` is readable (or closed) or `timeout` passes. `ppoll` takes a
/// nanosecond timeout on high-resolution timers; a socket read timeout (`SO_RCVTIMEO`) is
/// rounded to the kernel's jiffies and fired the 6 ms watchdog 2–4 ms late.
fn wait_readable(stream: &TcpStream, timeout: Duration) -> io::Result<bool> {
    use std::os::fd::AsRawFd;
    let mut fd = libc::pollfd { fd: stream.as_raw_fd(), events: libc::POLLIN, revents: 0 };
    let ts = libc::timespec {
        tv_sec: libc::time_t::try_from(timeout.as_secs()).unwrap_or(libc::time_t::MAX),
        tv_nsec: libc::c_long::from(timeout.subsec_nanos() as i32),
    };
    // SAFETY: `fd` and `ts` are valid for the call; one pollfd is passed with count 1; a null
    // signal mask leaves the mask unchanged. The fd is owned by `stream`, open for the call.
    let n = unsafe { libc::ppoll(&mut fd, 1, &ts, std::ptr::null()) };
    if n < 0 {
        let e = io::Error::last_os_error();
        return if e.kind() == io::ErrorKind::Interrupted { Ok(false) } else { Err(e) };
    }
    Ok(n > 0)
}

struct ReceiveLoop {
    stream: TcpStream,
    shared: Arc<Shared>,
    recipe: Recipe,
    watchdog: Duration,
    periods: u32,
}

impl ReceiveLoop {
    fn run(mut self) {
        let mut framer = Framer::new();
        let mut last_data = Instant::now();
        let mut last_ns: Option<u64> = None;
        let mut index = 0u64;
        loop {
            if self.shared.stopping.load(Ordering::Acquire) && self.shared.paused.load(Ordering::Acquire) {
                return;
            }
            loop {
                match framer.next() {
                    Ok(Some(n)) => {
                        let result = self.handle(framer.package(n), &mut index, &mut last_ns);
                        framer.consume(n);
                        match result {
                            Ok(true) => last_data = Instant::now(),
                            Ok(false) => {}
                            Err(reason) => return self.shared.raise(UrFault::Protocol { reason }),
                        }
                    }
                    Ok(None) => break,
                    Err(e) => return self.shared.raise(UrFault::Protocol { reason: e.to_string() }),
                }
            }
            let now = Instant::now();
            let deadline = last_data + self.watchdog;
            if now >= deadline {
                if self.shared.stopping.load(Ordering::Acquire) {
                    return;
                }
                return self.shared.raise(UrFault::Watchdog {
                    silent_s: (now - last_data).as_secs_f64(),
                    limit_s: self.watchdog.as_secs_f64(),
                    periods: self.periods,
                });
            }
            match wait_readable(&self.stream, deadline - now) {
                Ok(true) => {}
                Ok(false) => continue, // the loop checks the deadline
                Err(e) => return self.shared.raise(UrFault::ConnectionLost { reason: e.to_string() }),
            }
            match self.stream.read(framer.spare()) {
                Ok(0) => {
                    if !self.shared.stopping.load(Ordering::Acquire) {
                        self.shared.raise(UrFault::ConnectionLost { reason: "closed by the controller".into() });
                    }
                    return;
                }
                Ok(n) => framer.filled(n),
                Err(e)
                    if matches!(
                        e.kind(),
                        io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut | io::ErrorKind::Interrupted
                    ) => {}
                Err(e) => {
                    if !self.shared.stopping.load(Ordering::Acquire) {
                        self.shared.raise(UrFault::ConnectionLost { reason: e.to_string() });
                    }
                    return;
                }
            }
        }
    }

    /// Handles one package; `Ok(true)` for a data package.
    fn handle(&self, bytes: &[u8], index: &mut u64, last_ns: &mut Option<u64>) -> Result<bool, String> {
        let received_at_ns = monotonic_now_ns();
        match Package::decode(bytes, Direction::ControllerToClient).map_err(|e| e.to_string())? {
            Package::Data { recipe_id, payload } => {
                let payload = self.recipe.check(recipe_id, payload).map_err(|e| e.to_string())?;
                let state = UrState::decode(&self.recipe, payload).map_err(|e| e.to_string())?;
                // Latch (and stop) before the state is visible: whoever sees a stopping
                // safety mode also sees the fault, and no command can slip in between.
                if state.safety_mode.stops_motion() && !self.shared.faulted.load(Ordering::Acquire) {
                    self.shared.raise(UrFault::Safety { mode: state.safety_mode });
                }
                self.shared.latest.write(&Sample { state, received_at_ns, index: *index }.to_words());
                if self.shared.has_waiter.load(Ordering::Acquire)
                    && let Some(t) = lock(&self.shared.waiter).as_ref()
                {
                    t.unpark();
                }
                self.shared.stats.record(last_ns.map(|t| received_at_ns.saturating_sub(t)));
                *last_ns = Some(received_at_ns);
                *index += 1;
                Ok(true)
            }
            Package::TextMessage { message, source, level } => {
                tracing::warn!(message, source, ?level, "RTDE text message from the controller");
                Ok(false)
            }
            Package::PauseAnswer { accepted } => {
                self.shared.paused.store(accepted, Ordering::Release);
                Ok(false)
            }
            other => {
                tracing::debug!(kind = ?other.kind(), "RTDE package ignored while streaming");
                Ok(false)
            }
        }
    }
}
