//! The cell state machine: the supervisor that runs episodes by driving the perception
//! thread and the motion thread, and reacts to faults.
//!
//! ```text
//!   Idle ─▶ Perceive ─▶ Plan ─▶ Execute ─▶ Verify ─┬─▶ Perceive …
//!             │           │         │               └─▶ episode over (cleared / attempt limit / stuck)
//!             ▼           ▼         ▼
//!          FrameTimeout  Unplannable  ProtectiveStop / GripperFault / DeviceLink
//! ```
//!
//! Every wait on another thread has a deadline, so the supervisor never hangs. Faults and
//! their safe reactions (each logged once, with the reason):
//!
//! | fault | reaction |
//! |---|---|
//! | `FrameTimeout` (no valid frame, camera still there) | hold: the arm stays home; retry up to 3 times, then stop |
//! | `CameraGone` (no publisher on the frame service) | stop: no motion without a camera |
//! | `ModelRuntime` | stop |
//! | `NoAction` (every action masked) | end the episode: nothing graspable in view |
//! | `Unplannable` (IK failure, envelope violation) | no motion; a failed attempt, the scene unchanged |
//! | `GripperFault` | retreat home, re-activate the gripper once; stop if that fails |
//! | `EnvelopeRefusal` (the guard refused a motion mid-primitive), `DeviceTimeout`, `DeviceRefused` | retreat home, re-activate the gripper; stop if that fails |
//! | `ProtectiveStop` | stay stopped; clear it and go home once per episode; stop on a second one |
//! | `DeviceLink` (device not answering), `MotionTimeout`, `Halted` | stop |
//! | `PerceptionGone` / `PerceptionTimeout` (the perception thread died or hangs) | stop |
//!
//! Faults that come from a device carry the device and the primitive's phase
//! ([`AttemptRecord::fault_device`], [`AttemptRecord::fault_phase`]).
//!
//! A grasp is only executed if it was planned from a frame captured after the arm left the
//! camera's view ([`crate::perception`] enforces this), and only the most recent plan is
//! ever sent: a plan that missed its budget never reaches the motion side.

use crate::motion::{MotionDone, MotionError, MotionJob};
use crate::perception::{PerceptionFault, PerceptionRequest, PlannedGrasp};
use crossbeam_channel::{Receiver, Sender};
use hpsg_calib::config::Calibration;
use hpsg_calib::grasp::plan_pose;
use hpsg_hal::devices::{
    ArmError, Device, DeviceFaultKind, GraspCommand, GraspFault, GraspPhase, GraspPlan, GraspPrimitiveConfig,
    GraspReport, GripperError, PrimitiveError,
};
use hpsg_hal::kinematics::Joints;
pub use hpsg_hal::link::AttemptTruth;
use serde::{Deserialize, Serialize};
use std::time::{Duration, Instant};

/// Faults of the cell (see the module docs for the reactions).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, strum::IntoStaticStr, strum::EnumIter)]
#[serde(rename_all = "snake_case")]
#[strum(serialize_all = "snake_case")]
pub enum CellFault {
    FrameTimeout,
    CameraGone,
    ModelRuntime,
    PerceptionGone,
    PerceptionTimeout,
    NoAction,
    Unplannable,
    EnvelopeRefusal,
    GripperFault,
    ProtectiveStop,
    DeviceTimeout,
    DeviceRefused,
    DeviceLink,
    MotionTimeout,
    Halted,
}

