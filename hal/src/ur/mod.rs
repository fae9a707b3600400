//! The UR controller link (UR5e, e-Series; CB-series at 125 Hz):
//!
//! * [`rtde`]: the RTDE protocol-version-2 codec (packages, types, recipes);
//! * [`modes`]: robot mode, safety mode, runtime state.

pub mod modes;
pub mod rtde;

pub use modes::{RobotMode, RuntimeState, SafetyMode};
