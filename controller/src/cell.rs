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
//! | `ProtectiveStop` | stay stopped; clear it and go home once per episode; stop on a second one |
//! | `DeviceLink` (device not answering) or motion timeout | stop |
//!
//! A grasp is only executed if it was planned from a frame captured after the arm left the
//! camera's view ([`crate::perception`] enforces this), and only the most recent plan is
//! ever sent: a plan that missed its budget never reaches the motion side.

use crate::motion::{MotionDone, MotionJob};
use crate::perception::{PerceptionFault, PerceptionRequest, PlannedGrasp};
use crossbeam_channel::{Receiver, Sender};
use hpsg_hal::devices::{GraspCommand, GraspReport};
use hpsg_hal::kinematics::Joints;
use serde::Serialize;
use std::time::{Duration, Instant};

/// Faults of the cell (see the module docs for the reactions).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum CellFault {
    FrameTimeout,
    CameraGone,
    ModelRuntime,
    NoAction,
    Unplannable,
    GripperFault,
    ProtectiveStop,
    DeviceLink,
    MotionTimeout,
}

impl CellFault {
    /// snake_case name, as in the records' JSON and the report.
    pub fn name(self) -> &'static str {
        match self {
            CellFault::FrameTimeout => "frame_timeout",
            CellFault::CameraGone => "camera_gone",
            CellFault::ModelRuntime => "model_runtime",
            CellFault::NoAction => "no_action",
            CellFault::Unplannable => "unplannable",
            CellFault::GripperFault => "gripper_fault",
            CellFault::ProtectiveStop => "protective_stop",
            CellFault::DeviceLink => "device_link",
            CellFault::MotionTimeout => "motion_timeout",
        }
    }
}

/// Ground truth of one attempt, when the device can tell (the MuJoCo twin).
#[derive(Debug, Clone, Serialize, serde::Deserialize, PartialEq)]
pub struct AttemptTruth {
    pub success: bool,
    pub collision: bool,
    pub scene_changed: bool,
    pub objects_remaining: usize,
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

/// One attempt as the run report lists it.
#[derive(Debug, Clone, Serialize)]
pub struct AttemptRecord {
    pub episode: u32,
    pub attempt: u32,
    pub frame_sequence: Option<u64>,
    /// `(rotation, row, col)` and Q.
    pub action: Option<[f64; 4]>,
    pub selection: Option<&'static str>,
    pub command: Option<GraspCommand>,
    pub joints: Option<Joints>,
    pub refused_candidates: u32,
    /// Perception stage times (ms), [`crate::telemetry::STAGES`] order.
    pub stage_ms: Option<[f64; 9]>,
    pub report: Option<GraspReport>,
    /// The controller's verdict from the gripper's object flag.
    pub device_success: bool,
    pub truth: Option<AttemptTruth>,
    pub fault: Option<CellFault>,
    pub fault_message: Option<String>,
    /// Wall time of the whole attempt (perceive → motion done), s.
    pub wall_s: f64,
    /// Overlay picture, relative to the report.
    pub picture: Option<String>,
}

impl AttemptRecord {
    fn set_fault(&mut self, fault: CellFault, message: String) {
        self.fault = Some(fault);
        self.fault_message = Some(message);
    }
}

/// Why an episode ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum EpisodeEnd {
    Cleared,
    AttemptLimit,
    Stuck,
    NothingGraspable,
    Stopped,
}

