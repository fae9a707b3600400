//! The MuJoCo cell as a training environment: `hpsg_sim::SimEnv` behind [`GraspEnv`].
//!
//! Every step goes through the same code the controller runs on a frame, minus the
//! shared-memory transport and the ONNX runtime:
//!
//! ```text
//! SimEnv::observe (MuJoCo render, registered RGB-D)  → FrameValidator (the frame contract)
//!   → HeightmapProjector (the calibration)           → heightmap the agent acts on
//! action (rotation, row, col) → plan_action (target, IK of every waypoint, envelope)
//!   → the GraspPlan → SimEnv::execute_grasp (run_grasp_primitive behind the cell's
//!     GuardedArm: the same plan type and safety layer as the controller's motion thread)
//!   → ground truth: success, collision during descent, scene change, object distances
//! ```
//!
//! An action the planner refuses (outside the envelope, no IK solution, no depth at the
//! cell) is **not executed**, exactly as on the cell, and counts as a failed attempt that
//! changed nothing: the policy learns that such cells are worth nothing. The episode rules
//! (30 attempts, stuck after 10 unchanged) are kept here over all attempts, refused ones
//! included, so a policy cannot dodge the stuck rule by proposing unreachable grasps.
//!
//! Determinism: MuJoCo's stepping is deterministic on one machine and the scene of an
//! episode is a function of its seed, so replaying an episode's actions after a resume
//! reproduces it (the trainer relies on this, see `crate::run`).

use std::path::Path;
use std::time::Instant;

use hpsg_calib::config::Calibration;
use hpsg_calib::grasp::{GraspAction, plan_action};
use hpsg_calib::guard::MotionGuard;
use hpsg_calib::heightmap::Heightmap;
use hpsg_calib::projection::HeightmapProjector;
use hpsg_hal::devices::GraspPrimitiveConfig;
use hpsg_hal::frame::{FrameLimits, FrameValidator, RgbdFrame, monotonic_now_ns};
use hpsg_sim::env::{AttemptExecution, EnvConfig, EpisodeStatus, SimEnv};
use hpsg_sim::{HOME_JOINTS, Scenario};

use crate::env::{EnvTimings, EpisodeRules, GraspEnv, StepResult};
use crate::error::TrainError;
use crate::reward::GraspOutcome;

/// Counters of one environment instance (for logs and tests).
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct SimEnvCounters {
    /// Grasps executed in MuJoCo.
    pub executed: u64,
    /// Actions the planner refused (not executed).
    pub refused: u64,
}

/// The twin behind the training trait. See the module docs.
pub struct SimGraspEnv {
    env: SimEnv,
    calibration: Calibration,
    guard: MotionGuard,
    primitive: GraspPrimitiveConfig,
    projector: HeightmapProjector,
    validator: FrameValidator,
    frame: Box<RgbdFrame>,
    /// The heightmap of the last observation: actions are planned on what the agent saw.
    seen: Heightmap,
    observed: bool,
    sequence: u64,
    rules: EpisodeRules,
    attempts: u32,
    unchanged: u32,
    /// Counters since construction.
    pub counters: SimEnvCounters,
    timings: EnvTimings,
}

impl std::fmt::Debug for SimGraspEnv {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SimGraspEnv")
            .field("episode", self.env.episode())
            .field("counters", &self.counters)
            .finish_non_exhaustive()
    }
}

fn env_err(what: &str) -> impl Fn(hpsg_sim::SimError) -> TrainError + '_ {
    move |e| TrainError::Env(format!("{what}: {e}"))
}

impl SimGraspEnv {
    /// The sim cell with `scenario` objects, seen through the calibration file
    /// `calibration`, running each grasp as `execution` says.
    pub fn new(
        scenario: &str,
        calibration: &Path,
        rules: EpisodeRules,
        execution: AttemptExecution,
    ) -> Result<Self, TrainError> {
        let scenario: Scenario =
            scenario.parse().map_err(|e| TrainError::Config(format!("scenario '{scenario}': {e}")))?;
        Self::with_config(calibration, EnvConfig { scenario, rules, execution, ..EnvConfig::default() })
    }

    /// The sim cell built from `config` (its episode rules included), seen through the
    /// calibration file `calibration`.
    pub fn with_config(calibration: &Path, config: EnvConfig) -> Result<Self, TrainError> {
        let rules = config.rules;
        let calibration = Calibration::from_file(calibration)
            .map_err(|e| TrainError::Config(format!("calibration {}: {e}", calibration.display())))?;
        let projector = HeightmapProjector::new(&calibration)
            .map_err(|e| TrainError::Config(format!("heightmap projection of the calibration: {e}")))?;
        let env = SimEnv::new(config).map_err(env_err("starting the MuJoCo cell"))?;
        // Frames are validated right after rendering; the age limit guards against clocks,
        // not against a slow renderer, so it is generous here.
        let validator = FrameValidator::new(FrameLimits { max_age_ms: 60_000.0, ..FrameLimits::default() });
        let seen = projector.new_heightmap();
        let guard = MotionGuard::for_calibration(&calibration);
        let primitive = env.config().primitive;
        Ok(Self {
            env,
            calibration,
            guard,
            primitive,
            projector,
            validator,
            frame: RgbdFrame::new_boxed(),
            seen,
            observed: false,
            sequence: 0,
            rules,
            attempts: 0,
            unchanged: 0,
            counters: SimEnvCounters::default(),
            timings: EnvTimings::default(),
        })
    }

