//! The environment the trainer talks to, and a synthetic one for tests and CI.
//!
//! [`GraspEnv`] is the slice of the simulator the DQN loop needs: reset an episode from
//! a seed, observe a heightmap, execute a grasp in heightmap coordinates and report its
//! ground-truth outcome. The MuJoCo cell (`hpsg_sim::SimEnv`) gets an adapter behind this
//! trait; [`SyntheticBlocks`] is a fast, deterministic stand-in with the same episode
//! rules, so the training machinery is testable in milliseconds.
//!
//! Determinism matters beyond tests: resume re-creates the episode in progress by
//! resetting with the episode's seed and replaying its actions, so an environment must
//! give the same outcomes for the same seed and action sequence.

use hpsg_calib::heightmap::Heightmap;
use hpsg_models::select::GraspAction;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::error::TrainError;
use crate::reward::GraspOutcome;

/// The result of one executed grasp.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepResult {
    /// Ground truth of the grasp.
    pub outcome: GraspOutcome,
    /// The episode is over (cleared, attempt limit, or stuck); the next state is terminal.
    pub done: bool,
}

/// Wall time of the parts of the last [`GraspEnv::observe`] and [`GraspEnv::step`],
/// seconds (zero where an environment does not measure them).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct EnvTimings {
    /// Rendering the camera (last observation).
    pub render_s: f64,
    /// Frame validation and heightmap projection (last observation).
    pub heightmap_s: f64,
    /// Planning the grasp (last step).
    pub plan_s: f64,
    /// Executing the grasp (last step).
    pub primitive_s: f64,
}

/// What the trainer needs from a simulator. See the module docs.
pub trait GraspEnv {
    /// Side of the heightmaps this environment produces.
    fn heightmap_size(&self) -> usize;
    /// Starts a new episode, fully determined by `seed`.
    fn reset(&mut self, seed: u64) -> Result<(), TrainError>;
    /// Writes the current heightmap into `hm` (side [`Self::heightmap_size`]).
    fn observe(&mut self, hm: &mut Heightmap) -> Result<(), TrainError>;
    /// Executes a grasp at heightmap cell `(row, col)` with yaw bin `rotation`, planned on
    /// the last observation: call [`Self::observe`] before every step.
    fn step(&mut self, action: &GraspAction) -> Result<StepResult, TrainError>;
    /// Whether the workspace is empty (the episode "completed", for evaluation).
    fn is_cleared(&self) -> bool;
    /// Timings of the last observation and step.
    fn timings(&self) -> EnvTimings {
        EnvTimings::default()
    }
}

/// Episode rules (the paper's: at most 30 attempts, stuck after 10 unchanged attempts):
/// the simulator's own, so the trainer, the twin and the cell count alike.
pub use hpsg_sim::env::EpisodeRules;

#[derive(Debug, Clone, Copy)]
struct Block {
    row: f64,
    col: f64,
    half: f64,
    height: f32,
    color: [u8; 3],
}

/// Square toy blocks on a table. A grasp succeeds when its centre lands on a block's top
/// face at least `margin` cells inside the edge (the block is removed); it collides when
/// it lands on the table within `margin` cells of a block (the fingers hit the block,
/// which is pushed a few cells); otherwise nothing happens. 2 mm per cell, like the cell.
#[derive(Debug, Clone)]
pub struct SyntheticBlocks {
    size: usize,
    blocks_per_episode: usize,
    margin: f64,
    rules: EpisodeRules,
    rng: ChaCha8Rng,
    blocks: Vec<Block>,
    attempts: u32,
    unchanged: u32,
}

const PALETTE: [[u8; 3]; 4] = [[200, 40, 40], [40, 160, 60], [40, 70, 200], [230, 200, 40]];
const CELL_M: f64 = 0.002;

impl SyntheticBlocks {
    /// An environment with `size x size` heightmaps and `blocks` blocks per episode.
    pub fn new(size: usize, blocks: usize, rules: EpisodeRules) -> Result<Self, TrainError> {
        if size < 16 || blocks == 0 {
            return Err(TrainError::Config(format!(
                "synthetic env needs size >= 16 and >= 1 block, got {size}, {blocks}"
            )));
        }
        Ok(Self {
            size,
            blocks_per_episode: blocks,
            margin: (size as f64 / 40.0).max(1.0),
            rules,
            rng: ChaCha8Rng::seed_from_u64(0),
            blocks: Vec::new(),
            attempts: 0,
            unchanged: 0,
        })
    }

    /// Blocks left on the table.
    pub fn blocks_remaining(&self) -> usize {
        self.blocks.len()
    }

    fn on_block(&self, row: f64, col: f64, inset: f64) -> Option<usize> {
        // Topmost block first: later blocks are drawn over earlier ones.
        (0..self.blocks.len()).rev().find(|&i| {
            let b = &self.blocks[i];
            (row - b.row).abs() <= b.half - inset && (col - b.col).abs() <= b.half - inset
        })
    }
}

impl GraspEnv for SyntheticBlocks {
    fn heightmap_size(&self) -> usize {
        self.size
    }

