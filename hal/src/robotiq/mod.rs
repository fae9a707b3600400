//! The Robotiq 2F-85 driver: Modbus RTU over a serial port (115200 8N1, unit id 9).
//!
//! * [`frame`]: the Modbus RTU codec for the subset the gripper uses (FC03/04, FC16);
//! * [`registers`]: the 2F-85 register map as typed values, mapped to the hal's gripper types;
//! * [`driver`]: [`Robotiq2f85`], the [`crate::gripper::Gripper`] over `serialport`;
//! * [`fake`]: a fake 2F-85 on a pseudo-terminal that speaks the protocol byte for byte
//!   (for tests, and for running the cell without the gripper).

pub mod driver;
pub mod fake;
pub mod frame;
pub mod registers;

pub use driver::{Robotiq2f85, Robotiq2f85Config};
pub use fake::{FakeConfig, FakeInjection, FakeRobotiq};
