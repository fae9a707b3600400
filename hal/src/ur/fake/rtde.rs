//! The fake controller's RTDE server: one thread per connection, speaking protocol version 2
//! byte for byte with [`crate::ur::rtde::package`].
//!
//! * `V` accepts version 2 only; `v` answers the configured URControl version;
//! * `O` answers the type of every known output variable ([`OutputVar`]: the simulated ones
//!   and, as zeros, the rest of ur_rtde's default receive recipe) or `NOT_FOUND`
//!   (recipe id 0 when any is missing), accepts a trailing comma in the name list as
//!   ur_rtde sends it, and streams at the requested frequency (capped at the controller's
//!   maximum, 500 Hz for major ≥ 5, else 125 Hz);
//! * `I` answers `INT32`/`DOUBLE` for `input_int_register_N`/`input_double_register_N`,
//!   `IN_USE` for the registers configured as taken, `NOT_FOUND` for the rest;
//! * `S`/`P` start and pause the stream; `U` input packages of the cell's input recipe are
//!   handed to the simulated motion script and logged.
//!
//! Injections come from [`super::FakeUr`]: a stall stops the stream (the socket stays open),
//! a drop shuts every connection down.

use super::{Inner, SessionLog};
use crate::ur::command::{Command, INPUT_NAMES};
use crate::ur::modes::RobotMode;
use crate::ur::rtde::package::{Direction, Framer, MAX_PACKAGE_LEN, Package, PackageType, Writer};
use crate::ur::rtde::recipe::{Recipe, split_list};
use crate::ur::rtde::types::{Value, VariableType};
use crate::ur::state::UrState;
use std::io::{self, Read, Write};
use std::net::TcpStream;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

/// An output variable the fake serves.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OutputVar {
    Timestamp,
    ActualQ,
    ActualQd,
    ActualTcpPose,
    ActualTcpForce,
    TargetQ,
    TargetQd,
    RobotMode,
    SafetyMode,
    RuntimeState,
    SafetyStatusBits,
    RobotStatusBits,
    SpeedScaling,
    OutputInt(u8),
    OutputDouble(u8),
    /// A variable the fake knows but does not simulate: served as zeros of its type.
    Unsimulated(VariableType),
}

/// Output variables of the RTDE guide the fake serves as zeros (types as the guide gives
/// them; ur_rtde's default receive recipe asks for all of these).
const UNSIMULATED: [(&str, VariableType); 28] = [
    ("target_qdd", VariableType::Vector6d),
    ("target_current", VariableType::Vector6d),
    ("target_moment", VariableType::Vector6d),
    ("actual_current", VariableType::Vector6d),
    ("joint_control_output", VariableType::Vector6d),
    ("actual_TCP_speed", VariableType::Vector6d),
    ("target_TCP_pose", VariableType::Vector6d),
    ("target_TCP_speed", VariableType::Vector6d),
    ("actual_digital_input_bits", VariableType::Uint64),
    ("joint_temperatures", VariableType::Vector6d),
    ("actual_execution_time", VariableType::Double),
    ("joint_mode", VariableType::Vector6Int32),
    ("actual_tool_accelerometer", VariableType::Vector3d),
    ("target_speed_fraction", VariableType::Double),
    ("actual_momentum", VariableType::Double),
    ("actual_main_voltage", VariableType::Double),
    ("actual_robot_voltage", VariableType::Double),
    ("actual_robot_current", VariableType::Double),
    ("actual_joint_voltage", VariableType::Vector6d),
    ("actual_digital_output_bits", VariableType::Uint64),
    ("standard_analog_input0", VariableType::Double),
    ("standard_analog_input1", VariableType::Double),
    ("standard_analog_output0", VariableType::Double),
    ("standard_analog_output1", VariableType::Double),
    ("ft_raw_wrench", VariableType::Vector6d),
    ("payload", VariableType::Double),
    ("payload_cog", VariableType::Vector3d),
    ("payload_inertia", VariableType::Vector6d),
];

fn register(name: &str, prefix: &str) -> Option<u8> {
    let n: u8 = name.strip_prefix(prefix)?.parse().ok()?;
    (n < 48).then_some(n)
}

impl OutputVar {
    /// The variable of an RTDE output name.
    pub fn from_name(name: &str) -> Option<Self> {
        Some(match name {
            "timestamp" => Self::Timestamp,
            "actual_q" => Self::ActualQ,
            "actual_qd" => Self::ActualQd,
            "actual_TCP_pose" => Self::ActualTcpPose,
            "actual_TCP_force" => Self::ActualTcpForce,
            "target_q" => Self::TargetQ,
            "target_qd" => Self::TargetQd,
            "robot_mode" => Self::RobotMode,
            "safety_mode" => Self::SafetyMode,
            "runtime_state" => Self::RuntimeState,
            "safety_status_bits" => Self::SafetyStatusBits,
            "robot_status_bits" => Self::RobotStatusBits,
            "speed_scaling" => Self::SpeedScaling,
            other => {
                if let Some((_, ty)) = UNSIMULATED.iter().find(|(n, _)| *n == other) {
                    Self::Unsimulated(*ty)
                } else if let Some(n) = register(other, "output_int_register_") {
                    Self::OutputInt(n)
                } else {
                    Self::OutputDouble(register(other, "output_double_register_")?)
                }
            }
        })
    }

