//! The grasp primitive: the grasp pose ([`GraspCommand`]), the planned grasp the arm
//! executes ([`GraspPlan`]), the primitive's settings, phases and report, and
//! [`run_grasp_primitive`], which the controller runs on the real cell and the MuJoCo twin
//! runs in simulation and training, line for line.
//!
//! # One plan, executed as planned
//!
//! The planner solves IK once for every waypoint (pre-grasp, grasp, lift, drop-off), picks
//! the yaw (a bin's yaw or its 180 deg twin) and checks the whole path against the safety
//! envelope. The primitive sends those joint vectors and nothing else; the safety layer in
//! front of the arm (`hpsg_calib::guard::GuardedArm`) re-checks exactly the segments sent.
//!
//! # The sequence
//!
//! open, joint move to the pre-grasp pose above the target, guarded linear descent, close,
//! linear lift, check the object flag, carry to the drop-off, check again, open, return home
//! (out of the camera's view). It reports what the devices saw ([`GraspReport`]); a
//! simulator adds ground truth on top ([`GraspAttemptRecord`]).

use crate::arm::{Arm, ArmError, MotionLimits, MoveEnd, MoveOptions, MoveReport};
use crate::geometry::{Pose, UrPose, top_down};
use crate::gripper::{ActivationStatus, Gripper, GripperCommand, GripperError, GripperStatus};
use crate::kinematics::Joints;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use std::fmt;

/// A top-down grasp in the base frame: TCP position `(x, y, z)` (m) where the fingers
/// close, and `yaw` (rad) of the closing direction (tool x) about base +z.
///
/// The yaw is the one that will be executed: the planner chooses between a bin's yaw and
/// its 180 deg twin (the 2F-85 is symmetric) and nobody downstream changes it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GraspCommand {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub yaw: f64,
}

impl GraspCommand {
    /// A checked command (all values finite).
    pub fn new(x: f64, y: f64, z: f64, yaw: f64) -> Result<Self, PrimitiveError> {
        let c = Self { x, y, z, yaw };
        c.validate()?;
        Ok(c)
    }

    /// Checks every value is finite.
    pub fn validate(&self) -> Result<(), PrimitiveError> {
        for (what, v) in [("x", self.x), ("y", self.y), ("z", self.z), ("yaw", self.yaw)] {
            if !v.is_finite() {
                return Err(PrimitiveError::InvalidCommand { what, value: v });
            }
        }
        Ok(())
    }

    /// `base_from_tcp` at the grasp point (tool z down, tool x at `yaw`).
    pub fn base_from_tcp(&self) -> Pose {
        top_down(Vector3::new(self.x, self.y, self.z), self.yaw)
    }

    /// `base_from_tcp` `height_m` above the grasp point, same orientation.
    pub fn above(&self, height_m: f64) -> Pose {
        top_down(Vector3::new(self.x, self.y, self.z + height_m), self.yaw)
    }
}

/// The safety envelope's verdict on a whole planned path, recorded with the plan.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PathVerdict {
    /// TCP poses checked along every segment of the plan (joint paths sampled, linear
    /// segments at their IK steps).
    pub samples_checked: u32,
    /// Smallest distance of any checked TCP position to the envelope's box or floor (m).
    pub min_clearance_m: f64,
}

/// A grasp ready for the arm: the grasp pose with the chosen yaw, and the joints of every
/// waypoint, solved **once** by the planner (`hpsg_calib::grasp::plan_grasp`) and checked
/// against the envelope. The primitive sends exactly these joints; the safety layer checks
/// exactly the paths between them.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GraspPlan {
    /// Grasp point and the executed yaw.
    pub grasp: GraspCommand,
    /// `grasp.yaw` is the 180 deg twin of the yaw the action asked for.
    pub flipped: bool,
    /// The joints the plan starts from (the arm's joints when it was planned).
    pub start: Joints,
    /// Approach target: the pre-grasp pose above the grasp point (joint move).
    pub pre_grasp: Joints,
    /// Descent target: the grasp point (guarded linear move).
    pub at_grasp: Joints,
    /// Lift target (linear move).
    pub lift: Joints,
    /// Carry target: the drop-off pose (joint move).
    pub dropoff: Joints,
    /// What the envelope check of the whole path found.
    pub verdict: PathVerdict,
}

impl GraspPlan {
    /// Checks every value is finite.
    pub fn validate(&self) -> Result<(), PrimitiveError> {
        self.grasp.validate()?;
        for (what, q) in [
            ("start joints", &self.start),
            ("pre-grasp joints", &self.pre_grasp),
            ("grasp joints", &self.at_grasp),
            ("lift joints", &self.lift),
            ("drop-off joints", &self.dropoff),
        ] {
            if let Some(v) = q.iter().find(|v| !v.is_finite()) {
                return Err(PrimitiveError::InvalidCommand { what, value: *v });
            }
        }
        Ok(())
    }

