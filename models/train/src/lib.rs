//! # hpsg-train — stage 1 of HPSG: DQN pre-training of the Q network, and ONNX export
//!
//! The training side of the paper's section III-B, in Rust on burn's pure-Rust `flex`
//! CPU backend. It produces the `.onnx` policies the controller (`hpsg`) loads through
//! hpsg-models; the controller never depends on this crate (burn is a large build).
//!
//! ```text
//!  GraspEnv: the MuJoCo cell (render → frame contract →      crate::sim_env
//!  heightmap → plan_action → grasp primitive) or synthetic   crate::env
//!     │ heightmap
//!     ▼
//!  Agent::act    hpsg-models Preprocessor (8 rotations) → QNet (burn) → Postprocessor
//!     │          → Explorer (ε-greedy, paper's 10 cell / 45° rule)    crate::dqn
//!     ▼
//!  env.step → GraspOutcome → Reward (binary, binary-collision, ...)  crate::reward
//!     │
//!     ▼
//!  ReplayBuffer → Agent::learn: Huber TD on Q(s,a) via Postprocessor::taps,
//!                 target net, γ 0.5, Adam + cosine warm restarts       crate::replay, crate::schedule
//!     │
//!     ▼
//!  Trainer: run dir, metrics.jsonl, curves.png, checkpoints, exact resume  crate::run, crate::curves
//!     │
//!     ▼
//!  export_onnx: burn-onnx + contract metadata, validated               crate::export
//! ```
//!
//! Start with [`run::Trainer`] (what `hpsg-train pretrain` drives) and
//! [`export::export_onnx`]. The pre/post-processing and the exploration rule are not
//! re-implemented here: they come from hpsg-models, so training sees exactly what the
//! cell sees.
//!
//! Errors are [`error::TrainError`]; no panics on bad input.

pub mod actor;
pub mod bench;
pub mod curves;
pub mod dqn;
pub mod engine;
pub mod env;
pub mod error;
pub mod eval;
pub mod export;
pub mod learner;
pub mod net;
pub mod replay;
pub mod reward;
pub mod run;
pub mod schedule;
pub mod sim_env;

pub use crate::error::TrainError;
