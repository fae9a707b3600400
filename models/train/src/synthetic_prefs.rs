//! A preference dataset on the synthetic blocks scene ([`crate::env::SyntheticBlocks`]),
//! for the tests and CI's miniature of the HPSG chain: collect (four candidates per state,
//! each executed from the same state) → oracle (a fixed ranking of the outcomes) → groups
//! with mirror images and a state-level 9:1 split, as the real export makes them.
//!
//! The oracle prefers, in order: a successful grasp, no collision, a grasp point closer to
//! the nearest block's centre. Two of the four candidates aim at cells on a block, two at
//! any cell, so every state has something to rank.

use std::sync::Arc;

use hpsg_calib::heightmap::Heightmap;
use hpsg_models::select::GraspAction;
use hpsg_prefs::StateId;
use hpsg_prefs::export::flip_action;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::env::{EpisodeRules, GraspEnv, SyntheticBlocks};
use crate::error::TrainError;
use crate::pairs::{PrefGroup, PrefSplit, mirrored};
use crate::run::mix;

/// Training and validation splits of `states` synthetic states of side `size`.
pub fn synthetic_splits(states: usize, size: usize, seed: u64) -> Result<(PrefSplit, PrefSplit), TrainError> {
    let n_val = ((states as f64) / 10.0).round().max(1.0) as usize;
    let (mut train, mut val) = (PrefSplit::default(), PrefSplit::default());
    for k in 0..states {
        let side = if k < n_val { &mut val } else { &mut train };
        for g in synthetic_state(k, size, seed)? {
            side.groups.push(g);
        }
    }
    Ok((train, val))
}

/// State `k`: its group and its mirror image (none if every candidate ties).
pub fn synthetic_state(k: usize, size: usize, seed: u64) -> Result<Vec<PrefGroup>, TrainError> {
    if size != hpsg_calib::heightmap::HEIGHTMAP_SIZE {
        return Err(TrainError::Config(format!(
            "synthetic preferences mirror actions as the export does, on {0}x{0} heightmaps (got {size})",
            hpsg_calib::heightmap::HEIGHTMAP_SIZE
        )));
    }
    let mut env = SyntheticBlocks::new(size, 1 + k % 6, EpisodeRules::default())?;
    env.reset(mix(seed, k as u64, 11))?;
    let mut hm = Heightmap::new(size);
    env.observe(&mut hm)?;
    let mut rng = ChaCha8Rng::seed_from_u64(mix(seed, k as u64, 12));
    let on_blocks: Vec<usize> = (0..size * size).filter(|&i| hm.height[i] > 0.0).collect();
    let mut actions = Vec::with_capacity(4);
    for c in 0..4 {
        let cell = if c < 2 && !on_blocks.is_empty() {
            on_blocks[rng.gen_range(0..on_blocks.len())]
        } else {
            rng.gen_range(0..size * size)
        };
        actions.push(GraspAction { rotation: rng.gen_range(0..8), row: cell / size, col: cell % size });
    }
    // Each candidate from the same state.
    let mut keys = Vec::with_capacity(4);
    for a in &actions {
        let o = env.clone().step(a)?.outcome;
        keys.push((!o.success, o.collision, o.distance_m.unwrap_or(f64::INFINITY)));
    }
    let mut pairs = Vec::new();
    for i in 0..4 {
        for j in 0..4 {
            if keys[i].partial_cmp(&keys[j]) == Some(std::cmp::Ordering::Less) && actions[i] != actions[j] {
                pairs.push((i, j));
            }
        }
    }
    if pairs.is_empty() {
        return Ok(Vec::new());
    }
    let state = StateId(k as i64);
    let hm = Arc::new(hm);
    let flipped = PrefGroup {
        state,
        flipped: true,
        heightmap: Arc::new(mirrored(&hm)),
        actions: actions.iter().map(|&a| flip_action(a)).collect(),
        pairs: pairs.clone(),
    };
    Ok(vec![PrefGroup { state, flipped: false, heightmap: hm, actions, pairs }, flipped])
}
