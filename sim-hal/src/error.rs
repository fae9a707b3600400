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
    /// A mesh file that cannot become an object.
    /// (The cause is in the message, not a `source()`, so a chain printer states it once.)
    #[error("mesh {path}: {reason}")]
    Mesh { path: PathBuf, reason: MeshError },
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

/// Why a mesh file cannot become an object (each says its cause once; the path is added
/// by [`SimError::Mesh`]).
#[derive(Debug, thiserror::Error)]
pub enum MeshError {
    #[error("cannot read the file: {0}")]
    Io(#[from] std::io::Error),
    #[error("not a readable {format} file: {detail}")]
    Parse { format: &'static str, detail: String },
    #[error("unsupported mesh format '{0}' (expected .obj or .stl)")]
    Format(String),
    #[error("no triangles")]
    Empty,
    #[error("vertex {index} is not finite ({value:?})")]
    NonFinite { index: usize, value: [f64; 3] },
    #[error("triangle {triangle} uses vertex {vertex}, but the mesh has {vertices} vertices")]
    BadIndex { triangle: usize, vertex: u32, vertices: usize },
    #[error(
        "not a closed surface after repair: {open_edges} open and {non_manifold_edges} non-manifold edges \
         (welded {welded} vertices, dropped {dropped_triangles} degenerate triangles and {dropped_slivers} sliver pieces)"
    )]
    NotClosed {
        open_edges: usize,
        non_manifold_edges: usize,
        welded: usize,
        dropped_triangles: usize,
        dropped_slivers: usize,
    },
    #[error("encloses {volume_m3:.3e} m^3, less than the {min_m3:.0e} m^3 of a solid object")]
    TooThin { volume_m3: f64, min_m3: f64 },
    #[error("{0}")]
    Sidecar(String),
}

/// Result alias of this crate.
pub type SimResult<T> = Result<T, SimError>;