    /// Its RTDE type.
    pub fn ty(self) -> VariableType {
        match self {
            Self::Timestamp | Self::SpeedScaling | Self::OutputDouble(_) => VariableType::Double,
            Self::ActualQ
            | Self::ActualQd
            | Self::ActualTcpPose
            | Self::ActualTcpForce
            | Self::TargetQ
            | Self::TargetQd => VariableType::Vector6d,
            Self::RobotMode | Self::SafetyMode | Self::OutputInt(_) => VariableType::Int32,
            Self::RuntimeState | Self::SafetyStatusBits | Self::RobotStatusBits => VariableType::Uint32,
            Self::Unsimulated(ty) => ty,
        }
    }

    /// Its value in state `s`.
    pub fn value(self, s: &UrState) -> Value {
        match self {
            Self::Timestamp => Value::Double(s.timestamp_s),
            Self::ActualQ => Value::Vector6d(s.actual_q_rad),
            Self::ActualQd => Value::Vector6d(s.actual_qd_rad_s),
            Self::ActualTcpPose => Value::Vector6d(s.base_from_tcp.to_array()),
            Self::ActualTcpForce => Value::Vector6d(s.tcp_force),
            Self::TargetQ => Value::Vector6d(s.target_q_rad),
            Self::TargetQd => Value::Vector6d([0.0; 6]),
            Self::RobotMode => Value::Int32(s.robot_mode.rtde_value()),
            Self::SafetyMode => Value::Int32(s.safety_mode.rtde_value()),
            Self::RuntimeState => Value::Uint32(s.runtime_state.rtde_value()),
            Self::SafetyStatusBits => Value::Uint32(s.safety_mode.status_bits()),
            Self::RobotStatusBits => {
                let powered = matches!(s.robot_mode, RobotMode::Running | RobotMode::Idle | RobotMode::Backdrive);
                let playing = s.runtime_state == crate::ur::modes::RuntimeState::Playing;
                Value::Uint32(u32::from(powered) | (u32::from(playing) << 1))
            }
            Self::SpeedScaling => Value::Double(1.0),
            Self::OutputInt(0) => Value::Int32(s.ack_sequence),
            Self::OutputInt(1) => Value::Int32(s.script_status),
            Self::OutputInt(_) => Value::Int32(0),
            Self::OutputDouble(_) => Value::Double(0.0),
            Self::Unsimulated(ty) => match ty {
                VariableType::Bool => Value::Bool(false),
                VariableType::Uint8 => Value::Uint8(0),
                VariableType::Uint32 => Value::Uint32(0),
                VariableType::Uint64 => Value::Uint64(0),
                VariableType::Int32 => Value::Int32(0),
                VariableType::Double => Value::Double(0.0),
                VariableType::Vector3d => Value::Vector3d([0.0; 3]),
                VariableType::Vector6d => Value::Vector6d([0.0; 6]),
                VariableType::Vector6Int32 => Value::Vector6Int32([0; 6]),
                VariableType::Vector6Uint32 => Value::Vector6Uint32([0; 6]),
            },
        }
    }
}

fn input_type(name: &str) -> Option<VariableType> {
    if register(name, "input_int_register_").is_some() {
        Some(VariableType::Int32)
    } else if register(name, "input_double_register_").is_some() {
        Some(VariableType::Double)
    } else {
        None
    }
}

/// One `recv(MSG_DONTWAIT)`: what is there, or `WouldBlock`, without touching the socket's
/// blocking mode (which its clones share).
fn read_nonblocking(stream: &TcpStream, buf: &mut [u8]) -> io::Result<usize> {
    use std::os::fd::AsRawFd;
    // SAFETY: recv writes at most buf.len() bytes into buf, which we borrow mutably; the fd
    // is owned by `stream` and open for the duration of the call.
    let n = unsafe { libc::recv(stream.as_raw_fd(), buf.as_mut_ptr().cast(), buf.len(), libc::MSG_DONTWAIT) };
    if n < 0 { Err(io::Error::last_os_error()) } else { Ok(n as usize) }
}

struct Output {
    recipe: Recipe,
    vars: Vec<OutputVar>,
    period: Duration,
}

