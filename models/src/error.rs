//! Error types of the crate.
//!
//! Two layers, following "parse, don't validate":
//!
//! * [`ContractViolation`] says *which rule of the model contract* a model breaks
//!   ([`Rule`], a stable kebab-case identifier that tests and tooling can match on) and
//!   *how* (a sentence naming the offending key, tensor, axis or initializer). It needs no
//!   file path, so the pure checks in [`crate::contract`] and [`crate::onnx`] return it.
//! * [`ModelError`] is what the loading and running APIs return: it adds the path of the
//!   model, wraps I/O and ONNX Runtime failures with what we were doing at the time, and
//!   covers bad inputs on the hot path (a heightmap of the wrong size).
//!
//! Every error is built once, where the failure is detected, and carries all context
//! needed to act on it; nothing in this crate logs and re-raises.

use std::fmt;
use std::path::PathBuf;

/// A rule of the model contract (see [`crate::contract`] for the full text of each).
///
/// The identifiers returned by [`Rule::id`] are part of the contract's public surface:
/// they appear in `hpsg model inspect` output and may be matched by scripts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Rule {
    /// The model file can be read.
    FileReadable,
    /// The bytes decode as an ONNX `ModelProto` with a graph.
    OnnxDecodable,
    /// Every required `hpsg.*` metadata key is present.
    MetadataPresent,
    /// Every `hpsg.*` metadata value parses and is in range.
    MetadataValid,
    /// No unknown `hpsg.*` metadata key (catches typos and newer contracts).
    MetadataKnownKeys,
    /// `hpsg.contract_version` is one this build understands.
    ContractVersion,
    /// `hpsg.kind` is the kind the caller asked for (`policy` or `reward`).
    Kind,
    /// The graph has exactly one (non-initializer) input and one output.
    SingleInputOutput,
    /// Graph input/output names equal `hpsg.input.name` / `hpsg.output.name`.
    IoNames,
    /// Input and output tensors are `float32`.
    ElementType,
    /// Input and output tensors have rank 4 (NCHW).
    Rank,
    /// The input has 4 channels (r, g, b, height); the output has 1 (Q).
    Channels,
    /// Declared input/output dimensions agree with the contract's shapes.
    Shape,
    /// `hpsg.rotations` is 8 (22.5 degree yaw bins, the paper's action space).
    Rotations,
    /// Padded size, heightmap size and output stride fit together (see contract docs).
    Geometry,
    /// Normalisation means are finite and standard deviations finite and > 0.
    Normalisation,
    /// Every weight (initializer, `Constant` node, sparse initializer) is finite.
    FiniteWeights,
    /// Weights are embedded in the file (no external data files).
    EmbeddedWeights,
    /// The graph's operators and weights are of the precision `hpsg.precision` declares.
    Precision,
    /// Only for per-rotation runs (`RotationRuns::Pipelined`): every operator computes
    /// each rotation from that rotation alone (see [`crate::onnx::per_rotation`]).
    RotationsIndependent,
    /// ONNX Runtime accepts the graph and can build a session from it.
    RuntimeLoad,
    /// Running the model on the contract's input gives the contract's output shape.
    RuntimeOutputShape,
    /// Running the model on the empty scene gives finite outputs (no NaN or infinite Q).
    RuntimeFiniteOutputs,
}

impl Rule {
    /// Stable identifier, e.g. `"finite-weights"`.
    pub fn id(self) -> &'static str {
        match self {
            Rule::FileReadable => "file-readable",
            Rule::OnnxDecodable => "onnx-decodable",
            Rule::MetadataPresent => "metadata-present",
            Rule::MetadataValid => "metadata-valid",
            Rule::MetadataKnownKeys => "metadata-known-keys",
            Rule::ContractVersion => "contract-version",
            Rule::Kind => "kind",
            Rule::SingleInputOutput => "single-input-output",
            Rule::IoNames => "io-names",
            Rule::ElementType => "element-type",
            Rule::Rank => "rank",
            Rule::Channels => "channels",
            Rule::Shape => "shape",
            Rule::Rotations => "rotations",
            Rule::Geometry => "geometry",
            Rule::Normalisation => "normalisation",
            Rule::FiniteWeights => "finite-weights",
            Rule::EmbeddedWeights => "embedded-weights",
            Rule::Precision => "precision",
            Rule::RotationsIndependent => "rotations-independent",
            Rule::RuntimeLoad => "runtime-load",
            Rule::RuntimeOutputShape => "runtime-output-shape",
            Rule::RuntimeFiniteOutputs => "runtime-finite-outputs",
        }
    }
}

impl fmt::Display for Rule {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.id())
    }
}

