//! The reference model: an untrained, seeded fully convolutional Q network that meets the
//! contract. It stands in for trained networks in tests, benches and the demo, and its
//! layout is a sensible starting point for training.
//!
//! # Architecture (default: output stride 8, base width 8)
//!
//! ```text
//! input  [8, 4, 320, 320]                              r, g, b, height (normalised)
//! stem   Conv 3x3 s2   4 -> w   + BN + ReLU   [8, w, 160, 160]     stride 2
//! down1  Conv 3x3 s2   w -> 2w  + BN + ReLU   [8, 2w, 80, 80]      stride 4
//! down2  Conv 3x3 s2  2w -> 4w  + BN + ReLU   [8, 4w, 40, 40]      stride 8   (stride 8 only)
//! trunk1 Conv 3x3 d1  C -> C    + BN + ReLU                       (C = last width)
//! trunk2 Conv 3x3 d2  C -> C    + BN + ReLU                       dilation widens the view
//! head   Conv 1x1     C -> 1    (+ bias)      [8, 1, 40, 40]       "q"
//! ```
//!
//! Receptive field at stride 8: 63 input cells = 12.6 cm at 2 mm/cell, enough to see an
//! object and its neighbours across the 2F-85's 85 mm opening. (Stride 4 gives 31 cells.)
//! Every layer is a standard Conv/BN/ReLU block, which burn exports to ONNX and ONNX
//! Runtime fuses (BN folds into the convolution at optimisation level 3).
//!
//! Stride 8 is the default: the Q maps are then 16 mm cells before interpolation (VPG's
//! were 32 mm) and the receptive field twice that of stride 4 at about the same cost.
//! Measured ONNX Runtime time for the 8-rotation batch (release build, 2-core Xeon VM of
//! the project's machines, ORT 1.32 CPU, median of 40 runs; the machine was shared, so
//! read them as ±15%):
//!
//! | stride | base width | GMAC / batch | 1 thread | 2 threads |
//! | --- | --- | --- | --- | --- |
//! | **8** | **8** | **0.41** | **10.1 ms** | **5.5 ms** |
//! | 8 | 16 | 1.53 | 22.1 ms | 10.6 ms |
//! | 4 | 8 | 0.35 | 10.1 ms | 6.1 ms |
//! | 4 | 16 | 1.30 | 20.9 ms | 10.8 ms |
//!
//! Stride 4 is not faster despite 15% fewer MACs (its trunk works on 4x the pixels at
//! half the channels), and its receptive field is half as wide.
//!
//! # Initialisation (deterministic from the seed)
//!
//! Convolution weights: Kaiming-normal (`std = sqrt(2 / fan_in)`), head bias 0. Batch
//! norm: scale `1 + 0.1 n`, bias `0.1 n`, running mean `0.1 n`, running variance
//! `1 + 0.1 |n|` (`n` standard normal) — not the textbook 1/0/0/1, on purpose, so that
//! every parameter of the export and runtime path is exercised by the parity test.
//! Normal samples come from a `ChaCha8Rng` through Box–Muller, so the bytes of the file
//! depend only on the seed and the configuration.

use std::path::Path;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::contract::{INPUT_CHANNELS, ModelContract, ModelKind, Provenance, RewardType};
use crate::error::ModelError;
use crate::export::{ConvSpec, GraphBuilder};
use crate::onnx::proto::ModelProto;

/// Configuration of the reference network.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ReferenceNetConfig {
    /// What the model claims to be (the weights are random either way).
    pub kind: ModelKind,
    /// Output stride: 4 or 8.
    pub output_stride: usize,
    /// Width of the stem; later stages double it.
    pub base_width: usize,
}

impl Default for ReferenceNetConfig {
    fn default() -> Self {
        Self { kind: ModelKind::Policy, output_stride: 8, base_width: 8 }
    }
}

impl ReferenceNetConfig {
    /// The contract the reference model carries.
    pub fn contract(&self, seed: u64) -> ModelContract {
        ModelContract::new(
            self.kind,
            self.output_stride,
            Provenance {
                run_id: format!("reference-seed-{seed}"),
                reward_type: RewardType::None,
                step: 0,
                dataset_hash: "none".to_owned(),
            },
        )
    }

    /// Multiply-accumulates per 8-rotation batch, for cost reports.
    pub fn macs_per_batch(&self) -> u64 {
        let p = self.contract(0).padded_size;
        let mut side = p;
        let mut macs = 0u64;
        for layer in self.layers() {
            side /= layer.stride;
            macs += (side * side * layer.weight_len()) as u64;
        }
        macs * crate::contract::ROTATIONS as u64
    }

    fn layers(&self) -> Vec<ConvSpec> {
        let w = self.base_width.max(1);
        let conv = |i, o, s, d| ConvSpec { in_channels: i, out_channels: o, kernel: 3, stride: s, dilation: d };
        let mut layers = vec![conv(INPUT_CHANNELS, w, 2, 1), conv(w, 2 * w, 2, 1)];
        let mut c = 2 * w;
        if self.output_stride == 8 {
            layers.push(conv(c, 4 * w, 2, 1));
            c *= 2;
        }
        layers.push(conv(c, c, 1, 1));
        layers.push(conv(c, c, 1, 2));
        layers.push(ConvSpec { in_channels: c, out_channels: 1, kernel: 1, stride: 1, dilation: 1 });
        layers
    }
}

