//! The DQN agent of the paper's pre-training stage (section III-B).
//!
//! * **Acting**: the heightmap goes through the 8-rotation pre-processing of hpsg-models
//!   (the implementation the controller runs), the online net scores the 8 rotated
//!   images, the post-processing turns the `[8,1,L,L]` output into masked Q maps, and
//!   `hpsg_models::select::Explorer` picks the argmax or, with probability ε, the best
//!   action at least 10 cells / 45° away from it (the paper's exploration rule).
//! * **Learning** on a minibatch of replayed transitions: the TD target is
//!   `y = r + γ max_a' Q_target(s', a')` (`y = r` at the end of an episode), with the max
//!   over the target net's post-processed Q maps of `s'` — the same action space the
//!   policy acts in. The prediction `Q(s, a)` is the executed action's value: only the
//!   executed rotation's image is fed to the online net, and the value at the executed
//!   cell is the 4-tap bilinear sum given by `Postprocessor::taps`, so the gradient
//!   flows through exactly the post-processing that produced the action. Loss: Huber
//!   (δ = 1), mean over the minibatch. Optimiser: Adam, lr from [`crate::schedule::CosineWarmRestarts`].
//! * **Target network**: a frozen copy of the online net, refreshed every
//!   `target_update` learning steps.
//!
//! Why feed one rotation rather than all 8 while learning: the loss depends on one
//! rotation only, and batch norm would otherwise compute its statistics over images the
//! loss never sees. That is also what VPG does.

use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor, TensorData};
use hpsg_calib::heightmap::Heightmap;
use hpsg_models::contract::{INPUT_CHANNELS, Normalisation, ROTATIONS};
use hpsg_models::postprocess::Postprocessor;
use hpsg_models::preprocess::Preprocessor;
use hpsg_models::qmaps::QMaps;
use hpsg_models::rotation::RotationFrame;
use hpsg_models::select::{ExplorationRule, Explorer, Selection, argmax};
use serde::{Deserialize, Serialize};

use crate::error::TrainError;
use crate::net::{QNet, QNetConfig};
use crate::replay::{ReplayBuffer, Transition};

/// Geometry of the inputs: heightmap side S and padded side P. The contract fixes
/// 224/320 for exported models; tests use smaller frames to run in milliseconds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Geometry {
    /// Heightmap side S.
    pub heightmap_size: usize,
    /// Padded side P (`P >= S*sqrt(2) + 2`, `P - S` even, `P % stride == 0`).
    pub padded_size: usize,
}

impl Geometry {
    /// The cell's geometry (the model contract's S = 224, P = 320).
    pub const CELL: Geometry = Geometry { heightmap_size: 224, padded_size: 320 };
}

/// Hyper-parameters of the learner.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DqnConfig {
    /// Discount (the paper: 0.5).
    pub gamma: f32,
    /// Transitions per learning step.
    pub batch_size: usize,
    /// Learning steps between target-network refreshes.
    pub target_update: u64,
    /// Huber threshold.
    pub huber_delta: f32,
    /// Adam's epsilon (PyTorch's default 1e-8, not burn's 1e-5).
    pub adam_epsilon: f32,
    /// Exploration rule: minimum cell distance from the argmax ...
    pub explore_min_cells: usize,
    /// ... or minimum yaw difference, degrees.
    pub explore_min_yaw_deg: f64,
}

impl Default for DqnConfig {
    fn default() -> Self {
        Self {
            gamma: 0.5,
            batch_size: 4,
            target_update: 50,
            huber_delta: 1.0,
            adam_epsilon: 1e-8,
            explore_min_cells: ExplorationRule::PAPER.min_cells,
            explore_min_yaw_deg: ExplorationRule::PAPER.min_yaw_deg,
        }
    }
}

/// What one learning step did.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LearnStats {
    /// Huber loss of the minibatch (before the update).
    pub loss: f32,
    /// Mean predicted Q of the executed actions.
    pub mean_q: f32,
    /// Mean TD target.
    pub mean_target: f32,
}

/// Online net, target net, optimiser and the shared pre/post-processing.
pub struct Agent {
    net_config: QNetConfig,
    cfg: DqnConfig,
    train_device: Device,
    infer_device: Device,
    online: QNet,
    target: QNet,
    optim: ModuleOptimizer,
    pre: Preprocessor,
    post: Postprocessor,
    input: Vec<f32>,
    qmaps: QMaps,
    learn_steps: u64,
}

impl std::fmt::Debug for Agent {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Agent").field("net", &self.net_config).field("cfg", &self.cfg).finish_non_exhaustive()
    }
}

