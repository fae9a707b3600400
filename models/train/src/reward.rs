//! Reward functions: the paper's stage-1 binary reward, the three human-engineered
//! baselines of its Table I, and (in [`crate::rm_reward`]) the two rewards of a trained
//! reward model. One trait, one implementation each; the trainer only sees
//! `&mut dyn Reward`, made from a [`RewardKind`] by [`make_reward`].
//!
//! | name | reward |
//! | --- | --- |
//! | `binary` | 1 on success, else 0 |
//! | `binary-collision` | -5 on a collision during descent, else binary |
//! | `binary-push` | 1 on success, 0.5 for a failed grasp that changed the scene, else 0 (VPG) |
//! | `distance` | `1 - tanh(d)`, `d` the gripper-to-object-centre distance in centimetres |
//! | `rm-only` | `r(s, a)`, the reward model's score of the executed grasp (no success gate) |
//! | `wsr` | the paper's Weighted Success Reward: `r(s, a)` if the grasp succeeded, else 0 |
//!
//! The paper writes `1 - tanh(p_grasp - p_obj)` without a unit; metres would make every
//! reward ~1 (`tanh(0.02) = 0.02`), so `d` is measured in centimetres, where a grasp 1 cm
//! off the centre earns 0.24 and one 3 cm off earns 0.005.

use std::path::Path;

use hpsg_calib::heightmap::Heightmap;
use hpsg_models::contract::RewardType;
use hpsg_models::select::GraspAction;
use serde::{Deserialize, Serialize};

use crate::error::TrainError;

/// Which reward a run trains with (`config.json` and the CLI spell it in kebab-case).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum RewardKind {
    /// 1 on success, else 0.
    Binary,
    /// Binary with a -5 collision penalty.
    #[serde(alias = "binary_collision")]
    BinaryCollision,
    /// Binary with VPG's 0.5 push reward.
    #[serde(alias = "binary_push")]
    BinaryPush,
    /// `1 - tanh(d / 1 cm)`.
    Distance,
    /// The reward model's score, ungated.
    #[serde(alias = "rm_only")]
    RmOnly,
    /// The reward model's score if the grasp succeeded, else 0.
    Wsr,
}

impl RewardKind {
    /// Every kind, in Table I's order.
    pub const ALL: [RewardKind; 6] = [
        RewardKind::Binary,
        RewardKind::BinaryCollision,
        RewardKind::BinaryPush,
        RewardKind::Distance,
        RewardKind::RmOnly,
        RewardKind::Wsr,
    ];

    /// The contract's name of this reward (written into exported models).
    pub fn reward_type(self) -> RewardType {
        match self {
            RewardKind::Binary => RewardType::Binary,
            RewardKind::BinaryCollision => RewardType::BinaryCollision,
            RewardKind::BinaryPush => RewardType::BinaryPush,
            RewardKind::Distance => RewardType::Distance,
            RewardKind::RmOnly => RewardType::RmOnly,
            RewardKind::Wsr => RewardType::Wsr,
        }
    }

    /// The CLI spelling.
    pub fn name(self) -> &'static str {
        match self {
            RewardKind::Binary => "binary",
            RewardKind::BinaryCollision => "binary-collision",
            RewardKind::BinaryPush => "binary-push",
            RewardKind::Distance => "distance",
            RewardKind::RmOnly => "rm-only",
            RewardKind::Wsr => "wsr",
        }
    }

    /// The row name of the paper's Table I.
    pub fn paper_name(self) -> &'static str {
        match self {
            RewardKind::Binary => "Binary",
            RewardKind::BinaryCollision => "Binary + Collision",
            RewardKind::BinaryPush => "Binary + Push",
            RewardKind::Distance => "Distance",
            RewardKind::RmOnly => "RM-only",
            RewardKind::Wsr => "WSR",
        }
    }

    /// Whether the reward needs a trained reward model.
    pub fn needs_reward_model(self) -> bool {
        matches!(self, RewardKind::RmOnly | RewardKind::Wsr)
    }
}

impl std::fmt::Display for RewardKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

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

/// The reward of one grasp, and the reward model's score of it where one was asked.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scored {
    /// What the learner trains on.
    pub reward: f32,
    /// The reward model's `r(s, a)` (rewards made from a reward model only).
    pub model_score: Option<f32>,
}

/// A reward function r(s, a, outcome).
pub trait Reward: Send {
    /// The contract's name of this reward (written into exported models).
    fn reward_type(&self) -> RewardType;
    /// The reward of executing `action` in `state` with `outcome`.
    fn reward(&mut self, outcome: &GraspOutcome, state: &Heightmap, action: &GraspAction)
    -> Result<Scored, TrainError>;
}

/// A reward of the outcome alone (the human-engineered ones).
pub trait OutcomeReward: Send {
    /// The contract's name of this reward.
    fn reward_type(&self) -> RewardType;
    /// The reward of one grasp.
    fn value(&self, outcome: &GraspOutcome) -> f32;
}