impl CellFault {
    /// snake_case name, as in the records' JSON and the report.
    pub fn name(self) -> &'static str {
        self.into()
    }

    /// The cell fault of a fault the primitive recorded mid-way.
    pub fn of_grasp_fault(f: &GraspFault) -> Self {
        match f.kind {
            DeviceFaultKind::ProtectiveStop => Self::ProtectiveStop,
            DeviceFaultKind::GripperFault => Self::GripperFault,
            DeviceFaultKind::EnvelopeRefusal => Self::EnvelopeRefusal,
            DeviceFaultKind::Timeout => Self::DeviceTimeout,
            DeviceFaultKind::Transport => Self::DeviceLink,
            DeviceFaultKind::Refused => Self::DeviceRefused,
            DeviceFaultKind::Halted => Self::Halted,
        }
    }

    /// The cell fault of a motion job that failed as a whole, with the device it came from.
    pub fn of_motion_error(e: &MotionError) -> (Self, Option<Device>) {
        let arm = |e: &ArmError| match DeviceFaultKind::of_arm(e) {
            DeviceFaultKind::ProtectiveStop => Self::ProtectiveStop,
            DeviceFaultKind::EnvelopeRefusal => Self::EnvelopeRefusal,
            DeviceFaultKind::Timeout => Self::DeviceTimeout,
            DeviceFaultKind::Transport => Self::DeviceLink,
            DeviceFaultKind::Halted => Self::Halted,
            DeviceFaultKind::GripperFault | DeviceFaultKind::Refused => Self::DeviceRefused,
        };
        let gripper = |e: &GripperError| match DeviceFaultKind::of_gripper(e) {
            DeviceFaultKind::GripperFault => Self::GripperFault,
            DeviceFaultKind::Timeout => Self::DeviceTimeout,
            DeviceFaultKind::Transport => Self::DeviceLink,
            _ => Self::DeviceRefused,
        };
        match e {
            MotionError::Refused(PrimitiveError::Arm(a)) | MotionError::Arm { source: a, .. } => {
                (arm(a), Some(Device::Arm))
            }
            MotionError::Refused(PrimitiveError::Gripper(g)) | MotionError::Gripper { source: g, .. } => {
                (gripper(g), Some(Device::Gripper))
            }
            MotionError::GripperFault(_) => (Self::GripperFault, Some(Device::Gripper)),
            MotionError::Refused(_) => (Self::DeviceRefused, None),
        }
    }

    /// Faults after which the cell retreats home and re-activates the gripper.
    fn retreats(self) -> bool {
        matches!(self, Self::GripperFault | Self::EnvelopeRefusal | Self::DeviceTimeout | Self::DeviceRefused)
    }
}

/// Plans grasps that come as poses (the scripted policy) exactly as perception plans
/// actions: the same calibration, primitive and checks.
#[derive(Debug, Clone)]
pub struct PosePlanner {
    pub calibration: Calibration,
    pub primitive: GraspPrimitiveConfig,
}

/// Something that knows the truth about the scene (the twin; `None` on a real cell).
pub trait TruthSource {
    /// Reset the scene for a new episode; returns the number of objects.
    fn reset(&mut self, seed: u64) -> anyhow::Result<usize>;
    /// Start of an attempt (before motion).
    fn begin_attempt(&mut self, command: &GraspCommand) -> anyhow::Result<()>;
    /// End of an attempt: what really happened.
    fn end_attempt(&mut self) -> anyhow::Result<AttemptTruth>;
    /// A scripted grasp from ground-truth object poses (`None`: nothing left to grasp).
    fn oracle_grasp(&mut self) -> anyhow::Result<Option<GraspCommand>>;
    /// Save a picture of the scene for humans (the twin's front view).
    fn save_picture(&mut self, path: &std::path::Path) -> anyhow::Result<()>;
}

/// How an attempt's grasp was chosen: by the policy's selection rule
/// ([`hpsg_models::select::SelectionMode`]) or by the truth source's scripted policy.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, strum::IntoStaticStr)]
#[serde(rename_all = "snake_case")]
#[strum(serialize_all = "snake_case")]
pub enum GraspSelection {
    Greedy,
    Explore,
    ExploreFallback,
    Oracle,
}

impl From<hpsg_models::select::SelectionMode> for GraspSelection {
    fn from(mode: hpsg_models::select::SelectionMode) -> Self {
        use hpsg_models::select::SelectionMode;
        match mode {
            SelectionMode::Greedy => Self::Greedy,
            SelectionMode::Explore => Self::Explore,
            SelectionMode::ExploreFallback => Self::ExploreFallback,
        }
    }
}

impl GraspSelection {
    /// snake_case name, as in the records' JSON and the report.
    pub fn name(self) -> &'static str {
        self.into()
    }
}

