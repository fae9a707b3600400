//! The whole inference path for one frame: heightmap → 8 rotated inputs → one ONNX
//! Runtime run → 8 masked Q maps. Action selection ([`crate::select`]) runs on the result.
//!
//! ```text
//! Pipeline::load(file, kind, config)      once: read, check contract, build session,
//!                                                sampling maps, buffers; warm up
//! pipeline.infer(&heightmap)?             per frame, no allocation:
//!     pre   Preprocessor::write   -> ORT-owned input tensor [8,4,P,P]
//!     ort   Session::run          -> preallocated output     [8,1,L,L]
//!     post  Postprocessor::run    -> QMaps                   [8][S][S]
//! select::argmax(pipeline.qmaps()?.view())
//!
//! pipeline.project(&projector, &frame, &mut heightmap)?
//!                                         the frame's heightmap (pipelined: on two threads)
//! pipeline.infer_best_timed(&heightmap)?  the greedy path of the cell:
//!     pre, ort as above
//!     post  Postprocessor::best   -> the argmax, no maps written
//! pipeline.qmaps()?                       maps of the same frame, built only if asked
//!                                         (exploration, fallback candidates, pictures)
//! ```
//!
//! With [`RotationRuns::Pipelined`] the `pre` and `ort` lines become four runs of a
//! rotation pair each, fed by a worker thread ([`crate::pipelined`]); the results are the same numbers.
//!
//! A `Pipeline` is `Send` (move it to the perception thread) but not shareable across
//! threads: ONNX Runtime's `Run` is not thread-safe, so `infer` takes `&mut self`.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use hpsg_calib::heightmap::Heightmap;
use hpsg_calib::projection::{HeightmapProjector, ProjectionError, ProjectionStats};
use hpsg_hal::frame::FrameView;

use crate::contract::{ModelContract, ModelKind, ROTATIONS};
use crate::error::ModelError;
use crate::pipelined::PipelinedFront;
use crate::postprocess::Postprocessor;
use crate::preprocess::{Preprocessor, check_heightmap};
use crate::qmaps::QMaps;
use crate::runtime::{OrtRunner, RotationRuns, RuntimeConfig};
use crate::select::ScoredAction;

/// Wall time of each stage of one [`Pipeline::infer_timed`] call.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct StageTimes {
    /// Heightmap → input batch (pipelined: the part of it the frame waits for).
    pub pre: Duration,
    /// ONNX Runtime run (pipelined: the four runs together).
    pub ort: Duration,
    /// Output → masked Q maps.
    pub post: Duration,
}

impl StageTimes {
    /// `pre + ort + post`.
    pub fn total(&self) -> Duration {
        self.pre + self.ort + self.post
    }
}

/// A loaded model with everything it needs to turn heightmaps into Q maps.
pub struct Pipeline {
    contract: ModelContract,
    label: PathBuf,
    config: RuntimeConfig,
    front: Front,
    post: Postprocessor,
    qmaps: QMaps,
    /// The last frame's network output and validity mask, from which `qmaps` is built
    /// when it is asked for after [`Pipeline::infer_best_timed`].
    raw: Vec<f32>,
    valid: Vec<bool>,
    /// Whether `qmaps` holds the maps of the last frame.
    maps_current: bool,
}

/// Pre-processing and ONNX Runtime, one of the two ways.
enum Front {
    /// The whole batch in one run (the pre-processor writes the runner's input).
    Batched { pre: Box<Preprocessor>, runner: OrtRunner },
    /// Four runs fed by a worker thread.
    Pipelined(PipelinedFront),
}

impl std::fmt::Debug for Pipeline {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Pipeline")
            .field("model", &self.label)
            .field("contract", &self.contract)
            .field("config", &self.config)
            .finish_non_exhaustive()
    }
}

impl Pipeline {
    /// Loads a model file, refusing it if it breaks the contract or is not of
    /// `expected_kind`, and warms it up.
    pub fn load(path: &Path, expected_kind: ModelKind, config: &RuntimeConfig) -> Result<Self, ModelError> {
        let bytes = std::fs::read(path).map_err(|error| ModelError::Unreadable { path: path.to_owned(), error })?;
        Self::from_bytes(&bytes, path, expected_kind, config)
    }

