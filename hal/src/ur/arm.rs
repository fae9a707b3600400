//! [`UrArm`]: the [`Arm`] of the real UR5e: the RTDE link ([`RtdeClient`]), the motion script
//! ([`crate::ur::script::motion_program`], uploaded on connect) and, optionally, the
//! dashboard for unlocking protective stops.
//!
//! Every command gets a new sequence number; a motion is confirmed by the controller's
//! state only: the script's acknowledged sequence must equal the command's and its status
//! must say done (or contact stop, or refused). Nothing sleeps for a motion's duration.
//!
//! * a protective (or any motion-stopping) safety mode during a motion is
//!   [`ArmError::ProtectiveStop`], latched until [`Arm::clear_protective_stop`];
//! * a link fault (watchdog, lost connection) is [`ArmError::Communication`]; the link has
//!   already sent its one `stopj` and refuses every later command;
//! * a motion that outlasts [`UrArmConfig::motion_timeout`] is stopped (`stopj`) and is
//!   [`ArmError::Timeout`];
//! * [`Arm::stop`] sends `stopj` and waits for its acknowledgement;
//! * the cell never unlocks a protective stop unless [`UrArmConfig::allow_unlock_protective_stop`]
//!   (from the cell file) says so, and then only through the dashboard (asking again while
//!   the controller refuses, for up to [`UrArmConfig::unlock_wait`]).

use super::client::{RtdeClient, RtdeConfig, RtdeError};
use super::command::{Command, CommandKind, ScriptStatus};
use super::dashboard::{DashboardClient, DashboardError};
use super::fault::UrFault;
use super::modes::RuntimeState;
use super::script::{self, SCRIPT_PORT};
use super::state::{Sample, UrState};
use crate::arm::{Arm, ArmError, ArmState, MoveEnd, MoveOptions, MoveReport, ProtectiveStop, ProtectiveStopCause};
use crate::geometry::{Pose, UrPose};
use crate::kinematics::{Joints, UrParams};
use std::time::{Duration, Instant};

/// How the arm runs.
#[derive(Debug, Clone, PartialEq)]
pub struct UrArmConfig {
    pub rtde: RtdeConfig,
    /// The controller's script port (30002).
    pub script_port: u16,
    /// The dashboard port (29999); `None`: no dashboard (protective stops cannot be
    /// unlocked from the cell).
    pub dashboard_port: Option<u16>,
    /// The active TCP, set on the controller by the motion script.
    pub flange_from_tcp: UrPose,
    /// Longest motion before the arm stops it.
    pub motion_timeout: Duration,
    /// Longest wait for the script to acknowledge a command.
    pub ack_timeout: Duration,
    /// Deceleration of `stopj` (rad/s²).
    pub stop_deceleration_rad_s2: f64,
    /// The cell file allows unlocking a protective stop (through the dashboard).
    pub allow_unlock_protective_stop: bool,
    /// How long an allowed unlock keeps asking while the controller refuses (a UR refuses
    /// within 5 s of the stop); the request is repeated every [`UNLOCK_RETRY`].
    pub unlock_wait: Duration,
}

/// Interval between `unlock protective stop` requests while the controller refuses.
pub const UNLOCK_RETRY: Duration = Duration::from_millis(250);

impl UrArmConfig {
    /// Defaults for `host`: standard ports, no TCP offset, 30 s motions, 1 s acks, stopj at
    /// 4 rad/s², no unlocking (when allowed: asking for up to 6 s).
    pub fn new(host: impl Into<String>) -> Self {
        Self {
            rtde: RtdeConfig::new(host),
            script_port: SCRIPT_PORT,
            dashboard_port: Some(super::dashboard::DASHBOARD_PORT),
            flange_from_tcp: UrPose::default(),
            motion_timeout: Duration::from_secs(30),
            ack_timeout: Duration::from_secs(1),
            stop_deceleration_rad_s2: 4.0,
            allow_unlock_protective_stop: false,
            unlock_wait: Duration::from_secs(6),
        }
    }
}

fn comm(e: impl std::fmt::Display) -> ArmError {
    ArmError::Communication(e.to_string())
}

/// The real arm.
pub struct UrArm {
    client: RtdeClient,
    config: UrArmConfig,
    flange_from_tcp: Pose,
    params: UrParams,
    sequence: i32,
    latched: Option<ProtectiveStop>,
    epoch: Instant,
}