struct Connection {
    stream: TcpStream,
    inner: Arc<Inner>,
    framer: Framer,
    buf: Box<[u8; MAX_PACKAGE_LEN]>,
    output: Option<Output>,
    input: Option<(Recipe, bool)>,
    next_recipe_id: u8,
    started: bool,
    next_tick: Instant,
    log: SessionLog,
    session: usize,
}

/// Serves one RTDE connection until it closes, fails, is dropped by injection, or the fake
/// stops.
pub(super) fn serve(stream: TcpStream, inner: Arc<Inner>, session: usize) {
    let mut c = Connection {
        stream,
        inner,
        framer: Framer::new(),
        buf: Box::new([0u8; MAX_PACKAGE_LEN]),
        output: None,
        input: None,
        next_recipe_id: 1,
        started: false,
        next_tick: Instant::now(),
        log: SessionLog::default(),
        session,
    };
    let _ = c.stream.set_nodelay(true);
    let result = c.run();
    if let Err(e) = result {
        tracing::debug!(error = %e, "fake RTDE connection ended");
    }
    c.publish_log();
}

impl Connection {
    fn publish_log(&self) {
        let mut sessions = super::lock(&self.inner.sessions);
        if let Some(slot) = sessions.get_mut(self.session) {
            *slot = self.log.clone();
        }
    }

    /// Before `S`: blocking reads with a 10 ms timeout. While streaming: the loop sleeps to
    /// each tick (`nanosleep` is precise; a socket read timeout is rounded to the kernel's
    /// jiffies and would pace the stream at ~100 Hz), sends the state, then drains whatever
    /// the client sent with non-blocking reads (writes stay blocking, so a package is never
    /// cut).
    fn run(&mut self) -> io::Result<()> {
        self.stream.set_read_timeout(Some(Duration::from_millis(10)))?;
        loop {
            if self.inner.stopping.load(Ordering::Acquire) {
                return Ok(());
            }
            let streaming = self.started && self.output.is_some();
            if let Some(period) = self.output.as_ref().map(|o| o.period)
                && streaming
            {
                let now = Instant::now();
                if now < self.next_tick {
                    std::thread::sleep(self.next_tick - now);
                }
                let now = Instant::now();
                if !self.inner.stalled.load(Ordering::Acquire) {
                    self.send_state(now)?;
                }
                self.next_tick += period;
                if self.next_tick + period < now {
                    self.next_tick = now + period; // fell behind by more than a period: no burst
                }
            }
            loop {
                let got = if streaming {
                    read_nonblocking(&self.stream, self.framer.spare())
                } else {
                    self.stream.read(self.framer.spare())
                };
                match got {
                    Ok(0) => return Ok(()),
                    Ok(n) => self.framer.filled(n),
                    Err(e) if matches!(e.kind(), io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut) => break,
                    Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                    Err(e) => return Err(e),
                }
                if !streaming {
                    break;
                }
            }
            while let Some(n) = self.framer.next().map_err(io::Error::other)? {
                let package = self.framer.package(n).to_vec();
                self.framer.consume(n);
                self.handle(&package)?;
                if package.get(2) != Some(&PackageType::Data.byte()) {
                    self.publish_log();
                }
            }
        }
    }

    fn send(&mut self, package: Package<'_>) -> io::Result<()> {
        let n = package.encode(&mut self.buf[..]).map_err(io::Error::other)?;
        self.stream.write_all(&self.buf[..n])
    }

    fn send_state(&mut self, now: Instant) -> io::Result<()> {
        let Some(out) = &self.output else { return Ok(()) };
        let state = {
            let mut sim = super::lock(&self.inner.sim);
            sim.update(now);
            sim.state(now)
        };
        let mut w = Writer::new(&mut self.buf[..], PackageType::Data).map_err(io::Error::other)?;
        w.put(&[out.recipe.id()]).map_err(io::Error::other)?;
        for var in &out.vars {
            let n = var.value(&state).encode(w.rest()).map_err(io::Error::other)?;
            w.advance(n).map_err(io::Error::other)?;
        }
        let len = w.finish().map_err(io::Error::other)?;
        self.stream.write_all(&self.buf[..len])?;
        self.log.data_packages_sent += 1;
        Ok(())
    }

