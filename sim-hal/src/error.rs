//! The crate's error type. Every fallible public function returns [`SimError`]; nothing
//! panics on bad input.

use hpsg_hal::devices::{ArmError, GripperError, PrimitiveError};
use hpsg_hal::transport::TransportError;
use std::path::PathBuf;

/// Everything that can go wrong building, stepping, rendering or resetting the twin.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// The robosuite assets are not where the build or `HPSG_DEPS_DIR` says.
    #[error("simulation assets not found at {path}: run scripts/setup.sh or set HPSG_DEPS_DIR ({detail})")]
    AssetsMissing { path: PathBuf, detail: String },
    /// An asset file could not be read.
    #[error("cannot read {path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    /// An asset file is not the MJCF we expect.
    #[error("unexpected MJCF in {path}: {detail}")]
    BadAsset { path: PathBuf, detail: String },
    /// MuJoCo refused the generated scene.
    #[error("MuJoCo could not compile the generated scene: {0}")]
    Compile(String),
    /// A named element the twin relies on is not in the compiled model.
    #[error("the compiled scene has no {kind} named '{name}'")]
    MissingElement { kind: &'static str, name: String },
    /// A configuration value is out of range.
    #[error("invalid simulation config: {0}")]
    InvalidConfig(String),
    /// A scenario that is reserved in the API but not built yet.
    #[error("scenario '{0}' is not available yet (only blocks10 and blocks30 are)")]
    UnsupportedScenario(String),
    /// The analytic kinematics and the MJCF model disagree (wrong assets or mounting).
    #[error(
        "kinematics self-check failed: hal FK and MuJoCo disagree by {position_error_m:.2e} m / {rotation_error_rad:.2e} rad"
    )]
    KinematicsMismatch { position_error_m: f64, rotation_error_rad: f64 },
    /// Offscreen rendering failed (no EGL device, context creation, readback).
    #[error("rendering failed: {0}")]
    Render(String),
    /// A snapshot from another scene (reset in between) or a corrupt state vector.
    #[error("snapshot rejected: {0}")]
    Snapshot(String),
    /// The episode has ended; call `reset`.
    #[error("the planner refused the grasp: {0}")]
    Unplannable(#[from] hpsg_calib::grasp::GraspError),
    #[error("episode is over ({0}); call reset")]
    EpisodeOver(&'static str),
    #[error(transparent)]
    Arm(#[from] ArmError),
    #[error(transparent)]
    Gripper(#[from] GripperError),
    #[error(transparent)]
    Grasp(#[from] PrimitiveError),
    #[error(transparent)]
    Transport(#[from] TransportError),
}

/// Result alias of this crate.
pub type SimResult<T> = Result<T, SimError>;