/// One attempt as the run report lists it (and as `report.json` is read back).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct AttemptRecord {
    pub episode: u32,
    pub attempt: u32,
    pub frame_sequence: Option<u64>,
    /// `(rotation, row, col)` and Q.
    pub action: Option<[f64; 4]>,
    pub selection: Option<GraspSelection>,
    /// The grasp pose as executed (the plan's, with its chosen yaw).
    pub command: Option<GraspCommand>,
    /// The plan the motion side executed: the joints of every waypoint and the envelope's
    /// verdict.
    pub plan: Option<GraspPlan>,
    pub refused_candidates: u32,
    /// Perception stage times (ms), [`crate::telemetry::STAGES`] order.
    #[serde(deserialize_with = "crate::nan_null::opt_array")]
    pub stage_ms: Option<[f64; 9]>,
    pub report: Option<GraspReport>,
    /// The controller's verdict from the gripper's object flag.
    pub device_success: bool,
    pub truth: Option<AttemptTruth>,
    pub fault: Option<CellFault>,
    pub fault_message: Option<String>,
    /// The device a device fault came from.
    pub fault_device: Option<Device>,
    /// The primitive's phase when a device fault happened.
    pub fault_phase: Option<GraspPhase>,
    /// Wall time of the whole attempt (perceive → motion done), s.
    #[serde(deserialize_with = "crate::nan_null::f64")]
    pub wall_s: f64,
    /// Overlay picture, relative to the report.
    pub picture: Option<String>,
}

impl AttemptRecord {
    fn set_fault(&mut self, fault: CellFault, message: String) {
        self.fault = Some(fault);
        self.fault_message = Some(message);
    }

    fn set_device_fault(
        &mut self,
        fault: CellFault,
        device: Option<Device>,
        phase: Option<GraspPhase>,
        message: String,
    ) {
        self.set_fault(fault, message);
        self.fault_device = device;
        self.fault_phase = phase;
    }
}

/// Why an episode ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, strum::IntoStaticStr)]
#[serde(rename_all = "snake_case")]
#[strum(serialize_all = "snake_case")]
pub enum EpisodeEnd {
    Cleared,
    AttemptLimit,
    Stuck,
    NothingGraspable,
    /// A fault stopped the run.
    Stopped,
    /// SIGINT / SIGTERM: the attempt in progress finished (the arm home), then the run
    /// ended.
    Interrupted,
}

impl EpisodeEnd {
    /// snake_case name, as in the records' JSON and the report.
    pub fn name(self) -> &'static str {
        self.into()
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct EpisodeRecord {
    pub episode: u32,
    pub seed: u64,
    pub objects_at_start: Option<usize>,
    pub end: EpisodeEnd,
    pub attempts: u32,
    pub successes: u32,
    pub collisions: u32,
    /// Objects that left the workspace other than by a grasp (pushed off), ground truth.
    pub objects_lost: u32,
    pub stop_fault: Option<CellFault>,
}

/// What the supervisor needs to talk to the threads.
pub struct Supervisor {
    pub perception_tx: Sender<PerceptionRequest>,
    pub perception_rx: Receiver<Result<PlannedGrasp, PerceptionFault>>,
    pub motion_tx: Sender<MotionJob>,
    pub motion_rx: Receiver<MotionDone>,
    pub truth: Option<Box<dyn TruthSource>>,
    pub max_attempts: u32,
    pub stuck_after: u32,
    pub epsilon: f64,
    /// Perception deadline (beyond the frame timeout: inference on a loaded machine).
    pub perception_deadline: Duration,
    pub motion_deadline: Duration,
    /// Oldest frame (capture → execution) a plan may come from.
    pub max_plan_age: Duration,
    pub joints: Joints,
    /// Frames captured before this (monotonic ns) show a scene that has changed since: the
    /// arm was in view, the scene was reset, or it was settling.
    pub scene_valid_from_ns: u64,
    pub protective_stops_this_episode: u32,
    /// Called after each attempt (progress output).
    pub on_attempt: Box<dyn FnMut(&AttemptRecord)>,
    /// Take grasps from the truth source's scripted policy instead of the model (a
    /// ground-truth baseline and demo; perception is skipped).
    pub oracle: bool,
    /// Where to save a picture of the scene at the end of each episode.
    pub picture_dir: Option<std::path::PathBuf>,
    /// Plans the scripted policy's poses.
    pub planner: Option<PosePlanner>,
    /// Set by SIGINT / SIGTERM: no new attempt starts; the one in progress finishes.
    pub interrupt: std::sync::Arc<std::sync::atomic::AtomicBool>,
}

impl Supervisor {
    /// Whether an interrupt (SIGINT / SIGTERM) asked the run to end.
    pub fn interrupted(&self) -> bool {
        self.interrupt.load(std::sync::atomic::Ordering::Relaxed)
    }
}

const MAX_FRAME_TIMEOUTS: u32 = 3;

impl Supervisor {
    /// Home the arm (activate gripper); `Err` is a stop.
    pub fn home(&mut self, clear_protective_stop: bool) -> Result<MotionDone, (CellFault, String)> {
        self.motion_tx
            .send(MotionJob::Home { clear_protective_stop })
            .map_err(|_| (CellFault::DeviceLink, "motion thread is gone".to_string()))?;
        let done = self.wait_motion()?;
        if done.attempt != 0 {
            return Err((
                CellFault::DeviceLink,
                format!("motion side answered attempt {} to a homing job", done.attempt),
            ));
        }
        if let Err(e) = &done.result {
            let (fault, _) = CellFault::of_motion_error(e);
            return Err((fault, format!("homing failed: {e}")));
        }
        self.after_motion(&done);
        Ok(done)
    }

