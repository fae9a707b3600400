//! The fine-tuning stage's regulariser (paper section III-D, Eq. 4), added with weight β
//! to the Huber loss of each replayed transition, in one of two forms ([`KlEstimate`]):
//!
//! * `exact` (the default): `KL(π_θ(·|s) ‖ π_θ̂(·|s))` over every cell of the executed
//!   yaw, the divergence the paper names;
//! * `sample`: Eq. 4 as printed, `log(π_θ(a|s) / π_θ̂(a|s))` at the replayed action `a`.
//!
//! Why two: the sampled log ratio is an estimate of the KL only when `a` is drawn from
//! π_θ itself and the score-function term of the gradient is kept. With `a` from the replay
//! buffer and the plain gradient, minimising it lowers the probability of every replayed
//! action: it pushes the policy away from what it did, not towards π_θ̂. The exact form has
//! the gradient the paper's intent needs, and the full map it needs is already computed.
//!
//! `π(·|s)` is **yaw-specific**: a softmax over the Q values of every heightmap cell of the
//! executed action's rotation (the cells the policy chooses among; cells without valid depth
//! are masked as the post-processing masks them):
//!
//! ```text
//! log π_θ(a|s) = Q_θ(s, a) − log Σ_{cells c of rotation(a), valid} exp Q_θ(s, c)
//! ```
//!
//! `Q_θ` of every cell comes from the online net's output map of that rotation through the
//! same four bilinear taps per cell as the cell's post-processing (a gather on the burn
//! side, so the gradient flows through every cell's value); `π_θ̂` is the policy frozen
//! before fine-tuning, whose Q maps come from ONNX Runtime (no gradient is needed: it is a
//! constant of the loss). The term is averaged over the minibatch like the Huber loss.

use burn::tensor::activation::log_softmax;
use burn::tensor::{Bool, Device, Int, Tensor, TensorData};
use hpsg_models::postprocess::Postprocessor;
use serde::{Deserialize, Serialize};

use crate::engine::{OrtQ, PolicySnapshot};
use crate::error::TrainError;
use crate::replay::Transition;

/// Which form of the regulariser (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum KlEstimate {
    /// `KL(π_θ ‖ π_θ̂)` over every cell of the executed yaw.
    #[default]
    Exact,
    /// `log(π_θ(a|s) / π_θ̂(a|s))` at the replayed action (Eq. 4 as printed).
    Sample,
}

/// The frozen reference policy and the gather tables of the yaw-specific softmax.
pub struct KlRegulariser {
    reference: OrtQ,
    estimate: KlEstimate,
    /// Heightmap side S.
    size: usize,
    /// Output side L.
    side: usize,
    /// Per rotation, tap-major (`t * S² + cell`): each cell's taps into that rotation's
    /// `L x L` output map, and their weights.
    index: Vec<Vec<i64>>,
    weight: Vec<Vec<f32>>,
}

impl std::fmt::Debug for KlRegulariser {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("KlRegulariser").field("size", &self.size).field("side", &self.side).finish_non_exhaustive()
    }
}

/// The fine-tuning loss of one transition, Eq. 4 of the paper: Huber (threshold `delta`)
/// of `q − y` plus `beta · (log π − log π̂)`. The learner computes the same on tensors;
/// this scalar form is the definition its tests check against.
pub fn finetune_loss(q: f64, y: f64, log_pi: f64, log_pi_ref: f64, beta: f64, delta: f64) -> f64 {
    let d = (q - y).abs();
    let huber = if d < delta { 0.5 * d * d } else { delta * (d - 0.5 * delta) };
    huber + beta * (log_pi - log_pi_ref)
}

/// `log softmax` of every value over the finite ones; masked (non-finite) values give 0.
pub fn log_softmax_all(values: &[f32]) -> Vec<f32> {
    let max = values.iter().copied().filter(|x| x.is_finite()).fold(f32::NEG_INFINITY, f32::max) as f64;
    let sum: f64 = values.iter().filter(|x| x.is_finite()).map(|&x| (f64::from(x) - max).exp()).sum();
    let lse = max + sum.ln();
    values.iter().map(|&x| if x.is_finite() { (f64::from(x) - lse) as f32 } else { 0.0 }).collect()
}