impl Agent {
    /// A fresh agent: online net from `seed`, target = online.
    pub fn new(net_config: QNetConfig, cfg: DqnConfig, geometry: Geometry, seed: u64) -> Result<Self, TrainError> {
        if !(0.0..1.0).contains(&cfg.gamma) || cfg.batch_size == 0 || cfg.target_update == 0 {
            return Err(TrainError::Config(format!(
                "need 0 <= gamma < 1, batch size >= 1, target update >= 1 (got {}, {}, {})",
                cfg.gamma, cfg.batch_size, cfg.target_update
            )));
        }
        let frame = RotationFrame::new(geometry.heightmap_size, geometry.padded_size)
            .map_err(|v| TrainError::Config(format!("geometry: {v}")))?;
        let post = Postprocessor::new(frame.clone(), net_config.output_stride)
            .map_err(|v| TrainError::Config(format!("geometry: {v}")))?;
        let pre = Preprocessor::new(frame, &Normalisation::VPG);
        let infer_device = Device::flex();
        let train_device = infer_device.clone().autodiff();
        let online = net_config.init(seed, &train_device)?;
        let target = online.valid();
        let optim = AdamConfig::new().with_epsilon(cfg.adam_epsilon).init();
        Ok(Self {
            input: vec![0.0; pre.input_len()],
            qmaps: QMaps::new(geometry.heightmap_size),
            net_config,
            cfg,
            train_device,
            infer_device,
            online,
            target,
            optim,
            pre,
            post,
            learn_steps: 0,
        })
    }

    /// The network shape.
    pub fn net_config(&self) -> &QNetConfig {
        &self.net_config
    }

    /// The online network (training mode).
    pub fn online(&self) -> &QNet {
        &self.online
    }

    /// The target network.
    pub fn target(&self) -> &QNet {
        &self.target
    }

    /// Learning steps taken so far.
    pub fn learn_steps(&self) -> u64 {
        self.learn_steps
    }

    /// Replaces the networks, optimiser state and step counter (checkpoint resume).
    pub fn restore(&mut self, online: QNet, target: QNet, optim: ModuleOptimizer, learn_steps: u64) {
        self.online = online;
        self.target = target;
        self.optim = optim;
        self.learn_steps = learn_steps;
    }

    /// The optimiser (its state goes into checkpoints).
    pub fn optimizer(&self) -> &ModuleOptimizer {
        &self.optim
    }

    /// The device the online net trains on.
    pub fn train_device(&self) -> &Device {
        &self.train_device
    }

    /// The plain (inference) device.
    pub fn infer_device(&self) -> &Device {
        &self.infer_device
    }

    /// Q maps of `hm` under `net` (inference mode), into the agent's buffer.
    fn q_maps_with(&mut self, use_target: bool, hm: &Heightmap) -> Result<&QMaps, TrainError> {
        self.pre.process(hm, &mut self.input)?;
        let p = self.pre.frame().padded_size();
        let x = Tensor::<4>::from_data(
            TensorData::new(self.input.clone(), [ROTATIONS, INPUT_CHANNELS, p, p]),
            &self.infer_device,
        );
        let net = if use_target { self.target.clone() } else { self.online.valid() };
        let raw = to_vec(net.forward(x))?;
        self.post.run(&raw, &hm.valid, &mut self.qmaps)?;
        Ok(&self.qmaps)
    }

    /// Q maps of `hm` under the online net.
    pub fn q_maps(&mut self, hm: &Heightmap) -> Result<&QMaps, TrainError> {
        self.q_maps_with(false, hm)
    }

    /// ε-greedy action with the paper's exploration rule. `coin_seed` seeds the coin flip
    /// (derived from the run seed and the step, so a resumed run flips the same coins).
    /// `None` only if every cell is masked.
    pub fn act(&mut self, hm: &Heightmap, epsilon: f64, coin_seed: u64) -> Result<Option<Selection>, TrainError> {
        let rule = ExplorationRule { min_cells: self.cfg.explore_min_cells, min_yaw_deg: self.cfg.explore_min_yaw_deg };
        let q = self.q_maps_with(false, hm)?;
        Ok(Explorer::new(coin_seed, rule).select(q.view(), epsilon))
    }

    /// Refreshes the target network from the online one.
    pub fn sync_target(&mut self) {
        self.target = self.online.valid();
    }