    /// Loads a model file of either kind (a policy's Q maps or a reward model's logit
    /// maps: the same pipeline), refusing it only if it breaks the contract. For tools that
    /// show any model (`hpsg model run`); the cell loads with [`Pipeline::load`].
    pub fn load_any(path: &Path, config: &RuntimeConfig) -> Result<Self, ModelError> {
        let bytes = std::fs::read(path).map_err(|error| ModelError::Unreadable { path: path.to_owned(), error })?;
        Self::from_bytes_of(&bytes, path, None, config)
    }

    /// As [`Pipeline::load`], from bytes in memory; `label` names the model in errors.
    pub fn from_bytes(
        bytes: &[u8],
        label: &Path,
        expected_kind: ModelKind,
        config: &RuntimeConfig,
    ) -> Result<Self, ModelError> {
        Self::from_bytes_of(bytes, label, Some(expected_kind), config)
    }

    fn from_bytes_of(
        bytes: &[u8],
        label: &Path,
        expected_kind: Option<ModelKind>,
        config: &RuntimeConfig,
    ) -> Result<Self, ModelError> {
        let refused = |violation| ModelError::Refused { path: label.to_owned(), violation };
        let model = crate::onnx::decode(bytes).map_err(refused)?;
        let contract = crate::onnx::validate_model(&model, expected_kind).map_err(refused)?;
        let pre = Preprocessor::from_contract(&contract).map_err(refused)?;
        let post = Postprocessor::from_contract(&contract).map_err(refused)?;
        let front = match config.rotation_runs {
            RotationRuns::Batched => {
                let mut runner = OrtRunner::new(bytes, &contract, ROTATIONS, config, label)?;
                pre.prepare(runner.input_mut())?;
                runner.probe_output_shape()?;
                Front::Batched { pre: Box::new(pre), runner }
            }
            RotationRuns::Pipelined => {
                let split = crate::onnx::per_rotation::per_rotation_graph(&model).map_err(refused)?;
                let mut runner =
                    OrtRunner::new(&crate::onnx::encode(&split), &contract, crate::pipelined::PAIR, config, label)?;
                for rotation in runner.input_mut().chunks_exact_mut(pre.rotation_len()) {
                    pre.prepare_rotation(rotation)?;
                }
                runner.probe_output_shape()?;
                Front::Pipelined(PipelinedFront::start(pre, runner, &contract, label)?)
            }
        };
        drop(model);
        let cells = contract.heightmap_size * contract.heightmap_size;
        let mut pipeline = Self {
            qmaps: QMaps::new(contract.heightmap_size),
            raw: vec![0.0; post.raw_len()],
            valid: vec![false; cells],
            maps_current: false,
            contract,
            label: label.to_owned(),
            config: config.clone(),
            front,
            post,
        };
        // Warm-up on an empty scene: the first runs size the arena and settle the kernels.
        let empty = Heightmap::new(pipeline.contract.heightmap_size);
        for _ in 0..config.warmup_runs {
            pipeline.infer(&empty)?;
        }
        Ok(pipeline)
    }

    /// The model's contract.
    pub fn contract(&self) -> &ModelContract {
        &self.contract
    }

    /// The model's path (or label).
    pub fn label(&self) -> &Path {
        &self.label
    }

    /// The runtime configuration the session was built with.
    pub fn config(&self) -> &RuntimeConfig {
        &self.config
    }

    /// Restricts grasps to the cells where `mask` is true (see
    /// [`Postprocessor::set_workspace_mask`]).
    pub fn set_workspace_mask(&mut self, mask: &[bool]) -> Result<(), ModelError> {
        self.post.set_workspace_mask(mask)
    }

    /// The post-processor (sampling taps for training, workspace mask).
    pub fn postprocessor(&self) -> &Postprocessor {
        &self.post
    }

    /// Runs the whole path on one heightmap, Q maps included.
    pub fn infer(&mut self, hm: &Heightmap) -> Result<&QMaps, ModelError> {
        self.infer_timed(hm)?;
        Ok(&self.qmaps)
    }

    /// [`Self::infer`], returning the time spent in each stage (`post` = writing the maps).
    pub fn infer_timed(&mut self, hm: &Heightmap) -> Result<StageTimes, ModelError> {
        let (pre, ort) = self.pre_and_ort(hm)?;
        let t = Instant::now();
        self.maps_current = false;
        self.post.run(&self.raw, &self.valid, &mut self.qmaps)?;
        self.maps_current = true;
        Ok(StageTimes { pre, ort, post: t.elapsed() })
    }

