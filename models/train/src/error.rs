//! Errors of the training library (the binary wraps them with `anyhow` context).

use std::path::PathBuf;

/// Everything that can go wrong while training, checkpointing or exporting.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// A configuration value is out of range or inconsistent.
    #[error("invalid configuration: {0}")]
    Config(String),
    /// Reading or writing a run file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A run file (config, state, metrics) does not parse.
    #[error("{path}: {reason}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// burn could not save or load a record (checkpoint weights or optimizer state).
    #[error("checkpoint record: {0}")]
    Record(String),
    /// The ONNX exporter failed, or its output breaks the model contract.
    #[error("export: {0}")]
    Export(String),
    /// Pre/post-processing or the ONNX runtime (hpsg-models) refused something.
    #[error(transparent)]
    Model(#[from] hpsg_models::error::ModelError),
    /// The environment failed (simulator error, bad action).
    #[error("environment: {0}")]
    Env(String),
    /// The learner thread stopped (its own error, if any, is reported when it is joined).
    #[error("the learner thread stopped")]
    LearnerGone,
    /// The actor thread stopped.
    #[error("the actor stopped")]
    ActorGone,
    /// A resumed run does not match its directory (different config, missing files).
    #[error("cannot resume: {0}")]
    Resume(String),
    /// A slot of the replay ring file (see [`crate::replay`]) cannot give a resume the
    /// transition it needs: the slot fails its CRC (a torn or damaged write, or one never
    /// made) or holds another transition (overwritten: more than `slack` transitions were
    /// pushed after the checkpoint).
    #[error("{path}: replay slot {slot} (needed for transition {transition}): {reason}")]
    ReplaySlot {
        /// The ring file.
        path: PathBuf,
        /// The slot (0-based, after the header).
        slot: u64,
        /// The transition number (0-based over the run) the resume needs from it.
        transition: u64,
        /// What is wrong.
        reason: String,
    },
}

impl TrainError {
    /// An I/O error on `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io { path: path.into(), source }
    }
}
