//! The fake controller's simulated arm: joint state moving toward a target at the commanded
//! joint speed (all joints arrive together), the modes, and the motion script's side of
//! the register contract ([`crate::ur::command`]): a new command sequence is acknowledged in
//! `output_int_register_0` with its status in `output_int_register_1`.
//!
//! `actual_TCP_pose` is the forward kinematics of `actual_q` with the official UR5e
//! parameters (no TCP offset: the TCP is the flange; the fake does not apply the program's
//! `set_tcp`). `movel(q)` is moved in joint space
//! like `movej` (the fake does not interpolate the TCP line; it arrives at the same joints).
//! Commands are executed only while a program runs ([`Sim::program_running`], set by an
//! upload on the script port), as on a controller.

use crate::geometry::UrPose;
use crate::kinematics::{Joints, UrParams};
use crate::ur::command::{Command, CommandKind, ScriptStatus};
use crate::ur::modes::{RobotMode, RuntimeState, SafetyMode};
use crate::ur::state::UrState;
use std::time::{Duration, Instant};

/// The simulated controller.
#[derive(Debug, Clone)]
pub struct Sim {
    pub q: Joints,
    pub qd: Joints,
    pub target_q: Joints,
    pub speed_rad_s: f64,
    pub robot_mode: RobotMode,
    pub safety_mode: SafetyMode,
    pub runtime_state: RuntimeState,
    pub ack_sequence: i32,
    pub script_status: ScriptStatus,
    pub protective_stop_at: Option<Instant>,
    /// The external force on the TCP (N, along the tool's z), injected by tests.
    pub external_force_n: f64,
    /// The contact guard of the running command (N; 0 = none).
    pub force_limit_n: f64,
    /// A program (the motion script) runs: `runtime_state` PLAYING, commands executed.
    pub program_running: bool,
    pub started: Instant,
    last_update: Instant,
    params: UrParams,
}

impl Sim {
    /// At rest at `q`.
    pub fn new(q: Joints, robot_mode: RobotMode, program_running: bool) -> Self {
        let now = Instant::now();
        Self {
            q,
            qd: [0.0; 6],
            target_q: q,
            speed_rad_s: 1.0,
            robot_mode,
            safety_mode: SafetyMode::Normal,
            runtime_state: if program_running { RuntimeState::Playing } else { RuntimeState::Stopped },
            ack_sequence: 0,
            script_status: ScriptStatus::Idle,
            protective_stop_at: None,
            external_force_n: 0.0,
            force_limit_n: 0.0,
            program_running,
            started: now,
            last_update: now,
            params: UrParams::official(),
        }
    }

    fn can_move(&self) -> bool {
        self.robot_mode == RobotMode::Running && !self.safety_mode.stops_motion()
    }

    /// Advances the joints to `now`.
    pub fn update(&mut self, now: Instant) {
        let dt = now.saturating_duration_since(self.last_update).as_secs_f64();
        self.last_update = now;
        if !self.can_move() {
            self.qd = [0.0; 6];
            return;
        }
        if self.script_status == ScriptStatus::Busy
            && self.force_limit_n > 0.0
            && self.external_force_n > self.force_limit_n
        {
            // The script's contact guard: kill the motion, stopl.
            self.target_q = self.q;
            self.qd = [0.0; 6];
            self.script_status = ScriptStatus::ContactStop;
            return;
        }
        let delta: [f64; 6] = std::array::from_fn(|i| self.target_q[i] - self.q[i]);
        let largest = delta.iter().fold(0.0f64, |m, d| m.max(d.abs()));
        if largest < 1e-12 {
            self.q = self.target_q;
            self.qd = [0.0; 6];
            if self.script_status == ScriptStatus::Busy {
                self.script_status = ScriptStatus::Done;
            }
            return;
        }
        let step = (self.speed_rad_s * dt).min(largest);
        let fraction = step / largest;
        for ((q, qd), d) in self.q.iter_mut().zip(self.qd.iter_mut()).zip(delta) {
            *q += d * fraction;
            *qd = if dt > 0.0 { d * fraction / dt } else { 0.0 };
        }
        if fraction >= 1.0 {
            self.q = self.target_q;
        }
    }

    /// The motion script's handling of an input data package.
    pub fn command(&mut self, c: &Command) {
        if !self.program_running || c.sequence == self.ack_sequence {
            return;
        }
        self.ack_sequence = c.sequence;
        if !self.can_move() && matches!(c.kind, CommandKind::MoveJ | CommandKind::MoveL) {
            self.script_status = ScriptStatus::Refused;
            return;
        }
        match c.kind {
            CommandKind::Idle => {}
            CommandKind::MoveJ | CommandKind::MoveL => {
                self.target_q = c.target;
                self.speed_rad_s = c.speed.max(1e-6);
                self.force_limit_n = c.force_limit_n;
                self.script_status = ScriptStatus::Busy;
            }
            CommandKind::StopJ | CommandKind::StopL => {
                self.target_q = self.q;
                self.qd = [0.0; 6];
                self.script_status = ScriptStatus::Done;
            }
        }
    }

    /// A program was uploaded: it runs from now on.
    pub fn start_program(&mut self) {
        self.program_running = true;
        self.runtime_state = RuntimeState::Playing;
        self.ack_sequence = 0;
        self.script_status = ScriptStatus::Idle;
    }

