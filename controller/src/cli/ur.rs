//! `hpsg ur …`: bring-up of a UR controller for integrators, one JSON object on stdout per
//! command, exit code 2 with a clear message on any failure.
//!
//! * `hpsg ur state --host H [--rtde-port 30004] [--frequency F]`: one RTDE state package
//!   (output recipe only: nothing is written to the controller's registers);
//! * `hpsg ur dashboard --host H [--port 29999] CMD…`: one dashboard command, its reply
//!   typed (`robotmode` gives a robot mode, `unlock-protective-stop` success or the
//!   controller's refusal, …). `raw TEXT…` sends any other line and prints the reply line.

use anyhow::Context;
use clap::{Args, Subcommand};
use hpsg_hal::ur::dashboard::DASHBOARD_PORT;
use hpsg_hal::ur::{DashboardClient, RobotMode, RtdeClient, RtdeConfig, RuntimeState, SafetyMode};
use serde::Serialize;
use std::process::ExitCode;
use std::time::Duration;

#[derive(Debug, Subcommand)]
pub enum UrCmd {
    /// Print one RTDE state (joints, TCP pose, modes, controller version) as JSON.
    State(StateArgs),
    /// Send one dashboard command (port 29999) and print its typed reply as JSON.
    Dashboard(DashboardArgs),
}

#[derive(Debug, Args)]
pub struct StateArgs {
    /// Controller address (IP or host name).
    #[arg(long)]
    pub host: String,
    /// RTDE port.
    #[arg(long, default_value_t = hpsg_hal::ur::client::RTDE_PORT)]
    pub rtde_port: u16,
    /// Output frequency (Hz); default: the controller's maximum (500 e-Series, 125 CB).
    #[arg(long)]
    pub frequency: Option<f64>,
    /// Longest wait for the connection and for the first state package (s).
    #[arg(long, default_value_t = 2.0)]
    pub timeout_s: f64,
}

#[derive(Debug, Args)]
pub struct DashboardArgs {
    /// Controller address (IP or host name).
    #[arg(long)]
    pub host: String,
    /// Dashboard port.
    #[arg(long, default_value_t = DASHBOARD_PORT)]
    pub port: u16,
    /// Longest wait for the connection and for each reply (s).
    #[arg(long, default_value_t = 2.0)]
    pub timeout_s: f64,
    #[command(subcommand)]
    pub command: DashboardCmd,
}

/// The dashboard commands the cell uses, each with a typed reply.
#[derive(Debug, Clone, Subcommand)]
pub enum DashboardCmd {
    /// `robotmode`.
    Robotmode,
    /// `safetymode`.
    Safetymode,
    /// `is in remote control`.
    IsInRemoteControl,
    /// `power on`.
    PowerOn,
    /// `brake release`.
    BrakeRelease,
    /// `unlock protective stop` (refused by the controller within 5 s of the stop).
    UnlockProtectiveStop,
    /// `close safety popup`.
    CloseSafetyPopup,
    /// Any other command line (`raw load my.urp`): the reply line, untyped.
    Raw {
        #[arg(required = true, trailing_var_arg = true, allow_hyphen_values = true)]
        words: Vec<String>,
    },
}

/// A mode as its controller name (absent for a code this build does not know) and code.
#[derive(Debug, Serialize)]
struct ModeJson {
    name: Option<&'static str>,
    code: i64,
}

impl From<RobotMode> for ModeJson {
    fn from(m: RobotMode) -> Self {
        Self { name: m.name(), code: i64::from(m.rtde_value()) }
    }
}
impl From<SafetyMode> for ModeJson {
    fn from(m: SafetyMode) -> Self {
        Self { name: m.name(), code: i64::from(m.rtde_value()) }
    }
}

#[derive(Debug, Serialize)]
struct VersionJson {
    major: u32,
    minor: u32,
    bugfix: u32,
    build: u32,
}

#[derive(Debug, Serialize)]
struct StateJson {
    host: String,
    rtde_port: u16,
    controller_version: VersionJson,
    frequency_hz: f64,
    timestamp_s: f64,
    /// Joint positions (rad), base to wrist 3.
    actual_q: [f64; 6],
    /// Joint velocities (rad/s).
    actual_qd: [f64; 6],
    /// TCP pose in the base frame: x, y, z (m), rotation vector (rad).
    actual_tcp_pose: [f64; 6],
    target_q: [f64; 6],
    robot_mode: ModeJson,
    safety_mode: ModeJson,
    /// `true` when the safety mode stops motion (protective stop, emergency stop, …).
    safety_stops_motion: bool,
    runtime_state: RuntimeStateJson,
}

#[derive(Debug, Serialize)]
struct RuntimeStateJson {
    name: &'static str,
    code: u32,
}

impl From<RuntimeState> for RuntimeStateJson {
    fn from(r: RuntimeState) -> Self {
        let name = match r {
            RuntimeState::Stopping => "stopping",
            RuntimeState::Stopped => "stopped",
            RuntimeState::Playing => "playing",
            RuntimeState::Pausing => "pausing",
            RuntimeState::Paused => "paused",
            RuntimeState::Resuming => "resuming",
            RuntimeState::Unknown(_) => "unknown",
        };
        Self { name, code: r.rtde_value() }
    }
}

