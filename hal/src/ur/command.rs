//! The cell's RTDE input recipe: the register contract between the driver and the motion
//! script running on the controller ([`Command`] → input registers, acknowledgements ←
//! output registers), in the style of ur_rtde's control script.
//!
//! | register | meaning |
//! |---|---|
//! | `input_int_register_0` | command sequence (a new value means a new command) |
//! | `input_int_register_1` | [`CommandKind`] |
//! | `input_double_register_0..=5` | target joints (rad), for `movej(q)` and `movel(q)` alike (the arm's motions take joint targets) |
//! | `input_double_register_6` | speed (rad/s or m/s) |
//! | `input_double_register_7` | acceleration (rad/s² or m/s²) |
//! | `input_double_register_8` | contact guard: stop when the TCP force exceeds this (N); 0 = none |
//! | `output_int_register_0` | the last sequence the script accepted |
//! | `output_int_register_1` | [`ScriptStatus`] of that command |

use super::rtde::recipe::{DataError, Recipe};
use super::rtde::types::{Value, VariableType};

/// `input_int_register_N`: the command sequence.
pub const SEQUENCE_REGISTER: usize = 0;
/// `input_int_register_N`: the [`CommandKind`].
pub const KIND_REGISTER: usize = 1;
/// `input_double_register_N..N+6`: the target.
pub const TARGET_REGISTER: usize = 0;
/// `input_double_register_N`: speed.
pub const SPEED_REGISTER: usize = 6;
/// `input_double_register_N`: acceleration.
pub const ACCELERATION_REGISTER: usize = 7;
/// `input_double_register_N`: the contact guard's force limit (N; 0 = no guard).
pub const FORCE_LIMIT_REGISTER: usize = 8;
/// `output_int_register_N`: the acknowledged sequence.
pub const ACK_REGISTER: usize = 0;
/// `output_int_register_N`: the [`ScriptStatus`].
pub const STATUS_REGISTER: usize = 1;

/// The input recipe, in request order.
pub const INPUT_NAMES: [&str; 11] = [
    "input_int_register_0",
    "input_int_register_1",
    "input_double_register_0",
    "input_double_register_1",
    "input_double_register_2",
    "input_double_register_3",
    "input_double_register_4",
    "input_double_register_5",
    "input_double_register_6",
    "input_double_register_7",
    "input_double_register_8",
];

/// The types a UR controller gives [`INPUT_NAMES`].
pub const INPUT_TYPES: [VariableType; 11] = [
    VariableType::Int32,
    VariableType::Int32,
    VariableType::Double,
    VariableType::Double,
    VariableType::Double,
    VariableType::Double,
    VariableType::Double,
    VariableType::Double,
    VariableType::Double,
    VariableType::Double,
    VariableType::Double,
];

/// What the script is asked to do.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CommandKind {
    /// 0: nothing (keep-alive).
    Idle,
    /// 1: `movej(target joints, a, v)`.
    MoveJ,
    /// 2: `movel(target joints, a, v)`: a straight TCP line to the pose of those joints.
    MoveL,
    /// 3: `stopj(a)`.
    StopJ,
    /// 4: `stopl(a)`.
    StopL,
}

impl CommandKind {
    /// The register value.
    pub fn code(self) -> i32 {
        match self {
            Self::Idle => 0,
            Self::MoveJ => 1,
            Self::MoveL => 2,
            Self::StopJ => 3,
            Self::StopL => 4,
        }
    }
    /// From the register value.
    pub fn from_code(code: i32) -> Option<Self> {
        Some(match code {
            0 => Self::Idle,
            1 => Self::MoveJ,
            2 => Self::MoveL,
            3 => Self::StopJ,
            4 => Self::StopL,
            _ => return None,
        })
    }
}

/// `output_int_register_1`: what the script did with the acknowledged command.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ScriptStatus {
    /// 0: no command yet.
    Idle,
    /// 1: executing.
    Busy,
    /// 2: finished.
    Done,
    /// 3: refused (unknown kind, unreachable target).
    Refused,
    /// 4: the contact guard stopped the motion.
    ContactStop,
    /// Any other value.
    Unknown(i32),
}

impl ScriptStatus {
    /// From the register value.
    pub fn from_code(code: i32) -> Self {
        match code {
            0 => Self::Idle,
            1 => Self::Busy,
            2 => Self::Done,
            3 => Self::Refused,
            4 => Self::ContactStop,
            other => Self::Unknown(other),
        }
    }
    /// The register value.
    pub fn code(self) -> i32 {
        match self {
            Self::Idle => 0,
            Self::Busy => 1,
            Self::Done => 2,
            Self::Refused => 3,
            Self::ContactStop => 4,
            Self::Unknown(c) => c,
        }
    }
}

