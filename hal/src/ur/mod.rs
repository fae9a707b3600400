//! The UR controller link (UR5e, e-Series; CB-series at 125 Hz):
//!
//! * [`rtde`]: the RTDE protocol-version-2 codec (packages, types, recipes);
//! * [`client`]: [`RtdeClient`], the handshake, the receive thread with its lock-free
//!   latest state ([`seqlock`]), the watchdog and the fault stop;
//! * [`state`] and [`command`]: the cell's output and input recipes (state, and the
//!   registers of the motion script);
//! * [`modes`]: robot mode, safety mode, runtime state; [`fault`]: [`UrFault`];
//! * [`dashboard`]: [`DashboardClient`] on port 29999;
//! * [`script`]: the URScript motion program and its upload on port 30002;
//! * [`arm`]: [`UrArm`], the [`crate::arm::Arm`] of the real UR5e over all of the above;
//! * [`fake`]: [`FakeUr`], a fake controller on loopback speaking RTDE and the dashboard
//!   protocol byte for byte, with fault injection.

pub mod arm;
pub mod client;
pub mod command;
pub mod dashboard;
pub mod fake;
pub mod fault;
pub mod modes;
pub mod rtde;
pub mod script;
pub mod seqlock;
pub mod state;

pub use arm::{UrArm, UrArmConfig};
pub use client::{ReceiveStats, RtdeClient, RtdeConfig, RtdeError};
pub use dashboard::{DashboardClient, DashboardError};
pub use fake::{FakeUr, FakeUrConfig};
pub use fault::UrFault;
pub use modes::{RobotMode, RuntimeState, SafetyMode};
pub use state::{Sample, UrState};