    /// The scene may have changed until now (a reset, or a truth source letting it settle):
    /// perception takes only frames captured after this moment. Frames stamp their capture
    /// on the host's monotonic clock, which every process on the cell PC shares.
    fn scene_changed_now(&mut self) {
        self.scene_valid_from_ns = self.scene_valid_from_ns.max(hpsg_hal::frame::monotonic_now_ns());
    }

    fn after_motion(&mut self, done: &MotionDone) {
        self.scene_valid_from_ns = done.out_of_view_ns;
        if let Some(q) = done.joints {
            self.joints = q;
        }
    }

    fn wait_motion(&mut self) -> Result<MotionDone, (CellFault, String)> {
        self.motion_rx.recv_timeout(self.motion_deadline).map_err(|_| {
            (CellFault::MotionTimeout, format!("no answer from the motion side within {:?}", self.motion_deadline))
        })
    }

    fn perceive(&mut self) -> Result<PlannedGrasp, (CellFault, String)> {
        let mut timeouts = 0;
        let mut stale = 0;
        loop {
            let req = PerceptionRequest {
                not_before_ns: self.scene_valid_from_ns,
                joints: self.joints,
                epsilon: self.epsilon,
            };
            self.perception_tx
                .send(req)
                .map_err(|_| (CellFault::PerceptionGone, "perception thread is gone".to_string()))?;
            let reply = self.perception_rx.recv_timeout(self.perception_deadline).map_err(|e| match e {
                crossbeam_channel::RecvTimeoutError::Disconnected => {
                    (CellFault::PerceptionGone, "perception thread is gone".to_string())
                }
                crossbeam_channel::RecvTimeoutError::Timeout => (
                    CellFault::PerceptionTimeout,
                    format!("perception did not answer within {:?}", self.perception_deadline),
                ),
            })?;
            match reply {
                Ok(p) => {
                    let age = Duration::from_nanos(hpsg_hal::frame::monotonic_now_ns().saturating_sub(p.capture_ns));
                    if age <= self.max_plan_age {
                        return Ok(p);
                    }
                    // Never execute a stale plan; ask for a new one (bounded, so a machine
                    // too slow for its budgets ends in a fault instead of looping).
                    stale += 1;
                    tracing::warn!(age_ms = age.as_millis() as u64, stale, "plan too old to execute; perceiving again");
                    if stale >= 10 {
                        return Err((
                            CellFault::ModelRuntime,
                            format!("10 plans in a row older than {:?}", self.max_plan_age),
                        ));
                    }
                }
                Err(PerceptionFault::FrameTimeout { .. }) if timeouts + 1 < MAX_FRAME_TIMEOUTS => {
                    timeouts += 1;
                    tracing::warn!(timeouts, "fault frame_timeout: holding (arm home), waiting for the camera again");
                }
                Err(e @ PerceptionFault::FrameTimeout { .. }) => return Err((CellFault::FrameTimeout, e.to_string())),
                Err(e @ PerceptionFault::CameraGone { .. }) => return Err((CellFault::CameraGone, e.to_string())),
                Err(e @ (PerceptionFault::Transport(_) | PerceptionFault::Model(_))) => {
                    return Err((CellFault::ModelRuntime, e.to_string()));
                }
                Err(e @ PerceptionFault::NoAction) => return Err((CellFault::NoAction, e.to_string())),
                Err(e @ PerceptionFault::Unplannable(_)) => return Err((CellFault::Unplannable, e.to_string())),
            }
        }
    }