    /// The joint targets in the order the primitive sends them (after a successful lift).
    pub fn targets(&self) -> [Joints; 4] {
        [self.pre_grasp, self.at_grasp, self.lift, self.dropoff]
    }
}

/// Everything about how the primitive moves, except the target.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GraspPrimitiveConfig {
    /// Joints of the home pose, out of the camera's view.
    pub home: Joints,
    /// TCP pose above the drop-off area where the object is released (pendant format).
    pub dropoff: UrPose,
    /// Pre-grasp height above the grasp point (m): approach ends there, descent starts.
    pub pre_grasp_height_m: f64,
    /// The lift goes up to at least this TCP z (m, base frame) before the object check.
    pub lift_z_m: f64,
    /// Limits of the free-space moves (approach, carry, return).
    pub transit: MotionLimits,
    /// Limits of the guarded descent.
    pub fine: MotionLimits,
    /// Limits of the lift (linear, with the object in the fingers).
    pub lift: MotionLimits,
    /// Contact guard of the descent (N); `None` descends blindly to z.
    pub descent_stop_force_n: Option<f64>,
    /// Closing speed and force fractions (see [`GripperCommand`]).
    pub close_speed: f64,
    pub close_force: f64,
    /// Opening speed and force fractions.
    pub open_speed: f64,
    pub open_force: f64,
}

impl GraspPrimitiveConfig {
    /// The primitive the twin and the example cell use, for a cell's `home` and
    /// `dropoff`: 12 cm pre-grasp, lift to z 0.25 m, transit/fine/lift limits, a 25 N
    /// contact guard on the descent, full-speed full-force close, half-force open.
    pub fn standard(home: Joints, dropoff: UrPose) -> Self {
        Self {
            home,
            dropoff,
            pre_grasp_height_m: 0.12,
            lift_z_m: 0.25,
            transit: MotionLimits::TRANSIT,
            fine: MotionLimits::FINE,
            lift: MotionLimits::LIFT,
            descent_stop_force_n: Some(25.0),
            close_speed: 1.0,
            close_force: 1.0,
            open_speed: 1.0,
            open_force: 0.5,
        }
    }

    /// Checks limits, heights and gripper fractions.
    pub fn validate(&self) -> Result<(), PrimitiveError> {
        self.transit.validate().map_err(PrimitiveError::InvalidConfig)?;
        self.fine.validate().map_err(PrimitiveError::InvalidConfig)?;
        self.lift.validate().map_err(PrimitiveError::InvalidConfig)?;
        if self.home.iter().any(|v| !v.is_finite()) {
            return Err(PrimitiveError::InvalidConfig(ArmError::NotFinite { what: "home joints" }));
        }
        if self.dropoff.to_isometry().is_err() {
            return Err(PrimitiveError::InvalidConfig(ArmError::NotFinite { what: "drop-off pose" }));
        }
        for (what, v) in [("pre_grasp_height_m", self.pre_grasp_height_m), ("lift_z_m", self.lift_z_m)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(PrimitiveError::InvalidCommand { what, value: v });
            }
        }
        if let Some(f) = self.descent_stop_force_n
            && !(f.is_finite() && f > 0.0)
        {
            return Err(PrimitiveError::InvalidCommand { what: "descent_stop_force_n", value: f });
        }
        GripperCommand::new(1.0, self.close_speed, self.close_force).map_err(PrimitiveError::Gripper)?;
        GripperCommand::new(0.0, self.open_speed, self.open_force).map_err(PrimitiveError::Gripper)?;
        Ok(())
    }
}

/// The steps of the primitive, in order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GraspPhase {
    /// Open the gripper (at home).
    Prepare,
    /// Joint move to the pre-grasp pose above the target.
    Approach,
    /// Guarded linear descent to the grasp point.
    Descend,
    /// Close the fingers.
    Close,
    /// Linear lift.
    Lift,
    /// Read the object flag.
    Check,
    /// Joint move to the drop-off.
    Carry,
    /// Open over the drop-off (or at the lift height after a miss).
    Release,
    /// Joint move home, out of the camera's view.
    Return,
}

impl GraspPhase {
    /// All phases in execution order.
    pub const ALL: [GraspPhase; 9] = [
        GraspPhase::Prepare,
        GraspPhase::Approach,
        GraspPhase::Descend,
        GraspPhase::Close,
        GraspPhase::Lift,
        GraspPhase::Check,
        GraspPhase::Carry,
        GraspPhase::Release,
        GraspPhase::Return,
    ];
    /// snake_case name.
    pub fn name(self) -> &'static str {
        match self {
            GraspPhase::Prepare => "prepare",
            GraspPhase::Approach => "approach",
            GraspPhase::Descend => "descend",
            GraspPhase::Close => "close",
            GraspPhase::Lift => "lift",
            GraspPhase::Check => "check",
            GraspPhase::Carry => "carry",
            GraspPhase::Release => "release",
            GraspPhase::Return => "return",
        }
    }
}