/// `log softmax` of `values` at `at`, over the finite values (masked cells are −∞).
pub fn log_softmax_at(values: &[f32], at: usize) -> Option<f64> {
    let v = f64::from(*values.get(at)?);
    if !v.is_finite() {
        return None;
    }
    let max = values.iter().copied().filter(|x| x.is_finite()).fold(f32::NEG_INFINITY, f32::max) as f64;
    let sum: f64 = values.iter().filter(|x| x.is_finite()).map(|&x| (f64::from(x) - max).exp()).sum();
    Some(v - max - sum.ln())
}

impl KlRegulariser {
    /// The regulariser against `reference`, for outputs post-processed by `post`.
    pub fn new(reference: &PolicySnapshot, post: &Postprocessor, estimate: KlEstimate) -> Result<Self, TrainError> {
        let size = post.frame().heightmap_size();
        let side = post.frame().padded_size() / post.stride();
        let cells = size * size;
        let (mut index, mut weight) = (Vec::with_capacity(8), Vec::with_capacity(8));
        for rotation in 0..hpsg_models::contract::ROTATIONS {
            let (mut idx, mut w) = (vec![0i64; 4 * cells], vec![0f32; 4 * cells]);
            for row in 0..size {
                for col in 0..size {
                    let taps = post.taps(rotation, row, col).ok_or_else(|| {
                        TrainError::Config(format!("no taps for cell ({row}, {col}) of rotation {rotation}"))
                    })?;
                    for (t, (i, wt)) in taps.into_iter().enumerate() {
                        idx[t * cells + row * size + col] = (i % (side * side)) as i64;
                        w[t * cells + row * size + col] = wt;
                    }
                }
            }
            index.push(idx);
            weight.push(w);
        }
        Ok(Self { reference: OrtQ::new(reference)?, estimate, size, side, index, weight })
    }

    /// The reference policy's `log π_θ̂(a|s)` of a transition.
    pub fn reference_log_prob(&mut self, t: &Transition) -> Result<f64, TrainError> {
        let a = t.action;
        let maps = self.reference.q_maps(&t.state)?;
        log_softmax_at(maps.rotation(a.rotation), a.row * self.size + a.col)
            .ok_or_else(|| TrainError::Env(format!("the reference policy masks the replayed action {a:?}")))
    }

    /// The reference policy's `log π_θ̂` of every cell of the transition's executed yaw,
    /// 0 at masked cells (where π_θ is 0 too).
    pub fn reference_log_probs(&mut self, t: &Transition) -> Result<Vec<f32>, TrainError> {
        let maps = self.reference.q_maps(&t.state)?;
        Ok(log_softmax_all(maps.rotation(t.action.rotation)))
    }