/// One command for the motion script.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Command {
    pub sequence: i32,
    pub kind: CommandKind,
    /// Target joints (rad); unused by stops.
    pub target: [f64; 6],
    pub speed: f64,
    pub acceleration: f64,
    /// Contact guard: stop when the TCP force exceeds this (N); 0 = no guard.
    pub force_limit_n: f64,
}

impl Command {
    /// A stop (`stopj`) with this deceleration (rad/s²).
    pub fn stop_j(sequence: i32, deceleration_rad_s2: f64) -> Self {
        Self {
            sequence,
            kind: CommandKind::StopJ,
            target: [0.0; 6],
            speed: 0.0,
            acceleration: deceleration_rad_s2,
            force_limit_n: 0.0,
        }
    }

    /// The values of [`INPUT_NAMES`] in order.
    pub fn values(&self) -> [Value; 11] {
        let t = self.target;
        [
            Value::Int32(self.sequence),
            Value::Int32(self.kind.code()),
            Value::Double(t[0]),
            Value::Double(t[1]),
            Value::Double(t[2]),
            Value::Double(t[3]),
            Value::Double(t[4]),
            Value::Double(t[5]),
            Value::Double(self.speed),
            Value::Double(self.acceleration),
            Value::Double(self.force_limit_n),
        ]
    }

    /// Reads a payload of the input recipe; `Ok(None)` for an unknown kind code.
    pub fn decode(recipe: &Recipe, payload: &[u8]) -> Result<Option<Self>, DataError> {
        let v = |i| recipe.read(payload, i);
        let Some(kind) = CommandKind::from_code(v(1)?.as_i32()?) else { return Ok(None) };
        let mut target = [0.0; 6];
        for (i, t) in target.iter_mut().enumerate() {
            *t = v(2 + i)?.as_f64()?;
        }
        Ok(Some(Self {
            sequence: v(0)?.as_i32()?,
            kind,
            target,
            speed: v(8)?.as_f64()?,
            acceleration: v(9)?.as_f64()?,
            force_limit_n: v(10)?.as_f64()?,
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_command_round_trips_and_packs_registers_in_order() {
        let recipe = Recipe::from_types(2, &INPUT_TYPES).expect("recipe");
        let c = Command {
            sequence: 7,
            kind: CommandKind::MoveJ,
            target: [0.0, -1.57, 1.57, -1.57, -1.57, 0.0],
            speed: 1.0,
            acceleration: 2.0,
            force_limit_n: 25.0,
        };
        let mut payload = [0u8; 128];
        let n = recipe.pack(&c.values(), &mut payload).expect("packs");
        assert_eq!(n, 4 + 4 + 9 * 8);
        assert_eq!(&payload[..8], &[0, 0, 0, 7, 0, 0, 0, 1]);
        // speed at 4 + 4 + 6 * 8 = 56, acceleration at 64.
        assert_eq!(&payload[56..64], &1.0f64.to_be_bytes());
        assert_eq!(&payload[64..72], &[0x40, 0, 0, 0, 0, 0, 0, 0]);
        assert_eq!(Command::decode(&recipe, &payload[..n]), Ok(Some(c)));
        payload[7] = 99;
        // The register numbers the script uses are the recipe's.
        assert_eq!(INPUT_NAMES[SEQUENCE_REGISTER], "input_int_register_0");
        assert_eq!(INPUT_NAMES[KIND_REGISTER], "input_int_register_1");
        assert_eq!(INPUT_NAMES[2 + TARGET_REGISTER], format!("input_double_register_{TARGET_REGISTER}"));
        assert_eq!(INPUT_NAMES[2 + SPEED_REGISTER], format!("input_double_register_{SPEED_REGISTER}"));
        assert_eq!(INPUT_NAMES[2 + ACCELERATION_REGISTER], format!("input_double_register_{ACCELERATION_REGISTER}"));
        assert_eq!(INPUT_NAMES[2 + FORCE_LIMIT_REGISTER], format!("input_double_register_{FORCE_LIMIT_REGISTER}"));
        assert_eq!(crate::ur::state::OUTPUT_NAMES[9], format!("output_int_register_{ACK_REGISTER}"));
        assert_eq!(crate::ur::state::OUTPUT_NAMES[10], format!("output_int_register_{STATUS_REGISTER}"));
        assert_eq!(Command::decode(&recipe, &payload[..n]), Ok(None));
        assert_eq!(ScriptStatus::from_code(ScriptStatus::Refused.code()), ScriptStatus::Refused);
    }
}
