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
//! select::argmax(pipeline.qmaps().view())
//! ```
//!
//! A `Pipeline` is `Send` (move it to the perception thread) but not shareable across
//! threads: ONNX Runtime's `Run` is not thread-safe, so `infer` takes `&mut self`.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use hpsg_calib::heightmap::Heightmap;

use crate::contract::{ModelContract, ModelKind};
use crate::error::ModelError;
use crate::postprocess::Postprocessor;
use crate::preprocess::{Preprocessor, check_heightmap};
use crate::qmaps::QMaps;
use crate::runtime::{OrtRunner, RuntimeConfig};

/// Wall time of each stage of one [`Pipeline::infer_timed`] call.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct StageTimes {
    /// Heightmap → input batch.
    pub pre: Duration,
    /// ONNX Runtime run.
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
    pre: Preprocessor,
    post: Postprocessor,
    runner: OrtRunner,
    qmaps: QMaps,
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
        drop(model);
        let pre = Preprocessor::from_contract(&contract).map_err(refused)?;
        let post = Postprocessor::from_contract(&contract).map_err(refused)?;
        let mut runner = OrtRunner::new(bytes, &contract, config, label)?;
        pre.prepare(runner.input_mut())?;
        runner.probe_output_shape(&contract)?;
        let mut pipeline = Self {
            qmaps: QMaps::new(contract.heightmap_size),
            contract,
            label: label.to_owned(),
            config: config.clone(),
            pre,
            post,
            runner,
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

    /// Runs the whole path on one heightmap; the result is also kept in [`Self::qmaps`].
    pub fn infer(&mut self, hm: &Heightmap) -> Result<&QMaps, ModelError> {
        self.infer_timed(hm)?;
        Ok(&self.qmaps)
    }

    /// [`Self::infer`], returning the time spent in each stage.
    pub fn infer_timed(&mut self, hm: &Heightmap) -> Result<StageTimes, ModelError> {
        // Validate once up front so that a bad heightmap never leaves a half-written batch.
        check_heightmap(hm, self.contract.heightmap_size)?;
        let t0 = Instant::now();
        self.pre.write(hm, self.runner.input_mut())?;
        let t1 = Instant::now();
        let mut t2 = t1;
        let (post, qmaps) = (&mut self.post, &mut self.qmaps);
        self.runner.run(|raw| {
            t2 = Instant::now();
            post.run(raw, &hm.valid, qmaps)
        })??;
        let t3 = Instant::now();
        Ok(StageTimes { pre: t1 - t0, ort: t2 - t1, post: t3 - t2 })
    }

    /// The Q maps of the last [`Self::infer`] call.
    pub fn qmaps(&self) -> &QMaps {
        &self.qmaps
    }

    /// The input batch of the last call, `[8][4][P][P]` (for diagnostics and parity tests).
    pub fn input_batch(&mut self) -> &[f32] {
        self.runner.input_mut()
    }
}
