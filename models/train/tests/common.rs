//! Shared helpers: a tiny run (the cell's geometry, which the in-training ONNX models must
//! meet, with a width-2 net learning on crops) that trains in a fraction of a second per step.

#![allow(dead_code)]

use hpsg_calib::heightmap::Heightmap;
use hpsg_train::dqn::Geometry;
use hpsg_train::env::EpisodeRules;
use hpsg_train::run::{EnvSpec, RunConfig, StepMetrics};
use hpsg_train::schedule::{CosineWarmRestarts, EpsilonSchedule};
use rand::Rng;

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

/// Every line of a run's `metrics.jsonl`.
pub fn metrics(dir: &std::path::Path) -> Vec<StepMetrics> {
    std::fs::read_to_string(dir.join("metrics.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

/// A heightmap with `blocks` red square blocks of side `side` cells, all cells valid.
pub fn block_scene(rng: &mut impl Rng, size: usize, blocks: usize, side: usize) -> Heightmap {
    let mut hm = Heightmap::new(size);
    hm.valid.fill(true);
    for _ in 0..blocks {
        let (r, c, h) = (rng.gen_range(0..size - side), rng.gen_range(0..size - side), rng.gen_range(0.01..0.05));
        for y in r..r + side {
            for x in c..c + side {
                hm.height[y * size + x] = h;
                hm.color[3 * (y * size + x)..3 * (y * size + x) + 3].copy_from_slice(&[200, 40, 40]);
            }
        }
    }
    hm
}
