//! The training's forward passes that need no gradient, in ONNX Runtime: acting (the
//! online net's Q maps of the observed heightmap) and the TD bootstrap (the target net's
//! Q maps of each replayed next state).
//!
//! burn's `flex` CPU backend needs 0.10–0.23 s for the 8-rotation forward pass of one
//! heightmap; ONNX Runtime, the library the controller runs, needs about a tenth of that
//! for the same graph on one thread. Only the learning step (forward + backward of the
//! executed rotations) needs burn.
//!
//! ```text
//! QNet (burn) ──OnnxTemplate::trace──► burn-onnx export, stamped with the contract  (once)
//!      │                                   │
//!      └──OnnxTemplate::snapshot(net)──► the same graph with this net's weights
//!                                          │   (initializers rewritten by parameter path:
//!                                          │    no trace, a copy of the weights + encode)
//!                                          ▼
//!                              PolicySnapshot { version, onnx bytes }   Send, cheap to clone
//!                                          │
//!                              OrtQ::new(snapshot) ─► hpsg_models::pipeline::Pipeline
//!                                          │
//!                              OrtQ::q_maps(heightmap) ─► QMaps (the cell's own pre/post)
//! ```
//!
//! There is one pre/post-processing implementation: [`OrtQ`] is the controller's
//! [`Pipeline`], so acting in training is byte for byte what the cell does with an exported
//! model, and the learner's gradient path uses the same `hpsg_models` pre-processing and
//! sampling taps (see [`crate::dqn`]). `tests/engine_parity.rs` checks that burn and ONNX
//! Runtime choose the same action from the same weights.

use std::path::Path;
use std::sync::Arc;

use burn::module::{Module, ModuleVisitor, Param};
use burn::tensor::Tensor;
use hpsg_calib::heightmap::Heightmap;
use hpsg_models::contract::{ModelContract, ModelKind, Provenance, RewardType};
use hpsg_models::onnx::{decode, encode};
use hpsg_models::pipeline::Pipeline;
use hpsg_models::proto::ModelProto;
use hpsg_models::qmaps::QMaps;
use hpsg_models::runtime::RuntimeConfig;

use crate::dqn::Geometry;
use crate::error::TrainError;
use crate::export::{burn_onnx_bytes, policy_contract, stamp_onnx};
use crate::net::{QNet, QNetConfig};

/// The contract of the in-memory models of a run: the policy contract of `net` in the
/// run's geometry (tests train on small heightmaps; exported files use the cell's).
pub fn training_contract(net: &QNetConfig, geometry: Geometry) -> ModelContract {
    let provenance = Provenance {
        run_id: "in-training".to_owned(),
        reward_type: RewardType::Binary,
        step: 0,
        dataset_hash: "none".to_owned(),
    };
    ModelContract {
        heightmap_size: geometry.heightmap_size,
        padded_size: geometry.padded_size,
        ..policy_contract(net, provenance)
    }
}

/// A traced ONNX graph of the network whose weights can be replaced without tracing again.
#[derive(Debug, Clone)]
pub struct OnnxTemplate {
    model: ModelProto,
    /// `(initializer index, parameter path)` of every parameter and running statistic.
    slots: Vec<(usize, String)>,
}

/// Every parameter and running statistic of `net` with its module path, named as
/// burn-onnx names initializers (`blocks.0.conv.weight`: the module names joined by dots).
fn param_data(net: &QNet) -> Result<Vec<(String, Vec<f32>)>, TrainError> {
    #[derive(Default)]
    struct Named {
        path: Vec<String>,
        out: Vec<(String, Vec<f32>)>,
        error: Option<String>,
    }
    impl ModuleVisitor for Named {
        fn enter_module(&mut self, name: &str, _container_type: &str) {
            self.path.push(name.to_owned());
        }
        fn exit_module(&mut self, _name: &str, _container_type: &str) {
            self.path.pop();
        }
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            let name = self.path.join(".");
            match param.val().into_data().try_to_vec::<f32>() {
                Ok(v) => self.out.push((name, v)),
                Err(e) => self.error = Some(format!("parameter {name} is not float32: {e:?}")),
            }
        }
    }
    let mut named = Named::default();
    // Through `valid()`: batch norm's running statistics are updated lazily and only a
    // synchronising copy sees the latest values (as for checkpoints, see crate::run).
    net.valid().visit(&mut named);
    match named.error {
        Some(e) => Err(TrainError::Export(e)),
        None => Ok(named.out),
    }
}

