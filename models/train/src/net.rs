//! The fully convolutional Q network in burn: the same layout and contract as the
//! reference network of `hpsg_models::reference`, with a configurable width and depth.
//!
//! ```text
//! input  [N, 4, P, P]                          r, g, b, height (normalised by hpsg-models)
//! stem   Conv 3x3 s2   4 -> w   + BN + ReLU     stride 2
//! down1  Conv 3x3 s2   w -> 2w  + BN + ReLU     stride 4
//! down2  Conv 3x3 s2  2w -> 4w  + BN + ReLU     stride 8   (output stride 8 only)
//! trunk  `trunk_depth` x Conv 3x3 C -> C + BN + ReLU, dilations 1, 2, 1, 2, ...
//! head   Conv 1x1     C -> 1 (+ bias)           [N, 1, P/stride, P/stride]
//! ```
//!
//! `N` is 8 (the rotations of one heightmap) at inference and export; training feeds only
//! the executed rotation of each sampled transition, so `N` is the minibatch size there.
//!
//! Initialisation is deterministic from a seed (Kaiming-normal convolutions from a
//! `ChaCha8Rng`, textbook batch norm 1/0/0/1, head bias 0) rather than burn's global RNG,
//! so two runs with the same seed start from the same bytes even when tests run in
//! parallel.

use burn::module::{Module, Param};
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{BatchNorm, BatchNormConfig, PaddingConfig2d};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor, TensorData};
use hpsg_models::contract::INPUT_CHANNELS;
use hpsg_models::reference::normals;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::error::TrainError;

/// Shape of the network.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct QNetConfig {
    /// Width of the stem; each downsampling stage doubles it.
    pub base_width: usize,
    /// Output stride, 4 or 8 (the contract's `hpsg.output_stride`).
    pub output_stride: usize,
    /// Number of 3x3 trunk convolutions at full width (alternating dilation 1 and 2).
    pub trunk_depth: usize,
    /// Batch norm after each convolution (trained in batch-statistics mode). Without it
    /// each convolution has a bias and the net is purely local: an output cell depends
    /// only on the [`Self::receptive_field`] around it, which lets the learner train on
    /// crops around the executed action with exactly the gradient of the full image (see
    /// `crate::dqn`). Runs from before this option had batch norm.
    #[serde(default = "yes")]
    pub batch_norm: bool,
}

fn yes() -> bool {
    true
}

impl Default for QNetConfig {
    /// The reference net's shape: base width 8, stride 8, two trunk layers (~25 k
    /// parameters), with batch norm.
    fn default() -> Self {
        Self { base_width: 8, output_stride: 8, trunk_depth: 2, batch_norm: true }
    }
}

impl QNetConfig {
    /// Refuses shapes the contract or the exporter cannot represent.
    pub fn validate(&self) -> Result<(), TrainError> {
        if self.output_stride != 4 && self.output_stride != 8 {
            return Err(TrainError::Config(format!("output stride must be 4 or 8, got {}", self.output_stride)));
        }
        if self.base_width == 0 || self.base_width > 256 {
            return Err(TrainError::Config(format!("base width must be 1..=256, got {}", self.base_width)));
        }
        if self.trunk_depth > 16 {
            return Err(TrainError::Config(format!("trunk depth must be 0..=16, got {}", self.trunk_depth)));
        }
        Ok(())
    }

    /// `(in, out, stride, dilation)` of every 3x3 block, in order.
    fn blocks(&self) -> Vec<(usize, usize, usize, usize)> {
        let w = self.base_width;
        let mut v = vec![(INPUT_CHANNELS, w, 2, 1), (w, 2 * w, 2, 1)];
        let mut c = 2 * w;
        if self.output_stride == 8 {
            v.push((c, 4 * w, 2, 1));
            c *= 2;
        }
        for i in 0..self.trunk_depth {
            v.push((c, c, 1, if i % 2 == 0 { 1 } else { 2 }));
        }
        v
    }

    /// Side, in input pixels, of the square an output cell depends on.
    pub fn receptive_field(&self) -> usize {
        let (mut rf, mut jump) = (1, 1);
        for (_, _, stride, dilation) in self.blocks() {
            rf += 2 * dilation * jump;
            jump *= stride;
        }
        rf
    }

    /// Channels entering the head.
    pub fn head_channels(&self) -> usize {
        self.blocks().last().map_or(INPUT_CHANNELS, |b| b.1)
    }

