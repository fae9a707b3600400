//! Reward functions: the paper's stage-1 binary reward and the three human-engineered
//! baselines of its Table I. One trait, one implementation each; the trainer only sees
//! `&dyn Reward`.
//!
//! | name | reward |
//! | --- | --- |
//! | `binary` | 1 on success, else 0 |
//! | `binary-collision` | -5 on a collision during descent, else binary |
//! | `binary-push` | 1 on success, 0.5 for a failed grasp that changed the scene, else 0 (VPG) |
//! | `distance` | `1 - tanh(d)`, `d` the gripper-to-object-centre distance in centimetres |
//!
//! The paper writes `1 - tanh(p_grasp - p_obj)` without a unit; metres would make every
//! reward ~1 (`tanh(0.02) = 0.02`), so `d` is measured in centimetres, where a grasp 1 cm
//! off the centre earns 0.24 and one 3 cm off earns 0.005.

use hpsg_models::contract::RewardType;

use crate::error::TrainError;

/// What the environment reports about one executed grasp (ground truth in simulation).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GraspOutcome {
    /// An object was lifted and held.
    pub success: bool,
    /// The gripper hit an object or the table while descending.
    pub collision: bool,
    /// Objects moved noticeably (the sim's scene-change rule).
    pub scene_changed: bool,
    /// Distance from the grasp point to the nearest object's centre of mass, metres
    /// (`None` when the scene is empty).
    pub distance_m: Option<f64>,
}

/// A reward function r(outcome).
pub trait Reward: Send + Sync {
    /// The contract's name of this reward (written into exported models).
    fn reward_type(&self) -> RewardType;
    /// The reward of one grasp.
    fn reward(&self, outcome: &GraspOutcome) -> f32;
}

/// 1 on success, else 0 (the paper's pre-training reward).
#[derive(Debug, Clone, Copy, Default)]
pub struct Binary;

impl Reward for Binary {
    fn reward_type(&self) -> RewardType {
        RewardType::Binary
    }
    fn reward(&self, o: &GraspOutcome) -> f32 {
        if o.success { 1.0 } else { 0.0 }
    }
}

/// Binary with a collision penalty.
#[derive(Debug, Clone, Copy)]
pub struct BinaryCollision {
    /// Reward of a colliding grasp (the baseline uses -5).
    pub penalty: f32,
}

impl Default for BinaryCollision {
    fn default() -> Self {
        Self { penalty: -5.0 }
    }
}

impl Reward for BinaryCollision {
    fn reward_type(&self) -> RewardType {
        RewardType::BinaryCollision
    }
    fn reward(&self, o: &GraspOutcome) -> f32 {
        // A collision is penalised even if the grasp then succeeded: the baseline exists
        // to teach safe descents.
        if o.collision { self.penalty } else { Binary.reward(o) }
    }
}

/// Binary with VPG's intrinsic push reward.
#[derive(Debug, Clone, Copy)]
pub struct BinaryPush {
    /// Reward of a failed grasp that changed the scene (the baseline uses 0.5).
    pub push_reward: f32,
}

impl Default for BinaryPush {
    fn default() -> Self {
        Self { push_reward: 0.5 }
    }
}

impl Reward for BinaryPush {
    fn reward_type(&self) -> RewardType {
        RewardType::BinaryPush
    }
    fn reward(&self, o: &GraspOutcome) -> f32 {
        match (o.success, o.scene_changed) {
            (true, _) => 1.0,
            (false, true) => self.push_reward,
            (false, false) => 0.0,
        }
    }
}

/// Dense distance shaping, `1 - tanh(d / scale)`.
#[derive(Debug, Clone, Copy)]
pub struct Distance {
    /// Length unit of `d`, metres (0.01: centimetres, see the module docs).
    pub scale_m: f64,
}

impl Default for Distance {
    fn default() -> Self {
        Self { scale_m: 0.01 }
    }
}

impl Reward for Distance {
    fn reward_type(&self) -> RewardType {
        RewardType::Distance
    }
    fn reward(&self, o: &GraspOutcome) -> f32 {
        match o.distance_m {
            Some(d) if d.is_finite() => (1.0 - (d.abs() / self.scale_m).tanh()) as f32,
            _ => 0.0,
        }
    }
}

/// The CLI spellings, in help order.
pub const REWARD_NAMES: [&str; 4] = ["binary", "binary-collision", "binary-push", "distance"];

/// The reward named `name` (see [`REWARD_NAMES`]; the contract's snake_case works too).
pub fn reward_by_name(name: &str) -> Result<Box<dyn Reward>, TrainError> {
    Ok(match name {
        "binary" => Box::new(Binary),
        "binary-collision" | "binary_collision" => Box::new(BinaryCollision::default()),
        "binary-push" | "binary_push" => Box::new(BinaryPush::default()),
        "distance" => Box::new(Distance::default()),
        other => {
            return Err(TrainError::Config(format!(
                "unknown reward `{other}`, expected one of {}",
                REWARD_NAMES.join(", ")
            )));
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn o(success: bool, collision: bool, scene_changed: bool, d: Option<f64>) -> GraspOutcome {
        GraspOutcome { success, collision, scene_changed, distance_m: d }
    }

    #[test]
    fn each_reward_matches_its_definition() {
        assert_eq!(Binary.reward(&o(true, false, true, None)), 1.0);
        assert_eq!(Binary.reward(&o(false, true, true, None)), 0.0);
        let c = BinaryCollision::default();
        assert_eq!(c.reward(&o(true, true, false, None)), -5.0);
        assert_eq!(c.reward(&o(true, false, false, None)), 1.0);
        let p = BinaryPush::default();
        assert_eq!(p.reward(&o(false, false, true, None)), 0.5);
        assert_eq!(p.reward(&o(false, false, false, None)), 0.0);
        assert_eq!(p.reward(&o(true, false, true, None)), 1.0);
        let d = Distance::default();
        assert_eq!(d.reward(&o(false, false, false, Some(0.0))), 1.0);
        assert!((d.reward(&o(false, false, false, Some(0.01))) - (1.0 - 1f64.tanh()) as f32).abs() < 1e-6);
        assert_eq!(d.reward(&o(false, false, false, None)), 0.0);
        assert_eq!(d.reward(&o(false, false, false, Some(f64::NAN))), 0.0);
    }

    #[test]
    fn names_round_trip() {
        for n in REWARD_NAMES {
            let r = reward_by_name(n).unwrap();
            assert_eq!(r.reward_type().as_str().replace('_', "-"), n);
        }
        assert!(reward_by_name("wsr").is_err());
    }
}
