//! The cell's RTDE output recipe and the state it carries: [`OUTPUT_NAMES`] (what the client
//! requests, in order, with the types a UR controller answers), [`UrState`] (one data
//! package as typed values in SI units) and [`Sample`] (a state with its receive time), and
//! the packing of a sample into the words of the lock-free [`crate::ur::seqlock::SeqLock`].

use super::modes::{RobotMode, RuntimeState, SafetyMode};
use super::rtde::recipe::{DataError, Recipe};
use super::rtde::types::{Value, VariableType};
use crate::geometry::UrPose;
use crate::kinematics::Joints;

/// The output recipe, in request order. `output_int_register_0` is the motion script's
/// acknowledged command sequence, `output_int_register_1` its status (see
/// [`crate::ur::command`]).
pub const OUTPUT_NAMES: [&str; 11] = [
    "timestamp",
    "actual_q",
    "actual_qd",
    "actual_TCP_pose",
    "actual_TCP_force",
    "target_q",
    "robot_mode",
    "safety_mode",
    "runtime_state",
    "output_int_register_0",
    "output_int_register_1",
];

/// The types a UR controller gives [`OUTPUT_NAMES`] (RTDE guide).
pub const OUTPUT_TYPES: [VariableType; 11] = [
    VariableType::Double,
    VariableType::Vector6d,
    VariableType::Vector6d,
    VariableType::Vector6d,
    VariableType::Vector6d,
    VariableType::Vector6d,
    VariableType::Int32,
    VariableType::Int32,
    VariableType::Uint32,
    VariableType::Int32,
    VariableType::Int32,
];

/// One output data package of the cell's recipe.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UrState {
    /// `timestamp`: seconds since the controller started.
    pub timestamp_s: f64,
    /// `actual_q`
    pub actual_q_rad: Joints,
    /// `actual_qd`
    pub actual_qd_rad_s: Joints,
    /// `actual_TCP_pose`: the active TCP in the base frame (m, rotation vector in rad).
    pub base_from_tcp: UrPose,
    /// `actual_TCP_force`: the external wrench at the TCP (N, N·m) as the controller
    /// estimates it.
    pub tcp_force: [f64; 6],
    /// `target_q`
    pub target_q_rad: Joints,
    /// `robot_mode`
    pub robot_mode: RobotMode,
    /// `safety_mode`
    pub safety_mode: SafetyMode,
    /// `runtime_state`
    pub runtime_state: RuntimeState,
    /// `output_int_register_0`: the last command sequence the motion script acknowledged.
    pub ack_sequence: i32,
    /// `output_int_register_1`: the motion script's status word.
    pub script_status: i32,
}

impl Default for UrState {
    fn default() -> Self {
        Self {
            timestamp_s: 0.0,
            actual_q_rad: [0.0; 6],
            actual_qd_rad_s: [0.0; 6],
            base_from_tcp: UrPose::default(),
            tcp_force: [0.0; 6],
            target_q_rad: [0.0; 6],
            robot_mode: RobotMode::Unknown(i32::MIN),
            safety_mode: SafetyMode::Unknown(i32::MIN),
            runtime_state: RuntimeState::Unknown(u32::MAX),
            ack_sequence: 0,
            script_status: 0,
        }
    }
}

impl UrState {
    /// Reads a payload checked against the cell's output recipe (whose types are
    /// [`OUTPUT_TYPES`], checked when the recipe was accepted).
    pub fn decode(recipe: &Recipe, payload: &[u8]) -> Result<Self, DataError> {
        let v = |i| recipe.read(payload, i);
        Ok(Self {
            timestamp_s: v(0)?.as_f64()?,
            actual_q_rad: v(1)?.as_vector6d()?,
            actual_qd_rad_s: v(2)?.as_vector6d()?,
            base_from_tcp: UrPose::from_array(v(3)?.as_vector6d()?),
            tcp_force: v(4)?.as_vector6d()?,
            target_q_rad: v(5)?.as_vector6d()?,
            robot_mode: RobotMode::from_rtde(v(6)?.as_i32()?),
            safety_mode: SafetyMode::from_rtde(v(7)?.as_i32()?),
            runtime_state: RuntimeState::from_rtde(v(8)?.as_u32()?),
            ack_sequence: v(9)?.as_i32()?,
            script_status: v(10)?.as_i32()?,
        })
    }

    /// The values of [`OUTPUT_NAMES`] in order (the fake controller packs them).
    pub fn values(&self) -> [Value; 11] {
        [
            Value::Double(self.timestamp_s),
            Value::Vector6d(self.actual_q_rad),
            Value::Vector6d(self.actual_qd_rad_s),
            Value::Vector6d(self.base_from_tcp.to_array()),
            Value::Vector6d(self.tcp_force),
            Value::Vector6d(self.target_q_rad),
            Value::Int32(self.robot_mode.rtde_value()),
            Value::Int32(self.safety_mode.rtde_value()),
            Value::Uint32(self.runtime_state.rtde_value()),
            Value::Int32(self.ack_sequence),
            Value::Int32(self.script_status),
        ]
    }
}

