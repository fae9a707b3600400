//! `[device] kind = "real"`: the UR arm (`[device.arm]`) and the Robotiq 2F-85
//! (`[device.gripper]`) of a real cell, typed at parse time.
//!
//! Every value that has a valid range is a type that refuses the others while the file
//! is parsed ([`FrequencyHz`], [`Seconds`], [`UnitId`], [`TcpPort`]), so a loaded
//! cell cannot hold an out-of-range value and the error names the key. The grasp's speeds
//! and forces stay in `[motion]` (shared with the simulated cell); `[device.arm.limits]`
//! caps them for this arm, checked against `[motion]` when the file loads.

use hpsg_hal::arm::{ArmError, MotionLimits};
use hpsg_hal::geometry::UrPose;
use hpsg_hal::robotiq::Robotiq2f85Config;
use hpsg_hal::ur::{RtdeConfig, UrArmConfig};
use serde::{Deserialize, Serialize};
use std::time::Duration;

/// A real cell's devices.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RealDeviceConfig {
    pub arm: UrDeviceConfig,
    pub gripper: GripperDeviceConfig,
}

/// The UR controller.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UrDeviceConfig {
    /// The controller's address (IP or host name).
    pub host: Host,
    #[serde(default = "default_rtde_port")]
    pub rtde_port: TcpPort,
    #[serde(default = "default_script_port")]
    pub script_port: TcpPort,
    #[serde(default = "default_dashboard_port")]
    pub dashboard_port: TcpPort,
    /// RTDE output frequency; absent: the controller's maximum (500 Hz e-Series, 125 Hz
    /// CB-series).
    #[serde(default)]
    pub frequency_hz: Option<FrequencyHz>,
    /// Periods without an RTDE data package before the watchdog stops the cell (3..=25;
    /// 3 = 6 ms at 500 Hz). Raise it only on a controller PC that cannot keep the pace.
    #[serde(default = "default_watchdog_periods")]
    pub watchdog_periods: WatchdogPeriods,
    /// The active TCP in the flange frame (m, rotation vector rad): the gripper's fingertip
    /// centre. Set on the controller by the motion script.
    pub flange_from_tcp: UrPose,
    /// The cell may unlock a protective stop through the dashboard (after the
    /// controller's 5 s). Off: a protective stop ends the run; unlock it on the pendant.
    #[serde(default)]
    pub allow_unlock_protective_stop: bool,
    /// Longest motion before the arm stops it.
    #[serde(default = "default_motion_timeout")]
    pub motion_timeout_s: Seconds,
    /// Longest wait for the motion script to acknowledge a command.
    #[serde(default = "default_ack_timeout")]
    pub ack_timeout_s: Seconds,
    /// Deceleration of the `stopj` that ends a motion early (rad/s²).
    #[serde(default = "default_stop_deceleration")]
    pub stop_deceleration_rad_s2: f64,
    /// The fastest this cell may move: every `[motion]` profile must stay within it.
    #[serde(default = "ur5e_max")]
    pub limits: MotionLimits,
}

/// The 2F-85 on its RS-485 adapter.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GripperDeviceConfig {
    /// Serial port (`/dev/ttyUSB0`; better a `/dev/serial/by-id/…` path).
    pub port: SerialPath,
    /// Modbus unit id (9 on a 2F-85 as shipped).
    #[serde(default = "default_unit_id")]
    pub unit_id: UnitId,
    /// Longest activation (the fingers travel the stroke).
    #[serde(default = "default_activation_timeout")]
    pub activation_timeout_s: Seconds,
    /// Longest finger motion.
    #[serde(default = "default_gripper_motion_timeout")]
    pub motion_timeout_s: Seconds,
}

fn ur5e_max() -> MotionLimits {
    MotionLimits::UR5E_MAX
}
fn default_rtde_port() -> TcpPort {
    TcpPort(hpsg_hal::ur::client::RTDE_PORT)
}
fn default_script_port() -> TcpPort {
    TcpPort(hpsg_hal::ur::script::SCRIPT_PORT)
}
fn default_dashboard_port() -> TcpPort {
    TcpPort(hpsg_hal::ur::dashboard::DASHBOARD_PORT)
}
fn default_watchdog_periods() -> WatchdogPeriods {
    WatchdogPeriods(3)
}
fn default_motion_timeout() -> Seconds {
    Seconds(30.0)
}
fn default_ack_timeout() -> Seconds {
    Seconds(1.0)
}
fn default_stop_deceleration() -> f64 {
    4.0
}
fn default_unit_id() -> UnitId {
    UnitId(hpsg_hal::robotiq::registers::UNIT_ID)
}
fn default_activation_timeout() -> Seconds {
    Seconds(10.0)
}
fn default_gripper_motion_timeout() -> Seconds {
    Seconds(6.0)
}