    /// The simulator (for pictures and tests).
    pub fn sim(&mut self) -> &mut SimEnv {
        &mut self.env
    }

    /// The calibration the cell is seen and planned through.
    pub fn calibration(&self) -> &Calibration {
        &self.calibration
    }

    /// The twin's grasp primitive, which the planner plans every action for.
    pub fn primitive(&self) -> &GraspPrimitiveConfig {
        &self.primitive
    }

    /// The safety layer every grasp runs behind (the cell's motion guard).
    pub fn guard(&self) -> &MotionGuard {
        &self.guard
    }

    /// Metres from `(x, y)` to the nearest object still in the workspace (table plane).
    fn nearest_object_m(&self, x: f64, y: f64) -> Option<f64> {
        self.env
            .cell()
            .objects()
            .iter()
            .filter(|o| o.in_scene)
            .map(|o| (o.position[0] - x).hypot(o.position[1] - y))
            .min_by(f64::total_cmp)
    }

    fn finish(&mut self, outcome: GraspOutcome) -> StepResult {
        let done = self.count_attempt(outcome.scene_changed);
        StepResult { outcome, done }
    }

    /// Counts an attempt run (or refused) outside [`GraspEnv::step`] under the episode
    /// rules, and says whether the episode is over. The preference collector runs its
    /// candidates itself and counts the one the episode goes on from.
    pub fn count_attempt(&mut self, scene_changed: bool) -> bool {
        self.attempts += 1;
        self.unchanged = if scene_changed { 0 } else { self.unchanged + 1 };
        self.observed = false;
        self.is_cleared()
            || self.env.episode().status.is_over()
            || self.attempts >= self.rules.max_attempts
            || self.unchanged >= self.rules.stuck_after
    }
}

impl GraspEnv for SimGraspEnv {
    fn heightmap_size(&self) -> usize {
        self.seen.size
    }

    fn reset(&mut self, seed: u64) -> Result<(), TrainError> {
        self.env.reset(seed).map_err(env_err("resetting the episode"))?;
        self.attempts = 0;
        self.unchanged = 0;
        self.observed = false;
        Ok(())
    }

    fn observe(&mut self, hm: &mut Heightmap) -> Result<(), TrainError> {
        let t0 = Instant::now();
        self.env.observe(&mut self.frame).map_err(env_err("rendering the camera"))?;
        let t1 = Instant::now();
        // observe() leaves sequencing to a publisher; the validator wants it increasing.
        self.sequence += 1;
        self.frame.header.sequence = self.sequence;
        let view = self
            .validator
            .validate(&self.frame, monotonic_now_ns())
            .map_err(|e| TrainError::Env(format!("rendered frame breaks the frame contract: {e}")))?;
        self.projector
            .project(&view, &mut self.seen)
            .map_err(|e| TrainError::Env(format!("rendered frame does not match the calibration: {e}")))?;
        hm.clone_from(&self.seen);
        self.observed = true;
        self.timings.render_s = (t1 - t0).as_secs_f64();
        self.timings.heightmap_s = t1.elapsed().as_secs_f64();
        Ok(())
    }

    fn step(&mut self, action: &GraspAction) -> Result<StepResult, TrainError> {
        if !self.observed {
            return Err(TrainError::Env("step before observe: the action must be planned on a fresh heightmap".into()));
        }
        let ga = GraspAction { rotation: action.rotation, row: action.row, col: action.col };
        let (cx, cy) = self.calibration.workspace().cell_center(action.row, action.col).ok_or_else(|| {
            TrainError::Env(format!("action cell ({}, {}) outside the heightmap", action.row, action.col))
        })?;
        let distance_m = self.nearest_object_m(cx, cy);
        let t0 = Instant::now();
        let planned = plan_action(&self.calibration, &self.seen, ga, &HOME_JOINTS, &self.primitive);
        self.timings.plan_s = t0.elapsed().as_secs_f64();
        self.timings.primitive_s = 0.0;
        let plan = match planned {
            Ok(plan) => plan,
            Err(e) => {
                tracing::debug!(?action, "grasp refused by the planner, not executed: {e}");
                self.counters.refused += 1;
                return Ok(self.finish(GraspOutcome {
                    success: false,
                    collision: false,
                    scene_changed: false,
                    distance_m,
                }));
            }
        };
        let t1 = Instant::now();
        let attempt = self.env.execute_grasp(&plan, &self.guard).map_err(env_err("executing the grasp"))?;
        self.timings.primitive_s = t1.elapsed().as_secs_f64();
        self.counters.executed += 1;
        let record = &attempt.record;
        Ok(self.finish(GraspOutcome {
            success: record.success,
            collision: record.collision,
            scene_changed: record.scene_changed.unwrap_or(false),
            distance_m,
        }))
    }

    fn is_cleared(&self) -> bool {
        self.env.episode().status == EpisodeStatus::Cleared || self.env.objects_remaining() == 0
    }

    fn timings(&self) -> EnvTimings {
        self.timings
    }
}
