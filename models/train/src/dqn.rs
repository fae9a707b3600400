//! The DQN learner of the paper's pre-training stage (section III-B).
//!
//! * **Acting** is not here: the actor runs snapshots of the online net in ONNX Runtime
//!   ([`crate::actor`], [`crate::engine`]); [`Agent::snapshot`] makes them.
//! * **Learning** on a minibatch of replayed transitions: the TD target is
//!   `y = r + γ max_a' Q_target(s', a')` (`y = r` at the end of an episode), with the max
//!   over the target net's post-processed Q maps of `s'` — the same action space the
//!   policy acts in — computed in ONNX Runtime (no gradient needed). The prediction
//!   `Q(s, a)` is the executed action's value: only the executed rotation's image is fed to
//!   the online net, and the value at the executed cell is the 4-tap bilinear sum given by
//!   `Postprocessor::taps`, so the gradient flows through exactly the post-processing that
//!   produced the action. Loss: Huber (δ = 1), mean over the minibatch. Optimiser: Adam,
//!   lr from [`crate::schedule::CosineWarmRestarts`].
//! * **Crops** ([`DqnConfig::learn_crop`]): a net without batch norm is local, so the four
//!   taps see only the receptive field around them. The learner then feeds a window of the
//!   executed rotation's image just large enough for that ([`LearnWindow`], 96 x 96 of the
//!   320 x 320 image for the default net), aligned to the output stride: the loss and the
//!   gradient are those of the full image (`tests/learn_crop.rs` checks it to 1e-5) at a
//!   tenth of the cost.
//! * **Target network**: a frozen copy of the online net, refreshed every
//!   `target_update` learning steps (its ONNX Runtime session with it).
//!
//! Why feed one rotation rather than all 8 while learning: the loss depends on one
//! rotation only, and batch norm would otherwise compute its statistics over images the
//! loss never sees. That is also what VPG does.

use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor, TensorData};
use std::time::Instant;

use hpsg_models::rotation::RotationFrame;
use hpsg_models::select::{ExplorationRule, argmax};
use serde::{Deserialize, Serialize};

pub use crate::crop::LearnWindow;
use crate::crop::{ActionImages, forward_values};
use crate::engine::{OnnxTemplate, OrtQ, PolicySnapshot, training_contract};
use crate::error::TrainError;
pub use crate::kl::KlEstimate;
use crate::kl::KlRegulariser;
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
    /// Learn on a crop of each executed rotation around the executed action, as large as
    /// the net's receptive field needs for the 4 sampling taps to see exactly what they
    /// see in the full image (needs a net without batch norm, whose batch statistics
    /// would couple every pixel). Runs from before this option learn on full images.
    #[serde(default)]
    pub learn_crop: bool,
    /// Exploration rule: minimum cell distance from the argmax ...
    pub explore_min_cells: usize,
    /// ... or minimum yaw difference, degrees.
    pub explore_min_yaw_deg: f64,
    /// Weight β of the fine-tuning stage's regulariser `β log(π_θ(a|s) / π_θ̂(a|s))`
    /// (the paper's Eq. 4: 0.01; 0 = plain DQN, the pre-training stage). Needs the frozen
    /// reference policy ([`Agent::set_reference`]) and full images (no `learn_crop`): the
    /// yaw-specific softmax normalises over every cell of the executed rotation.
    #[serde(default)]
    pub kl_beta: f32,
    /// How the regulariser is computed (see [`KlEstimate`]).
    #[serde(default)]
    pub kl_estimate: KlEstimate,
}

impl DqnConfig {
    /// The exploration rule these settings describe (what the actor acts with).
    pub fn exploration_rule(&self) -> ExplorationRule {
        ExplorationRule { min_cells: self.explore_min_cells, min_yaw_deg: self.explore_min_yaw_deg }
    }
}

