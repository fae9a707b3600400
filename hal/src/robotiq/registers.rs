//! The Robotiq 2F-85 register map as typed values: the robot's request registers
//! ([`RobotRequest`], written with FC16 from 0x03E8) and the gripper's status registers
//! ([`RobotStatus`], read with FC04 — or FC03 — from 0x07D0), and their mapping to the
//! hal's [`GripperCommand`] and [`GripperStatus`].
//!
//! Each register holds two bytes, high byte first; the manual numbers the bytes 0..=5:
//!
//! | byte | request (0x03E8..)                              | status (0x07D0..)                                   |
//! |------|-------------------------------------------------|-----------------------------------------------------|
//! | 0    | rACT bit 0, rGTO bit 3, rATR bit 4              | gACT bit 0, gGTO bit 3, gSTA bits 4–5, gOBJ bits 6–7 |
//! | 1    | reserved                                        | reserved                                            |
//! | 2    | reserved                                        | gFLT (low nibble; high nibble kFLT)                 |
//! | 3    | rPR position request (0 open .. 255 closed)     | gPR position request echo                           |
//! | 4    | rSP speed (0 min .. 255 max)                    | gPO actual position                                 |
//! | 5    | rFR force (0 min .. 255 max)                    | gCU finger current (× 10 mA)                        |

use crate::gripper::{ActivationStatus, GripperCommand, GripperFault, GripperStatus, ObjectDetection};

/// The 2F-85's Modbus unit (slave) id.
pub const UNIT_ID: u8 = 9;
/// First request register (the robot's output, the gripper's input).
pub const REQUEST_ADDRESS: u16 = 0x03E8;
/// First status register (the gripper's output, the robot's input).
pub const STATUS_ADDRESS: u16 = 0x07D0;
/// Number of request registers (bytes 0..=5).
pub const REQUEST_REGISTERS: usize = 3;
/// Number of status registers (bytes 0..=5).
pub const STATUS_REGISTERS: usize = 3;

const ACT: u8 = 1 << 0;
const GTO: u8 = 1 << 3;
const ATR: u8 = 1 << 4;

/// Status registers that cannot be the 2F-85's.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum RegisterError {
    #[error("2F-85 status needs {STATUS_REGISTERS} registers, got {0}")]
    Count(usize),
    #[error("2F-85 status has gSTA = {0}, which the 2F-85 does not use")]
    InvalidGsta(u8),
}

/// The request registers (what the robot writes).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RobotRequest {
    /// rACT: activate (0 resets the gripper and clears faults).
    pub activate: bool,
    /// rGTO: go to the requested position.
    pub go_to: bool,
    /// rATR: automatic release (emergency release; overrides everything else).
    pub auto_release: bool,
    /// rPR: 0 open .. 255 closed.
    pub position: u8,
    /// rSP: 0 slowest .. 255 fastest.
    pub speed: u8,
    /// rFR: 0 weakest .. 255 strongest.
    pub force: u8,
}

impl RobotRequest {
    /// All zero: the reset that precedes activation (and clears a fault).
    pub fn clear() -> Self {
        Self::default()
    }

    /// rACT = 1 only: start the activation.
    pub fn activate() -> Self {
        Self { activate: true, ..Self::default() }
    }

    /// rACT = 1, rGTO = 1 with the command's position, speed and force bytes
    /// ([`GripperCommand::registers`]: fractions 0..1 → 0..255).
    pub fn go_to(command: &GripperCommand) -> Self {
        let (position, speed, force) = command.registers();
        Self { activate: true, go_to: true, auto_release: false, position, speed, force }
    }

    /// The three register values, high byte first.
    pub fn to_registers(&self) -> [u16; REQUEST_REGISTERS] {
        let action = (if self.activate { ACT } else { 0 })
            | (if self.go_to { GTO } else { 0 })
            | (if self.auto_release { ATR } else { 0 });
        [u16::from(action) << 8, u16::from(self.position), u16::from_be_bytes([self.speed, self.force])]
    }

    /// From the register values a robot wrote starting at [`REQUEST_ADDRESS`] (fewer than
    /// three leave the rest zero, as a partial write would on the device's shadow copy).
    pub fn from_registers(regs: &[u16]) -> Self {
        let r = |i: usize| regs.get(i).copied().unwrap_or(0).to_be_bytes();
        let (b01, b23, b45) = (r(0), r(1), r(2));
        Self {
            activate: b01[0] & ACT != 0,
            go_to: b01[0] & GTO != 0,
            auto_release: b01[0] & ATR != 0,
            position: b23[1],
            speed: b45[0],
            force: b45[1],
        }
    }
}

/// The status registers (what the gripper reports).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RobotStatus {
    /// gACT: echo of rACT.
    pub activated: bool,
    /// gGTO: echo of rGTO.
    pub go_to: bool,
    /// gSTA.
    pub activation: ActivationStatus,
    /// gOBJ (meaningful while gGTO = 1).
    pub object: ObjectDetection,
    /// gFLT (low nibble of byte 2).
    pub fault: GripperFault,
    /// kFLT (high nibble of byte 2): controller-specific, kept for diagnostics.
    pub controller_fault: u8,
    /// gPR: echo of the requested position.
    pub requested_position: u8,
    /// gPO: actual position, 0 open .. 255 closed.
    pub position: u8,
    /// gCU: finger current in units of 10 mA.
    pub current: u8,
}