    /// One learning step on the transitions at `indices` of `replay`, with learning rate
    /// `lr`. Refreshes the target net every `target_update` steps.
    pub fn learn(&mut self, replay: &ReplayBuffer, indices: &[usize], lr: f64) -> Result<LearnStats, TrainError> {
        let batch: Vec<&Transition> = indices.iter().filter_map(|&i| replay.get(i)).collect();
        if batch.is_empty() {
            return Err(TrainError::Config("learning step on an empty minibatch".into()));
        }
        let p = self.pre.frame().padded_size();
        let l = p / self.net_config.output_stride;
        let image = INPUT_CHANNELS * p * p;
        let b = batch.len();

        // TD targets from the target network (no gradient): the non-terminal next states
        // go through one batched forward pass ([8k, 4, P, P]), then each through the
        // post-processing, whose max is the bootstrap value.
        let live: Vec<&Transition> = batch.iter().copied().filter(|t| !t.done).collect();
        let mut futures = Vec::with_capacity(live.len());
        if !live.is_empty() {
            let mut next_images = Vec::with_capacity(live.len() * self.input.len());
            for t in &live {
                self.pre.process(&t.next_state, &mut self.input)?;
                next_images.extend_from_slice(&self.input);
            }
            let x = Tensor::<4>::from_data(
                TensorData::new(next_images, [live.len() * ROTATIONS, INPUT_CHANNELS, p, p]),
                &self.infer_device,
            );
            let raw = to_vec(self.target.forward(x))?;
            for (t, out) in live.iter().zip(raw.chunks_exact(ROTATIONS * l * l)) {
                self.post.run(out, &t.next_state.valid, &mut self.qmaps)?;
                futures.push(argmax(self.qmaps.view()).map_or(0.0, |a| a.q));
            }
        }
        let mut futures = futures.into_iter();
        let targets: Vec<f32> = batch
            .iter()
            .map(|t| t.reward + if t.done { 0.0 } else { self.cfg.gamma * futures.next().unwrap_or(0.0) })
            .collect();

        // Executed-rotation images and the taps selecting Q(s, a) from the output.
        let mut images = Vec::with_capacity(b * image);
        let mut weights = vec![0.0f32; b * l * l];
        for (k, t) in batch.iter().enumerate() {
            let a = t.action;
            let taps = self
                .post
                .taps(a.rotation, a.row, a.col)
                .ok_or_else(|| TrainError::Config(format!("replayed action {a:?} outside the Q maps")))?;
            self.pre.process(&t.state, &mut self.input)?;
            images.extend_from_slice(&self.input[a.rotation * image..(a.rotation + 1) * image]);
            for (idx, w) in taps {
                // Taps index the [8][L][L] output; this rotation's image is row k.
                let local = idx - a.rotation * l * l;
                weights[k * l * l + local] += w;
            }
        }
        let x = Tensor::<4>::from_data(TensorData::new(images, [b, INPUT_CHANNELS, p, p]), &self.train_device);
        let w = Tensor::<2>::from_data(TensorData::new(weights, [b, l * l]), &self.train_device);
        let y = Tensor::<1>::from_data(TensorData::new(targets.clone(), [b]), &self.train_device);
        let out = self.online.forward(x).reshape([b, l * l]);
        let q: Tensor<1> = (out * w).sum_dim(1).reshape([b]);
        let loss = huber(q.clone() - y, self.cfg.huber_delta).mean();
        let loss_value = to_vec(loss.clone())?.first().copied().unwrap_or(f32::NAN);
        let mean_q = to_vec(q.detach())?.iter().sum::<f32>() / b as f32;
        let grads = GradientsParams::from_grads(loss.backward(), &self.online);
        let online = self.online.clone();
        self.online = self.optim.step(lr, online, grads);
        self.learn_steps += 1;
        if self.learn_steps.is_multiple_of(self.cfg.target_update) {
            self.sync_target();
        }
        Ok(LearnStats { loss: loss_value, mean_q, mean_target: targets.iter().sum::<f32>() / b as f32 })
    }
}

/// Elementwise Huber: `0.5 d^2` for `|d| <= delta`, `delta (|d| - delta/2)` beyond,
/// written as `m (|d| - m/2)` with `m = min(|d|, delta)`.
fn huber(d: Tensor<1>, delta: f32) -> Tensor<1> {
    let a = d.abs();
    let m = a.clone().clamp_max(delta);
    m.clone() * (a - m * 0.5)
}

fn to_vec<const D: usize>(t: Tensor<D>) -> Result<Vec<f32>, TrainError> {
    t.into_data().try_to_vec::<f32>().map_err(|e| TrainError::Config(format!("tensor readback: {e:?}")))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn huber_matches_definition() {
        let d = Tensor::<1>::from_data(TensorData::new(vec![0.5f32, -2.0, 1.0], [3]), &Device::flex());
        let v = to_vec(huber(d, 1.0)).unwrap();
        assert!((v[0] - 0.125).abs() < 1e-7 && (v[1] - 1.5).abs() < 1e-7 && (v[2] - 0.5).abs() < 1e-7);
    }
}