/// A non-empty host name or address without spaces.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct Host(String);

impl TryFrom<String> for Host {
    type Error = String;
    fn try_from(s: String) -> Result<Self, String> {
        if s.is_empty() || s.chars().any(char::is_whitespace) {
            return Err(format!("host {s:?} must be a non-empty address without spaces"));
        }
        Ok(Self(s))
    }
}
impl From<Host> for String {
    fn from(h: Host) -> Self {
        h.0
    }
}
impl Host {
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

/// A serial port path: absolute.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct SerialPath(String);

impl TryFrom<String> for SerialPath {
    type Error = String;
    fn try_from(s: String) -> Result<Self, String> {
        if !s.starts_with('/') {
            return Err(format!("serial port {s:?} must be an absolute path such as /dev/ttyUSB0"));
        }
        Ok(Self(s))
    }
}
impl From<SerialPath> for String {
    fn from(p: SerialPath) -> Self {
        p.0
    }
}
impl SerialPath {
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

/// An RTDE output frequency: (0, 500] Hz (the controller refuses more than its maximum,
/// 125 Hz on CB-series, at the handshake).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "f64", into = "f64")]
pub struct FrequencyHz(f64);

impl TryFrom<f64> for FrequencyHz {
    type Error = String;
    fn try_from(hz: f64) -> Result<Self, String> {
        if !(hz.is_finite() && hz > 0.0 && hz <= 500.0) {
            return Err(format!("frequency_hz {hz} is outside (0, 500] (500 on e-Series, 125 on CB-series)"));
        }
        Ok(Self(hz))
    }
}
impl From<FrequencyHz> for f64 {
    fn from(f: FrequencyHz) -> Self {
        f.0
    }
}

/// The RTDE watchdog's limit in output periods: 3..=25.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "i64", into = "u32")]
pub struct WatchdogPeriods(u32);

impl TryFrom<i64> for WatchdogPeriods {
    type Error = String;
    fn try_from(n: i64) -> Result<Self, String> {
        match u32::try_from(n) {
            Ok(n) if (3..=25).contains(&n) => Ok(Self(n)),
            _ => Err(format!("watchdog_periods {n} is outside 3..=25")),
        }
    }
}
impl From<WatchdogPeriods> for u32 {
    fn from(w: WatchdogPeriods) -> Self {
        w.0
    }
}

/// A TCP port: 1..=65535.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "i64", into = "u16")]
pub struct TcpPort(u16);

impl TryFrom<i64> for TcpPort {
    type Error = String;
    fn try_from(p: i64) -> Result<Self, String> {
        match u16::try_from(p) {
            Ok(port) if port > 0 => Ok(Self(port)),
            _ => Err(format!("TCP port {p} is outside 1..=65535")),
        }
    }
}
impl From<TcpPort> for u16 {
    fn from(p: TcpPort) -> Self {
        p.0
    }
}
impl TcpPort {
    pub fn get(self) -> u16 {
        self.0
    }
}

/// A positive, finite duration in seconds (at most a day).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "f64", into = "f64")]
pub struct Seconds(f64);

impl TryFrom<f64> for Seconds {
    type Error = String;
    fn try_from(s: f64) -> Result<Self, String> {
        if !(s.is_finite() && s > 0.0 && s <= 86_400.0) {
            return Err(format!("a duration of {s} s must be positive and finite"));
        }
        Ok(Self(s))
    }
}
impl From<Seconds> for f64 {
    fn from(s: Seconds) -> Self {
        s.0
    }
}
impl Seconds {
    pub fn duration(self) -> Duration {
        Duration::from_secs_f64(self.0)
    }
}

/// A Modbus RTU unit id: 1..=247.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "u8", into = "u8")]
pub struct UnitId(u8);

impl TryFrom<u8> for UnitId {
    type Error = String;
    fn try_from(id: u8) -> Result<Self, String> {
        if !(1..=247).contains(&id) {
            return Err(format!("unit_id {id} is outside the Modbus range 1..=247 (a 2F-85 ships as 9)"));
        }
        Ok(Self(id))
    }
}
impl From<UnitId> for u8 {
    fn from(u: UnitId) -> Self {
        u.0
    }
}

impl UrDeviceConfig {
    /// The driver's configuration.
    pub fn arm_config(&self) -> UrArmConfig {
        UrArmConfig {
            rtde: RtdeConfig {
                port: self.rtde_port.get(),
                frequency_hz: self.frequency_hz.map(f64::from),
                watchdog_periods: self.watchdog_periods.into(),
                ..RtdeConfig::new(self.host.as_str())
            },
            script_port: self.script_port.get(),
            dashboard_port: Some(self.dashboard_port.get()),
            flange_from_tcp: self.flange_from_tcp,
            motion_timeout: self.motion_timeout_s.duration(),
            ack_timeout: self.ack_timeout_s.duration(),
            stop_deceleration_rad_s2: self.stop_deceleration_rad_s2,
            allow_unlock_protective_stop: self.allow_unlock_protective_stop,
            ..UrArmConfig::new(self.host.as_str())
        }
    }

