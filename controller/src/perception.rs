//! The perception half of the loop (DESIGN §3, steps 1–7), in its own thread.
//!
//! One cycle: wait (blocking, WaitSet) for a frame captured after `not_before_ns` → validate
//! → heightmap → 8-rotation batch → ONNX Runtime → Q maps → action → grasp pose, IK and
//! envelope check. Each stage is timed against its budget; a cycle with any stage over
//! budget is **stale**: it is logged, counted and thrown away, and the next frame is used.
//! Nothing from a stale or failed cycle reaches the motion side.
//!
//! Everything a cycle touches is allocated when the thread starts (heightmap, model
//! buffers, Q maps, candidate list); steady-state cycles on a waiting frame do not allocate
//! (see the counting-allocator test at the end of this file); a blocking wait for the next
//! frame costs 2 small allocations inside iceoryx2's WaitSet.

use crate::config::StageBudgets;
use crate::telemetry::{Stage, StageHistograms};
use hpsg_calib::config::Calibration;
use hpsg_calib::grasp::{GraspError, GraspPlan, plan_action};
use hpsg_calib::heightmap::Heightmap;
use hpsg_calib::projection::HeightmapProjector;
use hpsg_hal::devices::GraspPrimitiveConfig;
use hpsg_hal::frame::{FrameLimits, FrameStats, FrameValidator, RgbdFrame, monotonic_now_ns};
use hpsg_hal::kinematics::Joints;
use hpsg_hal::transport::{FrameSubscriber, SubscriberOptions, WaitOutcome};
use hpsg_models::Pipeline;
use hpsg_models::error::ModelError;
use hpsg_models::qmaps::QMaps;
use hpsg_models::select::{ExplorationRule, Explorer, ScoredAction, Selection};
use std::ops::Deref;
use std::time::{Duration, Instant};

/// What the supervisor asks for: a grasp planned from a frame captured after
/// `not_before_ns` (when the arm had left the camera's view).
#[derive(Debug, Clone, Copy)]
pub struct PerceptionRequest {
    pub not_before_ns: u64,
    /// Current joints: IK picks the solution nearest to them.
    pub joints: Joints,
    pub epsilon: f64,
}

/// A grasp ready for the motion side.
#[derive(Debug, Clone, Copy)]
pub struct PlannedGrasp {
    pub frame_sequence: u64,
    pub capture_ns: u64,
    pub selection: Selection,
    /// The action actually planned (a later candidate if the selected one was unreachable).
    pub action: ScoredAction,
    pub plan: GraspPlan,
    /// Candidates refused before this one (unreachable / outside the envelope).
    pub refused_candidates: u32,
    /// Stage times of this cycle (ms), in [`Stage::ALL`] order.
    pub stage_ms: [f64; 9],
}

/// Why a request produced no grasp. Each maps to a cell fault with a defined reaction.
#[derive(Debug, Clone, thiserror::Error)]
pub enum PerceptionFault {
    #[error("no valid frame for {waited_ms} ms ({publishers} camera publisher(s) connected)")]
    FrameTimeout { waited_ms: u64, publishers: usize },
    #[error("camera process gone: no publisher on the frame service after {waited_ms} ms")]
    CameraGone { waited_ms: u64 },
    #[error("frame transport failed: {0}")]
    Transport(String),
    #[error("model failed at run time: {0}")]
    Model(String),
    #[error("every action of the Q maps is masked (nothing graspable in view)")]
    NoAction,
    #[error("no candidate grasp is executable: {0}")]
    Unplannable(GraspError),
}

/// Counters that outlive one cycle.
#[derive(Debug, Default, Clone)]
pub struct PerceptionCounters {
    pub cycles: u64,
    pub stale_cycles: u64,
    pub frames_too_early: u64,
    pub projection_rejects: u64,
}

/// Everything the perception thread owns.
pub struct Perception {
    subscriber: FrameSubscriber,
    validator: FrameValidator,
    projector: HeightmapProjector,
    heightmap: Heightmap,
    pipeline: Pipeline,
    explorer: Explorer,
    calibration: Calibration,
    primitive: GraspPrimitiveConfig,
    budgets: StageBudgets,
    frame_timeout: Duration,
    candidates: Vec<ScoredAction>,
    pub histograms: StageHistograms,
    pub counters: PerceptionCounters,
}

