//! HPSG stage 2b: the reward model (paper section III-C.3, Eq. 2).
//!
//! The reward model is the policy's fully convolutional net, initialised from the
//! pre-trained policy, whose output is read as a logit `r_ψ(s, a)` per cell and rotation.
//! It is trained on the preference pairs of [`crate::pairs`] with the Bradley–Terry
//! cross-entropy
//!
//! ```text
//! L(ψ) = − mean over pairs (a_w ≻ a_l in s) of log σ(r_ψ(s, a_w) − r_ψ(s, a_l))
//! ```
//!
//! (the paper's `1/C(4,2)` per ranking is this mean up to a constant when every ranking is
//! strict), with Adam, the paper's schedule (3 epochs, batches of 96 pairs, lr 1e-4 with
//! cosine warm restarts of a fixed period of 500 steps), on the state-level 9:1 split and
//! the mirror images of the export.
//!
//! **Batches** are whole groups (one state or its mirror image with all its pairs, shuffled
//! per epoch by `mix(seed, epoch)`), added until a batch holds at least `batch_pairs` pairs:
//! each candidate is scored once per batch, on a window of its rotation as large as the
//! net's receptive field ([`crate::crop`]), which gives exactly the full image's value.
//!
//! **Centring.** Bradley–Terry fixes differences of logits only. After training, the head's
//! bias is shifted so that the mean logit over the training candidates is zero; the
//! rewards of [`crate::rm_reward`] read `2σ(logit)`. Pairwise accuracy is unchanged by it.
//!
//! **Resume** is per epoch: each finished epoch writes `checkpoints/epoch-N/` (net, Adam,
//! the report so far), and `--resume` continues with the next epoch, whose shuffle depends
//! only on the seed and the epoch.

use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::store::ModuleRecord;
use burn::tensor::activation::log_sigmoid;
use burn::tensor::{Bytes, Device, Int, Tensor, TensorData};
use hpsg_models::contract::{ModelContract, ModelKind, Provenance, RewardType};
use hpsg_models::rotation::RotationFrame;
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::crop::{ActionImages, LearnWindow, forward_values};
use crate::dqn::{Geometry, to_vec};
use crate::engine::{OnnxTemplate, training_contract};
use crate::error::TrainError;
use crate::net::{QNet, QNetConfig};
use crate::pairs::{LabelAgreement, PrefGroup, PrefSplit};
use crate::run::{mix, save_net};
use crate::schedule::CosineWarmRestarts;

/// Hyper-parameters of reward-model training.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RmConfig {
    /// Passes over the training pairs (the paper: 3).
    pub epochs: u32,
    /// Pairs per batch, at least (the paper: 96).
    pub batch_pairs: usize,
    /// Learning rate (the paper: 1e-4, warm restarts every 500 steps).
    pub lr: CosineWarmRestarts,
    /// Adam's epsilon.
    pub adam_epsilon: f32,
    /// Seed of the shuffles.
    pub seed: u64,
}

impl Default for RmConfig {
    fn default() -> Self {
        Self {
            epochs: 3,
            batch_pairs: 96,
            lr: CosineWarmRestarts { base_lr: 1e-4, min_lr: 0.0, t0: 500, t_mult: 1 },
            adam_epsilon: 1e-8,
            seed: 1,
        }
    }
}

/// Loss and pairwise accuracy over a split.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PairScore {
    /// Mean Bradley–Terry loss.
    pub loss: f64,
    /// Pairs whose winner scores higher (ties count one half), over all pairs.
    pub accuracy: f64,
    /// Pairs scored.
    pub pairs: u64,
}

/// One finished epoch.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RmEpoch {
    /// Epoch number, from 1.
    pub epoch: u32,
    /// Optimiser steps done after it.
    pub steps: u64,
    /// Mean training loss and accuracy of its batches (before each update).
    pub train: PairScore,
    /// The validation split after it.
    pub val: PairScore,
    /// Wall time of the epoch, seconds.
    pub wall_s: f64,
}

/// One optimiser step (for the curves).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RmStep {
    /// Step number, from 0.
    pub step: u64,
    /// Batch loss.
    pub loss: f32,
    /// Batch accuracy.
    pub accuracy: f32,
    /// Learning rate.
    pub lr: f64,
}