impl Default for DqnConfig {
    fn default() -> Self {
        Self {
            gamma: 0.5,
            batch_size: 4,
            target_update: 50,
            huber_delta: 1.0,
            learn_crop: false,
            adam_epsilon: 1e-8,
            kl_beta: 0.0,
            kl_estimate: KlEstimate::default(),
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
    /// The regulariser's mean over the minibatch before `kl_beta` (fine-tuning only; see
    /// [`crate::kl::KlEstimate`]); the loss above includes `kl_beta` times it.
    pub kl: Option<f32>,
}

/// Wall time of the parts of one learning step, seconds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct LearnTimes {
    /// TD targets: the target net's Q maps of the next states (ONNX Runtime).
    pub target_s: f64,
    /// Pre-processing of the executed rotations, online forward pass, loss and backward.
    pub forward_backward_s: f64,
    /// Adam update.
    pub optimiser_s: f64,
}

/// Online net (burn, trained), target net (burn for checkpoints, ONNX Runtime for the
/// bootstrap), optimiser and the shared pre/post-processing.
pub struct Agent {
    net_config: QNetConfig,
    cfg: DqnConfig,
    train_device: Device,
    online: QNet,
    target: QNet,
    target_q: OrtQ,
    template: OnnxTemplate,
    optim: ModuleOptimizer,
    images: ActionImages,
    kl: Option<KlRegulariser>,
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
        if cfg.learn_crop && net_config.batch_norm {
            return Err(TrainError::Config(
                "learning on crops needs a net without batch norm (its batch statistics couple every pixel)".into(),
            ));
        }
        if !(0.0..1.0).contains(&cfg.kl_beta) || (cfg.kl_beta > 0.0 && cfg.learn_crop) {
            return Err(TrainError::Config(format!(
                "the fine-tuning regulariser needs 0 <= beta < 1 and full images, not crops (got beta {}, crops {})",
                cfg.kl_beta, cfg.learn_crop
            )));
        }
        let frame = RotationFrame::new(geometry.heightmap_size, geometry.padded_size)
            .map_err(|v| TrainError::Config(format!("geometry: {v}")))?;
        let window = if cfg.learn_crop {
            LearnWindow::receptive(geometry.padded_size, &net_config)
        } else {
            LearnWindow::full(geometry.padded_size, net_config.output_stride)
        };
        let images = ActionImages::new(frame, net_config.output_stride, window)?;
        let train_device = Device::flex().autodiff();
        let online = net_config.init(seed, &train_device)?;
        let target = online.valid();
        let template = OnnxTemplate::trace(&online, &training_contract(&net_config, geometry))?;
        let target_q = OrtQ::new(&template.snapshot(&target, 0)?)?;
        let optim = AdamConfig::new().with_epsilon(cfg.adam_epsilon).init();
        Ok(Self {
            net_config,
            cfg,
            train_device,
            online,
            target,
            target_q,
            template,
            optim,
            images,
            kl: None,
            learn_steps: 0,
        })
    }

