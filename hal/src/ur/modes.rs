//! The controller's modes as typed values: [`RobotMode`], [`SafetyMode`] and
//! [`RuntimeState`], parsed from RTDE's integers (`robot_mode` INT32, `safety_mode` INT32,
//! `runtime_state` UINT32) and from the dashboard server's names (`Robotmode: RUNNING`,
//! `Safetymode: PROTECTIVE_STOP`).
//!
//! Values the tables below do not know are kept as `Unknown(n)` / refused by name, never
//! mapped to a neighbour: a newer controller's mode must not read as "normal".
//! [`SafetyMode::stops_motion`] is the one place that decides which safety modes are cell
//! faults.

/// RTDE `robot_mode` / dashboard `robotmode` (UR RTDE guide, "robot_mode").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum RobotMode {
    /// -1
    NoController,
    /// 0
    Disconnected,
    /// 1
    ConfirmSafety,
    /// 2
    Booting,
    /// 3
    PowerOff,
    /// 4
    PowerOn,
    /// 5
    Idle,
    /// 6
    Backdrive,
    /// 7: powered, brakes released, ready to move.
    Running,
    /// 8
    UpdatingFirmware,
    /// A value this table does not know.
    Unknown(i32),
}

const ROBOT_MODES: [(RobotMode, i32, &str); 10] = [
    (RobotMode::NoController, -1, "NO_CONTROLLER"),
    (RobotMode::Disconnected, 0, "DISCONNECTED"),
    (RobotMode::ConfirmSafety, 1, "CONFIRM_SAFETY"),
    (RobotMode::Booting, 2, "BOOTING"),
    (RobotMode::PowerOff, 3, "POWER_OFF"),
    (RobotMode::PowerOn, 4, "POWER_ON"),
    (RobotMode::Idle, 5, "IDLE"),
    (RobotMode::Backdrive, 6, "BACKDRIVE"),
    (RobotMode::Running, 7, "RUNNING"),
    (RobotMode::UpdatingFirmware, 8, "UPDATING_FIRMWARE"),
];

impl RobotMode {
    /// From RTDE's `robot_mode`.
    pub fn from_rtde(value: i32) -> Self {
        ROBOT_MODES.iter().find(|(_, v, _)| *v == value).map_or(Self::Unknown(value), |(m, _, _)| *m)
    }
    /// RTDE's `robot_mode` value.
    pub fn rtde_value(self) -> i32 {
        match self {
            Self::Unknown(v) => v,
            known => ROBOT_MODES.iter().find(|(m, _, _)| *m == known).map_or(i32::MIN, |(_, v, _)| *v),
        }
    }
    /// From the dashboard's name (`RUNNING`); `None` for a name this table does not know.
    pub fn from_name(name: &str) -> Option<Self> {
        ROBOT_MODES.iter().find(|(_, _, n)| *n == name).map(|(m, _, _)| *m)
    }
    /// The dashboard's name; `None` for [`RobotMode::Unknown`].
    pub fn name(self) -> Option<&'static str> {
        ROBOT_MODES.iter().find(|(m, _, _)| *m == self).map(|(_, _, n)| *n)
    }
}

/// RTDE `safety_mode` / dashboard `safetymode` (UR RTDE guide, "safety_mode").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum SafetyMode {
    /// 1
    Normal,
    /// 2
    Reduced,
    /// 3: a protective stop; cleared with the dashboard's `unlock protective stop`.
    ProtectiveStop,
    /// 4: a joint is outside the safety limits.
    Recovery,
    /// 5
    SafeguardStop,
    /// 6
    SystemEmergencyStop,
    /// 7
    RobotEmergencyStop,
    /// 8
    Violation,
    /// 9
    Fault,
    /// 10
    ValidateJointId,
    /// 11
    UndefinedSafetyMode,
    /// 12
    AutomaticModeSafeguardStop,
    /// 13
    SystemThreePositionEnablingStop,
    /// A value this table does not know.
    Unknown(i32),
}

const SAFETY_MODES: [(SafetyMode, i32, &str); 13] = [
    (SafetyMode::Normal, 1, "NORMAL"),
    (SafetyMode::Reduced, 2, "REDUCED"),
    (SafetyMode::ProtectiveStop, 3, "PROTECTIVE_STOP"),
    (SafetyMode::Recovery, 4, "RECOVERY"),
    (SafetyMode::SafeguardStop, 5, "SAFEGUARD_STOP"),
    (SafetyMode::SystemEmergencyStop, 6, "SYSTEM_EMERGENCY_STOP"),
    (SafetyMode::RobotEmergencyStop, 7, "ROBOT_EMERGENCY_STOP"),
    (SafetyMode::Violation, 8, "VIOLATION"),
    (SafetyMode::Fault, 9, "FAULT"),
    (SafetyMode::ValidateJointId, 10, "VALIDATE_JOINT_ID"),
    (SafetyMode::UndefinedSafetyMode, 11, "UNDEFINED_SAFETY_MODE"),
    (SafetyMode::AutomaticModeSafeguardStop, 12, "AUTOMATIC_MODE_SAFEGUARD_STOP"),
    (SafetyMode::SystemThreePositionEnablingStop, 13, "SYSTEM_THREE_POSITION_ENABLING_STOP"),
];