/// `report.json` of a reward-model run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RmReport {
    /// Settings.
    pub config: RmConfig,
    /// Network shape (the initial policy's).
    pub net: QNetConfig,
    /// The policy checkpoint it started from.
    pub init: PathBuf,
    /// The export it trained on, its SHA-256 and the labeler.
    pub pairs_dir: PathBuf,
    /// The export's hash.
    pub dataset_sha256: String,
    /// Labeler trained on (`all` for every labeler's pairs).
    pub labeler: String,
    /// Groups and pairs of each side.
    pub train_groups: u64,
    /// Training pairs, mirror images included.
    pub train_pairs: u64,
    /// Validation groups.
    pub val_groups: u64,
    /// Validation pairs, mirror images included.
    pub val_pairs: u64,
    /// The validation split before training (the initial policy read as a reward model).
    pub val_before: Option<PairScore>,
    /// Finished epochs.
    pub epochs: Vec<RmEpoch>,
    /// Every optimiser step.
    pub steps: Vec<RmStep>,
    /// Other labelers' agreement with the trained-on labels on the validation pairs.
    pub label_agreement: Vec<LabelAgreement>,
    /// The logit shift applied before export (minus the mean training logit).
    pub centre_shift: Option<f32>,
    /// Training wall time, seconds.
    pub wall_s: f64,
}

/// The trainer: the net (trained), Adam and the image builder.
pub struct RewardModelTrainer {
    net: QNet,
    net_config: QNetConfig,
    geometry: Geometry,
    optim: ModuleOptimizer,
    images: ActionImages,
    device: Device,
    cfg: RmConfig,
    steps: u64,
}

impl std::fmt::Debug for RewardModelTrainer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RewardModelTrainer").field("cfg", &self.cfg).field("steps", &self.steps).finish_non_exhaustive()
    }
}

/// The values of a batch's candidates and the pairs as index pairs into them.
struct Batch {
    winners: Vec<i64>,
    losers: Vec<i64>,
}

impl RewardModelTrainer {
    /// A trainer starting from `init` (a policy net of shape `net_config`, without batch
    /// norm) for heightmaps of `geometry`.
    pub fn new(init: QNet, net_config: QNetConfig, geometry: Geometry, cfg: RmConfig) -> Result<Self, TrainError> {
        if net_config.batch_norm {
            return Err(TrainError::Config(
                "the reward model trains on windows of the image and needs a net without batch norm".into(),
            ));
        }
        if cfg.epochs == 0 || cfg.batch_pairs == 0 {
            return Err(TrainError::Config("reward-model training needs >= 1 epoch and >= 1 pair per batch".into()));
        }
        let frame = RotationFrame::new(geometry.heightmap_size, geometry.padded_size)
            .map_err(|v| TrainError::Config(format!("geometry: {v}")))?;
        let images = ActionImages::new(
            frame,
            net_config.output_stride,
            LearnWindow::receptive(geometry.padded_size, &net_config),
        )?;
        let device = Device::flex().autodiff();
        let net = init.to_device(&device).train();
        let optim = AdamConfig::new().with_epsilon(cfg.adam_epsilon).init();
        Ok(Self { net, net_config, geometry, optim, images, device, cfg, steps: 0 })
    }

    /// Optimiser steps taken.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// The net (training mode).
    pub fn net(&self) -> &QNet {
        &self.net
    }

    /// Restores the net, Adam state and step counter of a checkpoint.
    pub fn restore(&mut self, net: QNet, optim: ModuleOptimizer, steps: u64) {
        self.net = net.to_device(&self.device).train();
        self.optim = optim;
        self.steps = steps;
    }

    /// Builds the images of `groups` and their pair indices.
    fn build(&mut self, groups: &[&PrefGroup]) -> Result<Batch, TrainError> {
        self.images.clear();
        let (mut winners, mut losers) = (Vec::new(), Vec::new());
        for g in groups {
            let base = self.images.len() as i64;
            self.images.load_state(&g.heightmap)?;
            for &a in &g.actions {
                self.images.push_action(a)?;
            }
            for &(w, l) in &g.pairs {
                winners.push(base + w as i64);
                losers.push(base + l as i64);
            }
        }
        Ok(Batch { winners, losers })
    }

    /// Loss (mean over pairs) and the margins `r_w − r_l` of a batch, on `net`.
    fn margins(&self, net: &QNet, batch: &Batch) -> Tensor<1> {
        let (x, w) = self.images.tensors(&self.device);
        let (_, values) = forward_values(net, x, w);
        let n = batch.winners.len();
        let wi = Tensor::<1, Int>::from_data(TensorData::new(batch.winners.clone(), [n]), &self.device);
        let li = Tensor::<1, Int>::from_data(TensorData::new(batch.losers.clone(), [n]), &self.device);
        values.clone().select(0, wi) - values.select(0, li)
    }

