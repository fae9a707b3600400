//! The Robotiq 2F-85 driver: Modbus RTU over a serial port (115200 8N1, unit id 9).
//!
//! * [`frame`]: the Modbus RTU codec for the subset the gripper uses (FC03/04, FC16);
//! * [`registers`]: the 2F-85 register map as typed values, mapped to the hal's gripper types.

pub mod frame;
pub mod registers;
