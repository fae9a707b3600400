//! # hpsg-train — stage 1 of HPSG: DQN pre-training of the Q network, and ONNX export
//!
//! The training side of the paper's section III-B, in Rust on burn's pure-Rust `flex`
//! CPU backend (the gradient) and ONNX Runtime (every forward pass without one). It
//! produces the `.onnx` policies the controller (`hpsg`) loads through hpsg-models; the
//! controller never depends on this crate (burn is a large build).
//!
//! ```text
//!  actor thread (crate::actor)                      learner thread (crate::learner)
//!  GraspEnv: the MuJoCo cell (render → frame         ToLearner::Step ──►  ReplayBuffer (ring file,
//!  contract → heightmap → plan_action → grasp                              crate::replay)
//!  primitive, full or training shortcut) or           ◄── PolicySnapshot   Agent::learn: Huber TD on
//!  synthetic (crate::sim_env, crate::env)                                  Q(s,a) of a receptive-field
//!     │ heightmap                                                          crop, bootstrap in ONNX
//!     ▼                                                                    Runtime, Adam + CAWR
//!  Policy::act: the published snapshot in ONNX Runtime (the controller's    (crate::dqn, crate::schedule)
//!  Pipeline: 8 rotations, Q maps) → Explorer (ε-greedy, the paper's rule)  metrics.jsonl, checkpoints,
//!     │                                                                    curves (crate::run, crate::curves)
//!     ▼
//!  env.step → GraspOutcome → Reward (binary, binary-collision, ...)  crate::reward
//!
//!  Trainer (crate::run): run dir, config, exact resume; export_onnx (crate::export):
//!  burn-onnx + contract metadata, validated; crate::engine: traced graph + weight snapshots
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
pub mod collect;
pub mod crop;
pub mod curves;
pub mod digest;
pub mod dqn;
pub mod engine;
pub mod env;
pub mod error;
pub mod eval;
pub mod eval_chunks;
pub mod export;
pub mod kl;
pub mod learner;
pub mod net;
pub mod pairs;
pub mod rates;
pub mod replay;
pub mod reward;
pub mod reward_model;
pub mod rm_reward;
pub mod rm_run;
pub mod run;
pub mod schedule;
pub mod sim_env;
pub mod synthetic_prefs;
pub mod table1;
pub mod table2;
pub mod table_dir;

pub use crate::error::TrainError;