    /// One optimiser step on `groups`.
    pub fn step(&mut self, groups: &[&PrefGroup]) -> Result<RmStep, TrainError> {
        let batch = self.build(groups)?;
        if batch.winners.is_empty() {
            return Err(TrainError::Config("a reward-model batch without pairs".into()));
        }
        let margins = self.margins(&self.net, &batch);
        let loss = log_sigmoid(margins.clone()).neg().mean();
        let loss_value = to_vec(loss.clone())?.first().copied().unwrap_or(f32::NAN);
        let accuracy = accuracy(&to_vec(margins.detach())?);
        let grads = GradientsParams::from_grads(loss.backward(), &self.net);
        let lr = self.cfg.lr.lr(self.steps);
        let net = self.net.clone();
        self.net = self.optim.step(lr, net, grads);
        let step = RmStep { step: self.steps, loss: loss_value, accuracy: accuracy as f32, lr };
        self.steps += 1;
        Ok(step)
    }

    /// Loss and accuracy of the current net over `split` (no gradient).
    pub fn evaluate(&mut self, split: &PrefSplit) -> Result<PairScore, TrainError> {
        let net = self.net.valid().to_device(&self.device);
        let (mut loss_sum, mut correct, mut pairs) = (0.0f64, 0.0f64, 0u64);
        for chunk in split.groups.chunks(16) {
            let refs: Vec<&PrefGroup> = chunk.iter().collect();
            let batch = self.build(&refs)?;
            if batch.winners.is_empty() {
                continue;
            }
            let m = to_vec(self.margins(&net, &batch).detach())?;
            loss_sum += m.iter().map(|&d| bt_loss(f64::from(d))).sum::<f64>();
            correct += accuracy(&m) * m.len() as f64;
            pairs += m.len() as u64;
        }
        let n = pairs.max(1) as f64;
        Ok(PairScore { loss: loss_sum / n, accuracy: correct / n, pairs })
    }

    /// Runs epoch `epoch` (from 1) over `train`; `on_step` sees every step.
    pub fn epoch(
        &mut self,
        train: &PrefSplit,
        epoch: u32,
        mut on_step: impl FnMut(&RmStep),
    ) -> Result<(PairScore, Vec<RmStep>), TrainError> {
        let mut order: Vec<&PrefGroup> = train.groups.iter().collect();
        order.shuffle(&mut ChaCha8Rng::seed_from_u64(mix(self.cfg.seed, u64::from(epoch), 7)));
        let (mut steps, mut batch, mut in_batch) = (Vec::new(), Vec::new(), 0usize);
        let (mut loss_sum, mut acc_sum, mut pairs) = (0.0f64, 0.0f64, 0u64);
        for (i, g) in order.iter().enumerate() {
            batch.push(*g);
            in_batch += g.pairs.len();
            if in_batch >= self.cfg.batch_pairs || i + 1 == order.len() {
                if in_batch > 0 {
                    let s = self.step(&batch)?;
                    loss_sum += f64::from(s.loss) * in_batch as f64;
                    acc_sum += f64::from(s.accuracy) * in_batch as f64;
                    pairs += in_batch as u64;
                    on_step(&s);
                    steps.push(s);
                }
                batch.clear();
                in_batch = 0;
            }
        }
        let n = pairs.max(1) as f64;
        Ok((PairScore { loss: loss_sum / n, accuracy: acc_sum / n, pairs }, steps))
    }

    /// The mean logit of the candidates of `split` (what centring subtracts).
    pub fn mean_logit(&mut self, split: &PrefSplit) -> Result<f32, TrainError> {
        let net = self.net.valid().to_device(&self.device);
        let (mut sum, mut n) = (0.0f64, 0usize);
        for chunk in split.groups.chunks(16) {
            let refs: Vec<&PrefGroup> = chunk.iter().collect();
            self.build(&refs)?;
            if self.images.is_empty() {
                continue;
            }
            let (x, w) = self.images.tensors(&self.device);
            let values = to_vec(forward_values(&net, x, w).1.detach())?;
            sum += values.iter().map(|&v| f64::from(v)).sum::<f64>();
            n += values.len();
        }
        Ok(if n == 0 { 0.0 } else { (sum / n as f64) as f32 })
    }

    /// The centred net, ready to export (inference mode, CPU).
    pub fn centred(&mut self, train: &PrefSplit) -> Result<(QNet, f32), TrainError> {
        let shift = -self.mean_logit(train)?;
        Ok((self.net.valid().shift_output(shift)?, shift))
    }

    /// The reward-model contract of this net (kind `reward`) with `provenance`, in the
    /// trainer's geometry.
    pub fn contract(&self, provenance: Provenance) -> ModelContract {
        ModelContract { kind: ModelKind::Reward, provenance, ..training_contract(&self.net_config, self.geometry) }
    }

    /// `net` as ONNX bytes meeting the reward contract (validated).
    pub fn export_bytes(&self, net: &QNet, provenance: Provenance) -> Result<Vec<u8>, TrainError> {
        let template = OnnxTemplate::trace(net, &self.contract(provenance))?;
        template.snapshot_bytes(net)
    }