/// A state as received: when (monotonic clock, [`crate::frame::monotonic_now_ns`]) and its
/// index in the stream (0 for the first package).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Sample {
    pub state: UrState,
    pub received_at_ns: u64,
    pub index: u64,
}

/// Words of a [`Sample`] in the seqlock.
pub const SAMPLE_WORDS: usize = 39;

impl Sample {
    /// Packs into seqlock words.
    pub fn to_words(&self) -> [u64; SAMPLE_WORDS] {
        let s = &self.state;
        let mut w = [0u64; SAMPLE_WORDS];
        w[0] = s.timestamp_s.to_bits();
        for i in 0..6 {
            w[1 + i] = s.actual_q_rad[i].to_bits();
            w[7 + i] = s.actual_qd_rad_s[i].to_bits();
            w[13 + i] = s.base_from_tcp.to_array()[i].to_bits();
            w[19 + i] = s.target_q_rad[i].to_bits();
            w[25 + i] = s.tcp_force[i].to_bits();
        }
        w[31] = u64::from(s.robot_mode.rtde_value() as u32);
        w[32] = u64::from(s.safety_mode.rtde_value() as u32);
        w[33] = u64::from(s.runtime_state.rtde_value());
        w[34] = u64::from(s.ack_sequence as u32);
        w[35] = u64::from(s.script_status as u32);
        w[36] = self.received_at_ns;
        w[37] = self.index;
        w[38] = 1; // written
        w
    }

    /// Unpacks seqlock words; `None` when nothing has been written yet.
    pub fn from_words(w: &[u64; SAMPLE_WORDS]) -> Option<Self> {
        if w[38] == 0 {
            return None;
        }
        let f = |i: usize| f64::from_bits(w[i]);
        let six = |at: usize| std::array::from_fn(|i| f(at + i));
        Some(Self {
            state: UrState {
                timestamp_s: f(0),
                actual_q_rad: six(1),
                actual_qd_rad_s: six(7),
                base_from_tcp: UrPose::from_array(six(13)),
                tcp_force: six(25),
                target_q_rad: six(19),
                robot_mode: RobotMode::from_rtde(w[31] as u32 as i32),
                safety_mode: SafetyMode::from_rtde(w[32] as u32 as i32),
                runtime_state: RuntimeState::from_rtde(w[33] as u32),
                ack_sequence: w[34] as u32 as i32,
                script_status: w[35] as u32 as i32,
            },
            received_at_ns: w[36],
            index: w[37],
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state() -> UrState {
        UrState {
            timestamp_s: 12.5,
            actual_q_rad: [0.1, -1.2, 1.3, -1.6, -1.57, 0.0],
            actual_qd_rad_s: [0.0, 0.01, -0.02, 0.0, 0.0, 0.5],
            base_from_tcp: UrPose::from_array([0.3, -0.1, 0.4, 3.0, 0.0, 0.0]),
            tcp_force: [1.0, -2.0, 30.0, 0.1, 0.2, -0.3],
            target_q_rad: [0.1, -1.2, 1.3, -1.6, -1.57, 0.01],
            robot_mode: RobotMode::Running,
            safety_mode: SafetyMode::ProtectiveStop,
            runtime_state: RuntimeState::Playing,
            ack_sequence: -3,
            script_status: 2,
        }
    }

    #[test]
    fn a_state_round_trips_through_a_data_package_payload() {
        let recipe = Recipe::from_types(1, &OUTPUT_TYPES).expect("recipe");
        assert_eq!(recipe.payload_len(), 8 + 5 * 48 + 5 * 4);
        let mut payload = [0u8; 512];
        let n = recipe.pack(&state().values(), &mut payload).expect("packs");
        assert_eq!(UrState::decode(&recipe, &payload[..n]), Ok(state()));
        // robot_mode is at 8 + 5*48 = 248: RUNNING = 7, big-endian.
        assert_eq!(&payload[248..252], &[0, 0, 0, 7]);
    }

    #[test]
    fn a_sample_round_trips_through_seqlock_words() {
        assert_eq!(Sample::from_words(&[0; SAMPLE_WORDS]), None);
        let s = Sample { state: state(), received_at_ns: 123_456_789, index: 42 };
        assert_eq!(Sample::from_words(&s.to_words()), Some(s));
        let mut odd = s;
        odd.state.robot_mode = RobotMode::NoController;
        odd.state.safety_mode = SafetyMode::Unknown(-7);
        assert_eq!(Sample::from_words(&odd.to_words()), Some(odd));
    }
}
