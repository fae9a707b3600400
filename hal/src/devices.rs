//! The device layer in one import: the [`Arm`] ([`crate::arm`]), the [`Gripper`]
//! ([`crate::gripper`]) and the grasp primitive that drives both ([`crate::grasp`]).
//!
//! # Why one set of traits
//!
//! The real drivers (RTDE/URScript, Modbus RTU) and the simulated devices in `hpsg-sim`
//! implement the same traits, so the grasp primitive, the cell state machine and the
//! hardware-in-the-loop tests never know which back end they drive (embassy style: the
//! mode lives in the type, the behaviour behind the trait).

pub use crate::arm::*;
pub use crate::grasp::*;
pub use crate::gripper::*;