/// The typed reply of one dashboard command.
#[derive(Debug, Serialize)]
#[serde(tag = "command", rename_all = "snake_case")]
enum DashboardReply {
    Robotmode { robot_mode: ModeJson },
    Safetymode { safety_mode: ModeJson, stops_motion: bool },
    IsInRemoteControl { remote_control: bool },
    PowerOn { ok: bool },
    BrakeRelease { ok: bool },
    UnlockProtectiveStop { ok: bool },
    CloseSafetyPopup { ok: bool },
    Raw { line: String, reply: String },
}

fn timeout(s: f64, flag: &str) -> anyhow::Result<Duration> {
    anyhow::ensure!(s.is_finite() && s > 0.0, "{flag} must be a positive number of seconds, got {s}");
    Ok(Duration::from_secs_f64(s))
}

fn state(a: StateArgs) -> anyhow::Result<ExitCode> {
    if let Some(f) = a.frequency {
        anyhow::ensure!(f.is_finite() && f > 0.0 && f <= 500.0, "--frequency must be in (0, 500] Hz, got {f}");
    }
    let wait = timeout(a.timeout_s, "--timeout-s")?;
    let config = RtdeConfig {
        port: a.rtde_port,
        connect_timeout: wait,
        io_timeout: wait,
        frequency_hz: a.frequency,
        // Read only: the motion script's input registers are left alone.
        inputs: false,
        ..RtdeConfig::new(a.host.clone())
    };
    let client =
        RtdeClient::connect(&config).with_context(|| format!("connecting to RTDE at {}:{}", a.host, a.rtde_port))?;
    let sample = client.wait_sample(None, wait).with_context(|| format!("reading a state from {}", a.host))?;
    let s = sample.state;
    let p = s.base_from_tcp;
    let v = client.controller_version();
    let out = StateJson {
        host: a.host,
        rtde_port: a.rtde_port,
        controller_version: VersionJson { major: v.major, minor: v.minor, bugfix: v.bugfix, build: v.build },
        frequency_hz: client.frequency_hz(),
        timestamp_s: s.timestamp_s,
        actual_q: s.actual_q_rad,
        actual_qd: s.actual_qd_rad_s,
        actual_tcp_pose: [p.x, p.y, p.z, p.rx, p.ry, p.rz],
        target_q: s.target_q_rad,
        robot_mode: s.robot_mode.into(),
        safety_mode: s.safety_mode.into(),
        safety_stops_motion: s.safety_mode.stops_motion(),
        runtime_state: s.runtime_state.into(),
    };
    println!("{}", serde_json::to_string_pretty(&out)?);
    Ok(ExitCode::SUCCESS)
}

fn dashboard(a: DashboardArgs) -> anyhow::Result<ExitCode> {
    let wait = timeout(a.timeout_s, "--timeout-s")?;
    let mut d = DashboardClient::connect(&a.host, a.port, wait)
        .with_context(|| format!("connecting to the dashboard at {}:{}", a.host, a.port))?;
    let what = |c: &str| format!("dashboard `{c}` on {}:{}", a.host, a.port);
    let reply = match a.command {
        DashboardCmd::Robotmode => {
            DashboardReply::Robotmode { robot_mode: d.robot_mode().with_context(|| what("robotmode"))?.into() }
        }
        DashboardCmd::Safetymode => {
            let mode = d.safety_mode().with_context(|| what("safetymode"))?;
            DashboardReply::Safetymode { safety_mode: mode.into(), stops_motion: mode.stops_motion() }
        }
        DashboardCmd::IsInRemoteControl => DashboardReply::IsInRemoteControl {
            remote_control: d.is_in_remote_control().with_context(|| what("is in remote control"))?,
        },
        DashboardCmd::PowerOn => {
            d.power_on().with_context(|| what("power on"))?;
            DashboardReply::PowerOn { ok: true }
        }
        DashboardCmd::BrakeRelease => {
            d.brake_release().with_context(|| what("brake release"))?;
            DashboardReply::BrakeRelease { ok: true }
        }
        DashboardCmd::UnlockProtectiveStop => {
            d.unlock_protective_stop().with_context(|| what("unlock protective stop"))?;
            DashboardReply::UnlockProtectiveStop { ok: true }
        }
        DashboardCmd::CloseSafetyPopup => {
            d.close_safety_popup().with_context(|| what("close safety popup"))?;
            DashboardReply::CloseSafetyPopup { ok: true }
        }
        DashboardCmd::Raw { words } => {
            let line = words.join(" ");
            anyhow::ensure!(!line.contains('\n'), "a dashboard command is one line");
            let reply = d.command(&line).with_context(|| what(&line))?;
            DashboardReply::Raw { line, reply }
        }
    };
    println!("{}", serde_json::to_string_pretty(&reply)?);
    Ok(ExitCode::SUCCESS)
}

pub fn run(cmd: UrCmd) -> anyhow::Result<ExitCode> {
    match cmd {
        UrCmd::State(a) => state(a),
        UrCmd::Dashboard(a) => dashboard(a),
    }
}