    /// The Adam state (for checkpoints).
    pub fn optimizer(&self) -> &ModuleOptimizer {
        &self.optim
    }

    /// A fresh optimiser of this trainer's settings, restored from `bytes`.
    pub fn optimizer_from_bytes(&self, bytes: Vec<u8>) -> Result<ModuleOptimizer, TrainError> {
        AdamConfig::new()
            .with_epsilon(self.cfg.adam_epsilon)
            .init()
            .from_bytes(Bytes::from_bytes_vec(bytes))
            .map_err(|e| TrainError::Record(format!("{e:?}")))
    }
}

/// The Bradley–Terry loss of one pair with margin `d = r_w − r_l`: `−log σ(d)`, stably.
pub fn bt_loss(d: f64) -> f64 {
    if d >= 0.0 { (-d).exp().ln_1p() } else { -d + d.exp().ln_1p() }
}

/// Fraction of margins above zero, ties one half.
pub fn accuracy(margins: &[f32]) -> f64 {
    if margins.is_empty() {
        return 0.0;
    }
    let s: f64 = margins
        .iter()
        .map(|&d| {
            if d > 0.0 {
                1.0
            } else if d == 0.0 {
                0.5
            } else {
                0.0
            }
        })
        .sum();
    s / margins.len() as f64
}

/// The provenance of a reward model trained `steps` steps on the export hashed `sha256`.
pub fn reward_provenance(run_id: &str, steps: u64, sha256: &str) -> Provenance {
    Provenance {
        run_id: run_id.to_owned(),
        reward_type: RewardType::Preference,
        step: steps,
        dataset_hash: format!("sha256:{sha256}"),
    }
}

/// Writes an epoch checkpoint (net, Adam, report) under `dir/checkpoints/epoch-N`,
/// atomically (written under a temporary name, then renamed), and points `latest` at it.
pub fn write_epoch_checkpoint(
    dir: &Path,
    trainer: &RewardModelTrainer,
    report: &RmReport,
    epoch: u32,
) -> Result<PathBuf, TrainError> {
    let root = dir.join("checkpoints");
    let name = format!("epoch-{epoch}");
    let tmp = root.join(format!("{name}.tmp"));
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir_all(&tmp).map_err(|e| TrainError::io(&tmp, e))?;
    save_net(trainer.net(), &tmp.join("online.bpk"))?;
    let optim = trainer.optimizer().into_bytes().map_err(|e| TrainError::Record(format!("{e:?}")))?;
    std::fs::write(tmp.join("optim.bpk"), &*optim).map_err(|e| TrainError::io(&tmp, e))?;
    let json = serde_json::to_vec_pretty(report).unwrap_or_default();
    std::fs::write(tmp.join("report.json"), json).map_err(|e| TrainError::io(&tmp, e))?;
    let dst = root.join(&name);
    let _ = std::fs::remove_dir_all(&dst);
    std::fs::rename(&tmp, &dst).map_err(|e| TrainError::io(&dst, e))?;
    std::fs::write(root.join("latest"), name.as_bytes()).map_err(|e| TrainError::io(&root, e))?;
    Ok(dst)
}

/// Reads the latest epoch checkpoint of `dir`: the net's record bytes, Adam's bytes and the
/// report. `None` when no epoch has finished.
pub fn read_epoch_checkpoint(
    dir: &Path,
    net_config: &QNetConfig,
) -> Result<Option<(QNet, Vec<u8>, RmReport)>, TrainError> {
    let root = dir.join("checkpoints");
    let Ok(name) = std::fs::read_to_string(root.join("latest")) else { return Ok(None) };
    let ck = root.join(name.trim());
    let read = |f: &str| std::fs::read(ck.join(f)).map_err(|e| TrainError::io(ck.join(f), e));
    let record = ModuleRecord::from_bytes(Bytes::from_bytes_vec(read("online.bpk")?))
        .map_err(|e| TrainError::Record(format!("{e:?}")))?;
    let net = net_config
        .init(0, &Device::flex())?
        .try_load_record(record)
        .map_err(|e| TrainError::Record(format!("{e:?}")))?;
    let report: RmReport = serde_json::from_slice(&read("report.json")?)
        .map_err(|e| TrainError::Parse { path: ck.join("report.json"), reason: e.to_string() })?;
    Ok(Some((net, read("optim.bpk")?, report)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn accuracy_counts_ties_as_half() {
        assert_eq!(accuracy(&[1.0, -1.0, 0.0, 2.0]), 0.625);
        assert_eq!(accuracy(&[]), 0.0);
        assert!((bt_loss(0.0) - std::f64::consts::LN_2).abs() < 1e-12);
        assert!((bt_loss(-3.0) - (1.0 + 3f64.exp()).ln()).abs() < 1e-12);
    }
}