/// Candidates tried when the selected action cannot be planned (argmax + 3 distinct, the
/// same rule as exploration).
const MAX_CANDIDATES: usize = 4;

/// One cycle's stage times and whether any stage missed its budget.
#[derive(Debug, Clone, Copy)]
struct CycleMarks {
    stage_ms: [f64; 9],
    over_budget: bool,
    budgets: StageBudgets,
}

impl CycleMarks {
    fn new(budgets: StageBudgets) -> Self {
        Self { stage_ms: [0.0; 9], over_budget: false, budgets }
    }

    /// Records `d` for `stage`; a stage over its budget marks the cycle for discarding.
    fn mark(&mut self, hist: &mut StageHistograms, stage: Stage, d: Duration) {
        let ms = d.as_secs_f64() * 1e3;
        self.stage_ms[stage.index()] = ms;
        hist.record(stage, d);
        if let Some(budget) = self.budgets.of(stage)
            && ms > budget
        {
            hist.record_miss(stage);
            self.over_budget = true;
            tracing::warn!(stage = stage.name(), ms, budget_ms = budget, "stage over budget: result will be discarded");
        }
    }
}

impl Perception {
    /// Open the camera service and take ownership of the loaded model. Call in the thread
    /// that will run the cycles (iceoryx2 ports are not `Send`).
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        service: &str,
        limits: FrameLimits,
        calibration: Calibration,
        primitive: GraspPrimitiveConfig,
        mut pipeline: Pipeline,
        budgets: StageBudgets,
        frame_timeout: Duration,
        seed: u64,
    ) -> anyhow::Result<Self> {
        use anyhow::Context;
        let subscriber = FrameSubscriber::open(service, &SubscriberOptions::default())
            .with_context(|| format!("opening camera service '{service}'"))?;
        let projector = HeightmapProjector::new(&calibration).context("precomputing the heightmap projection")?;
        let heightmap = projector.new_heightmap();
        anyhow::ensure!(
            heightmap.size == pipeline.contract().heightmap_size,
            "calibration grid is {} cells, the model expects {}",
            heightmap.size,
            pipeline.contract().heightmap_size
        );
        // Grasps only inside the calibrated workspace footprint (all cells are, for a
        // square grid; the hook is here for cells with keep-out zones).
        let mask = vec![true; heightmap.size * heightmap.size];
        pipeline.set_workspace_mask(&mask).context("setting the workspace mask")?;
        Ok(Self {
            subscriber,
            validator: FrameValidator::new(limits),
            projector,
            heightmap,
            pipeline,
            explorer: Explorer::new(seed, ExplorationRule::default()),
            calibration,
            primitive,
            budgets,
            frame_timeout,
            candidates: Vec::with_capacity(MAX_CANDIDATES),
            histograms: StageHistograms::new(),
            counters: PerceptionCounters::default(),
        })
    }

    /// [`Perception::new`] with the cell file's camera settings, budgets and policy seed:
    /// the one place that turns `[camera]` into frame limits and a timeout.
    pub fn for_cell(
        cam: &crate::config::CameraConfig,
        budgets: StageBudgets,
        seed: u64,
        calibration: Calibration,
        primitive: GraspPrimitiveConfig,
        pipeline: Pipeline,
    ) -> anyhow::Result<Self> {
        let limits = FrameLimits {
            max_age_ms: cam.max_frame_age_ms,
            min_valid_depth_fraction: cam.min_valid_depth_fraction,
            camera_id: Some(cam.camera_id),
            ..FrameLimits::default()
        };
        let timeout = Duration::from_millis(cam.frame_timeout_ms);
        Self::new(&cam.service, limits, calibration, primitive, pipeline, budgets, timeout, seed)
    }

    pub fn frame_stats(&self) -> &FrameStats {
        self.validator.stats()
    }

    /// The heightmap and the Q maps of the last successful cycle, for pictures (the maps
    /// are built now if the cycle did not need them: off the timed path).
    pub fn last_maps(&mut self) -> Result<(&Heightmap, &QMaps), ModelError> {
        Ok((&self.heightmap, self.pipeline.qmaps()?))
    }

    /// Run cycles until one produces a fresh, executable grasp, or a fault.
    pub fn perceive(&mut self, req: &PerceptionRequest) -> Result<PlannedGrasp, PerceptionFault> {
        let start = Instant::now();
        loop {
            let waited = start.elapsed();
            let Some(left) = self.frame_timeout.checked_sub(waited) else {
                let publishers = self.subscriber.cleanup_and_count_publishers();
                let waited_ms = waited.as_millis() as u64;
                return Err(if publishers == 0 {
                    PerceptionFault::CameraGone { waited_ms }
                } else {
                    PerceptionFault::FrameTimeout { waited_ms, publishers }
                });
            };
            if let Some(result) = self.cycle(req, left)? {
                return Ok(result);
            }
        }
    }

    /// One cycle on the next frame. `Ok(None)`: no usable result from this frame (too early,
    /// rejected, stale); the caller tries the next one.
    fn cycle(&mut self, req: &PerceptionRequest, wait: Duration) -> Result<Option<PlannedGrasp>, PerceptionFault> {
        let mut marks = CycleMarks::new(self.budgets);
        let t_wait = Instant::now();
        let frame = match self.subscriber.wait_for_frame(wait).map_err(|e| PerceptionFault::Transport(e.to_string()))? {
            WaitOutcome::Frame(f) => f,
            WaitOutcome::Timeout | WaitOutcome::Interrupted => return Ok(None),
        };
        marks.mark(&mut self.histograms, Stage::Wait, t_wait.elapsed());
        if frame.new_publisher {
            tracing::warn!("camera restarted (new publisher): frame sequence reset");
            self.validator.reset_sequence();
        }
        self.process(frame, req, marks)
    }

    /// One cycle on a frame already in memory, without waiting on the camera service: the
    /// cell's own stages from validation to the plan, for recorded frames (`hpsg bench
    /// compare`). `Ok(None)` as for a cycle: rejected, too early or over budget.
    pub fn process_frame(
        &mut self,
        frame: &RgbdFrame,
        req: &PerceptionRequest,
    ) -> Result<Option<PlannedGrasp>, PerceptionFault> {
        self.process(frame, req, CycleMarks::new(self.budgets))
    }

    /// The stages after the wait. `frame` is dropped (its shared-memory sample released)
    /// as soon as the heightmap is made.
    fn process<F: Deref<Target = RgbdFrame>>(
        &mut self,
        frame: F,
        req: &PerceptionRequest,
        mut marks: CycleMarks,
    ) -> Result<Option<PlannedGrasp>, PerceptionFault> {
        let t = Instant::now();
        let view = match self.validator.validate(&frame, monotonic_now_ns()) {
            Ok(v) => v,
            Err(e) => {
                tracing::warn!(kind = %e.kind(), "frame rejected: {e}");
                return Ok(None);
            }
        };
        let (sequence, capture_ns) = (view.header.sequence, view.header.capture_time_ns);
        if capture_ns < req.not_before_ns {
            // Taken while the arm was still in view: the scene in it is not the scene now.
            self.counters.frames_too_early += 1;
            return Ok(None);
        }
        marks.mark(&mut self.histograms, Stage::Validate, t.elapsed());

        let t = Instant::now();
        if let Err(e) = self.pipeline.project(&self.projector, &view, &mut self.heightmap) {
            self.counters.projection_rejects += 1;
            tracing::error!("frame does not match the calibration: {e}");
            return Ok(None);
        }
        drop(frame); // release the shared-memory sample as soon as it has been read
        marks.mark(&mut self.histograms, Stage::Heightmap, t.elapsed());

        // The greedy argmax comes out of the post-processing pass itself; the Q maps are
        // built only when the coin says explore or the argmax cannot be planned.
        let (times, greedy) =
            self.pipeline.infer_best_timed(&self.heightmap).map_err(|e| PerceptionFault::Model(e.to_string()))?;
        marks.mark(&mut self.histograms, Stage::Preprocess, times.pre);
        marks.mark(&mut self.histograms, Stage::Infer, times.ort);
        marks.mark(&mut self.histograms, Stage::Postprocess, times.post);

        let t = Instant::now();
        let greedy = greedy.ok_or(PerceptionFault::NoAction)?;
        let selection = if self.explorer.coin(req.epsilon) {
            let q = self.pipeline.qmaps().map_err(|e| PerceptionFault::Model(e.to_string()))?;
            self.explorer.explore(q.view(), greedy)
        } else {
            Selection::greedy(greedy)
        };
        marks.mark(&mut self.histograms, Stage::Select, t.elapsed());

        let t = Instant::now();
        // The selected action first; only if it cannot be executed, the next best distinct
        // candidates (argmax + 3 under the exploration rule), so a single unreachable
        // pixel does not cost an attempt.
        let plan_one = |scored: &ScoredAction| {
            plan_action(&self.calibration, &self.heightmap, scored.action, &req.joints, &self.primitive)
        };
        let mut planned = None;
        let mut last_error = None;
        match plan_one(&selection.action) {
            Ok(plan) => planned = Some((selection.action, plan, 0)),
            Err(e) => {
                tracing::debug!(action = ?selection.action, "selected grasp refused: {e}");
                last_error = Some(e);
                let q = self.pipeline.qmaps().map_err(|e| PerceptionFault::Model(e.to_string()))?;
                self.explorer.candidates(q.view(), MAX_CANDIDATES, &mut self.candidates);
                let mut refused = 1;
                for action in self.candidates.iter().filter(|a| a.action != selection.action.action) {
                    match plan_one(action) {
                        Ok(plan) => {
                            planned = Some((*action, plan, refused));
                            break;
                        }
                        Err(e) => {
                            tracing::debug!(?action, "candidate refused: {e}");
                            refused += 1;
                            last_error = Some(e);
                        }
                    }
                }
            }
        }
        marks.mark(&mut self.histograms, Stage::Pose, t.elapsed());
        self.counters.cycles += 1;
        let Some((action, plan, refused_candidates)) = planned else {
            // The selected action was tried, so there is an error; the fallback keeps the
            // hot path free of panics even if that ever changes.
            let error = last_error.unwrap_or(GraspError::InvalidRotation(selection.action.action.rotation));
            return Err(PerceptionFault::Unplannable(error));
        };
        let planned_ns = monotonic_now_ns();
        let e2e = Duration::from_nanos(planned_ns.saturating_sub(capture_ns));
        let CycleMarks { mut stage_ms, over_budget, .. } = marks;
        stage_ms[Stage::FrameToGrasp.index()] = e2e.as_secs_f64() * 1e3;
        self.histograms.record(Stage::FrameToGrasp, e2e);
        if over_budget {
            self.counters.stale_cycles += 1;
            return Ok(None);
        }
        Ok(Some(PlannedGrasp {
            frame_sequence: sequence,
            capture_ns,
            selection,
            action,
            plan,
            refused_candidates,
            stage_ms,
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::alloc_count::allocations_in;
    use hpsg_calib::synthetic::{Scene, SceneBox, render};
    use hpsg_hal::frame::RgbdFrame;
    use hpsg_hal::transport::{FramePublisher, PublisherOptions};
    use hpsg_models::contract::ModelKind;
    use hpsg_models::runtime::{RotationRuns, RuntimeConfig};
    use std::path::Path;
    use std::sync::Arc;
    use std::sync::atomic::{AtomicBool, Ordering};

    fn repo(path: &str) -> std::path::PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(path)
    }

    /// DESIGN §3: a steady-state cycle on a waiting frame (receive → validate → heightmap →
    /// pre → infer → post → select → pose) makes no heap allocation. A camera thread
    /// republishes one rendered frame (blocks on the table, through the sim cell's camera
    /// model) every 2 ms with fresh sequence numbers and capture times over real iceoryx2;
    /// the perception side runs on this thread, counted.
    ///
    /// Known exception, measured and not hidden: when no frame is waiting, the blocking
    /// wait (iceoryx2 WaitSet attach + wait in `FrameSubscriber::wait_for_frame`) makes
    /// 2 heap allocations per wait (a 100 ms camera period gives exactly 20 in 10 cycles).
    #[test]
    fn steady_state_perception_cycles_on_a_waiting_frame_do_not_allocate() {
        let calibration = Calibration::from_file(repo("calib/cells/sim.toml")).unwrap();
        let block =
            |x: f64, y: f64, color| SceneBox { min: [x - 0.02, y - 0.02, 0.0], max: [x + 0.02, y + 0.02, 0.04], color };
        let scene = Scene {
            table_z: 0.0,
            table_color: [60, 60, 60],
            boxes: vec![
                block(0.45, 0.0, [200, 40, 40]),
                block(0.55, 0.1, [40, 200, 40]),
                block(0.38, -0.12, [40, 40, 200]),
            ],
        };
        let synthetic = render(calibration.camera(), &scene, 0.0001);
        let mut rendered = RgbdFrame::new_boxed();
        rendered.header = synthetic.header;
        rendered.color_used_mut().copy_from_slice(&synthetic.color);
        rendered.depth_used_mut().copy_from_slice(&synthetic.depth);

        let service = format!("hpsg/test/alloc/{}", std::process::id());
        let stop = Arc::new(AtomicBool::new(false));
        let camera = {
            let (service, stop) = (service.clone(), Arc::clone(&stop));
            std::thread::spawn(move || {
                let mut publisher = FramePublisher::create(&service, &PublisherOptions::default()).unwrap();
                while !stop.load(Ordering::Relaxed) {
                    publisher
                        .publish_with(|frame| {
                            frame.header = rendered.header;
                            frame.header.capture_time_ns = monotonic_now_ns();
                            frame.color_used_mut().copy_from_slice(rendered.color_used());
                            frame.depth_used_mut().copy_from_slice(rendered.depth_used());
                        })
                        .unwrap();
                    // Faster than a cycle, so a frame is always waiting (see the test's doc).
                    std::thread::sleep(Duration::from_millis(2));
                }
            })
        };

        let cell = crate::config::CellConfig::load(&repo("cells/sim.toml")).unwrap();
        // Both front ends: pipelined, the frame is projected half on the worker thread.
        for rotation_runs in [RotationRuns::Batched, RotationRuns::Pipelined] {
            let config = RuntimeConfig { rotation_runs, ..RuntimeConfig::default() };
            let pipeline =
                Pipeline::load(&repo("models/shipped/reference-fcn.onnx"), ModelKind::Policy, &config).unwrap();
            // Budgets far above anything a loaded CI machine takes: a stale cycle would be
            // retried (and logged), which is not the steady state under test.
            let b = 60_000.0;
            let budgets =
                StageBudgets { validate: b, heightmap: b, preprocess: b, infer: b, postprocess: b, select: b, pose: b };
            let mut perception = Perception::new(
                &service,
                FrameLimits { max_age_ms: 60_000.0, ..FrameLimits::default() },
                calibration.clone(),
                cell.file.motion,
                pipeline,
                budgets,
                Duration::from_secs(30),
                7,
            )
            .unwrap();
            let req = PerceptionRequest { not_before_ns: 0, joints: cell.file.motion.home, epsilon: 0.0 };
            // Warm-up: first-use growth of buffers, ORT's arena, iceoryx2's lazy set-up.
            for _ in 0..3 {
                perception.perceive(&req).unwrap();
            }
            let cycles = 10;
            let (planned, allocations) = allocations_in(|| {
                let mut planned = 0u32;
                for _ in 0..cycles {
                    if perception.perceive(&req).is_ok() {
                        planned += 1;
                    }
                }
                planned
            });
            assert_eq!(planned, cycles, "{rotation_runs}: every cycle planned a grasp");
            assert!(perception.counters.cycles >= u64::from(cycles) + 3);
            assert_eq!(
                allocations, 0,
                "{rotation_runs}: {allocations} heap allocations in {cycles} steady-state cycles"
            );
        }
        stop.store(true, Ordering::Relaxed);
        camera.join().unwrap();
        // The counter itself works: one Vec is one allocation.
        let (_, control) = allocations_in(|| std::hint::black_box(vec![0u8; 64]));
        assert_eq!(control, 1);
    }
}
