//! Errors of loading and validating a calibration.

use hpsg_hal::geometry::GeometryError;
use hpsg_hal::kinematics::KinematicsError;
use std::path::PathBuf;

/// Why a calibration could not be loaded. Messages name the offending key as it is written
/// in the TOML file (`camera.fx`, `workspace.x_m`, ...), and state their cause once, in the
/// message itself (no `source()`), so a printer of the whole chain never repeats it.
#[derive(Debug, thiserror::Error)]
pub enum CalibError {
    /// The file could not be read.
    #[error("cannot read calibration file {}: {error}", path.display())]
    Io { path: PathBuf, error: std::io::Error },
    /// TOML syntax, a missing key, a wrong type or an unknown key (the message carries the
    /// line and column).
    #[error("{}: {message}", path.display())]
    Parse { path: PathBuf, message: String },
    /// `version` is not one this build reads.
    #[error("unsupported calibration file version {found}; this build reads version {supported}")]
    Version { found: u32, supported: u32 },
    /// A number is NaN or infinite (TOML allows `nan` and `inf`).
    #[error("{key} = {value} is not finite")]
    NotFinite { key: String, value: f64 },
    /// A value is out of its valid range, or values are inconsistent.
    #[error("{key}: {message}")]
    Invalid { key: &'static str, message: String },
    /// A rotation that is not one.
    #[error("{key}: {error}")]
    Rotation { key: &'static str, error: GeometryError },
    /// Robot joint limits or parameters rejected by the kinematics.
    #[error("{key}: {error}")]
    Robot { key: &'static str, error: KinematicsError },
    /// A workspace point the policy may choose cannot be reached with a top-down TCP.
    #[error(
        "workspace point ({x:.3}, {y:.3}, {z:.3}) m is outside the arm's reach for a top-down grasp at yaw \
         {yaw_deg:.1} deg (nor yaw + 180): {error}"
    )]
    Unreachable { x: f64, y: f64, z: f64, yaw_deg: f64, error: KinematicsError },
    /// Part of the workspace lies outside the camera's image.
    #[error(
        "workspace corner ({x:.3}, {y:.3}, {z:.3}) m is not visible: it projects to pixel {pixel}, outside the \
         {width}x{height} image"
    )]
    NotVisible { x: f64, y: f64, z: f64, pixel: String, width: u32, height: u32 },
}

impl CalibError {
    pub(crate) fn invalid(key: &'static str, message: impl Into<String>) -> Self {
        CalibError::Invalid { key, message: message.into() }
    }
}