    fn handle(&mut self, bytes: &[u8]) -> io::Result<()> {
        let package = Package::decode(bytes, Direction::ClientToController).map_err(io::Error::other)?;
        match package {
            Package::RequestProtocolVersion { version } => {
                self.log.protocol_version = Some(version);
                self.send(Package::ProtocolVersionAnswer { accepted: version == 2 })
            }
            Package::GetUrControlVersion => {
                self.log.asked_version = true;
                self.send(Package::UrControlVersion(self.inner.config.version))
            }
            Package::SetupOutputs { frequency_hz, names } => {
                let names: Vec<String> = split_list(names).map(str::to_owned).collect();
                let missing = &self.inner.config.missing_outputs;
                let vars: Vec<Option<OutputVar>> =
                    names.iter().map(|n| if missing.contains(n) { None } else { OutputVar::from_name(n) }).collect();
                let types: Vec<&str> = vars.iter().map(|v| v.map_or("NOT_FOUND", |v| v.ty().name())).collect();
                self.log.output_names = names;
                self.log.output_frequency_hz = Some(frequency_hz);
                let types_text = types.join(",");
                if vars.iter().any(Option::is_none) {
                    return self.send(Package::SetupOutputsAnswer { recipe_id: 0, types: &types_text });
                }
                let vars: Vec<OutputVar> = vars.into_iter().flatten().collect();
                let tys: Vec<VariableType> = vars.iter().map(|v| v.ty()).collect();
                let id = self.next_recipe_id;
                self.next_recipe_id = self.next_recipe_id.wrapping_add(1).max(1);
                let recipe = Recipe::from_types(id, &tys).map_err(io::Error::other)?;
                let max = self.inner.config.version.max_frequency_hz();
                let hz = if frequency_hz > 0.0 { frequency_hz.min(max) } else { max };
                self.output = Some(Output { recipe, vars, period: Duration::from_secs_f64(1.0 / hz) });
                self.send(Package::SetupOutputsAnswer { recipe_id: id, types: &types_text })
            }
            Package::SetupInputs { names } => {
                let names: Vec<String> = split_list(names).map(str::to_owned).collect();
                let in_use = &self.inner.config.inputs_in_use;
                let types: Vec<Option<&str>> = names
                    .iter()
                    .map(|n| {
                        if in_use.iter().any(|u| u == n) {
                            Some("IN_USE")
                        } else {
                            input_type(n).map(VariableType::name)
                        }
                    })
                    .collect();
                let text: Vec<&str> = types.iter().map(|t| t.unwrap_or("NOT_FOUND")).collect();
                let text = text.join(",");
                let refused = types.iter().any(|t| matches!(t, None | Some("IN_USE")));
                self.log.input_names = names.clone();
                if refused {
                    return self.send(Package::SetupInputsAnswer { recipe_id: 0, types: &text });
                }
                let tys: Vec<VariableType> = names.iter().filter_map(|n| input_type(n)).collect();
                let id = self.next_recipe_id;
                self.next_recipe_id = self.next_recipe_id.wrapping_add(1).max(1);
                let recipe = Recipe::from_types(id, &tys).map_err(io::Error::other)?;
                let is_cell_recipe = names.iter().map(String::as_str).eq(INPUT_NAMES.iter().copied());
                self.input = Some((recipe, is_cell_recipe));
                self.send(Package::SetupInputsAnswer { recipe_id: id, types: &text })
            }
            Package::Start => {
                let ok = self.output.is_some();
                self.started = ok;
                self.log.started = ok;
                self.next_tick = Instant::now();
                self.send(Package::StartAnswer { accepted: ok })
            }
            Package::Pause => {
                self.started = false;
                self.log.paused = true;
                self.send(Package::PauseAnswer { accepted: true })
            }
            Package::Data { recipe_id, payload } => {
                let Some((recipe, is_cell)) = &self.input else { return Ok(()) };
                let payload = recipe.check(recipe_id, payload).map_err(io::Error::other)?;
                if *is_cell && let Some(command) = Command::decode(recipe, payload).map_err(io::Error::other)? {
                    super::lock(&self.inner.sim).command(&command);
                    super::lock(&self.inner.commands).push(command);
                }
                self.log.input_packages += 1;
                Ok(())
            }
            Package::TextMessage { message, .. } => {
                tracing::info!(message, "fake RTDE: text message from the client");
                Ok(())
            }
            other => Err(io::Error::other(format!("controller-side package {:?} from a client", other.kind()))),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn output_names_map_to_the_controller_types() {
        assert_eq!(OutputVar::from_name("actual_TCP_pose").map(OutputVar::ty), Some(VariableType::Vector6d));
        assert_eq!(OutputVar::from_name("runtime_state").map(OutputVar::ty), Some(VariableType::Uint32));
        assert_eq!(OutputVar::from_name("output_int_register_47"), Some(OutputVar::OutputInt(47)));
        assert_eq!(OutputVar::from_name("output_int_register_48"), None);
        assert_eq!(OutputVar::from_name("actual_tcp_pose"), None, "names are case-sensitive");
        assert_eq!(OutputVar::from_name("joint_mode").map(OutputVar::ty), Some(VariableType::Vector6Int32));
        assert_eq!(OutputVar::from_name("payload_cog").map(OutputVar::ty), Some(VariableType::Vector3d));
        assert_eq!(input_type("input_double_register_5"), Some(VariableType::Double));
        assert_eq!(input_type("input_bit_register_64"), None);
    }
}