impl SafetyMode {
    /// From RTDE's `safety_mode`.
    pub fn from_rtde(value: i32) -> Self {
        SAFETY_MODES.iter().find(|(_, v, _)| *v == value).map_or(Self::Unknown(value), |(m, _, _)| *m)
    }
    /// RTDE's `safety_mode` value.
    pub fn rtde_value(self) -> i32 {
        match self {
            Self::Unknown(v) => v,
            known => SAFETY_MODES.iter().find(|(m, _, _)| *m == known).map_or(i32::MIN, |(_, v, _)| *v),
        }
    }
    /// From the dashboard's name (`PROTECTIVE_STOP`); `None` for a name this table does not know.
    pub fn from_name(name: &str) -> Option<Self> {
        SAFETY_MODES.iter().find(|(_, _, n)| *n == name).map(|(m, _, _)| *m)
    }
    /// The dashboard's name; `None` for [`SafetyMode::Unknown`].
    pub fn name(self) -> Option<&'static str> {
        SAFETY_MODES.iter().find(|(m, _, _)| *m == self).map(|(_, _, n)| *n)
    }
    /// Whether the arm may move in this mode: only `NORMAL` and `REDUCED`. Every other mode
    /// (stops, recovery, faults, undefined and unknown values) is a cell fault.
    pub fn stops_motion(self) -> bool {
        !matches!(self, Self::Normal | Self::Reduced)
    }
    /// The bit of RTDE's `safety_status_bits` this mode sets (bit 0 normal, 1 reduced,
    /// 2 protective stopped, 3 recovery, 4 safeguard stopped, 5 system e-stop, 6 robot e-stop,
    /// 8 violation, 9 fault); 0 for the modes without a bit.
    pub fn status_bits(self) -> u32 {
        match self {
            Self::Normal => 1 << 0,
            Self::Reduced => 1 << 1,
            Self::ProtectiveStop => 1 << 2,
            Self::Recovery => 1 << 3,
            Self::SafeguardStop | Self::AutomaticModeSafeguardStop => 1 << 4,
            Self::SystemEmergencyStop => (1 << 5) | (1 << 7),
            Self::RobotEmergencyStop => (1 << 6) | (1 << 7),
            Self::Violation => 1 << 8,
            Self::Fault => 1 << 9,
            _ => 0,
        }
    }
}

/// RTDE `runtime_state`: the state of the controller's program.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum RuntimeState {
    /// 0
    Stopping,
    /// 1
    Stopped,
    /// 2
    Playing,
    /// 3
    Pausing,
    /// 4
    Paused,
    /// 5
    Resuming,
    /// A value this table does not know.
    Unknown(u32),
}

impl RuntimeState {
    /// From RTDE's `runtime_state`.
    pub fn from_rtde(value: u32) -> Self {
        match value {
            0 => Self::Stopping,
            1 => Self::Stopped,
            2 => Self::Playing,
            3 => Self::Pausing,
            4 => Self::Paused,
            5 => Self::Resuming,
            other => Self::Unknown(other),
        }
    }
    /// RTDE's `runtime_state` value.
    pub fn rtde_value(self) -> u32 {
        match self {
            Self::Stopping => 0,
            Self::Stopped => 1,
            Self::Playing => 2,
            Self::Pausing => 3,
            Self::Paused => 4,
            Self::Resuming => 5,
            Self::Unknown(v) => v,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn modes_round_trip_through_values_and_names() {
        for (m, v, n) in ROBOT_MODES {
            assert_eq!(RobotMode::from_rtde(v), m);
            assert_eq!(m.rtde_value(), v);
            assert_eq!(RobotMode::from_name(n), Some(m));
            assert_eq!(m.name(), Some(n));
        }
        for (m, v, n) in SAFETY_MODES {
            assert_eq!(SafetyMode::from_rtde(v), m);
            assert_eq!(m.rtde_value(), v);
            assert_eq!(SafetyMode::from_name(n), Some(m));
        }
        for v in 0..6 {
            assert_eq!(RuntimeState::from_rtde(v).rtde_value(), v);
        }
    }

    #[test]
    fn unknown_values_stay_unknown_and_stop_motion() {
        assert_eq!(RobotMode::from_rtde(42), RobotMode::Unknown(42));
        assert_eq!(RobotMode::Unknown(42).rtde_value(), 42);
        assert_eq!(SafetyMode::from_rtde(0), SafetyMode::Unknown(0));
        assert!(SafetyMode::Unknown(0).stops_motion());
        assert_eq!(SafetyMode::from_name("normal"), None, "names are case-sensitive as the server sends them");
        assert_eq!(RuntimeState::from_rtde(9), RuntimeState::Unknown(9));
        assert!(!SafetyMode::Normal.stops_motion() && !SafetyMode::Reduced.stops_motion());
        assert!(SafetyMode::ProtectiveStop.stops_motion() && SafetyMode::Recovery.stops_motion());
    }
}