    /// Run one episode. Returns its record and the attempts; `stop` is set if a fault
    /// ended the whole run (the cell is then in its safe state: arm home or stopped).
    pub fn run_episode(&mut self, episode: u32, seed: u64) -> (EpisodeRecord, Vec<AttemptRecord>, bool) {
        let mut attempts = Vec::new();
        let mut rec = EpisodeRecord {
            episode,
            seed,
            objects_at_start: None,
            end: EpisodeEnd::Stopped,
            attempts: 0,
            successes: 0,
            collisions: 0,
            objects_lost: 0,
            stop_fault: None,
        };
        self.protective_stops_this_episode = 0;
        if let Some(truth) = self.truth.as_mut() {
            match truth.reset(seed) {
                Ok(n) => {
                    rec.objects_at_start = Some(n);
                    // A frame from before the reset shows the previous episode's table.
                    self.scene_changed_now();
                }
                Err(e) => {
                    tracing::error!("fault device_link: resetting the scene failed: {e:#}; stopping");
                    rec.stop_fault = Some(CellFault::DeviceLink);
                    return (rec, attempts, true);
                }
            }
        }
        let mut unchanged = 0;
        let mut stop = false;
        while rec.attempts < self.max_attempts {
            if self.interrupted() {
                tracing::warn!("interrupted: no new attempt; the arm is home");
                rec.end = EpisodeEnd::Interrupted;
                stop = true;
                break;
            }
            let attempt = rec.attempts + 1;
            let (record, fatal) = self.run_attempt(episode, attempt);
            rec.attempts = attempt;
            let success = record.truth.as_ref().map(|t| t.success).unwrap_or(record.device_success);
            let collision = record.truth.as_ref().is_some_and(|t| t.collision);
            // Without ground truth a failed grasp counts as "no change" (conservative).
            let changed = record.truth.as_ref().map(|t| t.scene_changed).unwrap_or(success);
            let cleared = record.truth.as_ref().is_some_and(|t| t.objects_remaining == 0);
            rec.successes += success as u32;
            rec.collisions += collision as u32;
            rec.objects_lost += record.truth.as_ref().map_or(0, |t| t.objects_lost as u32);
            unchanged = if changed { 0 } else { unchanged + 1 };
            let fault = record.fault;
            if fatal.is_some() && record.command.is_none() {
                // Stopped before a grasp was planned (camera gone, model failure): not an
                // attempt; the episode record keeps the fault.
                rec.attempts -= 1;
            } else {
                (self.on_attempt)(&record);
                attempts.push(record);
            }
            if let Some(f) = fatal {
                rec.stop_fault = Some(f);
                rec.end = EpisodeEnd::Stopped;
                stop = true;
                break;
            }
            if fault == Some(CellFault::NoAction) {
                rec.end = EpisodeEnd::NothingGraspable;
                rec.attempts -= 1; // no grasp was attempted
                attempts.pop();
                break;
            }
            if cleared {
                rec.end = EpisodeEnd::Cleared;
                break;
            }
            if unchanged >= self.stuck_after {
                rec.end = EpisodeEnd::Stuck;
                break;
            }
            rec.end = EpisodeEnd::AttemptLimit;
        }
        if let (Some(truth), Some(dir)) = (self.truth.as_mut(), self.picture_dir.as_ref()) {
            let path = dir.join(format!("episode-{episode:03}-front.png"));
            match truth.save_picture(&path) {
                Ok(()) => tracing::info!(path = %path.display(), "front view of the scene saved"),
                Err(e) => tracing::warn!("no front view for episode {episode}: {e:#}"),
            }
        }
        (rec, attempts, stop)
    }

    /// One attempt: perceive, execute, verify. Returns the record and, if the run must
    /// stop, the fault.
    fn run_attempt(&mut self, episode: u32, attempt: u32) -> (AttemptRecord, Option<CellFault>) {
        let start = Instant::now();
        let mut rec = AttemptRecord {
            episode,
            attempt,
            frame_sequence: None,
            action: None,
            selection: None,
            command: None,
            plan: None,
            refused_candidates: 0,
            stage_ms: None,
            report: None,
            device_success: false,
            truth: None,
            fault: None,
            fault_message: None,
            fault_device: None,
            fault_phase: None,
            wall_s: 0.0,
            picture: None,
        };
        if self.oracle {
            return self.run_oracle_attempt(rec, start);
        }
        let planned = match self.perceive() {
            Ok(p) => p,
            Err((f @ CellFault::Unplannable, msg)) => {
                tracing::warn!("fault unplannable: {msg}; no motion, counted as a failed attempt");
                rec.set_fault(f, msg);
                rec.wall_s = start.elapsed().as_secs_f64();
                return (rec, None);
            }
            Err((f @ CellFault::NoAction, msg)) => {
                tracing::info!("{msg}: ending the episode");
                rec.set_fault(f, msg);
                return (rec, None);
            }
            Err((f, msg)) => {
                tracing::error!(fault = ?f, "{msg}; stopping in the safe state (arm home, no motion)");
                rec.set_fault(f, msg);
                return (rec, Some(f));
            }
        };
        let a = planned.action;
        rec.frame_sequence = Some(planned.frame_sequence);
        rec.action = Some([a.action.rotation as f64, a.action.row as f64, a.action.col as f64, a.q as f64]);
        rec.selection = Some(planned.selection.mode.into());
        rec.refused_candidates = planned.refused_candidates;
        rec.stage_ms = Some(planned.stage_ms);
        self.execute(rec, planned.plan, start)
    }