impl<T: OutcomeReward> Reward for T {
    fn reward_type(&self) -> RewardType {
        OutcomeReward::reward_type(self)
    }
    fn reward(&mut self, outcome: &GraspOutcome, _: &Heightmap, _: &GraspAction) -> Result<Scored, TrainError> {
        Ok(Scored { reward: self.value(outcome), model_score: None })
    }
}

/// 1 on success, else 0 (the paper's pre-training reward).
#[derive(Debug, Clone, Copy, Default)]
pub struct Binary;

impl OutcomeReward for Binary {
    fn reward_type(&self) -> RewardType {
        RewardType::Binary
    }
    fn value(&self, o: &GraspOutcome) -> f32 {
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

impl OutcomeReward for BinaryCollision {
    fn reward_type(&self) -> RewardType {
        RewardType::BinaryCollision
    }
    fn value(&self, o: &GraspOutcome) -> f32 {
        // A collision is penalised even if the grasp then succeeded: the baseline exists
        // to teach safe descents.
        if o.collision { self.penalty } else { Binary.value(o) }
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

impl OutcomeReward for BinaryPush {
    fn reward_type(&self) -> RewardType {
        RewardType::BinaryPush
    }
    fn value(&self, o: &GraspOutcome) -> f32 {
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

impl OutcomeReward for Distance {
    fn reward_type(&self) -> RewardType {
        RewardType::Distance
    }
    fn value(&self, o: &GraspOutcome) -> f32 {
        match o.distance_m {
            Some(d) if d.is_finite() => (1.0 - (d.abs() / self.scale_m).tanh()) as f32,
            _ => 0.0,
        }
    }
}

/// The reward of `kind`; `reward_model` is the `.onnx` reward model that `rm-only` and
/// `wsr` score with (refused for the others, required by these two).
pub fn make_reward(kind: RewardKind, reward_model: Option<&Path>) -> Result<Box<dyn Reward>, TrainError> {
    Ok(match (kind, reward_model) {
        (RewardKind::RmOnly | RewardKind::Wsr, Some(path)) => {
            Box::new(crate::rm_reward::PreferenceReward::load(path, kind == RewardKind::Wsr)?)
        }
        (RewardKind::RmOnly | RewardKind::Wsr, None) => {
            return Err(TrainError::Config(format!("the `{kind}` reward needs a reward model (--rm RM.onnx)")));
        }
        (_, Some(p)) => {
            return Err(TrainError::Config(format!(
                "the `{kind}` reward does not use a reward model, but {} was given",
                p.display()
            )));
        }
        (RewardKind::Binary, None) => Box::new(Binary),
        (RewardKind::BinaryCollision, None) => Box::new(BinaryCollision::default()),
        (RewardKind::BinaryPush, None) => Box::new(BinaryPush::default()),
        (RewardKind::Distance, None) => Box::new(Distance::default()),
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
        assert_eq!(Binary.value(&o(true, false, true, None)), 1.0);
        assert_eq!(Binary.value(&o(false, true, true, None)), 0.0);
        let c = BinaryCollision::default();
        assert_eq!(c.value(&o(true, true, false, None)), -5.0);
        assert_eq!(c.value(&o(true, false, false, None)), 1.0);
        let p = BinaryPush::default();
        assert_eq!(p.value(&o(false, false, true, None)), 0.5);
        assert_eq!(p.value(&o(false, false, false, None)), 0.0);
        assert_eq!(p.value(&o(true, false, true, None)), 1.0);
        let d = Distance::default();
        assert_eq!(d.value(&o(false, false, false, Some(0.0))), 1.0);
        assert!((d.value(&o(false, false, false, Some(0.01))) - (1.0 - 1f64.tanh()) as f32).abs() < 1e-6);
        assert_eq!(d.value(&o(false, false, false, None)), 0.0);
        assert_eq!(d.value(&o(false, false, false, Some(f64::NAN))), 0.0);
    }

    #[test]
    fn names_round_trip_and_models_are_required_exactly_where_used() {
        for k in RewardKind::ALL {
            assert_eq!(k.reward_type().as_str().replace('_', "-"), k.name());
            let json = serde_json::to_string(&k).unwrap();
            assert_eq!(json, format!("\"{}\"", k.name()));
            assert_eq!(serde_json::from_str::<RewardKind>(&json).unwrap(), k);
            let made = make_reward(k, None);
            assert_eq!(made.is_ok(), !k.needs_reward_model(), "{k}");
            if !k.needs_reward_model() {
                assert!(make_reward(k, Some(Path::new("rm.onnx"))).is_err(), "{k} refuses a model it would not use");
            }
        }
        assert_eq!(serde_json::from_str::<RewardKind>("\"binary_collision\"").unwrap(), RewardKind::BinaryCollision);
        assert!(serde_json::from_str::<RewardKind>("\"nope\"").is_err());
    }
}