impl fmt::Display for GraspPhase {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Told when each phase starts and when the primitive ends (a simulator records ground
/// truth per phase; the controller timestamps phases for telemetry).
pub trait GraspObserver {
    /// `phase` is about to start.
    fn phase_started(&mut self, _phase: GraspPhase) {}
    /// The primitive is done (normally or after a fault).
    fn finished(&mut self) {}
}

/// An observer that ignores everything.
#[derive(Debug, Default, Clone, Copy)]
pub struct NoObserver;
impl GraspObserver for NoObserver {}

/// Device-clock duration of each phase (s), 0 for phases that did not run.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct PhaseDurations(pub [f64; 9]);

impl PhaseDurations {
    /// Duration of `phase`.
    pub fn get(&self, phase: GraspPhase) -> f64 {
        self.0[phase as usize]
    }
    /// Sum of all phases.
    pub fn total(&self) -> f64 {
        self.0.iter().sum()
    }
}

/// The descent as the arm saw it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DescentReport {
    pub end: MoveEnd,
    /// TCP z where the descent ended (m).
    pub reached_z_m: f64,
    /// Largest external force during the descent (N).
    pub max_force_n: f64,
}

/// The device that failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, strum::Display, strum::IntoStaticStr)]
#[serde(rename_all = "snake_case")]
#[strum(serialize_all = "snake_case")]
pub enum Device {
    Arm,
    Gripper,
}

/// What kind of failure ended a primitive early. Each has its own reaction in the cell.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, strum::Display, strum::IntoStaticStr)]
#[serde(rename_all = "snake_case")]
#[strum(serialize_all = "snake_case")]
pub enum DeviceFaultKind {
    /// The arm latched a protective stop.
    ProtectiveStop,
    /// The gripper reports a fault (`gFLT`).
    GripperFault,
    /// The safety layer refused a motion before it was sent.
    EnvelopeRefusal,
    /// The device did not finish in time.
    Timeout,
    /// The link to the device failed (connection, protocol).
    Transport,
    /// The device refused the command (limits, reachability, not activated).
    Refused,
    /// The motion was halted by a stop request (shutdown, another fault).
    Halted,
}

impl DeviceFaultKind {
    /// The kind of an arm failure.
    pub fn of_arm(e: &ArmError) -> Self {
        match e {
            ArmError::ProtectiveStop(_) => Self::ProtectiveStop,
            ArmError::SafetyRefused { .. } => Self::EnvelopeRefusal,
            ArmError::Timeout { .. } => Self::Timeout,
            ArmError::Halted => Self::Halted,
            ArmError::Communication(_) => Self::Transport,
            ArmError::NotFinite { .. }
            | ArmError::InvalidLimits { .. }
            | ArmError::OutsideJointLimits(_)
            | ArmError::Unreachable(_)
            | ArmError::PathDiscontinuity { .. } => Self::Refused,
        }
    }
    /// The kind of a gripper failure.
    pub fn of_gripper(e: &GripperError) -> Self {
        match e {
            GripperError::Fault(_) => Self::GripperFault,
            GripperError::Timeout { .. } => Self::Timeout,
            GripperError::Communication(_) => Self::Transport,
            GripperError::NotActivated | GripperError::InvalidCommand { .. } => Self::Refused,
        }
    }
}

/// Where and why the primitive stopped early.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GraspFault {
    pub device: Device,
    pub phase: GraspPhase,
    pub kind: DeviceFaultKind,
    /// The device's own description, for people.
    pub message: String,
}

impl GraspFault {
    /// The arm is latched in a protective stop (needs clearing before the next attempt).
    pub fn is_protective_stop(&self) -> bool {
        self.kind == DeviceFaultKind::ProtectiveStop
    }
}

impl fmt::Display for GraspFault {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} {} during {}: {}", self.device, self.kind, self.phase, self.message)
    }
}

/// What the devices saw during one grasp primitive (the plan it executed travels beside
/// it, in the attempt's record).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GraspReport {
    pub descent: Option<DescentReport>,
    /// `gOBJ = 2` right after closing.
    pub object_detected_after_close: bool,
    /// `gOBJ = 2` after the lift (the primitive's success check).
    pub object_detected_after_lift: bool,
    /// `gOBJ = 2` on arrival over the drop-off, just before opening.
    pub object_held_at_dropoff: bool,
    pub durations: PhaseDurations,
    pub fault: Option<GraspFault>,
}

