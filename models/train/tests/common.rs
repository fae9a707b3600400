//! Shared helpers: a tiny run (the cell's geometry, which the in-training ONNX models must
//! meet, with a width-2 net learning on crops) that trains in a fraction of a second per step.

#![allow(dead_code)]

use hpsg_train::dqn::Geometry;
use hpsg_train::env::EpisodeRules;
use hpsg_train::run::{EnvSpec, RunConfig};
use hpsg_train::schedule::{CosineWarmRestarts, EpsilonSchedule};

pub fn tiny_config(steps: u64, seed: u64) -> RunConfig {
    let mut cfg = RunConfig::paper("tiny", hpsg_train::reward::RewardKind::Binary, steps, seed);
    cfg.net.base_width = 2;
    cfg.geometry = Geometry::CELL;
    cfg.dqn.batch_size = 4;
    cfg.dqn.target_update = 10;
    cfg.dqn.explore_min_cells = 10;
    cfg.lr = CosineWarmRestarts { base_lr: 1e-3, min_lr: 1e-4, t0: 50, t_mult: 4 };
    cfg.epsilon = EpsilonSchedule { start: 0.5, end: 0.1, steps };
    cfg.replay_capacity = 64;
    cfg.learn_start = 4;
    cfg.checkpoint_every = 4;
    cfg.rules = EpisodeRules { max_attempts: 8, stuck_after: 4 };
    cfg.env = EnvSpec::Synthetic { blocks: 3 };
    cfg.eval_every = 6;
    cfg.eval_episodes = 2;
    cfg
}