    /// The regulariser's mean over the batch, with its gradient, and its value. `out` is the online net's full output map of each transition's executed
    /// rotation, `[n, L²]`; `placed` the rotation and window origin of each (the origin of
    /// a full map is (0, 0)).
    pub fn term(
        &mut self,
        out: Tensor<2>,
        batch: &[&Transition],
        placed: &[(usize, usize, usize)],
        device: &Device,
    ) -> Result<(Tensor<1>, f32), TrainError> {
        let [n, l2] = out.dims();
        let cells = self.size * self.size;
        if l2 != self.side * self.side || placed.len() != n || batch.len() != n {
            return Err(TrainError::Config(format!(
                "the regulariser needs the full {0}x{0} output maps, got {n} maps of {l2} cells",
                self.side
            )));
        }
        let (mut idx, mut w) = (Vec::with_capacity(n * 4 * cells), Vec::with_capacity(n * 4 * cells));
        let mut masked = Vec::with_capacity(n * cells);
        let mut chosen = Vec::with_capacity(n);
        let mut reference = Vec::with_capacity(n);
        let mut reference_maps = Vec::new();
        for (k, (t, &(rotation, r0, c0))) in batch.iter().zip(placed).enumerate() {
            if (r0, c0) != (0, 0) || t.action.rotation != rotation {
                return Err(TrainError::Config("the regulariser needs full, unshifted output maps".into()));
            }
            let base = (k * l2) as i64;
            idx.extend(self.index[rotation].iter().map(|&i| base + i));
            w.extend_from_slice(&self.weight[rotation]);
            masked.extend(t.state.valid.iter().map(|v| !v));
            chosen.push((t.action.row * self.size + t.action.col) as i64);
            match self.estimate {
                KlEstimate::Sample => reference.push(self.reference_log_prob(t)? as f32),
                KlEstimate::Exact => reference_maps.extend(self.reference_log_probs(t)?),
            }
        }
        let idx = Tensor::<1, Int>::from_data(TensorData::new(idx, [n * 4 * cells]), device);
        let w = Tensor::<1>::from_data(TensorData::new(w, [n * 4 * cells]), device);
        let masked = Tensor::<2, Bool>::from_data(TensorData::new(masked, [n, cells]), device);
        let q_all: Tensor<2> =
            (out.reshape([n * l2]).select(0, idx) * w).reshape([n, 4, cells]).sum_dim(1).reshape([n, cells]);
        let log_pi = log_softmax(q_all.mask_fill(masked, -1.0e9), 1);
        let term = match self.estimate {
            KlEstimate::Sample => {
                let chosen = Tensor::<2, Int>::from_data(TensorData::new(chosen, [n, 1]), device);
                let reference = Tensor::<1>::from_data(TensorData::new(reference, [n]), device);
                (log_pi.gather(1, chosen).reshape([n]) - reference).mean()
            }
            KlEstimate::Exact => {
                let reference = Tensor::<2>::from_data(TensorData::new(reference_maps, [n, cells]), device);
                // Masked cells: π = exp(−1e9 − lse) = 0, so they add exactly 0.
                let pi = log_pi.clone().exp();
                (pi * (log_pi - reference)).sum_dim(1).reshape([n]).mean()
            }
        };
        let value = crate::dqn::to_vec(term.clone().detach())?.first().copied().unwrap_or(f32::NAN);
        Ok((term, value))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finetune_loss_matches_eq_4_by_hand() {
        // |Q − y| = 1.3 ≥ 1: 1.3 − 0.5 = 0.8; β (log π − log π̂) = 0.01 · (−2.0 + 2.5) = 0.005.
        assert!((finetune_loss(1.5, 0.2, -2.0, -2.5, 0.01, 1.0) - 0.805).abs() < 1e-12);
        // |Q − y| = 0.4 < 1: 0.5 · 0.16 = 0.08; 0.01 · (−3 + 1) = −0.02.
        assert!((finetune_loss(0.1, 0.5, -3.0, -1.0, 0.01, 1.0) - 0.06).abs() < 1e-12);
        // β = 0 is the pre-training loss.
        assert!((finetune_loss(2.0, 0.0, -1.0, -9.0, 0.0, 1.0) - 1.5).abs() < 1e-12);
    }

    #[test]
    fn log_softmax_at_matches_the_definition_and_skips_masked_cells() {
        let v = [1.0f32, 2.0, f32::NEG_INFINITY, 0.5];
        let z: f64 = [1.0f64, 2.0, 0.5].iter().map(|x| x.exp()).sum();
        assert!((log_softmax_at(&v, 1).unwrap() - (2.0 - z.ln())).abs() < 1e-12);
        assert!(log_softmax_at(&v, 2).is_none());
        assert!(log_softmax_at(&v, 9).is_none());
        let all = log_softmax_all(&v);
        assert!((f64::from(all[1]) - log_softmax_at(&v, 1).unwrap()).abs() < 1e-6);
        assert_eq!(all[2], 0.0);
        let total: f64 = all.iter().zip(&v).filter(|(_, x)| x.is_finite()).map(|(l, _)| f64::from(*l).exp()).sum();
        assert!((total - 1.0).abs() < 1e-6);
    }
}