const LAYER_NAMES: [&str; 4] = ["stem", "down1", "down2", "trunk"];

/// The reference model for `seed` as an ONNX message (mutable: tests break it on purpose).
pub fn reference_model(seed: u64, cfg: &ReferenceNetConfig) -> Result<ModelProto, ModelError> {
    if cfg.output_stride != 4 && cfg.output_stride != 8 {
        return Err(ModelError::Config(format!(
            "reference net output stride must be 4 or 8, got {}",
            cfg.output_stride
        )));
    }
    if cfg.base_width == 0 || cfg.base_width > 256 {
        return Err(ModelError::Config(format!("reference net base width must be 1..=256, got {}", cfg.base_width)));
    }
    let contract = cfg.contract(seed);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut g = GraphBuilder::new();
    let layers = cfg.layers();
    let (head, body) = layers.split_last().expect("layers() always has a head");
    let mut x = contract.input_name.clone();
    let mut trunk_index = 0;
    for (i, spec) in body.iter().enumerate() {
        let name = if spec.stride == 2 {
            LAYER_NAMES[i].to_owned()
        } else {
            trunk_index += 1;
            format!("{}{trunk_index}", LAYER_NAMES[3])
        };
        let fan_in = (spec.in_channels * spec.kernel * spec.kernel) as f64;
        let weight = normals(&mut rng, spec.weight_len(), (2.0 / fan_in).sqrt());
        let c = spec.out_channels;
        let scale: Vec<f32> = normals(&mut rng, c, 0.1).iter().map(|n| 1.0 + n).collect();
        let bias = normals(&mut rng, c, 0.1);
        let mean = normals(&mut rng, c, 0.1);
        let var: Vec<f32> = normals(&mut rng, c, 0.1).iter().map(|n| 1.0 + n.abs()).collect();
        let conv = g.conv(&format!("{name}.conv"), &x, *spec, &weight, None);
        let bn = g.batch_norm(&format!("{name}.bn"), &conv, [&scale, &bias, &mean, &var], 1e-5);
        x = g.relu(&format!("{name}.relu"), &bn);
    }
    let fan_in = head.in_channels as f64;
    let weight = normals(&mut rng, head.weight_len(), (2.0 / fan_in).sqrt());
    g.conv("head", &x, *head, &weight, Some(&[0.0]));
    g.rename_last_output(&contract.output_name);
    Ok(g.finish("hpsg_reference_fcn", &contract, env!("CARGO_PKG_VERSION")))
}

/// The reference model's file bytes (identical for identical seed and configuration).
pub fn reference_model_bytes(seed: u64, cfg: &ReferenceNetConfig) -> Result<Vec<u8>, ModelError> {
    Ok(crate::onnx::encode(&reference_model(seed, cfg)?))
}

/// Writes the reference model to `path`.
pub fn write_reference_model(path: &Path, seed: u64, cfg: &ReferenceNetConfig) -> Result<(), ModelError> {
    let bytes = reference_model_bytes(seed, cfg)?;
    std::fs::write(path, bytes).map_err(|e| ModelError::Write { path: path.to_owned(), reason: e.to_string() })
}

/// `n` samples of N(0, std^2) as f32 (Box–Muller on a ChaCha stream: portable, seeded).
/// Shared with the training crate's initialisation.
pub fn normals(rng: &mut ChaCha8Rng, n: usize, std: f64) -> Vec<f32> {
    let mut out = Vec::with_capacity(n);
    while out.len() < n {
        // u1 in (0, 1] so that ln(u1) is finite.
        let u1: f64 = 1.0 - rng.r#gen::<f64>();
        let u2: f64 = rng.r#gen();
        let r = (-2.0 * u1.ln()).sqrt();
        let t = std::f64::consts::TAU * u2;
        out.push((r * t.cos() * std) as f32);
        if out.len() < n {
            out.push((r * t.sin() * std) as f32);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::onnx::validate_model;

    #[test]
    fn deterministic_and_valid() {
        let cfg = ReferenceNetConfig::default();
        let a = reference_model_bytes(7, &cfg).unwrap();
        assert_eq!(a, reference_model_bytes(7, &cfg).unwrap());
        assert_ne!(a, reference_model_bytes(8, &cfg).unwrap());
        let contract = validate_model(&crate::onnx::decode(&a).unwrap(), Some(ModelKind::Policy)).unwrap();
        assert_eq!(contract, cfg.contract(7));
        let s4 = ReferenceNetConfig { output_stride: 4, ..cfg.clone() };
        let c4 = validate_model(&reference_model(1, &s4).unwrap(), None).unwrap();
        assert_eq!(c4.output_shape(), [8, 1, 80, 80]);
        assert!(reference_model(1, &ReferenceNetConfig { output_stride: 16, ..cfg }).is_err());
    }

    #[test]
    fn cost_model() {
        // stem 160^2*8*4*9 + down1 80^2*16*8*9 + down2 40^2*32*16*9 + 2 trunk 40^2*32*32*9 + head.
        let per_image = 7_372_800 + 7_372_800 + 7_372_800 + 2 * 14_745_600 + 40 * 40 * 32;
        assert_eq!(ReferenceNetConfig::default().macs_per_batch(), 8 * per_image as u64);
    }
}