impl UrArm {
    /// Connects RTDE, uploads the motion script and waits until it runs.
    pub fn connect(config: UrArmConfig) -> Result<Self, ArmError> {
        let flange_from_tcp =
            config.flange_from_tcp.to_isometry().map_err(|_| ArmError::NotFinite { what: "flange_from_tcp" })?;
        let client = RtdeClient::connect(&config.rtde).map_err(comm)?;
        let first = client.wait_sample(None, config.ack_timeout).map_err(comm)?;
        let program = script::motion_program(&config.flange_from_tcp);
        script::upload(&config.rtde.host, config.script_port, &program, config.rtde.connect_timeout).map_err(comm)?;
        let deadline = Instant::now() + config.ack_timeout.max(Duration::from_secs(2));
        loop {
            let s = client.wait_sample(None, config.ack_timeout).map_err(comm)?;
            if s.state.runtime_state == RuntimeState::Playing && s.index > first.index {
                break;
            }
            if Instant::now() >= deadline {
                return Err(ArmError::Communication(format!(
                    "the motion script did not start: runtime_state {:?}",
                    s.state.runtime_state
                )));
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        let sequence = client.latest().map_or(0, |s| s.state.ack_sequence).max(client.last_sequence());
        Ok(Self {
            client,
            config,
            flange_from_tcp,
            params: UrParams::official(),
            sequence,
            latched: None,
            epoch: Instant::now(),
        })
    }

    /// The RTDE link (state, statistics, fault).
    pub fn client(&self) -> &RtdeClient {
        &self.client
    }

    fn now_s(&self) -> f64 {
        self.epoch.elapsed().as_secs_f64()
    }

    fn latch(&mut self, state: &UrState) -> ProtectiveStop {
        let stop = ProtectiveStop {
            cause: ProtectiveStopCause::Other { code: state.safety_mode.rtde_value() },
            joints: state.actual_q_rad,
            time_s: self.now_s(),
        };
        *self.latched.get_or_insert(stop)
    }

    /// The error for a latched link fault, or a protective stop.
    fn check(&mut self) -> Result<Sample, ArmError> {
        if let Some(stop) = self.latched {
            return Err(ArmError::ProtectiveStop(stop));
        }
        match self.client.fault() {
            Some(UrFault::Safety { .. }) => {
                let s = self.client.latest().ok_or_else(|| comm("no state"))?;
                Err(ArmError::ProtectiveStop(self.latch(&s.state)))
            }
            Some(f) => Err(comm(f)),
            None => self.client.latest().ok_or_else(|| comm("no state")),
        }
    }

    fn send(
        &mut self,
        kind: CommandKind,
        target: Joints,
        speed: f64,
        acceleration: f64,
        force_n: f64,
    ) -> Result<i32, ArmError> {
        self.sequence = self.sequence.wrapping_add(1).max(self.client.last_sequence().wrapping_add(1));
        let command = Command { sequence: self.sequence, kind, target, speed, acceleration, force_limit_n: force_n };
        self.client.send_command(&command).map_err(|e| match e {
            RtdeError::Faulted(f) => comm(f),
            other => comm(other),
        })?;
        Ok(self.sequence)
    }

    /// Waits until the script acknowledged `sequence` and ended it; the largest force seen.
    fn wait_end(&mut self, sequence: i32, timeout: Duration) -> Result<(ScriptStatus, UrState, f64), ArmError> {
        let start = Instant::now();
        let mut last_index = None;
        let mut max_force = 0.0f64;
        loop {
            // Errs only on a link fault (or no state within the ack timeout).
            let sample = self.client.wait_sample(last_index, self.config.ack_timeout).map_err(comm)?;
            last_index = Some(sample.index);
            let s = sample.state;
            max_force = max_force.max(force_n(&s));
            if s.safety_mode.stops_motion() {
                return Err(ArmError::ProtectiveStop(self.latch(&s)));
            }
            if let Some(f) = self.client.fault() {
                return Err(comm(f));
            }
            if s.ack_sequence == sequence {
                match ScriptStatus::from_code(s.script_status) {
                    ScriptStatus::Busy => {}
                    status => return Ok((status, s, max_force)),
                }
            }
            if start.elapsed() > timeout {
                return Err(ArmError::Timeout { timeout_s: timeout.as_secs_f64() });
            }
        }
    }

    fn motion(&mut self, kind: CommandKind, target: &Joints, options: &MoveOptions) -> Result<MoveReport, ArmError> {
        options.validate()?;
        if target.iter().any(|v| !v.is_finite()) {
            return Err(ArmError::NotFinite { what: "joint target" });
        }
        self.params.limits.check(target).map_err(ArmError::OutsideJointLimits)?;
        self.check()?;
        let l = options.limits;
        let (speed, accel) = match kind {
            CommandKind::MoveL => (l.tcp_speed_m_s, l.tcp_accel_m_s2),
            _ => (l.joint_speed_rad_s, l.joint_accel_rad_s2),
        };
        let t0 = self.now_s();
        let sequence = self.send(kind, *target, speed, accel, options.stop_on_contact_n.unwrap_or(0.0))?;
        let (status, end, max_force) = match self.wait_end(sequence, self.config.motion_timeout) {
            Ok(r) => r,
            Err(e @ ArmError::Timeout { .. }) => {
                let _ = self.stop();
                return Err(e);
            }
            Err(e) => return Err(e),
        };
        let end_kind = match status {
            ScriptStatus::Done => MoveEnd::Reached,
            ScriptStatus::ContactStop => MoveEnd::ContactStop { force_n: force_n(&end).max(max_force) },
            other => {
                return Err(ArmError::SafetyRefused { reason: format!("the motion script answered {other:?}") });
            }
        };
        let base_from_tcp = end.base_from_tcp.to_isometry().map_err(|_| comm("actual_TCP_pose is not finite"))?;
        Ok(MoveReport {
            end: end_kind,
            duration_s: self.now_s() - t0,
            joints: end.actual_q_rad,
            base_from_tcp,
            max_external_force_n: max_force,
        })
    }
}

/// The magnitude of the force part of `actual_TCP_force`.
fn force_n(s: &UrState) -> f64 {
    let f = s.tcp_force;
    (f[0] * f[0] + f[1] * f[1] + f[2] * f[2]).sqrt()
}

impl Arm for UrArm {
    fn state(&mut self) -> Result<ArmState, ArmError> {
        let sample = self.client.latest().ok_or_else(|| comm("no state yet"))?;
        if let Some(f) = self.client.fault()
            && f.is_link_fault()
        {
            return Err(comm(f));
        }
        let s = sample.state;
        let base_from_tcp = s.base_from_tcp.to_isometry().map_err(|_| comm("actual_TCP_pose is not finite"))?;
        let protective_stop = if s.safety_mode.stops_motion() { Some(self.latch(&s)) } else { self.latched };
        Ok(ArmState {
            joints: s.actual_q_rad,
            joint_velocities: s.actual_qd_rad_s,
            base_from_flange: base_from_tcp * self.flange_from_tcp.inverse(),
            base_from_tcp,
            external_force_n: force_n(&s),
            protective_stop,
        })
    }

    fn flange_from_tcp(&self) -> Pose {
        self.flange_from_tcp
    }

    fn clock_s(&mut self) -> f64 {
        self.now_s()
    }

    fn move_joints(&mut self, target: &Joints, options: &MoveOptions) -> Result<MoveReport, ArmError> {
        self.motion(CommandKind::MoveJ, target, options)
    }

    fn move_linear(&mut self, target: &Joints, options: &MoveOptions) -> Result<MoveReport, ArmError> {
        self.motion(CommandKind::MoveL, target, options)
    }

    fn stop(&mut self) -> Result<(), ArmError> {
        if let Some(f) = self.client.fault()
            && f.is_link_fault()
        {
            // The link sent its stopj when it faulted; nothing more can be sent.
            return Err(comm(f));
        }
        if self.client.is_faulted() {
            // A safety stop: the controller already holds the arm, and the link sent stopj.
            return Ok(());
        }
        let sequence = self.send(CommandKind::StopJ, [0.0; 6], 0.0, self.config.stop_deceleration_rad_s2, 0.0)?;
        match self.wait_end(sequence, self.config.ack_timeout) {
            Ok(_) | Err(ArmError::ProtectiveStop(_)) => Ok(()),
            Err(e) => Err(e),
        }
    }

    fn protective_stop(&mut self) -> Result<Option<ProtectiveStop>, ArmError> {
        Ok(self.state()?.protective_stop)
    }

    fn clear_protective_stop(&mut self) -> Result<(), ArmError> {
        let stopped = self.client.latest().is_some_and(|s| s.state.safety_mode.stops_motion());
        if !stopped {
            self.latched = None;
            return self.client.clear_safety_fault().map_err(comm);
        }
        if !self.config.allow_unlock_protective_stop {
            return Err(ArmError::SafetyRefused {
                reason: "the cell file does not allow unlocking a protective stop: unlock it on the pendant".into(),
            });
        }
        let port = self.config.dashboard_port.ok_or_else(|| ArmError::SafetyRefused {
            reason: "no dashboard port configured to unlock the protective stop".into(),
        })?;
        let mut dashboard =
            DashboardClient::connect(&self.config.rtde.host, port, self.config.ack_timeout).map_err(comm)?;
        // The controller refuses for 5 s after the stop: ask again until it accepts or
        // `unlock_wait` has passed.
        let give_up = Instant::now() + self.config.unlock_wait;
        loop {
            match dashboard.unlock_protective_stop() {
                Ok(()) => break,
                Err(DashboardError::UnlockRefused(_)) if Instant::now() + UNLOCK_RETRY < give_up => {
                    std::thread::sleep(UNLOCK_RETRY);
                }
                Err(e) => return Err(ArmError::SafetyRefused { reason: e.to_string() }),
            }
        }
        let deadline = Instant::now() + Duration::from_secs(2);
        while self.client.latest().is_some_and(|s| s.state.safety_mode.stops_motion()) {
            if Instant::now() >= deadline {
                return Err(ArmError::SafetyRefused { reason: "the safety mode did not return to normal".into() });
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        self.client.clear_safety_fault().map_err(comm)?;
        self.latched = None;
        Ok(())
    }
}