    /// A protective stop: motion halts, safety mode `PROTECTIVE_STOP`.
    pub fn protective_stop(&mut self, now: Instant) {
        self.update(now);
        self.safety_mode = SafetyMode::ProtectiveStop;
        self.target_q = self.q;
        self.qd = [0.0; 6];
        self.protective_stop_at = Some(now);
    }

    /// The dashboard's `unlock protective stop`: refused within `delay` of the stop.
    pub fn unlock_protective_stop(&mut self, now: Instant, delay: Duration) -> bool {
        match self.protective_stop_at {
            Some(at) if now.saturating_duration_since(at) < delay => false,
            _ => {
                if self.safety_mode == SafetyMode::ProtectiveStop {
                    self.safety_mode = SafetyMode::Normal;
                }
                self.protective_stop_at = None;
                true
            }
        }
    }

    /// The controller's timestamp at `now`, on the 2 ms control cycle.
    pub fn timestamp_s(&self, now: Instant) -> f64 {
        let t = now.saturating_duration_since(self.started).as_secs_f64();
        (t / 0.002).floor() * 0.002
    }

    /// The state an output data package carries.
    pub fn state(&self, now: Instant) -> UrState {
        UrState {
            timestamp_s: self.timestamp_s(now),
            actual_q_rad: self.q,
            actual_qd_rad_s: self.qd,
            base_from_tcp: UrPose::from_isometry(&self.params.fk(&self.q)),
            tcp_force: [0.0, 0.0, self.external_force_n, 0.0, 0.0, 0.0],
            target_q_rad: self.target_q,
            robot_mode: self.robot_mode,
            safety_mode: self.safety_mode,
            runtime_state: self.runtime_state,
            ack_sequence: self.ack_sequence,
            script_status: self.script_status.code(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn joints_move_to_the_target_at_the_commanded_speed_and_stop_on_a_protective_stop() {
        let t0 = Instant::now();
        let mut sim = Sim::new([0.0; 6], RobotMode::Running, false);
        sim.last_update = t0;
        sim.command(&Command::stop_j(1, 1.0));
        assert_eq!((sim.ack_sequence, sim.runtime_state), (0, RuntimeState::Stopped), "no program, no commands");
        sim.start_program();
        let target = [0.5, -0.25, 0.0, 0.0, 0.0, 0.1];
        sim.command(&Command {
            sequence: 1,
            kind: CommandKind::MoveJ,
            target,
            speed: 1.0,
            acceleration: 1.0,
            force_limit_n: 0.0,
        });
        assert_eq!((sim.ack_sequence, sim.script_status), (1, ScriptStatus::Busy));
        sim.update(t0 + Duration::from_millis(250));
        assert!((sim.q[0] - 0.25).abs() < 1e-9 && (sim.q[1] + 0.125).abs() < 1e-9, "{:?}", sim.q);
        assert!((sim.qd[0] - 1.0).abs() < 1e-9);
        sim.protective_stop(t0 + Duration::from_millis(300));
        sim.update(t0 + Duration::from_millis(900));
        assert!((sim.q[0] - 0.3).abs() < 1e-9, "no motion in a protective stop: {:?}", sim.q);
        assert!(!sim.unlock_protective_stop(t0 + Duration::from_millis(400), Duration::from_secs(1)));
        assert!(sim.unlock_protective_stop(t0 + Duration::from_millis(1400), Duration::from_secs(1)));
        assert_eq!(sim.safety_mode, SafetyMode::Normal);
        // The stop froze the target: nothing moves until a new command.
        sim.update(t0 + Duration::from_millis(1500));
        assert_eq!(sim.script_status, ScriptStatus::Done);
        sim.command(&Command {
            sequence: 2,
            kind: CommandKind::MoveJ,
            target,
            speed: 10.0,
            acceleration: 1.0,
            force_limit_n: 0.0,
        });
        sim.update(t0 + Duration::from_millis(1600));
        sim.update(t0 + Duration::from_millis(1601));
        assert_eq!((sim.q, sim.script_status), (target, ScriptStatus::Done));
        // A guarded move stops when the force exceeds its limit; an unguarded one does not.
        sim.command(&Command {
            sequence: 3,
            kind: CommandKind::MoveJ,
            target: [0.0; 6],
            speed: 1.0,
            acceleration: 1.0,
            force_limit_n: 20.0,
        });
        sim.update(t0 + Duration::from_millis(1700));
        sim.external_force_n = 25.0;
        sim.update(t0 + Duration::from_millis(1800));
        let held = sim.q;
        sim.update(t0 + Duration::from_millis(1900));
        assert_eq!((sim.q, sim.script_status), (held, ScriptStatus::ContactStop));
        sim.command(&Command {
            sequence: 4,
            kind: CommandKind::MoveJ,
            target: [0.0; 6],
            speed: 10.0,
            acceleration: 1.0,
            force_limit_n: 0.0,
        });
        sim.update(t0 + Duration::from_millis(2000));
        sim.update(t0 + Duration::from_millis(2001));
        assert_eq!((sim.q, sim.script_status), ([0.0; 6], ScriptStatus::Done));
    }
}