    fn reset(&mut self, seed: u64) -> Result<(), TrainError> {
        self.rng = ChaCha8Rng::seed_from_u64(seed);
        let s = self.size as f64;
        let half_range = (s / 28.0).max(2.0)..(s / 16.0).max(3.0);
        self.blocks = (0..self.blocks_per_episode)
            .map(|i| Block {
                row: self.rng.gen_range(0.15 * s..0.85 * s),
                col: self.rng.gen_range(0.15 * s..0.85 * s),
                half: self.rng.gen_range(half_range.clone()),
                height: self.rng.gen_range(0.025..0.05),
                color: PALETTE[i % PALETTE.len()],
            })
            .collect();
        self.attempts = 0;
        self.unchanged = 0;
        Ok(())
    }

    fn observe(&mut self, hm: &mut Heightmap) -> Result<(), TrainError> {
        if hm.size != self.size {
            *hm = Heightmap::new(self.size);
        }
        let n = self.size;
        hm.height.fill(0.0);
        hm.valid.fill(true);
        for px in hm.color.chunks_exact_mut(3) {
            px.copy_from_slice(&[120, 105, 90]);
        }
        for b in &self.blocks {
            let r0 = (b.row - b.half).floor().max(0.0) as usize;
            let r1 = ((b.row + b.half).ceil() as usize).min(n - 1);
            let c0 = (b.col - b.half).floor().max(0.0) as usize;
            let c1 = ((b.col + b.half).ceil() as usize).min(n - 1);
            for row in r0..=r1 {
                for col in c0..=c1 {
                    if (row as f64 - b.row).abs() <= b.half && (col as f64 - b.col).abs() <= b.half {
                        let i = row * n + col;
                        hm.height[i] = b.height;
                        hm.color[3 * i..3 * i + 3].copy_from_slice(&b.color);
                    }
                }
            }
        }
        Ok(())
    }

    fn is_cleared(&self) -> bool {
        self.blocks.is_empty()
    }

    fn step(&mut self, action: &GraspAction) -> Result<StepResult, TrainError> {
        if action.row >= self.size || action.col >= self.size {
            return Err(TrainError::Env(format!(
                "action cell ({}, {}) outside the {}x{} heightmap",
                action.row, action.col, self.size, self.size
            )));
        }
        let (row, col) = (action.row as f64, action.col as f64);
        let distance_m = self
            .blocks
            .iter()
            .map(|b| ((b.row - row).powi(2) + (b.col - col).powi(2)).sqrt() * CELL_M)
            .min_by(f64::total_cmp);
        let mut outcome = GraspOutcome { success: false, collision: false, scene_changed: false, distance_m };
        if let Some(i) = self.on_block(row, col, self.margin) {
            self.blocks.remove(i);
            outcome.success = true;
            outcome.scene_changed = true;
        } else if self.on_block(row, col, 0.0).is_none()
            && let Some(i) = self.on_block(row, col, -self.margin)
        {
            // The fingers come down on the block's edge: a collision that shoves it away
            // from the grasp point.
            outcome.collision = true;
            outcome.scene_changed = true;
            let b = &mut self.blocks[i];
            let (dr, dc) = (b.row - row, b.col - col);
            let norm = (dr * dr + dc * dc).sqrt().max(1e-9);
            let push = self.rng.gen_range(1.0..2.0) * self.margin;
            let s = self.size as f64;
            b.row = (b.row + push * dr / norm).clamp(b.half, s - 1.0 - b.half);
            b.col = (b.col + push * dc / norm).clamp(b.half, s - 1.0 - b.half);
        }
        self.attempts += 1;
        self.unchanged = if outcome.scene_changed { 0 } else { self.unchanged + 1 };
        let done = self.blocks.is_empty()
            || self.attempts >= self.rules.max_attempts
            || self.unchanged >= self.rules.stuck_after;
        Ok(StepResult { outcome, done })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn action(row: usize, col: usize) -> GraspAction {
        GraspAction { rotation: 0, row, col }
    }

    #[test]
    fn grasp_on_a_block_succeeds_and_removes_it() {
        let mut env = SyntheticBlocks::new(64, 3, EpisodeRules::default()).unwrap();
        env.reset(1).unwrap();
        let b = env.blocks[2];
        let r = env.step(&action(b.row.round() as usize, b.col.round() as usize)).unwrap();
        assert!(r.outcome.success && r.outcome.scene_changed);
        assert_eq!(env.blocks_remaining(), 2);
        let mut hm = Heightmap::new(64);
        env.observe(&mut hm).unwrap();
        assert!(hm.height.iter().any(|&h| h > 0.02));
        assert!(env.step(&action(64, 0)).is_err());
    }

    #[test]
    fn episodes_are_deterministic_and_end() {
        let mut a = SyntheticBlocks::new(48, 2, EpisodeRules { max_attempts: 5, stuck_after: 3 }).unwrap();
        let mut b = a.clone();
        a.reset(7).unwrap();
        b.reset(7).unwrap();
        let mut done = false;
        for _ in 0..5 {
            let (ra, rb) = (a.step(&action(0, 0)).unwrap(), b.step(&action(0, 0)).unwrap());
            assert_eq!(ra, rb);
            done = ra.done;
            if done {
                break;
            }
        }
        assert!(done, "stuck rule ends the episode");
    }
}
