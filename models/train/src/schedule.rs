//! Schedules as pure functions of the step: the learning rate (cosine annealing with warm
//! restarts, SGDR) and the exploration rate. Being closed forms, they need no state in a
//! checkpoint and a resumed run sees exactly the values an uninterrupted run sees.

use serde::{Deserialize, Serialize};

/// Cosine annealing with warm restarts (PyTorch's `CosineAnnealingWarmRestarts`): period
/// `t0` steps, each next period `t_mult` times longer, lr from `base_lr` down to `min_lr`.
/// burn 0.22 has cosine annealing without restarts only, hence this one.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CosineWarmRestarts {
    /// Learning rate at the start of each period.
    pub base_lr: f64,
    /// Learning rate the cosine decays towards.
    pub min_lr: f64,
    /// First period, steps (> 0).
    pub t0: u64,
    /// Period growth factor (>= 1).
    pub t_mult: u64,
}

impl CosineWarmRestarts {
    /// The paper's schedule: lr 5e-5, T0 50, Tmult 4.
    pub const PAPER: CosineWarmRestarts = CosineWarmRestarts { base_lr: 5e-5, min_lr: 0.0, t0: 50, t_mult: 4 };

    /// Learning rate at optimiser step `step` (0-based).
    pub fn lr(&self, step: u64) -> f64 {
        let t0 = self.t0.max(1);
        let (mut t_cur, mut t_i) = (step, t0);
        if self.t_mult <= 1 {
            t_cur = step % t0;
        } else {
            while t_cur >= t_i {
                t_cur -= t_i;
                t_i = t_i.saturating_mul(self.t_mult);
            }
        }
        let frac = t_cur as f64 / t_i as f64;
        self.min_lr + (self.base_lr - self.min_lr) * 0.5 * (1.0 + (std::f64::consts::PI * frac).cos())
    }
}

/// Linear exploration decay from `start` to `end` over `steps` env steps, then constant.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EpsilonSchedule {
    /// ε at step 0.
    pub start: f64,
    /// ε from `steps` on.
    pub end: f64,
    /// Decay length.
    pub steps: u64,
}

impl EpsilonSchedule {
    /// ε at `step`.
    pub fn epsilon(&self, step: u64) -> f64 {
        if self.steps == 0 || step >= self.steps {
            return self.end;
        }
        self.start + (self.end - self.start) * step as f64 / self.steps as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cawr_restarts_at_50_250_1050() {
        let s = CosineWarmRestarts::PAPER;
        assert!((s.lr(0) - 5e-5).abs() < 1e-15);
        assert!((s.lr(25) - 2.5e-5).abs() < 1e-12);
        assert!(s.lr(49) < 1e-7);
        for restart in [50, 250, 1050] {
            assert!((s.lr(restart) - 5e-5).abs() < 1e-15, "restart at {restart}");
            assert!(s.lr(restart - 1) < s.lr(restart));
        }
        assert!((s.lr(50 + 100) - 2.5e-5).abs() < 1e-12);
    }

    #[test]
    fn epsilon_decays_linearly() {
        let e = EpsilonSchedule { start: 0.5, end: 0.1, steps: 100 };
        assert_eq!(e.epsilon(0), 0.5);
        assert!((e.epsilon(50) - 0.3).abs() < 1e-12);
        assert_eq!(e.epsilon(1000), 0.1);
    }
}