impl RobotStatus {
    /// From the three status registers.
    pub fn from_registers(regs: &[u16]) -> Result<Self, RegisterError> {
        if regs.len() != STATUS_REGISTERS {
            return Err(RegisterError::Count(regs.len()));
        }
        let (b01, b23, b45) = (regs[0].to_be_bytes(), regs[1].to_be_bytes(), regs[2].to_be_bytes());
        let gsta = (b01[0] >> 4) & 0x03;
        let activation = ActivationStatus::from_gsta(gsta).ok_or(RegisterError::InvalidGsta(gsta))?;
        // gOBJ is two bits: every value 0..=3 has a meaning.
        let object = ObjectDetection::from_gobj(b01[0] >> 6).unwrap_or(ObjectDetection::Moving);
        Ok(Self {
            activated: b01[0] & ACT != 0,
            go_to: b01[0] & GTO != 0,
            activation,
            object,
            fault: GripperFault::from_code(b23[0] & 0x0F),
            controller_fault: b23[0] >> 4,
            requested_position: b23[1],
            position: b45[0],
            current: b45[1],
        })
    }

    /// The three register values (for a device or a fake).
    pub fn to_registers(&self) -> [u16; STATUS_REGISTERS] {
        let b0 = (if self.activated { ACT } else { 0 })
            | (if self.go_to { GTO } else { 0 })
            | (self.activation.gsta() << 4)
            | (self.object.gobj() << 6);
        let b2 = (self.fault.code() & 0x0F) | (self.controller_fault << 4);
        [
            u16::from(b0) << 8,
            u16::from_be_bytes([b2, self.requested_position]),
            u16::from_be_bytes([self.position, self.current]),
        ]
    }

    /// Finger current in milliamperes.
    pub fn current_ma(&self) -> u32 {
        u32::from(self.current) * 10
    }

    /// The hal's status (positions as fractions of 255).
    pub fn to_gripper_status(&self) -> GripperStatus {
        GripperStatus {
            activation: self.activation,
            object: self.object,
            fault: self.fault,
            requested_position: f64::from(self.requested_position) / 255.0,
            position: f64::from(self.position) / 255.0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn manual_request_registers() {
        assert_eq!(RobotRequest::clear().to_registers(), [0x0000, 0x0000, 0x0000]);
        assert_eq!(RobotRequest::activate().to_registers(), [0x0100, 0x0000, 0x0000]);
        let close = RobotRequest::go_to(&GripperCommand::new(1.0, 1.0, 1.0).unwrap());
        assert_eq!(close.to_registers(), [0x0900, 0x00FF, 0xFFFF]);
        let open = RobotRequest::go_to(&GripperCommand::new(0.0, 1.0, 1.0).unwrap());
        assert_eq!(open.to_registers(), [0x0900, 0x0000, 0xFFFF]);
        let half = RobotRequest::go_to(&GripperCommand::new(0.5, 0.0, 0.25).unwrap());
        assert_eq!((half.position, half.speed, half.force), (128, 0, 64));
        assert_eq!(RobotRequest::from_registers(&half.to_registers()), half);
        let atr = RobotRequest { auto_release: true, ..RobotRequest::activate() };
        assert_eq!(atr.to_registers()[0], 0x1100);
    }

    #[test]
    fn manual_status_registers() {
        // 0x11: gACT = 1, gSTA = 1 (activation in progress).
        let s = RobotStatus::from_registers(&[0x1100, 0, 0]).unwrap();
        assert!(s.activated && !s.go_to);
        assert_eq!(s.activation, ActivationStatus::Activating);
        // 0x31: activation complete.
        assert_eq!(RobotStatus::from_registers(&[0x3100, 0, 0]).unwrap().activation, ActivationStatus::Activated);
        // 0xB9 00 00FF BD00: gOBJ = 2 (object held while closing), gPR echo 255, gPO 189.
        let s = RobotStatus::from_registers(&[0xB900, 0x00FF, 0xBD00]).unwrap();
        assert_eq!(s.object, ObjectDetection::ContactClosing);
        assert_eq!((s.requested_position, s.position, s.current), (255, 189, 0));
        assert!(s.to_gripper_status().object_held());
        assert!(s.to_gripper_status().ready());
        // 0xF9: gOBJ = 3 at position; 0x39 gOBJ = 0 moving; gCU 0x10 = 160 mA.
        let s = RobotStatus::from_registers(&[0x3900, 0x0000, 0xBB10]).unwrap();
        assert_eq!(s.object, ObjectDetection::Moving);
        assert_eq!(s.current_ma(), 160);
        assert_eq!(RobotStatus::from_registers(&[0xF900, 0, 0x0D00]).unwrap().object, ObjectDetection::AtPosition);
        assert_eq!(s.to_registers(), [0x3900, 0x0000, 0xBB10]);
    }

    #[test]
    fn faults_and_bad_registers() {
        let s = RobotStatus::from_registers(&[0x3100, 0x0900, 0]).unwrap();
        assert_eq!(s.fault, GripperFault::CommunicationTimeout);
        assert!(!s.to_gripper_status().ready());
        let s = RobotStatus::from_registers(&[0x3100, 0xA700, 0]).unwrap();
        assert_eq!((s.fault, s.controller_fault), (GripperFault::ActivationBitNotSet, 0x0A));
        assert_eq!(s.to_registers()[1], 0xA700);
        assert_eq!(RobotStatus::from_registers(&[0x2100, 0, 0]), Err(RegisterError::InvalidGsta(2)));
        assert_eq!(RobotStatus::from_registers(&[0x3100]), Err(RegisterError::Count(1)));
    }
}