    /// A grasp from the scripted policy (no perception).
    fn run_oracle_attempt(&mut self, mut rec: AttemptRecord, start: Instant) -> (AttemptRecord, Option<CellFault>) {
        let oracle = match self.truth.as_mut().map(|t| t.oracle_grasp()) {
            Some(Ok(c)) => c,
            Some(Err(e)) => {
                rec.set_fault(CellFault::DeviceLink, format!("scripted policy failed: {e:#}"));
                return (rec, Some(CellFault::DeviceLink));
            }
            None => {
                rec.set_fault(
                    CellFault::NoAction,
                    "the scripted policy needs a device with ground truth (the twin)".into(),
                );
                return (rec, Some(CellFault::NoAction));
            }
        };
        let Some(pose) = oracle else {
            rec.set_fault(CellFault::NoAction, "scripted policy: nothing left to grasp".into());
            return (rec, None);
        };
        rec.selection = Some(GraspSelection::Oracle);
        let Some(planner) = self.planner.as_ref() else {
            rec.set_fault(CellFault::Unplannable, "no planner for the scripted policy's poses".into());
            return (rec, Some(CellFault::Unplannable));
        };
        match plan_pose(&planner.calibration, &pose, &self.joints, &planner.primitive) {
            Ok(plan) => self.execute(rec, plan, start),
            Err(e) => {
                tracing::warn!("fault unplannable: scripted grasp refused by the planner: {e}");
                rec.command = Some(pose);
                rec.set_fault(CellFault::Unplannable, e.to_string());
                rec.wall_s = start.elapsed().as_secs_f64();
                (rec, None)
            }
        }
    }