impl GraspReport {
    /// The report of a primitive that never ran (homing jobs, attempts judged without the
    /// devices' view): nothing detected, no phase durations, no fault.
    pub fn not_run() -> Self {
        Self {
            descent: None,
            object_detected_after_close: false,
            object_detected_after_lift: false,
            object_held_at_dropoff: false,
            durations: PhaseDurations::default(),
            fault: None,
        }
    }

    /// The devices' verdict: an object stayed in the fingers all the way to the drop-off.
    pub fn device_success(&self) -> bool {
        self.object_held_at_dropoff && self.fault.is_none()
    }
}

/// Where a [`GraspAttemptRecord`]'s verdicts come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OutcomeSource {
    /// Simulator ground truth (object poses, exact contacts).
    GroundTruth,
    /// The devices' own sensing (object flag, contact guard, frame differencing).
    Devices,
}

/// The per-attempt outcome record: what the metrics (success, collision, completion) and
/// the rewards (binary, collision penalty, push bonus) are computed from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GraspAttemptRecord {
    /// 1-based attempt number within the episode.
    pub attempt: u32,
    pub command: GraspCommand,
    /// The object was lifted and carried to the drop-off.
    pub success: bool,
    /// The gripper touched an object or the table during the descent, before the target
    /// height.
    pub collision: bool,
    /// The attempt moved something in the workspace (stuck rule, push reward); `None` when
    /// unknown.
    pub scene_changed: Option<bool>,
    pub source: OutcomeSource,
    pub report: GraspReport,
}

/// Refusals of the primitive before any motion.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PrimitiveError {
    #[error("grasp {what} = {value} is invalid")]
    InvalidCommand { what: &'static str, value: f64 },
    #[error("invalid grasp motion config: {0}")]
    InvalidConfig(ArmError),
    #[error("arm not ready: {0}")]
    Arm(ArmError),
    #[error("gripper not ready: {0}")]
    Gripper(GripperError),
}

/// Run the grasp primitive on `plan`: prepare (open) → approach (joint move to
/// `plan.pre_grasp`) → descend (guarded linear move to `plan.at_grasp`) → close → lift
/// (linear to `plan.lift`) → check `gOBJ` → carry (joint move to `plan.dropoff`) → release →
/// return home.
///
/// Every arm target is one of the plan's joint vectors or `config.home`: nothing is
/// re-planned here. After a miss (no object after the lift) it opens in place and returns
/// home without carrying. Errors are returned only for refusals before anything moves (bad
/// plan or config, protective stop latched, gripper not ready); a device failure mid-way
/// ends the primitive with [`GraspReport::fault`] set. After an arm failure it stops the arm
/// ([`Arm::stop`]) and does not move it again (a protective stop needs a human or the
/// supervisor's decision); after a gripper failure it still returns home.
pub fn run_grasp_primitive<A: Arm + ?Sized, G: Gripper + ?Sized>(
    arm: &mut A,
    gripper: &mut G,
    plan: &GraspPlan,
    config: &GraspPrimitiveConfig,
    observer: &mut dyn GraspObserver,
) -> Result<GraspReport, PrimitiveError> {
    plan.validate()?;
    config.validate()?;
    if let Some(stop) = arm.protective_stop().map_err(PrimitiveError::Arm)? {
        return Err(PrimitiveError::Arm(ArmError::ProtectiveStop(stop)));
    }
    let status = gripper.status().map_err(PrimitiveError::Gripper)?;
    if status.fault.is_fault() {
        return Err(PrimitiveError::Gripper(GripperError::Fault(status.fault)));
    }
    if status.activation != ActivationStatus::Activated {
        return Err(PrimitiveError::Gripper(GripperError::NotActivated));
    }

    let mut run = PrimitiveRun {
        arm,
        gripper,
        observer,
        // Filled in phase by phase from here.
        report: GraspReport::not_run(),
    };
    run.execute(plan, config);
    run.observer.finished();
    Ok(run.report)
}

/// One execution of the primitive; each step records its own duration and fault.
struct PrimitiveRun<'a, A: Arm + ?Sized, G: Gripper + ?Sized> {
    arm: &'a mut A,
    gripper: &'a mut G,
    observer: &'a mut dyn GraspObserver,
    report: GraspReport,
}

/// Marker: the step failed and its fault is recorded.
struct Failed;