    /// Checks what the types cannot: the stop deceleration, the limits against the UR5e's
    /// maxima, and each of `[motion]`'s profiles (`named`) against the limits.
    pub fn check(&self, named: &[(&str, MotionLimits)]) -> Result<(), String> {
        let d = self.stop_deceleration_rad_s2;
        if !(d.is_finite() && d > 0.0 && d <= 40.0) {
            return Err(format!("device.arm.stop_deceleration_rad_s2 {d} must be in (0, 40]"));
        }
        let p = self.flange_from_tcp;
        if ![p.x, p.y, p.z, p.rx, p.ry, p.rz].iter().all(|v| v.is_finite()) || p.x.hypot(p.y).hypot(p.z) > 0.5 {
            return Err("device.arm.flange_from_tcp must be finite and within 0.5 m of the flange".into());
        }
        let max = MotionLimits::UR5E_MAX;
        exceeds("device.arm.limits", &self.limits, "the UR5e's maxima", &max)?;
        for (name, profile) in named {
            exceeds(&format!("motion.{name}"), profile, "device.arm.limits", &self.limits)?;
        }
        Ok(())
    }
}

fn exceeds(what: &str, l: &MotionLimits, cap_name: &str, cap: &MotionLimits) -> Result<(), String> {
    l.validate_within(cap).map_err(|e| match e {
        ArmError::InvalidLimits { what: key, value, max } => {
            format!("{what}.{key} = {value} must be positive and at most {max} ({cap_name})")
        }
        other => format!("{what}: {other}"),
    })
}

impl GripperDeviceConfig {
    /// The driver's configuration.
    pub fn gripper_config(&self) -> Robotiq2f85Config {
        Robotiq2f85Config {
            unit_id: self.unit_id.into(),
            activation_timeout: self.activation_timeout_s.duration(),
            motion_timeout: self.motion_timeout_s.duration(),
            ..Robotiq2f85Config::new(self.port.as_str())
        }
    }
}

#[cfg(test)]
mod tests {
    use crate::config::test_cell::{shipped, write_cell};
    use crate::config::{CellConfig, DeviceConfig};

    /// The shipped real cell, pointed at stand-in files.
    fn good() -> String {
        shipped(include_str!("../../../cells/ur5e.toml"), "../calib/cells/ur5e.toml")
    }