    /// Execute `plan` on the motion side and verify the outcome.
    fn execute(
        &mut self,
        mut rec: AttemptRecord,
        plan: GraspPlan,
        start: Instant,
    ) -> (AttemptRecord, Option<CellFault>) {
        let attempt = rec.attempt;
        let command = plan.grasp;
        rec.command = Some(command);
        rec.plan = Some(plan);
        if let Some(truth) = self.truth.as_mut()
            && let Err(e) = truth.begin_attempt(&command)
        {
            let msg = format!("device refused to start the attempt: {e:#}");
            tracing::error!("fault device_link: {msg}; stopping");
            rec.set_fault(CellFault::DeviceLink, msg);
            return (rec, Some(CellFault::DeviceLink));
        }
        if self.motion_tx.send(MotionJob::Grasp { attempt, plan: Box::new(plan) }).is_err() {
            rec.set_fault(CellFault::DeviceLink, "motion thread is gone".into());
            return (rec, Some(CellFault::DeviceLink));
        }
        let done = match self.wait_motion() {
            Ok(d) if d.attempt == attempt => d,
            Ok(d) => {
                let msg = format!("motion side answered attempt {} while {attempt} was running", d.attempt);
                tracing::error!("fault device_link: {msg}; stopping");
                rec.set_fault(CellFault::DeviceLink, msg);
                return (rec, Some(CellFault::DeviceLink));
            }
            Err((f, msg)) => {
                tracing::error!("fault {f:?}: {msg}; stopping");
                rec.set_fault(f, msg);
                return (rec, Some(f));
            }
        };
        self.after_motion(&done);
        let mut fatal = None;
        match &done.result {
            Ok(report) => {
                rec.device_success = report.device_success();
                rec.report = Some(report.clone());
                if let Some(fault) = &report.fault {
                    rec.set_device_fault(
                        CellFault::of_grasp_fault(fault),
                        Some(fault.device),
                        Some(fault.phase),
                        format!("{} during {}", fault.message, fault.phase),
                    );
                }
            }
            Err(e) => {
                let (fault, device) = CellFault::of_motion_error(e);
                rec.set_device_fault(fault, device, None, e.to_string());
            }
        }
        if let Some(truth) = self.truth.as_mut() {
            match truth.end_attempt() {
                Ok(t) => rec.truth = Some(t),
                Err(e) => tracing::warn!("no ground truth for attempt {attempt}: {e:#}"),
            }
            // Judging may let the scene settle (the twin steps physics): the next plan
            // must come from a frame of the judged scene, not one taken while it moved.
            self.scene_changed_now();
        }
        // Safe reactions to motion-side faults.
        if done.protective_stop.is_some() || rec.fault == Some(CellFault::ProtectiveStop) {
            self.protective_stops_this_episode += 1;
            if self.protective_stops_this_episode > 1 {
                tracing::error!("fault protective_stop: second protective stop this episode; staying stopped");
                fatal = Some(CellFault::ProtectiveStop);
            } else {
                tracing::warn!("fault protective_stop: clearing it and retreating home");
                if let Err((f, msg)) = self.home(true) {
                    // The cell stays in its protective stop: that is the stop's cause (a
                    // real cell that may not unlock it lands here, refused before any motion).
                    tracing::error!("recovery failed ({}: {msg}); staying stopped", f.name());
                    fatal = Some(CellFault::ProtectiveStop);
                }
            }
        } else if rec.fault.is_some_and(CellFault::retreats) || done.gripper.is_some_and(|g| g.fault.is_fault()) {
            let name = rec.fault.map_or("gripper_fault", CellFault::name);
            tracing::warn!("fault {name}: retreating home and re-activating the gripper");
            if let Err((f, msg)) = self.home(false) {
                tracing::error!("recovery failed ({msg}); stopping");
                fatal = Some(f);
            }
        } else if let Some(f @ (CellFault::DeviceLink | CellFault::Halted)) = rec.fault {
            tracing::error!("fault {}: {}; stopping", f.name(), rec.fault_message.as_deref().unwrap_or(""));
            fatal = Some(f);
        }
        rec.wall_s = start.elapsed().as_secs_f64();
        (rec, fatal)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crossbeam_channel::bounded;
    use hpsg_calib::grasp::GraspError;
    use std::sync::Arc;
    use std::sync::atomic::{AtomicU32, Ordering};

    /// A supervisor whose perception always answers `fault`, and a motion side that counts
    /// the jobs it gets (and answers them as if homing worked).
    fn supervisor(fault: fn() -> PerceptionFault) -> (Supervisor, Arc<AtomicU32>) {
        let (req_tx, req_rx) = bounded::<PerceptionRequest>(1);
        let (plan_tx, plan_rx) = bounded(1);
        std::thread::spawn(move || {
            for _ in req_rx {
                if plan_tx.send(Err(fault())).is_err() {
                    break;
                }
            }
        });
        let (job_tx, job_rx) = bounded::<MotionJob>(1);
        let (done_tx, done_rx) = bounded::<MotionDone>(1);
        let grasps = Arc::new(AtomicU32::new(0));
        let counter = Arc::clone(&grasps);
        std::thread::spawn(move || {
            for job in job_rx {
                if let MotionJob::Grasp { .. } = job {
                    counter.fetch_add(1, Ordering::Relaxed);
                }
                let _ = done_tx.send(MotionDone {
                    attempt: 0,
                    result: Err(MotionError::GripperFault(hpsg_hal::devices::GripperFault::Internal)),
                    protective_stop: None,
                    gripper: None,
                    out_of_view_ns: 0,
                    joints: None,
                });
            }
        });
        let sup = Supervisor {
            perception_tx: req_tx,
            perception_rx: plan_rx,
            motion_tx: job_tx,
            motion_rx: done_rx,
            truth: None,
            max_attempts: 30,
            stuck_after: 3,
            epsilon: 0.0,
            perception_deadline: Duration::from_secs(10),
            motion_deadline: Duration::from_secs(10),
            max_plan_age: Duration::from_secs(1),
            joints: [0.0; 6],
            scene_valid_from_ns: 0,
            protective_stops_this_episode: 0,
            on_attempt: Box::new(|_| {}),
            oracle: false,
            picture_dir: None,
            planner: None,
            interrupt: Default::default(),
        };
        (sup, grasps)
    }

    #[test]
    fn unplannable_grasps_never_reach_the_motion_side_and_the_episode_ends_stuck() {
        let (mut sup, grasps) = supervisor(|| PerceptionFault::Unplannable(GraspError::NoDepth { row: 3, col: 4 }));
        let (rec, attempts, stop) = sup.run_episode(0, 0);
        assert!(!stop);
        assert_eq!(rec.end, EpisodeEnd::Stuck);
        assert_eq!(rec.attempts, 3);
        assert_eq!(attempts.len(), 3);
        assert!(attempts.iter().all(|a| a.fault == Some(CellFault::Unplannable) && a.command.is_none()));
        assert!(attempts[0].fault_message.as_deref().unwrap().contains("no valid depth"));
        assert_eq!(grasps.load(Ordering::Relaxed), 0);
    }

    #[test]
    fn camera_gone_stops_the_run_without_motion() {
        let (mut sup, grasps) = supervisor(|| PerceptionFault::CameraGone { waited_ms: 3000 });
        let (rec, attempts, stop) = sup.run_episode(0, 0);
        assert!(stop);
        assert_eq!(rec.end, EpisodeEnd::Stopped);
        assert_eq!(rec.stop_fault, Some(CellFault::CameraGone));
        assert_eq!(rec.attempts, 0);
        assert!(attempts.is_empty());
        assert_eq!(grasps.load(Ordering::Relaxed), 0);
    }

    #[test]
    fn an_interrupt_starts_no_attempt() {
        let (mut sup, grasps) = supervisor(|| PerceptionFault::NoAction);
        sup.interrupt.store(true, Ordering::Relaxed);
        let (rec, attempts, stop) = sup.run_episode(0, 0);
        assert!(stop);
        assert_eq!((rec.end, rec.attempts), (EpisodeEnd::Interrupted, 0));
        assert!(attempts.is_empty());
        assert_eq!(grasps.load(Ordering::Relaxed), 0);
    }

    #[test]
    fn cell_fault_names_are_their_json_names() {
        use strum::IntoEnumIterator;
        for f in CellFault::iter() {
            assert_eq!(serde_json::to_value(f).unwrap(), f.name());
        }
        assert_eq!(CellFault::EnvelopeRefusal.name(), "envelope_refusal");
        assert_eq!(EpisodeEnd::Interrupted.name(), "interrupted");
    }

    #[test]
    fn device_faults_keep_their_kind() {
        use hpsg_hal::devices::{ArmError, GripperError, GripperFault};
        let f = |device, kind| GraspFault { device, phase: GraspPhase::Descend, kind, message: String::new() };
        assert_eq!(
            CellFault::of_grasp_fault(&f(Device::Arm, DeviceFaultKind::EnvelopeRefusal)),
            CellFault::EnvelopeRefusal
        );
        assert_eq!(
            CellFault::of_grasp_fault(&f(Device::Arm, DeviceFaultKind::ProtectiveStop)),
            CellFault::ProtectiveStop
        );
        assert_eq!(CellFault::of_grasp_fault(&f(Device::Gripper, DeviceFaultKind::Timeout)), CellFault::DeviceTimeout);
        let refused = MotionError::Refused(PrimitiveError::Arm(ArmError::SafetyRefused { reason: "x".into() }));
        assert_eq!(CellFault::of_motion_error(&refused), (CellFault::EnvelopeRefusal, Some(Device::Arm)));
        let gripper =
            MotionError::Gripper { step: "activating", source: GripperError::Fault(GripperFault::Overcurrent) };
        assert_eq!(CellFault::of_motion_error(&gripper), (CellFault::GripperFault, Some(Device::Gripper)));
        let link = MotionError::Arm { step: "moving home", source: ArmError::Communication("gone".into()) };
        assert_eq!(CellFault::of_motion_error(&link).0, CellFault::DeviceLink);
    }

    #[test]
    fn frame_timeouts_are_retried_then_stop() {
        let (mut sup, grasps) = supervisor(|| PerceptionFault::FrameTimeout { waited_ms: 3000, publishers: 1 });
        let (rec, _, stop) = sup.run_episode(0, 0);
        assert!(stop);
        assert_eq!(rec.stop_fault, Some(CellFault::FrameTimeout));
        assert_eq!(grasps.load(Ordering::Relaxed), 0);
    }
}