impl<A: Arm + ?Sized, G: Gripper + ?Sized> PrimitiveRun<'_, A, G> {
    fn execute(&mut self, plan: &GraspPlan, cfg: &GraspPrimitiveConfig) {
        let transit = MoveOptions::new(cfg.transit);
        let lift_options = MoveOptions::new(cfg.lift);
        if self.gripper_step(GraspPhase::Prepare, |g| g.open(cfg.open_speed, cfg.open_force)).is_err() {
            return;
        }
        if self.arm_step(GraspPhase::Approach, |a| a.move_joints(&plan.pre_grasp, &transit)).is_err() {
            return;
        }
        let descent_options = MoveOptions { limits: cfg.fine, stop_on_contact_n: cfg.descent_stop_force_n };
        match self.arm_step(GraspPhase::Descend, |a| a.move_linear(&plan.at_grasp, &descent_options)) {
            Ok(m) => {
                self.report.descent = Some(DescentReport {
                    end: m.end,
                    reached_z_m: m.base_from_tcp.translation.z,
                    max_force_n: m.max_external_force_n,
                })
            }
            Err(Failed) => return,
        }
        match self.gripper_step(GraspPhase::Close, |g| g.close(cfg.close_speed, cfg.close_force)) {
            Ok(s) => self.report.object_detected_after_close = s.object_held(),
            Err(Failed) => return self.go_home(cfg),
        }
        if self.arm_step(GraspPhase::Lift, |a| a.move_linear(&plan.lift, &lift_options)).is_err() {
            return;
        }
        match self.gripper_step(GraspPhase::Check, |g| g.status()) {
            Ok(s) => self.report.object_detected_after_lift = s.object_held(),
            Err(Failed) => return self.go_home(cfg),
        }
        if self.report.object_detected_after_lift {
            if self.arm_step(GraspPhase::Carry, |a| a.move_joints(&plan.dropoff, &transit)).is_err() {
                return;
            }
            // Read the flag before opening: the object may have slipped out on the way.
            match self.gripper.status() {
                Ok(s) => self.report.object_held_at_dropoff = s.object_held(),
                Err(e) => self.record_fault(Device::Gripper, GraspPhase::Carry, DeviceFaultKind::of_gripper(&e), &e),
            }
        }
        if self.gripper_step(GraspPhase::Release, |g| g.open(cfg.open_speed, cfg.open_force)).is_err() {
            return self.go_home(cfg);
        }
        let _ = self.arm_step(GraspPhase::Return, |a| a.move_joints(&cfg.home, &transit));
    }

    /// Return home after a gripper failure (the arm itself is fine) — unless the gripper
    /// stopped answering: its fingers' state is unknown (an object may be held or
    /// half-released), so the arm is left where it stopped and nothing more is commanded.
    fn go_home(&mut self, cfg: &GraspPrimitiveConfig) {
        if self
            .report
            .fault
            .as_ref()
            .is_some_and(|f| f.device == Device::Gripper && f.kind == DeviceFaultKind::Transport)
        {
            tracing::error!("the gripper stopped answering: the arm stays where it is");
            return;
        }
        let transit = MoveOptions::new(cfg.transit);
        let _ = self.arm_step(GraspPhase::Return, |a| a.move_joints(&cfg.home, &transit));
    }

    fn arm_step(
        &mut self,
        phase: GraspPhase,
        f: impl FnOnce(&mut A) -> Result<MoveReport, ArmError>,
    ) -> Result<MoveReport, Failed> {
        self.observer.phase_started(phase);
        let t0 = self.arm.clock_s();
        let result = f(self.arm);
        self.report.durations.0[phase as usize] += self.arm.clock_s() - t0;
        result.map_err(|e| {
            self.record_fault(Device::Arm, phase, DeviceFaultKind::of_arm(&e), &e);
            // Make sure nothing keeps moving after a failed motion (a no-op on a stopped
            // arm); a failure to stop is logged, the fault above is the cause.
            if let Err(stop_error) = self.arm.stop() {
                tracing::error!("stopping the arm after a failed {phase} failed too: {stop_error}");
            }
            Failed
        })
    }

    fn gripper_step(
        &mut self,
        phase: GraspPhase,
        f: impl FnOnce(&mut G) -> Result<GripperStatus, GripperError>,
    ) -> Result<GripperStatus, Failed> {
        self.observer.phase_started(phase);
        let t0 = self.arm.clock_s();
        let result = f(self.gripper);
        self.report.durations.0[phase as usize] += self.arm.clock_s() - t0;
        result.map_err(|e| {
            self.record_fault(Device::Gripper, phase, DeviceFaultKind::of_gripper(&e), &e);
            Failed
        })
    }

    fn record_fault(&mut self, device: Device, phase: GraspPhase, kind: DeviceFaultKind, e: &dyn fmt::Display) {
        // The first fault is the cause; later ones (e.g. failing to go home) are symptoms.
        if self.report.fault.is_none() {
            self.report.fault = Some(GraspFault { device, phase, kind, message: e.to_string() });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::arm::{ArmState, ProtectiveStop, ProtectiveStopCause};
    use crate::gripper::{GripperFault, ObjectDetection};
    use std::f64::consts::PI;

    /// Devices that succeed instantly and log what they were asked to do.
    struct MockArm {
        clock: f64,
        log: Vec<String>,
        fail_on_descent: bool,
        stop: Option<ProtectiveStop>,
        stops: u32,
    }
    struct MockGripper {
        object_present: bool,
        lost_after_lift: bool,
        closed: bool,
        activation: ActivationStatus,
        /// Answers `Communication` from the close on (the gripper stopped answering).
        silent_from_close: bool,
    }
    struct Phases(Vec<GraspPhase>, bool);
    impl GraspObserver for Phases {
        fn phase_started(&mut self, phase: GraspPhase) {
            self.0.push(phase);
        }
        fn finished(&mut self) {
            self.1 = true;
        }
    }

    fn report(p: &Pose) -> MoveReport {
        MoveReport {
            end: MoveEnd::Reached,
            duration_s: 1.0,
            joints: [0.0; 6],
            base_from_tcp: *p,
            max_external_force_n: 0.0,
        }
    }

    impl Arm for MockArm {
        fn state(&mut self) -> Result<ArmState, ArmError> {
            Err(ArmError::Communication("unused".into()))
        }
        fn flange_from_tcp(&self) -> Pose {
            Pose::identity()
        }
        fn clock_s(&mut self) -> f64 {
            self.clock
        }
        fn move_joints(&mut self, q: &Joints, o: &MoveOptions) -> Result<MoveReport, ArmError> {
            o.validate()?;
            self.clock += 1.0;
            self.log.push(format!("joints q0={:.1}", q[0]));
            Ok(report(&Pose::identity()))
        }
        fn move_linear(&mut self, q: &Joints, o: &MoveOptions) -> Result<MoveReport, ArmError> {
            o.validate()?;
            self.clock += 1.0;
            self.log.push(format!("linear q0={:.1} guard={}", q[0], o.stop_on_contact_n.is_some()));
            let p = Pose::translation(0.5, 0.0, q[1]);
            if self.fail_on_descent && o.stop_on_contact_n.is_some() {
                let stop = ProtectiveStop {
                    cause: ProtectiveStopCause::Collision { force_n: 200.0 },
                    joints: [0.0; 6],
                    time_s: self.clock,
                };
                self.stop = Some(stop);
                return Err(ArmError::ProtectiveStop(stop));
            }
            Ok(report(&p))
        }
        fn stop(&mut self) -> Result<(), ArmError> {
            self.stops += 1;
            Ok(())
        }
        fn protective_stop(&mut self) -> Result<Option<ProtectiveStop>, ArmError> {
            Ok(self.stop)
        }
        fn clear_protective_stop(&mut self) -> Result<(), ArmError> {
            self.stop = None;
            Ok(())
        }
    }

    impl Gripper for MockGripper {
        fn activate(&mut self) -> Result<GripperStatus, GripperError> {
            self.activation = ActivationStatus::Activated;
            self.status()
        }
        fn status(&mut self) -> Result<GripperStatus, GripperError> {
            // A status read after closing happens after the lift: a "lost" object is gone.
            let held = self.closed && self.object_present && !self.lost_after_lift;
            Ok(self.status_with(held))
        }
        fn move_to(&mut self, c: &GripperCommand) -> Result<GripperStatus, GripperError> {
            c.validate()?;
            if self.silent_from_close && c.position > 0.5 {
                return Err(GripperError::Communication("no answer".into()));
            }
            if self.activation != ActivationStatus::Activated {
                return Err(GripperError::NotActivated);
            }
            self.closed = c.position > 0.5;
            Ok(self.status_with(self.closed && self.object_present))
        }
    }

    impl MockGripper {
        fn status_with(&self, held: bool) -> GripperStatus {
            GripperStatus {
                activation: self.activation,
                object: if held { ObjectDetection::ContactClosing } else { ObjectDetection::AtPosition },
                fault: GripperFault::None,
                requested_position: if self.closed { 1.0 } else { 0.0 },
                position: if held {
                    0.5
                } else if self.closed {
                    1.0
                } else {
                    0.0
                },
            }
        }
    }

    fn config() -> GraspPrimitiveConfig {
        GraspPrimitiveConfig {
            home: [0.0; 6],
            dropoff: UrPose::from_array([0.4, -0.5, 0.2, PI, 0.0, 0.0]),
            pre_grasp_height_m: 0.1,
            lift_z_m: 0.25,
            transit: MotionLimits::TRANSIT,
            fine: MotionLimits::FINE,
            lift: MotionLimits::LIFT,
            descent_stop_force_n: Some(20.0),
            close_speed: 1.0,
            close_force: 1.0,
            open_speed: 1.0,
            open_force: 0.5,
        }
    }

    /// A plan whose joint targets are tagged by joint 0 (1, 2, 3, 4) so the log shows which
    /// target each motion was sent to.
    fn plan(yaw: f64) -> GraspPlan {
        let q = |tag: f64, z: f64| [tag, z, 0.0, 0.0, 0.0, 0.0];
        GraspPlan {
            grasp: GraspCommand::new(0.5, 0.0, 0.02, yaw).unwrap(),
            flipped: false,
            start: [0.0; 6],
            pre_grasp: q(1.0, 0.12),
            at_grasp: q(2.0, 0.02),
            lift: q(3.0, 0.25),
            dropoff: q(4.0, 0.2),
            verdict: PathVerdict { samples_checked: 10, min_clearance_m: 0.01 },
        }
    }

    fn devices(object_present: bool) -> (MockArm, MockGripper) {
        (
            MockArm { clock: 0.0, log: Vec::new(), fail_on_descent: false, stop: None, stops: 0 },
            MockGripper {
                object_present,
                lost_after_lift: false,
                closed: false,
                activation: ActivationStatus::Activated,
                silent_from_close: false,
            },
        )
    }

    #[test]
    fn a_gripper_that_stops_answering_leaves_the_arm_where_it_stopped() {
        let (mut arm, mut gripper) = devices(true);
        gripper.silent_from_close = true;
        let r = run_grasp_primitive(&mut arm, &mut gripper, &plan(PI), &config(), &mut NoObserver).unwrap();
        let fault = r.fault.expect("a fault");
        assert_eq!(
            (fault.device, fault.phase, fault.kind),
            (Device::Gripper, GraspPhase::Close, DeviceFaultKind::Transport)
        );
        // Approach and descent only: no return home after the gripper went silent.
        assert_eq!(arm.log, ["joints q0=1.0", "linear q0=2.0 guard=true"]);
    }

    #[test]
    fn primitive_runs_every_phase_in_order_on_success() {
        let (mut arm, mut gripper) = devices(true);
        let mut phases = Phases(Vec::new(), false);
        let plan = plan(PI);
        let r = run_grasp_primitive(&mut arm, &mut gripper, &plan, &config(), &mut phases).unwrap();
        assert_eq!(phases.0, GraspPhase::ALL.to_vec());
        assert!(phases.1);
        assert!(r.device_success(), "{r:?}");
        // Exactly the plan's joints, in order, then home; nothing re-planned.
        assert_eq!(
            arm.log,
            [
                "joints q0=1.0",
                "linear q0=2.0 guard=true",
                "linear q0=3.0 guard=false",
                "joints q0=4.0",
                "joints q0=0.0"
            ]
        );
        assert!((r.descent.unwrap().reached_z_m - 0.02).abs() < 1e-12);
        assert_eq!(arm.stops, 0);
        assert_eq!(r.durations.get(GraspPhase::Approach), 1.0);
        assert_eq!(r.durations.total(), 5.0);
    }

    #[test]
    fn primitive_skips_the_carry_after_a_miss() {
        let (mut arm, mut gripper) = devices(false);
        let mut phases = Phases(Vec::new(), false);
        let r = run_grasp_primitive(&mut arm, &mut gripper, &plan(0.0), &config(), &mut phases).unwrap();
        assert!(!phases.0.contains(&GraspPhase::Carry));
        assert!(phases.0.ends_with(&[GraspPhase::Release, GraspPhase::Return]));
        assert!(!r.object_detected_after_close && !r.device_success() && r.fault.is_none());
    }

    #[test]
    fn primitive_reports_a_lost_object_and_stops_after_an_arm_fault() {
        let (mut arm, mut gripper) = devices(true);
        gripper.lost_after_lift = true;
        let cmd = plan(0.0);
        let r = run_grasp_primitive(&mut arm, &mut gripper, &cmd, &config(), &mut NoObserver).unwrap();
        assert!(r.object_detected_after_close && !r.object_detected_after_lift && !r.device_success());

        let (mut arm, mut gripper) = devices(true);
        arm.fail_on_descent = true;
        let r = run_grasp_primitive(&mut arm, &mut gripper, &cmd, &config(), &mut NoObserver).unwrap();
        let fault = r.fault.unwrap();
        assert_eq!(fault.phase, GraspPhase::Descend);
        assert_eq!((fault.device, fault.kind), (Device::Arm, DeviceFaultKind::ProtectiveStop));
        assert!(fault.is_protective_stop());
        assert_eq!(arm.log.len(), 2, "no motion after the stop: {:?}", arm.log);
        assert_eq!(arm.stops, 1, "the arm is told to stop after a failed motion");
        // The next attempt is refused until the stop is cleared.
        assert!(matches!(
            run_grasp_primitive(&mut arm, &mut gripper, &cmd, &config(), &mut NoObserver),
            Err(PrimitiveError::Arm(ArmError::ProtectiveStop(_)))
        ));
    }

    #[test]
    fn primitive_refuses_bad_input_before_moving() {
        let (mut arm, mut gripper) = devices(true);
        let mut cmd = plan(0.0);
        cmd.grasp.x = f64::NAN;
        assert!(run_grasp_primitive(&mut arm, &mut gripper, &cmd, &config(), &mut NoObserver).is_err());
        let mut cmd = plan(0.0);
        cmd.lift[3] = f64::INFINITY;
        let e = run_grasp_primitive(&mut arm, &mut gripper, &cmd, &config(), &mut NoObserver).unwrap_err();
        assert!(matches!(e, PrimitiveError::InvalidCommand { what: "lift joints", .. }), "{e}");
        let mut bad = config();
        bad.close_force = 3.0;
        let cmd = plan(0.0);
        assert!(run_grasp_primitive(&mut arm, &mut gripper, &cmd, &bad, &mut NoObserver).is_err());
        gripper.activation = ActivationStatus::Reset;
        assert!(matches!(
            run_grasp_primitive(&mut arm, &mut gripper, &cmd, &config(), &mut NoObserver),
            Err(PrimitiveError::Gripper(GripperError::NotActivated))
        ));
        assert!(arm.log.is_empty());
    }

    #[test]
    fn register_codes_round_trip() {
        for v in 0..=3u8 {
            assert_eq!(ObjectDetection::from_gobj(v).unwrap().gobj(), v);
        }
        assert_eq!(ObjectDetection::from_gobj(4), None);
        for v in [0u8, 1, 3] {
            assert_eq!(ActivationStatus::from_gsta(v).unwrap().gsta(), v);
        }
        assert_eq!(ActivationStatus::from_gsta(2), None);
        for code in 0..=0x0Fu8 {
            assert_eq!(GripperFault::from_code(code).code(), code);
        }
        assert!(!GripperFault::None.is_fault());
        assert!(GripperFault::CommunicationTimeout.is_fault());
    }

    #[test]
    fn gripper_commands_are_checked_and_quantised() {
        assert!(GripperCommand::new(0.5, 1.0, 0.0).is_ok());
        assert!(matches!(
            GripperCommand::new(1.5, 1.0, 0.0),
            Err(GripperError::InvalidCommand { field: "position", .. })
        ));
        assert!(GripperCommand::new(0.5, f64::NAN, 0.0).is_err());
        assert_eq!(GripperCommand::new(1.0, 0.5, 0.0).unwrap().registers(), (255, 128, 0));
    }

    #[test]
    fn motion_limits_are_checked() {
        MotionLimits::TRANSIT.validate().unwrap();
        MotionLimits::FINE.validate().unwrap();
        let mut l = MotionLimits::TRANSIT;
        l.tcp_speed_m_s = 2.0;
        assert!(matches!(l.validate(), Err(ArmError::InvalidLimits { what: "tcp_speed_m_s", .. })));
        l.tcp_speed_m_s = -1.0;
        assert!(l.validate().is_err());
        assert!(MoveOptions::guarded(MotionLimits::FINE, f64::NAN).validate().is_err());
    }

    #[test]
    fn grasp_commands_keep_their_yaw_and_refuse_nonsense() {
        // No canonicalisation: the planner's choice of yaw or its twin is final.
        let c = GraspCommand::new(0.5, 0.0, 0.02, 3.0 * PI / 4.0).unwrap();
        assert_eq!(c.yaw, 3.0 * PI / 4.0);
        assert!(GraspCommand::new(f64::INFINITY, 0.0, 0.0, 0.0).is_err());
        let p = c.above(0.1);
        assert!((p.translation.z - 0.12).abs() < 1e-12);
    }

    #[test]
    fn fault_kinds_follow_the_error() {
        assert_eq!(
            DeviceFaultKind::of_arm(&ArmError::SafetyRefused { reason: "x".into() }),
            DeviceFaultKind::EnvelopeRefusal
        );
        assert_eq!(DeviceFaultKind::of_arm(&ArmError::Timeout { timeout_s: 1.0 }), DeviceFaultKind::Timeout);
        assert_eq!(DeviceFaultKind::of_arm(&ArmError::Communication("x".into())), DeviceFaultKind::Transport);
        assert_eq!(
            DeviceFaultKind::of_gripper(&GripperError::Fault(GripperFault::Overcurrent)),
            DeviceFaultKind::GripperFault
        );
        assert_eq!(DeviceFaultKind::of_gripper(&GripperError::NotActivated), DeviceFaultKind::Refused);
        let f = GraspFault {
            device: Device::Gripper,
            phase: GraspPhase::Close,
            kind: DeviceFaultKind::GripperFault,
            message: "gFLT 0x0E".into(),
        };
        assert_eq!(f.to_string(), "gripper gripper_fault during close: gFLT 0x0E");
    }
}