    /// Sets the frozen policy π_θ̂ of the fine-tuning regulariser (the policy before
    /// fine-tuning, as an ONNX snapshot of the run's geometry).
    pub fn set_reference(&mut self, reference: &PolicySnapshot) -> Result<(), TrainError> {
        if self.cfg.kl_beta <= 0.0 {
            return Err(TrainError::Config("a reference policy was given, but the regulariser's beta is 0".into()));
        }
        self.kl = Some(KlRegulariser::new(reference, self.images.postprocessor(), self.cfg.kl_estimate)?);
        Ok(())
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
    pub fn restore(
        &mut self,
        online: QNet,
        target: QNet,
        optim: ModuleOptimizer,
        learn_steps: u64,
    ) -> Result<(), TrainError> {
        self.target_q = OrtQ::new(&self.template.snapshot(&target, learn_steps)?)?;
        self.online = online;
        self.target = target;
        self.optim = optim;
        self.learn_steps = learn_steps;
        Ok(())
    }

    /// The optimiser (its state goes into checkpoints).
    pub fn optimizer(&self) -> &ModuleOptimizer {
        &self.optim
    }

    /// The device the online net trains on.
    pub fn train_device(&self) -> &Device {
        &self.train_device
    }

    /// The online net's current weights as an in-memory ONNX model tagged `version`
    /// (what the actor runs).
    pub fn snapshot(&self, version: u64) -> Result<PolicySnapshot, TrainError> {
        self.template.snapshot(&self.online, version)
    }

    /// Any net of this agent's shape as an in-memory ONNX model (the traced graph with
    /// its weights).
    pub fn snapshot_of(&self, net: &QNet, version: u64) -> Result<PolicySnapshot, TrainError> {
        self.template.snapshot(net, version)
    }

    /// Refreshes the target network from the online one.
    pub fn sync_target(&mut self) -> Result<(), TrainError> {
        self.target = self.online.valid();
        self.target_q = OrtQ::new(&self.template.snapshot(&self.target, self.learn_steps)?)?;
        Ok(())
    }

    /// One learning step on the transitions at `indices` of `replay`, with learning rate
    /// `lr`. Refreshes the target net every `target_update` steps.
    pub fn learn(
        &mut self,
        replay: &ReplayBuffer,
        indices: &[usize],
        lr: f64,
    ) -> Result<(LearnStats, LearnTimes), TrainError> {
        let batch: Vec<&Transition> = indices.iter().filter_map(|&i| replay.get(i)).collect();
        if batch.is_empty() {
            return Err(TrainError::Config("learning step on an empty minibatch".into()));
        }
        if self.cfg.kl_beta > 0.0 && self.kl.is_none() {
            return Err(TrainError::Config("fine-tuning needs its reference policy (Agent::set_reference)".into()));
        }
        let t0 = Instant::now();
        let b = batch.len();

        // TD targets from the target network (no gradient, ONNX Runtime): the max of each
        // non-terminal next state's masked Q maps is its bootstrap value.
        let mut targets = Vec::with_capacity(b);
        for t in &batch {
            let future = if t.done {
                0.0
            } else {
                self.cfg.gamma * argmax(self.target_q.q_maps(&t.next_state)?.view()).map_or(0.0, |a| a.q)
            };
            targets.push(t.reward + future);
        }
        let t1 = Instant::now();

        // Executed-rotation images (or windows of them) and the taps selecting Q(s, a)
        // from the output.
        self.images.clear();
        for t in &batch {
            self.images.push(&t.state, t.action)?;
        }
        let (x, w) = self.images.tensors(&self.train_device);
        let y = Tensor::<1>::from_data(TensorData::new(targets.clone(), [b]), &self.train_device);
        let (out, q) = forward_values(&self.online, x, w);
        let mut loss = huber(q.clone() - y, self.cfg.huber_delta).mean();
        let mut regulariser = None;
        if let Some(kl) = &mut self.kl {
            let (term, mean) = kl.term(out, &batch, self.images.placed(), &self.train_device)?;
            loss = loss + term * self.cfg.kl_beta;
            regulariser = Some(mean);
        }
        let loss_value = to_vec(loss.clone())?.first().copied().unwrap_or(f32::NAN);
        let mean_q = to_vec(q.detach())?.iter().sum::<f32>() / b as f32;
        let grads = GradientsParams::from_grads(loss.backward(), &self.online);
        let t2 = Instant::now();
        let online = self.online.clone();
        self.online = self.optim.step(lr, online, grads);
        self.learn_steps += 1;
        let t3 = Instant::now();
        if self.learn_steps.is_multiple_of(self.cfg.target_update) {
            self.sync_target()?;
        }
        let stats = LearnStats {
            loss: loss_value,
            mean_q,
            mean_target: targets.iter().sum::<f32>() / b as f32,
            kl: regulariser,
        };
        let times = LearnTimes {
            target_s: (t1 - t0).as_secs_f64() + t3.elapsed().as_secs_f64(),
            forward_backward_s: (t2 - t1).as_secs_f64(),
            optimiser_s: (t3 - t2).as_secs_f64(),
        };
        Ok((stats, times))
    }
}

impl Agent {
    /// The window the learner feeds (see [`DqnConfig::learn_crop`]).
    pub fn learn_window(&self) -> LearnWindow {
        self.images.window()
    }
}

/// Elementwise Huber: `0.5 d^2` for `|d| <= delta`, `delta (|d| - delta/2)` beyond,
/// written as `m (|d| - m/2)` with `m = min(|d|, delta)`.
pub(crate) fn huber(d: Tensor<1>, delta: f32) -> Tensor<1> {
    let a = d.abs();
    let m = a.clone().clamp_max(delta);
    m.clone() * (a - m * 0.5)
}

pub(crate) fn to_vec<const D: usize>(t: Tensor<D>) -> Result<Vec<f32>, TrainError> {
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