impl EpisodeEnd {
    /// snake_case name, as in the records' JSON and the report.
    pub fn name(self) -> &'static str {
        match self {
            EpisodeEnd::Cleared => "cleared",
            EpisodeEnd::AttemptLimit => "attempt_limit",
            EpisodeEnd::Stuck => "stuck",
            EpisodeEnd::NothingGraspable => "nothing_graspable",
            EpisodeEnd::Stopped => "stopped",
        }
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct EpisodeRecord {
    pub episode: u32,
    pub seed: u64,
    pub objects_at_start: Option<usize>,
    pub end: EpisodeEnd,
    pub attempts: u32,
    pub successes: u32,
    pub collisions: u32,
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
    pub out_of_view_ns: u64,
    pub protective_stops_this_episode: u32,
    /// Called after each attempt (progress output).
    pub on_attempt: Box<dyn FnMut(&AttemptRecord)>,
    /// Take grasps from the truth source's scripted policy instead of the model (a
    /// ground-truth baseline and demo; perception is skipped).
    pub oracle: bool,
    /// Where to save a picture of the scene at the end of each episode.
    pub picture_dir: Option<std::path::PathBuf>,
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
            return Err((CellFault::DeviceLink, format!("homing failed: {e}")));
        }
        self.after_motion(&done);
        Ok(done)
    }

    fn after_motion(&mut self, done: &MotionDone) {
        self.out_of_view_ns = done.out_of_view_ns;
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
            let req =
                PerceptionRequest { not_before_ns: self.out_of_view_ns, joints: self.joints, epsilon: self.epsilon };
            self.perception_tx
                .send(req)
                .map_err(|_| (CellFault::ModelRuntime, "perception thread is gone".to_string()))?;
            let reply = self.perception_rx.recv_timeout(self.perception_deadline).map_err(|_| {
                (CellFault::ModelRuntime, format!("perception did not answer within {:?}", self.perception_deadline))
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
            stop_fault: None,
        };
        self.protective_stops_this_episode = 0;
        if let Some(truth) = self.truth.as_mut() {
            match truth.reset(seed) {
                Ok(n) => rec.objects_at_start = Some(n),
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
            joints: None,
            refused_candidates: 0,
            stage_ms: None,
            report: None,
            device_success: false,
            truth: None,
            fault: None,
            fault_message: None,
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
        rec.action = Some([a.rotation as f64, a.row as f64, a.col as f64, a.q as f64]);
        rec.selection = Some(match planned.selection.mode {
            hpsg_models::select::SelectionMode::Greedy => "greedy",
            hpsg_models::select::SelectionMode::Explore => "explore",
            hpsg_models::select::SelectionMode::ExploreFallback => "explore_fallback",
        });
        rec.refused_candidates = planned.refused_candidates;
        rec.stage_ms = Some(planned.stage_ms);
        rec.joints = Some(planned.plan.joints);
        let t = planned.plan.target;
        let command = GraspCommand { x: t.x, y: t.y, z: t.z, yaw: planned.plan.yaw_rad };
        rec.command = Some(command);

        self.execute(rec, command, start)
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
        let Some(command) = oracle else {
            rec.set_fault(CellFault::NoAction, "scripted policy: nothing left to grasp".into());
            return (rec, None);
        };
        rec.selection = Some("oracle");
        rec.command = Some(command);
        self.execute(rec, command, start)
    }

    /// Execute `command` on the motion side and verify the outcome.
    fn execute(
        &mut self,
        mut rec: AttemptRecord,
        command: GraspCommand,
        start: Instant,
    ) -> (AttemptRecord, Option<CellFault>) {
        let attempt = rec.attempt;
        if let Some(truth) = self.truth.as_mut()
            && let Err(e) = truth.begin_attempt(&command)
        {
            let msg = format!("device refused to start the attempt: {e:#}");
            tracing::error!("fault device_link: {msg}; stopping");
            rec.set_fault(CellFault::DeviceLink, msg);
            return (rec, Some(CellFault::DeviceLink));
        }
        if self.motion_tx.send(MotionJob::Grasp { attempt, command }).is_err() {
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
                    let kind = if fault.protective_stop { CellFault::ProtectiveStop } else { CellFault::GripperFault };
                    rec.set_fault(kind, format!("{} during {}", fault.message, fault.phase));
                }
            }
            Err(e) => rec.set_fault(CellFault::DeviceLink, e.clone()),
        }
        if let Some(truth) = self.truth.as_mut() {
            match truth.end_attempt() {
                Ok(t) => rec.truth = Some(t),
                Err(e) => tracing::warn!("no ground truth for attempt {attempt}: {e:#}"),
            }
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
                    tracing::error!("recovery failed ({msg}); staying stopped");
                    fatal = Some(f);
                }
            }
        } else if rec.fault == Some(CellFault::GripperFault) || done.gripper.is_some_and(|g| g.fault.is_fault()) {
            tracing::warn!("fault gripper_fault: retreating home and re-activating the gripper");
            if let Err((f, msg)) = self.home(false) {
                tracing::error!("recovery failed ({msg}); stopping");
                fatal = Some(f);
            }
        } else if rec.fault == Some(CellFault::DeviceLink) {
            tracing::error!("fault device_link: {}; stopping", rec.fault_message.as_deref().unwrap_or(""));
            fatal = Some(CellFault::DeviceLink);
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
                    result: Err("test motion side".into()),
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
            out_of_view_ns: 0,
            protective_stops_this_episode: 0,
            on_attempt: Box::new(|_| {}),
            oracle: false,
            picture_dir: None,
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
    fn frame_timeouts_are_retried_then_stop() {
        let (mut sup, grasps) = supervisor(|| PerceptionFault::FrameTimeout { waited_ms: 3000, publishers: 1 });
        let (rec, _, stop) = sup.run_episode(0, 0);
        assert!(stop);
        assert_eq!(rec.stop_fault, Some(CellFault::FrameTimeout));
        assert_eq!(grasps.load(Ordering::Relaxed), 0);
    }
}
