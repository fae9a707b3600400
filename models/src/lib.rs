//! # hpsg-models — the policy runtime of the HPSG cell
//!
//! Turns a heightmap into 8 Q maps and a grasp with an exported fully convolutional
//! network (the paper's section III-B), in a fixed-latency, allocation-free loop:
//!
//! ```text
//!  Heightmap 224x224 (colour + height + validity, from hpsg-calib)
//!     │ preprocess   8 rotations (yaw i*22.5°), padded to 320, normalised → [8,4,320,320]
//!     ▼
//!  ONNX Runtime      one run over the batch                               → [8,1,40,40]
//!     │ postprocess  rotate back + bilinear upsample + crop, masked        → [8][224][224]
//!     ▼
//!  select            argmax / ε-greedy exploration / 4 preference candidates
//! ```
//!
//! Start with [`Pipeline`] (load a model, `infer` a heightmap) and [`select`]. The
//! modules, in the order data flows:
//!
//! * [`contract`] — what an exported model promises (ONNX metadata `hpsg.*`), and the
//!   rules a model must satisfy to be loaded; [`error::Rule`] names each rule.
//! * [`onnx`] — decoding ONNX files and checking them against the contract in pure Rust
//!   (shapes, NaN weights, ...) before ONNX Runtime sees them; [`export`] writes them.
//! * [`rotation`] — **the conventions**: rotation `i` is gripper yaw `i * 22.5°` in the
//!   base frame (closing axis from +x towards +y); the network's input `i` is the
//!   heightmap rotated by `-yaw` so that the closing axis lies along image x.
//! * [`preprocess`] / [`postprocess`] — the one implementation of the 8-rotation input
//!   batch and of the Q-map reconstruction, shared with training.
//! * [`runtime`] — the process-wide ONNX Runtime environment and the session setup.
//! * [`pipeline`] — everything above behind `load` + `infer`.
//! * [`qmaps`], [`select`] — Q maps and action selection (argmax, the paper's exploration
//!   rule, preference candidates; seeded and deterministic).
//! * [`reference`](mod@reference) — an untrained, seeded reference network written by our own exporter,
//!   for tests and the demo until trained models exist.
//! * [`inspect`], [`overlay`], [`bench`](mod@bench), [`synthetic`] — what the `hpsg model`
//!   sub-commands need: the contract report, the Q-map picture, latency statistics, and
//!   a synthetic blocks scene.
//!
//! What this crate must not do: talk to devices, depend on the controller or the
//! simulator, or pull in the training framework (training lives in its own crate and
//! reuses [`preprocess`], [`postprocess`] and [`select`]).
//!
//! Errors: `thiserror` types in [`error`]; no panics on bad input (model files,
//! heightmaps, configuration are all parsed into typed errors).

pub mod bench;
pub mod contract;
pub mod error;
pub mod export;
pub mod inspect;
pub mod onnx;
pub mod overlay;
pub mod parity;
pub mod pipeline;
pub mod pipelined;
pub mod postprocess;
pub mod preprocess;
pub mod qmaps;
pub mod reference;
pub mod rotation;
pub mod runtime;
pub mod select;
pub mod synthetic;

/// The ONNX message types, for building or editing models (e.g. breaking them in tests).
pub use crate::onnx::proto;

pub use crate::pipeline::Pipeline;

/// The most used items, for `use hpsg_models::prelude::*`.
pub mod prelude {
    pub use crate::bench::{BenchReport, StageStats, bench};
    pub use crate::contract::{ModelContract, ModelKind, Normalisation, Provenance, ROTATIONS, RewardType};
    pub use crate::error::{ContractViolation, HeightmapError, ModelError, Rule};
    pub use crate::inspect::{ContractReport, inspect};
    pub use crate::overlay::write_overlay_png;
    pub use crate::pipeline::{Pipeline, StageTimes};
    pub use crate::qmaps::{MASKED, QMaps, QView};
    pub use crate::reference::{ReferenceNetConfig, reference_model_bytes, write_reference_model};
    pub use crate::runtime::RuntimeConfig;
    pub use crate::select::{
        ExplorationRule, Explorer, GraspAction, ScoredAction, Selection, SelectionMode, argmax, candidates,
    };
}
