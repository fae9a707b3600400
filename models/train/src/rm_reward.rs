//! The reward model at training time: an exported `reward`-kind model in ONNX Runtime (a
//! forward pass only, the controller's own pipeline), and the two rewards made from it,
//! RM-only and the paper's Weighted Success Reward (Eq. 3).
//!
//! The network's output is a logit per cell and rotation: Bradley–Terry training
//! (`crate::reward_model`) fixes differences of logits only, so the exporter shifts the
//! head's bias to make the mean logit over the training candidates zero. The score a reward
//! uses is `r(s, a) = 2 σ(logit)` ([`hpsg_models::contract::reward_of_logit`]), in (0, 2):
//! 1 for an average candidate, towards 2 for the preferred ones, never negative, which
//! Eq. 3 needs (with a raw logit a preferred success could be worth less than a failure).
//!
//! Why 1 and not σ's one half: the policy was pre-trained on the binary reward, so its Q
//! values are on the scale of "a success is worth 1". Session 7's first WSR run scored with
//! σ (successes worth 0.58 on average) and its training success fell from 93 % to 72 % in
//! 1,000 steps: every action it tried was revalued down while the ones it had not tried
//! kept their pre-trained values, so the argmax kept moving to untried cells.
//!
//! | reward | success | failure |
//! | --- | --- | --- |
//! | `rm-only` | `r(s, a)` | `r(s, a)` |
//! | `wsr` | `r(s, a)` | 0 |

use std::path::Path;

use hpsg_calib::heightmap::Heightmap;
use hpsg_models::contract::{ModelKind, RewardType};
use hpsg_models::pipeline::Pipeline;
use hpsg_models::qmaps::QMaps;
use hpsg_models::runtime::RuntimeConfig;
use hpsg_models::select::GraspAction;

use crate::error::TrainError;
use crate::reward::{GraspOutcome, Reward, Scored};

pub use hpsg_models::contract::reward_of_logit as score_of_logit;

/// A reward model in ONNX Runtime (one intra-op thread).
pub struct RewardModel {
    pipeline: Pipeline,
}

impl std::fmt::Debug for RewardModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RewardModel").field("model", &self.pipeline.label()).finish_non_exhaustive()
    }
}

impl RewardModel {
    /// Loads `path`, which must meet the model contract with kind `reward`.
    pub fn load(path: &Path) -> Result<Self, TrainError> {
        let config = RuntimeConfig { warmup_runs: 0, ..RuntimeConfig::default() };
        Ok(Self { pipeline: Pipeline::load(path, ModelKind::Reward, &config)? })
    }

    /// A reward model from ONNX bytes in memory (`label` names it in errors).
    pub fn from_bytes(bytes: &[u8], label: &Path) -> Result<Self, TrainError> {
        let config = RuntimeConfig { warmup_runs: 0, ..RuntimeConfig::default() };
        Ok(Self { pipeline: Pipeline::from_bytes(bytes, label, ModelKind::Reward, &config)? })
    }

    /// The logit maps of `hm`: every cell and rotation, masked like Q maps.
    pub fn logit_maps(&mut self, hm: &Heightmap) -> Result<&QMaps, TrainError> {
        Ok(self.pipeline.infer(hm)?)
    }

    /// `r(s, a) = 2 σ(logit)` of `action` in `hm`. A masked or non-finite value is an error:
    /// the policy never acts on a masked cell, so it means the model and the state disagree.
    pub fn score(&mut self, hm: &Heightmap, action: &GraspAction) -> Result<f32, TrainError> {
        let maps = self.logit_maps(hm)?;
        let logit = maps.get(action.rotation, action.row, action.col).ok_or_else(|| {
            TrainError::Env(format!("action {action:?} is outside the reward model's {0}x{0} maps", maps.size()))
        })?;
        if !logit.is_finite() {
            return Err(TrainError::Env(format!(
                "the reward model gives action {action:?} the value {logit} (a masked cell, or a broken model)"
            )));
        }
        Ok(score_of_logit(logit))
    }
}

/// RM-only (`gated: false`) or WSR (`gated: true`).
#[derive(Debug)]
pub struct PreferenceReward {
    model: RewardModel,
    gated: bool,
}

impl PreferenceReward {
    /// The reward of the reward model at `path`.
    pub fn load(path: &Path, gated: bool) -> Result<Self, TrainError> {
        Ok(Self { model: RewardModel::load(path)?, gated })
    }

    /// The reward of an already loaded model.
    pub fn new(model: RewardModel, gated: bool) -> Self {
        Self { model, gated }
    }
}

impl Reward for PreferenceReward {
    fn reward_type(&self) -> RewardType {
        if self.gated { RewardType::Wsr } else { RewardType::RmOnly }
    }

    fn reward(
        &mut self,
        outcome: &GraspOutcome,
        state: &Heightmap,
        action: &GraspAction,
    ) -> Result<Scored, TrainError> {
        let score = self.model.score(state, action)?;
        let reward = if self.gated && !outcome.success { 0.0 } else { score };
        Ok(Scored { reward, model_score: Some(score) })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn score_is_twice_a_sigmoid() {
        assert_eq!(score_of_logit(0.0), 1.0);
        assert!((score_of_logit(2.0) - 2.0 * 0.880_797).abs() < 1e-6);
        assert!((score_of_logit(-2.0) + score_of_logit(2.0) - 2.0).abs() < 1e-6);
    }
}