    #[test]
    fn the_shipped_real_cell_parses_into_the_drivers_configs() {
        let dir = tempfile::tempdir().unwrap();
        let cfg = CellConfig::load(&write_cell(dir.path(), &good())).unwrap();
        let DeviceConfig::Real(real) = &cfg.file.device else { panic!("not a real cell: {:?}", cfg.file.device) };
        let arm = real.arm.arm_config();
        assert_eq!((arm.rtde.host.as_str(), arm.rtde.port), ("192.168.56.101", 30004));
        assert_eq!((arm.script_port, arm.dashboard_port), (30002, Some(29999)));
        assert_eq!(arm.rtde.frequency_hz, Some(500.0));
        assert!((arm.flange_from_tcp.z - 0.174).abs() < 1e-12);
        assert!(!arm.allow_unlock_protective_stop, "unlocking must be opt-in");
        assert!(arm.rtde.inputs, "the arm needs the command registers");
        assert_eq!(arm.rtde.watchdog_periods, 3);
        let g = real.gripper.gripper_config();
        assert_eq!((g.port.as_str(), g.unit_id), ("/dev/ttyUSB0", 9));
        assert_eq!(g.activation_timeout, std::time::Duration::from_secs(10));

        // Defaults: only host, TCP and port are required.
        let arm_section =
            good().split("[device.arm]").nth(1).unwrap().split("[device.gripper]").next().unwrap().to_string();
        let minimal = good()
            .replace(
                &arm_section,
                "\nhost = \"ur\"\nflange_from_tcp = { x = 0.0, y = 0.0, z = 0.1, rx = 0.0, ry = 0.0, rz = 0.0 }\n\n",
            )
            .replace("unit_id = 9\n", "")
            .replace("activation_timeout_s = 10.0\n", "");
        let cfg = CellConfig::load(&write_cell(dir.path(), &minimal)).unwrap();
        let DeviceConfig::Real(real) = &cfg.file.device else { panic!("not real") };
        let arm = real.arm.arm_config();
        assert_eq!((arm.rtde.port, arm.script_port, arm.rtde.frequency_hz), (30004, 30002, None));
        assert!(!arm.allow_unlock_protective_stop);
        assert_eq!(real.gripper.gripper_config().unit_id, 9);
    }

    #[test]
    fn bad_real_cells_say_which_key_is_wrong() {
        let dir = tempfile::tempdir().unwrap();
        let g = good();
        let cases = [
            (g.replace("frequency_hz = 500.0", "frequency_hz = 1000.0"), "frequency_hz 1000 is outside (0, 500]"),
            (g.replace("watchdog_periods = 3", "watchdog_periods = 1"), "watchdog_periods 1 is outside 3..=25"),
            (g.replace("unit_id = 9", "unit_id = 0"), "unit_id 0 is outside the Modbus range"),
            (g.replace("rtde_port = 30004", "rtde_port = 0"), "TCP port 0 is outside 1..=65535"),
            (g.replace("rtde_port = 30004", "rtde_port = 70000"), "TCP port 70000 is outside"),
            (g.replace("host = \"192.168.56.101\"", "host = \"\""), "must be a non-empty address"),
            (g.replace("port = \"/dev/ttyUSB0\"", "port = \"ttyUSB0\""), "must be an absolute path"),
            (g.replace("motion_timeout_s = 30.0", "motion_timeout_s = -1.0"), "must be positive and finite"),
            (g.replace("unit_id = 9", "unit_id = 9\nbaud = 9600"), "unknown field `baud`"),
            (g.replace("allow_unlock_protective_stop = false", "allow_unlock = true"), "unknown field `allow_unlock`"),
            (g.replace("[device.gripper]", "[device.grip]"), "unknown field `grip`"),
            (g.replace("kind = \"real\"", "kind = \"ur\""), "unknown variant `ur`"),
            (g.replace("z = 0.174", "z = 1.5"), "flange_from_tcp must be finite and within 0.5 m"),
            // [motion] faster than this arm's limits: named with the limit it breaks.
            (
                g.replace("limits = { joint_speed_rad_s = 1.5", "limits = { joint_speed_rad_s = 1.0"),
                "motion.transit.joint_speed_rad_s = 1.5",
            ),
            (
                g.replace("limits = { joint_speed_rad_s = 1.5", "limits = { joint_speed_rad_s = 9.0"),
                "device.arm.limits.joint_speed_rad_s = 9",
            ),
            (g.replace("stop_deceleration_rad_s2 = 4.0", "stop_deceleration_rad_s2 = 0.0"), "stop_deceleration_rad_s2"),
        ];
        for (body, needle) in cases {
            assert_ne!(body, g, "case {needle:?} changed nothing");
            let err = format!("{:#}", CellConfig::load(&write_cell(dir.path(), &body)).unwrap_err());
            assert!(err.contains(needle), "expected {needle:?} in: {err}");
        }
        let missing = g.replace("host = \"192.168.56.101\"\n", "");
        let err = format!("{:#}", CellConfig::load(&write_cell(dir.path(), &missing)).unwrap_err());
        assert!(err.contains("missing field `host`"), "{err}");
    }
}