    /// Builds the network on `device`, deterministically from `seed`.
    pub fn init(&self, seed: u64, device: &Device) -> Result<QNet, TrainError> {
        self.validate()?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let blocks = self
            .blocks()
            .into_iter()
            .map(|(i, o, s, d)| ConvBlock {
                conv: conv(&mut rng, [i, o], 3, s, d, !self.batch_norm, device),
                bn: self.batch_norm.then(|| BatchNormConfig::new(o).init(device)),
            })
            .collect();
        let head = conv(&mut rng, [self.head_channels(), 1], 1, 1, 1, true, device);
        Ok(QNet { blocks, head })
    }
}

fn conv(
    rng: &mut ChaCha8Rng,
    channels: [usize; 2],
    kernel: usize,
    stride: usize,
    dilation: usize,
    bias: bool,
    device: &Device,
) -> Conv2d {
    // "Same" padding for odd kernels: pad = dilation * (k - 1) / 2 keeps P/stride exact.
    let pad = dilation * (kernel - 1) / 2;
    let mut c = Conv2dConfig::new(channels, [kernel, kernel])
        .with_stride([stride, stride])
        .with_dilation([dilation, dilation])
        .with_padding(PaddingConfig2d::Explicit(pad, pad, pad, pad))
        .with_bias(bias)
        .init(device);
    let fan_in = (channels[0] * kernel * kernel) as f64;
    let n = channels[0] * channels[1] * kernel * kernel;
    let w = normals(rng, n, (2.0 / fan_in).sqrt());
    c.weight =
        Param::from_tensor(Tensor::from_data(TensorData::new(w, [channels[1], channels[0], kernel, kernel]), device));
    if bias {
        c.bias = Some(Param::from_tensor(Tensor::from_data(
            TensorData::new(vec![0.0f32; channels[1]], [channels[1]]),
            device,
        )));
    }
    c
}

/// Conv + batch norm (or a bias) + ReLU.
#[derive(Module, Debug)]
pub struct ConvBlock {
    conv: Conv2d,
    bn: Option<BatchNorm>,
}

/// The Q network. `forward`: `[N, 4, P, P]` → `[N, 1, P/stride, P/stride]`.
#[derive(Module, Debug)]
pub struct QNet {
    blocks: Vec<ConvBlock>,
    head: Conv2d,
}

impl QNet {
    /// One forward pass (training or inference mode, depending on the module's state).
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let mut x = x;
        for b in &self.blocks {
            let y = b.conv.forward(x);
            x = relu(match &b.bn {
                Some(bn) => bn.forward(y),
                None => y,
            });
        }
        self.head.forward(x)
    }
}

impl QNet {
    /// The same net with `delta` added to every output (the head's bias): how the reward
    /// model's logits are centred, since Bradley–Terry training fixes only their
    /// differences (see `crate::reward_model`).
    pub fn shift_output(mut self, delta: f32) -> Result<Self, TrainError> {
        let bias = self.head.bias.take().ok_or_else(|| TrainError::Config("the head has no bias to shift".into()))?;
        self.head.bias = Some(Param::from_tensor(bias.val() + delta));
        Ok(self)
    }
}

/// Flat parameter and running-statistics values in visiting order (for checkpoint
/// comparisons), read through `valid()` so pending running-statistics updates are in.
pub fn flat_params(net: &QNet) -> Vec<f32> {
    struct Collect(Vec<f32>);
    impl burn::module::ModuleVisitor for Collect {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            if let Ok(v) = param.val().into_data().try_to_vec::<f32>() {
                self.0.extend(v);
            }
        }
    }
    let mut c = Collect(Vec::new());
    net.valid().visit(&mut c);
    c.0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shapes_and_determinism() {
        let device = Device::flex();
        let cfg = QNetConfig { base_width: 2, output_stride: 8, trunk_depth: 2, batch_norm: true };
        let a = cfg.init(3, &device).unwrap();
        let b = cfg.init(3, &device).unwrap();
        assert_eq!(flat_params(&a), flat_params(&b));
        assert_ne!(flat_params(&a), flat_params(&cfg.init(4, &device).unwrap()));
        let y = a.valid().forward(Tensor::zeros([2, 4, 64, 64], &device));
        assert_eq!(y.dims(), [2, 1, 8, 8]);
        let s4 = QNetConfig { output_stride: 4, ..cfg.clone() };
        assert_eq!(
            s4.init(1, &device).unwrap().valid().forward(Tensor::zeros([1, 4, 64, 64], &device)).dims(),
            [1, 1, 16, 16]
        );
        assert!(QNetConfig { output_stride: 16, ..cfg.clone() }.init(0, &device).is_err());
        assert_eq!(cfg.receptive_field(), 63);
        assert_eq!(QNetConfig { trunk_depth: 4, ..cfg }.receptive_field(), 111);
    }
}