/// A model breaks one rule of the contract. The first broken rule is reported; the
/// checks run in the order metadata, graph signature, weights, runtime.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{detail} (contract rule `{rule}`)")]
pub struct ContractViolation {
    /// Which rule.
    pub rule: Rule,
    /// What exactly is wrong, naming the key / tensor / axis / initializer.
    pub detail: String,
}

impl ContractViolation {
    pub(crate) fn new(rule: Rule, detail: impl Into<String>) -> Self {
        Self { rule, detail: detail.into() }
    }
}

/// Where the ONNX Runtime shared library path came from (see [`crate::runtime`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum DylibSource {
    /// `RuntimeConfig::dylib_path` (e.g. from a config file).
    Config,
    /// The `ORT_DYLIB_PATH` environment variable of the running process.
    EnvVar,
    /// `ORT_DYLIB_PATH` as it was when this crate was compiled (set by `.cargo/config.toml`).
    BuildTime,
    /// Nothing configured: the bare library name, resolved by the dynamic loader.
    LoaderDefault,
}

impl fmt::Display for DylibSource {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            DylibSource::Config => "runtime config",
            DylibSource::EnvVar => "ORT_DYLIB_PATH at run time",
            DylibSource::BuildTime => "ORT_DYLIB_PATH at build time",
            DylibSource::LoaderDefault => "dynamic loader default",
        })
    }
}

/// Errors of the loading, running and tooling APIs. Each message states its cause once, in
/// the message itself (no `source()`), so a printer of the whole chain never repeats it.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// The model file could not be read (missing, permissions, ...).
    #[error("cannot read model file {path}: {error} (contract rule `file-readable`)")]
    Unreadable {
        /// The file.
        path: PathBuf,
        /// The OS error.
        error: std::io::Error,
    },
    /// The model breaks the contract and is refused.
    #[error("model {path} refused: {violation}")]
    Refused {
        /// The model (a file path, or `<memory:LABEL>` for in-memory models).
        path: PathBuf,
        /// The first rule broken.
        violation: ContractViolation,
    },
    /// The ONNX Runtime library could not be loaded or initialised.
    #[error("cannot initialise ONNX Runtime from {path} ({source_kind}): {reason}")]
    RuntimeLibrary {
        /// The library path that was tried.
        path: PathBuf,
        /// Where that path came from.
        source_kind: DylibSource,
        /// What went wrong.
        reason: String,
    },
    /// An ONNX Runtime call failed on a model that had passed the contract checks.
    #[error("ONNX Runtime failed to {action} for model {path}: {error}")]
    Runtime {
        /// The model.
        path: PathBuf,
        /// What we were doing ("run inference", "allocate the input tensor", ...).
        action: &'static str,
        /// The runtime's error.
        error: ort::Error,
    },
    /// The heightmap handed to the pipeline does not have the contract's geometry.
    #[error("heightmap rejected: {0}")]
    Heightmap(#[from] HeightmapError),
    /// A workspace mask of the wrong size.
    #[error("workspace mask has {found} cells, expected {expected} ({size}x{size})")]
    WorkspaceMask {
        /// Cells given.
        found: usize,
        /// Cells expected.
        expected: usize,
        /// Heightmap side.
        size: usize,
    },
    /// The pipelined front end's pre-processing thread could not be started.
    #[error("cannot start the pre-processing thread of the pipelined front end: {0}")]
    WorkerSpawn(std::io::Error),
    /// The pipelined front end's pre-processing thread has stopped; the pipeline cannot
    /// run frames any more (load the model again).
    #[error("the pre-processing thread of the pipelined front end has stopped")]
    WorkerStopped,
    /// Invalid pipeline / bench / overlay configuration (a caller bug, reported, not panicked).
    #[error("invalid configuration: {0}")]
    Config(String),
    /// Writing an output file (PNG overlay, reference model) failed.
    #[error("cannot write {path}: {reason}")]
    Write {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        reason: String,
    },
}

impl ModelError {
    /// The contract rule this error reports, if it is a refusal (or an unreadable file).
    pub fn rule(&self) -> Option<Rule> {
        match self {
            ModelError::Unreadable { .. } => Some(Rule::FileReadable),
            ModelError::Refused { violation, .. } => Some(violation.rule),
            _ => None,
        }
    }
}

/// A heightmap whose geometry does not match what the model was built for.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum HeightmapError {
    /// Side length differs from the contract's `hpsg.heightmap_size`.
    #[error("heightmap is {found}x{found}, the model expects {expected}x{expected}")]
    Size {
        /// Side length found.
        found: usize,
        /// Side length expected.
        expected: usize,
    },
    /// A buffer has the wrong length for the declared size.
    #[error("heightmap buffer `{buffer}` has {found} elements, expected {expected}")]
    BufferLength {
        /// `color`, `height` or `valid`.
        buffer: &'static str,
        /// Elements found.
        found: usize,
        /// Elements expected.
        expected: usize,
    },
}