impl OnnxTemplate {
    /// Traces `net` once with burn-onnx on the contract's input shape and records which
    /// initializer holds which parameter. Fails if a parameter is not an initializer of
    /// its own (then weights could not be swapped in).
    pub fn trace(net: &QNet, contract: &ModelContract) -> Result<Self, TrainError> {
        let bytes = stamp_onnx(&burn_onnx_bytes(net, contract.input_shape())?, contract)?;
        let model = decode(&bytes).map_err(|v| TrainError::Export(format!("re-reading the export: {v}")))?;
        let graph = model.graph.as_ref().ok_or_else(|| TrainError::Export("export has no graph".into()))?;
        let mut slots = Vec::new();
        for (name, data) in param_data(net)? {
            let Some(index) = graph.initializer.iter().position(|i| i.name() == name) else {
                return Err(TrainError::Export(format!("burn-onnx did not keep parameter {name} as an initializer")));
            };
            let init = &graph.initializer[index];
            if init.raw_data.as_ref().map(Vec::len) != Some(4 * data.len()) {
                return Err(TrainError::Export(format!(
                    "initializer {name} does not hold {} raw float32 values",
                    data.len()
                )));
            }
            slots.push((index, name));
        }
        Ok(Self { model, slots })
    }

    /// The template's graph with `net`'s weights, as ONNX bytes (`net` must have the
    /// traced shape).
    pub fn snapshot_bytes(&self, net: &QNet) -> Result<Vec<u8>, TrainError> {
        let mut model = self.model.clone();
        let graph = model.graph.as_mut().ok_or_else(|| TrainError::Export("template has no graph".into()))?;
        let params = param_data(net)?;
        if params.len() != self.slots.len() {
            return Err(TrainError::Export(format!(
                "the net has {} parameters, the traced graph {}",
                params.len(),
                self.slots.len()
            )));
        }
        for ((index, name), (path, data)) in self.slots.iter().zip(params) {
            let init = &mut graph.initializer[*index];
            let raw = init.raw_data.get_or_insert_with(Vec::new);
            if *name != path || raw.len() != 4 * data.len() {
                return Err(TrainError::Export(format!("parameter {path} does not match the traced graph's {name}")));
            }
            for (dst, v) in raw.chunks_exact_mut(4).zip(data) {
                dst.copy_from_slice(&v.to_le_bytes());
            }
        }
        Ok(encode(&model))
    }

    /// [`Self::snapshot_bytes`] tagged with the policy `version` it represents.
    pub fn snapshot(&self, net: &QNet, version: u64) -> Result<PolicySnapshot, TrainError> {
        Ok(PolicySnapshot { version, onnx: Arc::from(self.snapshot_bytes(net)?) })
    }
}

/// The weights of a network at one point of training, as an ONNX model in memory.
/// `version` is the number of env steps whose learning update the weights include.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PolicySnapshot {
    /// Env steps whose learning the weights include.
    pub version: u64,
    /// The ONNX model (contract-stamped).
    pub onnx: Arc<[u8]>,
}

impl PolicySnapshot {
    /// Writes the model to `path` (checkpoints keep the acting policy).
    pub fn save(&self, path: &Path) -> Result<(), TrainError> {
        std::fs::write(path, &self.onnx).map_err(|e| TrainError::io(path, e))
    }

    /// Reads a snapshot written by [`Self::save`].
    pub fn load(path: &Path, version: u64) -> Result<Self, TrainError> {
        let bytes = std::fs::read(path).map_err(|e| TrainError::io(path, e))?;
        Ok(Self { version, onnx: Arc::from(bytes) })
    }
}

/// Q maps in ONNX Runtime (one intra-op thread: the other core belongs to the other
/// thread of the training loop).
pub struct OrtQ {
    pipeline: Pipeline,
    version: u64,
}

impl std::fmt::Debug for OrtQ {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OrtQ").field("version", &self.version).finish_non_exhaustive()
    }
}

impl OrtQ {
    /// A session running `snapshot`.
    pub fn new(snapshot: &PolicySnapshot) -> Result<Self, TrainError> {
        // No warm-up runs: the first real run pays for the arena, once per session.
        let config = RuntimeConfig { warmup_runs: 0, ..RuntimeConfig::default() };
        let label = format!("in-memory policy v{}", snapshot.version);
        let pipeline = Pipeline::from_bytes(&snapshot.onnx, Path::new(&label), ModelKind::Policy, &config)?;
        Ok(Self { pipeline, version: snapshot.version })
    }

    /// The policy version this session runs.
    pub fn version(&self) -> u64 {
        self.version
    }

    /// Masked Q maps of `hm` (the controller's pipeline: pre-processing, ORT, post-processing).
    pub fn q_maps(&mut self, hm: &Heightmap) -> Result<&QMaps, TrainError> {
        Ok(self.pipeline.infer(hm)?)
    }
}