    /// The greedy path: pre-processing, the run, and the argmax of the Q maps computed
    /// without writing them ([`Postprocessor::best`]; `post` is its time). `None` when
    /// every cell is masked. The maps of this frame are built by [`Self::qmaps`] only if
    /// they are asked for.
    pub fn infer_best_timed(&mut self, hm: &Heightmap) -> Result<(StageTimes, Option<ScoredAction>), ModelError> {
        let (pre, ort) = self.pre_and_ort(hm)?;
        let t = Instant::now();
        self.maps_current = false;
        let best = self.post.best(&self.raw, &self.valid)?;
        Ok((StageTimes { pre, ort, post: t.elapsed() }, best))
    }

    /// The frame's heightmap, for [`Self::infer_best_timed`] and the rest:
    /// [`HeightmapProjector::project`], with half the rows projected on the pipelined front
    /// end's worker, which is idle until there is a heightmap to pre-process. The same
    /// heightmap either way, to the bit. Allocation-free.
    pub fn project(
        &mut self,
        projector: &HeightmapProjector,
        frame: &FrameView<'_>,
        out: &mut Heightmap,
    ) -> Result<ProjectionStats, ProjectionError> {
        match &mut self.front {
            Front::Batched { .. } => projector.project(frame, out),
            Front::Pipelined(front) => front.project(projector, frame, out),
        }
    }

    /// Pre-processing and the ONNX Runtime run(s); keeps the output and the validity mask.
    fn pre_and_ort(&mut self, hm: &Heightmap) -> Result<(Duration, Duration), ModelError> {
        // Validate once up front so that a bad heightmap never leaves a half-written batch.
        check_heightmap(hm, self.contract.heightmap_size)?;
        let times = match &mut self.front {
            Front::Batched { pre, runner } => {
                let t0 = Instant::now();
                pre.write(hm, runner.input_mut())?;
                let t1 = Instant::now();
                let raw = &mut self.raw;
                runner.run(|out| {
                    if out.len() == raw.len() {
                        raw.copy_from_slice(out);
                        Ok(())
                    } else {
                        Err(ModelError::Config(format!(
                            "network output has {} values, the contract's [8,1,L,L] has {}",
                            out.len(),
                            raw.len()
                        )))
                    }
                })??;
                (t1 - t0, t1.elapsed())
            }
            Front::Pipelined(front) => match front.run(hm, &mut self.raw) {
                Ok(times) => times,
                Err(e) => {
                    // Some pairs' outputs may already be in `raw`: a frame that failed
                    // half-way must not come back as maps. Masked everywhere, it offers no
                    // grasp until the next good frame.
                    self.valid.fill(false);
                    self.maps_current = false;
                    return Err(e);
                }
            },
        };
        self.valid.copy_from_slice(&hm.valid);
        Ok(times)
    }

    /// The Q maps of the last frame (built now if the last call was
    /// [`Self::infer_best_timed`]; before any frame, and after a pipelined frame that
    /// failed half-way: all masked).
    pub fn qmaps(&mut self) -> Result<&QMaps, ModelError> {
        if !self.maps_current {
            self.post.run(&self.raw, &self.valid, &mut self.qmaps)?;
            self.maps_current = true;
        }
        Ok(&self.qmaps)
    }

    /// How the rotations go through ONNX Runtime.
    pub fn rotation_runs(&self) -> RotationRuns {
        match self.front {
            Front::Batched { .. } => RotationRuns::Batched,
            Front::Pipelined(_) => RotationRuns::Pipelined,
        }
    }

    /// Runs `f` on the pipelined front end's worker thread and returns its result; `None`
    /// when the rotations are batched (there is no worker). For set-up (real-time
    /// scheduling of the worker); it allocates.
    pub fn run_on_worker<R: Send + 'static>(
        &mut self,
        f: impl FnOnce() -> R + Send + 'static,
    ) -> Result<Option<R>, ModelError> {
        match &mut self.front {
            Front::Batched { .. } => Ok(None),
            Front::Pipelined(front) => front.run_on_worker(f).map(Some),
        }
    }

    /// The input batch of the last call, `[8][4][P][P]` (for diagnostics and parity
    /// tests); `None` when the rotations are pipelined (they live in four tensors that
    /// move between threads).
    pub fn input_batch(&mut self) -> Option<&[f32]> {
        match &mut self.front {
            Front::Batched { runner, .. } => Some(runner.input_mut()),
            Front::Pipelined(_) => None,
        }
    }
}
