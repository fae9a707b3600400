//! The model contract, version 1: what an exported HPSG network promises, written into
//! the ONNX file as `metadata_props` and checked before the controller runs it.
//!
//! # Why a contract
//!
//! The controller, the trainer and the evaluation tools exchange networks as `.onnx` files.
//! A file that looks runnable but was trained on a different normalisation, padding or
//! rotation set produces plausible-looking but wrong grasps. So every file carries the
//! facts the pre/post-processing depends on, and [`crate::onnx::validate_model`] refuses a
//! file that breaks any rule, saying which ([`Rule`]).
//!
//! # Metadata keys (all values are UTF-8 strings)
//!
//! | key | example | meaning |
//! | --- | --- | --- |
//! | `hpsg.contract_version` | `1` | this document's version; v1 loaders refuse others |
//! | `hpsg.kind` | `policy` | `policy` (Q network) or `reward` (reward model r(s,a)) |
//! | `hpsg.input.name` | `heightmaps` | the graph's only input |
//! | `hpsg.input.shape` | `8,4,320,320` | `[rotations, channels, P, P]`, NCHW |
//! | `hpsg.input.channels` | `r,g,b,height` | channel order; v1 requires exactly this |
//! | `hpsg.output.name` | `q` | the graph's only output |
//! | `hpsg.output.shape` | `8,1,40,40` | `[rotations, 1, P/stride, P/stride]` |
//! | `hpsg.rotations` | `8` | rotation `i` is gripper yaw `i * 180/8 = i * 22.5` deg |
//! | `hpsg.heightmap_size` | `224` | side S of the heightmap the model was trained on |
//! | `hpsg.padded_size` | `320` | side P of each rotated, padded input |
//! | `hpsg.output_stride` | `8` | input pixels per output cell |
//! | `hpsg.norm.color_mean` | `0.485,0.456,0.406` | per channel, applied to colour/255 |
//! | `hpsg.norm.color_std` | `0.229,0.224,0.225` | per channel, > 0 |
//! | `hpsg.norm.height_mean` | `0.01` | metres |
//! | `hpsg.norm.height_std` | `0.03` | metres, > 0 |
//! | `hpsg.provenance.run_id` | `pretrain-2024-05-01-a` | training run (free text, non-empty) |
//! | `hpsg.provenance.reward_type` | `binary` | see [`RewardType`] |
//! | `hpsg.provenance.step` | `20000` | training step the weights come from |
//! | `hpsg.provenance.dataset_hash` | `sha256:…` or `none` | data the model was trained on |
//! | `hpsg.precision` (optional) | `int8` | arithmetic of the graph: `fp32` (written as absent, so fp32 exports are the files they were before the key existed) or `int8` (quantised weights and activations, float32 input and output) |
//!
//! Keys outside the `hpsg.` namespace (e.g. the exporter's own) are kept and shown by
//! `inspect`, never interpreted. An unknown `hpsg.` key is refused: it is either a typo of
//! a real key or written by a newer contract this build does not understand.
//!
//! # Rules (checked in this order; the first broken one is reported)
//!
//! 1. `file-readable`, `onnx-decodable`: the file reads and decodes as an ONNX model with a graph.
//! 2. `metadata-present`, `metadata-valid`, `metadata-known-keys`, `contract-version`:
//!    every key above is present exactly once, parses, and nothing unknown is under `hpsg.`.
//! 3. `rotations`: 8 rotations. `geometry`: `S` = 224 (the cell's heightmap),
//!    `P` even and `P - S` even (symmetric padding, the rotation centre `P/2` is a pixel),
//!    `P >= S*sqrt(2) + 2` (every heightmap pixel stays inside the padded frame under any
//!    rotation), `P % stride == 0` and `P / stride >= 2`. `normalisation`: finite means,
//!    finite stds > 0. The shapes in the metadata agree with these numbers (`shape`).
//! 4. `kind`: the kind the caller asked for.
//! 5. Graph signature: `single-input-output`, `io-names`, `element-type` (float32),
//!    `rank` (4), `channels` (input 4, output 1), `shape` (every declared dimension is
//!    either symbolic or equal to the contract's).
//! 6. Weights: `embedded-weights` (no external data), `finite-weights` (no NaN or ±inf in
//!    any initializer, sparse initializer, `Constant` node or float node attribute such as
//!    `epsilon`, in the main graph, in sub-graphs and in functions). `precision`: the graph
//!    is what `hpsg.precision` says: an `fp32` graph has no quantisation operator
//!    (`QuantizeLinear`, `DequantizeLinear`, `QLinear*`, `*Integer`), an `int8` graph has
//!    some, with 8-bit integer weights.
//! 7. Runtime (at load only, not in `inspect`): `runtime-load` (ONNX Runtime builds a
//!    session), `runtime-output-shape` (the warm-up run's output is exactly
//!    `hpsg.output.shape`), `runtime-finite-outputs` (and every value of it, on the empty
//!    scene, is finite).
//! 8. Only when the loader is asked for pipelined rotation runs
//!    ([`crate::runtime::RotationRuns::Pipelined`]): `rotations-independent`, every operator
//!    of the graph computes each rotation from that rotation alone (see
//!    [`crate::onnx::per_rotation`]); then rule 7 runs again on the per-rotation session.
//!
//! The geometry conventions (what rotation `i` means, how the image is rotated) are in
//! [`crate::rotation`]; the normalisation formula is in [`crate::preprocess`].

use std::collections::BTreeMap;
use std::fmt;

use hpsg_calib::heightmap::HEIGHTMAP_SIZE;
use serde::Serialize;

use crate::error::{ContractViolation, Rule};

/// The contract version this build writes and accepts.
pub const CONTRACT_VERSION: u32 = 1;
/// Number of yaw bins (rotations) of the action space: 8 x 22.5 deg covers the 180 deg
/// a parallel-jaw gripper distinguishes. The planner's constant, re-exported: one number
/// for the planner, the pre/post-processing and the Q maps.
pub use hpsg_calib::grasp::ROTATIONS;
/// Input channels, in order: colour red, green, blue, height.
pub const INPUT_CHANNELS: usize = 4;
/// The channel order string v1 requires.
pub const CHANNEL_ORDER: &str = "r,g,b,height";

/// Metadata keys of contract v1.
pub mod keys {
    /// Prefix of every contract key.
    pub const PREFIX: &str = "hpsg.";
    /// Contract version.
    pub const CONTRACT_VERSION: &str = "hpsg.contract_version";
    /// `policy` or `reward`.
    pub const KIND: &str = "hpsg.kind";
    /// Input tensor name.
    pub const INPUT_NAME: &str = "hpsg.input.name";
    /// Input shape `R,C,P,P`.
    pub const INPUT_SHAPE: &str = "hpsg.input.shape";
    /// Input channel order.
    pub const INPUT_CHANNELS: &str = "hpsg.input.channels";
    /// Output tensor name.
    pub const OUTPUT_NAME: &str = "hpsg.output.name";
    /// Output shape `R,1,P/s,P/s`.
    pub const OUTPUT_SHAPE: &str = "hpsg.output.shape";
    /// Rotations.
    pub const ROTATIONS: &str = "hpsg.rotations";
    /// Heightmap side.
    pub const HEIGHTMAP_SIZE: &str = "hpsg.heightmap_size";
    /// Padded side.
    pub const PADDED_SIZE: &str = "hpsg.padded_size";
    /// Output stride.
    pub const OUTPUT_STRIDE: &str = "hpsg.output_stride";
    /// Colour means.
    pub const COLOR_MEAN: &str = "hpsg.norm.color_mean";
    /// Colour stds.
    pub const COLOR_STD: &str = "hpsg.norm.color_std";
    /// Height mean.
    pub const HEIGHT_MEAN: &str = "hpsg.norm.height_mean";
    /// Height std.
    pub const HEIGHT_STD: &str = "hpsg.norm.height_std";
    /// Training run id.
    pub const RUN_ID: &str = "hpsg.provenance.run_id";
    /// Reward type.
    pub const REWARD_TYPE: &str = "hpsg.provenance.reward_type";
    /// Training step.
    pub const STEP: &str = "hpsg.provenance.step";
    /// Dataset hash.
    pub const DATASET_HASH: &str = "hpsg.provenance.dataset_hash";

    /// Arithmetic of the graph (optional; absent means fp32).
    pub const PRECISION: &str = "hpsg.precision";

    /// Keys that may be absent (files written before they existed), with their meaning
    /// when absent documented on the key.
    pub const OPTIONAL: [&str; 1] = [PRECISION];

    /// Every required key of contract v1, in documentation order.
    pub const ALL: [&str; 19] = [
        CONTRACT_VERSION,
        KIND,
        INPUT_NAME,
        INPUT_SHAPE,
        INPUT_CHANNELS,
        OUTPUT_NAME,
        OUTPUT_SHAPE,
        ROTATIONS,
        HEIGHTMAP_SIZE,
        PADDED_SIZE,
        OUTPUT_STRIDE,
        COLOR_MEAN,
        COLOR_STD,
        HEIGHT_MEAN,
        HEIGHT_STD,
        RUN_ID,
        REWARD_TYPE,
        STEP,
        DATASET_HASH,
    ];
}

/// What the network computes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum ModelKind {
    /// A Q network: Q(s, a) for every pixel and yaw (pre-training and fine-tuning stages).
    Policy,
    /// A reward model r(s, a) trained on human preferences (reward-modelling stage). Its
    /// output is a logit per cell and rotation, centred on its training candidates; the
    /// reward it gives is [`reward_of_logit`].
    Reward,
}

/// The reward of a reward model's logit: `2 σ(logit)`, in (0, 2). Bradley–Terry training
/// fixes only differences of logits; the exporter centres them (mean 0 over the training
/// candidates), and the factor 2 gives the average candidate the reward 1, the binary
/// reward of a success, so a policy pre-trained on binary rewards keeps the scale of its Q
/// values when it is fine-tuned on a reward model's rewards.
pub fn reward_of_logit(logit: f32) -> f32 {
    2.0 / (1.0 + (-logit).exp())
}

impl ModelKind {
    /// The metadata spelling.
    pub fn as_str(self) -> &'static str {
        match self {
            ModelKind::Policy => "policy",
            ModelKind::Reward => "reward",
        }
    }

    fn parse(s: &str) -> Option<Self> {
        match s {
            "policy" => Some(ModelKind::Policy),
            "reward" => Some(ModelKind::Reward),
            _ => None,
        }
    }
}

impl fmt::Display for ModelKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The arithmetic of the graph between its float32 input and output.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Precision {
    /// 32-bit float throughout (what training exports).
    #[default]
    Fp32,
    /// Quantised: 8-bit integer weights and activations between quantise/dequantise
    /// operators (ONNX Runtime's static quantisation, `hpsg model quantize`).
    Int8,
}

impl Precision {
    /// The metadata spelling.
    pub fn as_str(self) -> &'static str {
        match self {
            Precision::Fp32 => "fp32",
            Precision::Int8 => "int8",
        }
    }

    fn parse(s: &str) -> Option<Self> {
        match s {
            "fp32" => Some(Precision::Fp32),
            "int8" => Some(Precision::Int8),
            _ => None,
        }
    }
}

impl fmt::Display for Precision {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The reward the weights were trained with (the paper's baselines and stages).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum RewardType {
    /// Not trained (the reference model of [`crate::reference`]).
    None,
    /// 1 on grasp success, else 0 (pre-training).
    Binary,
    /// Binary, -5 on collision.
    BinaryCollision,
    /// Binary, +0.5 for a failed grasp that changed the scene.
    BinaryPush,
    /// 1 - tanh(d).
    Distance,
    /// Human preferences (the reward model itself, pairwise Bradley-Terry).
    Preference,
    /// The reward model's r(s, a) alone.
    RmOnly,
    /// Weighted success reward: r(s, a) on success, else 0 (fine-tuning).
    Wsr,
}

impl RewardType {
    /// Every value, for error messages.
    pub const ALL: [RewardType; 8] = [
        RewardType::None,
        RewardType::Binary,
        RewardType::BinaryCollision,
        RewardType::BinaryPush,
        RewardType::Distance,
        RewardType::Preference,
        RewardType::RmOnly,
        RewardType::Wsr,
    ];

    /// The metadata spelling.
    pub fn as_str(self) -> &'static str {
        match self {
            RewardType::None => "none",
            RewardType::Binary => "binary",
            RewardType::BinaryCollision => "binary_collision",
            RewardType::BinaryPush => "binary_push",
            RewardType::Distance => "distance",
            RewardType::Preference => "preference",
            RewardType::RmOnly => "rm_only",
            RewardType::Wsr => "wsr",
        }
    }

    fn parse(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|r| r.as_str() == s)
    }
}

/// Input normalisation: `x = (raw - mean) / std` per channel, with colour first scaled to
/// [0, 1] (`raw = byte / 255`) and height in metres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Normalisation {
    /// Mean of r, g, b after /255.
    pub color_mean: [f32; 3],
    /// Std of r, g, b after /255.
    pub color_std: [f32; 3],
    /// Mean height, metres.
    pub height_mean: f32,
    /// Height std, metres.
    pub height_std: f32,
}

impl Normalisation {
    /// The VPG values: ImageNet colour statistics, height mean 0.01 m, std 0.03 m.
    pub const VPG: Normalisation = Normalisation {
        color_mean: [0.485, 0.456, 0.406],
        color_std: [0.229, 0.224, 0.225],
        height_mean: 0.01,
        height_std: 0.03,
    };
}

/// Where the weights come from.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Provenance {
    /// Training run identifier.
    pub run_id: String,
    /// Reward the weights were trained with.
    pub reward_type: RewardType,
    /// Training step of the checkpoint.
    pub step: u64,
    /// Hash of the training data set, or `none`.
    pub dataset_hash: String,
}

/// A parsed, internally consistent contract (contract version 1).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ModelContract {
    /// Always [`CONTRACT_VERSION`] once parsed.
    pub version: u32,
    /// Policy or reward model.
    pub kind: ModelKind,
    /// Graph input name.
    pub input_name: String,
    /// Graph output name.
    pub output_name: String,
    /// Rotations (always [`ROTATIONS`]).
    pub rotations: usize,
    /// Heightmap side S.
    pub heightmap_size: usize,
    /// Padded side P.
    pub padded_size: usize,
    /// Output stride.
    pub output_stride: usize,
    /// Input normalisation.
    pub normalisation: Normalisation,
    /// Where the weights come from.
    pub provenance: Provenance,
    /// The graph's arithmetic (`hpsg.precision`; fp32 when absent).
    pub precision: Precision,
}

impl ModelContract {
    /// A contract with this crate's default geometry (S = 224, P = 320) and VPG
    /// normalisation; used by the reference model and as a template by exporters.
    pub fn new(kind: ModelKind, output_stride: usize, provenance: Provenance) -> Self {
        Self {
            version: CONTRACT_VERSION,
            kind,
            input_name: "heightmaps".to_owned(),
            output_name: "q".to_owned(),
            rotations: ROTATIONS,
            heightmap_size: HEIGHTMAP_SIZE,
            padded_size: default_padded_size(HEIGHTMAP_SIZE),
            output_stride,
            normalisation: Normalisation::VPG,
            provenance,
            precision: Precision::Fp32,
        }
    }

    /// `[rotations, 4, P, P]`.
    pub fn input_shape(&self) -> [usize; 4] {
        [self.rotations, INPUT_CHANNELS, self.padded_size, self.padded_size]
    }

    /// `[rotations, 1, P/stride, P/stride]`.
    pub fn output_shape(&self) -> [usize; 4] {
        let l = self.output_side();
        [self.rotations, 1, l, l]
    }

    /// Side of the model's output map, `P / stride`.
    pub fn output_side(&self) -> usize {
        self.padded_size / self.output_stride.max(1)
    }

    /// Padding on each side of the heightmap, `(P - S) / 2`.
    pub fn pad(&self) -> usize {
        self.padded_size.saturating_sub(self.heightmap_size) / 2
    }

    /// The metadata entries that encode this contract: [`keys::ALL`] in order, then
    /// `hpsg.precision` unless it is fp32 (absent means fp32, so an fp32 export is the
    /// same file as before the key existed).
    pub fn to_metadata(&self) -> Vec<(String, String)> {
        let n = &self.normalisation;
        let p = &self.provenance;
        let shape = |s: [usize; 4]| format!("{},{},{},{}", s[0], s[1], s[2], s[3]);
        let floats = |v: &[f32]| v.iter().map(|x| format!("{x}")).collect::<Vec<_>>().join(",");
        let values = [
            self.version.to_string(),
            self.kind.as_str().to_owned(),
            self.input_name.clone(),
            shape(self.input_shape()),
            CHANNEL_ORDER.to_owned(),
            self.output_name.clone(),
            shape(self.output_shape()),
            self.rotations.to_string(),
            self.heightmap_size.to_string(),
            self.padded_size.to_string(),
            self.output_stride.to_string(),
            floats(&n.color_mean),
            floats(&n.color_std),
            format!("{}", n.height_mean),
            format!("{}", n.height_std),
            p.run_id.clone(),
            p.reward_type.as_str().to_owned(),
            p.step.to_string(),
            p.dataset_hash.clone(),
        ];
        let mut entries: Vec<_> = keys::ALL.iter().zip(values).map(|(k, v)| ((*k).to_owned(), v)).collect();
        if self.precision != Precision::Fp32 {
            entries.push((keys::PRECISION.to_owned(), self.precision.as_str().to_owned()));
        }
        entries
    }

    /// Parses and checks the metadata entries of a model (rules 2 and 3 of the module docs).
    /// Entries outside `hpsg.` are ignored here.
    pub fn from_metadata(entries: &[(String, String)]) -> Result<Self, ContractViolation> {
        let mut map: BTreeMap<&str, &str> = BTreeMap::new();
        for (k, v) in entries {
            if !k.starts_with(keys::PREFIX) {
                continue;
            }
            if !keys::ALL.contains(&k.as_str()) && !keys::OPTIONAL.contains(&k.as_str()) {
                return Err(ContractViolation::new(
                    Rule::MetadataKnownKeys,
                    format!(
                        "unknown contract metadata key `{k}` (contract v{CONTRACT_VERSION} knows: {}, {})",
                        keys::ALL.join(", "),
                        keys::OPTIONAL.join(", ")
                    ),
                ));
            }
            if map.insert(k.as_str(), v.as_str()).is_some() {
                return Err(ContractViolation::new(
                    Rule::MetadataValid,
                    format!("metadata key `{k}` appears more than once"),
                ));
            }
        }
        let get = |key: &'static str| -> Result<&str, ContractViolation> {
            map.get(key).copied().ok_or_else(|| {
                ContractViolation::new(Rule::MetadataPresent, format!("required metadata key `{key}` is missing"))
            })
        };

        // The version decides how to read everything else, so it goes first.
        let version_str = get(keys::CONTRACT_VERSION)?;
        let version: u32 = parse_int(keys::CONTRACT_VERSION, version_str)?;
        if version != CONTRACT_VERSION {
            return Err(ContractViolation::new(
                Rule::ContractVersion,
                format!(
                    "`{}` is {version}, this build understands only version {CONTRACT_VERSION}",
                    keys::CONTRACT_VERSION
                ),
            ));
        }
        // Presence of every key before any value check, so a model missing several keys
        // gets the "missing" message rather than an unrelated consistency error.
        for key in keys::ALL {
            get(key)?;
        }

        let kind_str = get(keys::KIND)?;
        let kind =
            ModelKind::parse(kind_str).ok_or_else(|| invalid(keys::KIND, kind_str, "expected `policy` or `reward`"))?;
        let input_name = non_empty(keys::INPUT_NAME, get(keys::INPUT_NAME)?)?;
        let output_name = non_empty(keys::OUTPUT_NAME, get(keys::OUTPUT_NAME)?)?;
        let channels = get(keys::INPUT_CHANNELS)?;
        if channels.replace(' ', "") != CHANNEL_ORDER {
            return Err(invalid(keys::INPUT_CHANNELS, channels, &format!("contract v1 requires `{CHANNEL_ORDER}`")));
        }
        let rotations: usize = parse_int(keys::ROTATIONS, get(keys::ROTATIONS)?)?;
        let heightmap_size: usize = parse_int(keys::HEIGHTMAP_SIZE, get(keys::HEIGHTMAP_SIZE)?)?;
        let padded_size: usize = parse_int(keys::PADDED_SIZE, get(keys::PADDED_SIZE)?)?;
        let output_stride: usize = parse_int(keys::OUTPUT_STRIDE, get(keys::OUTPUT_STRIDE)?)?;
        let input_shape = parse_shape(keys::INPUT_SHAPE, get(keys::INPUT_SHAPE)?)?;
        let output_shape = parse_shape(keys::OUTPUT_SHAPE, get(keys::OUTPUT_SHAPE)?)?;
        let color_mean = parse_floats3(keys::COLOR_MEAN, get(keys::COLOR_MEAN)?)?;
        let color_std = parse_floats3(keys::COLOR_STD, get(keys::COLOR_STD)?)?;
        let height_mean = parse_float(keys::HEIGHT_MEAN, get(keys::HEIGHT_MEAN)?)?;
        let height_std = parse_float(keys::HEIGHT_STD, get(keys::HEIGHT_STD)?)?;
        let run_id = non_empty(keys::RUN_ID, get(keys::RUN_ID)?)?;
        let reward_str = get(keys::REWARD_TYPE)?;
        let reward_type = RewardType::parse(reward_str).ok_or_else(|| {
            let all: Vec<_> = RewardType::ALL.iter().map(|r| r.as_str()).collect();
            invalid(keys::REWARD_TYPE, reward_str, &format!("expected one of {}", all.join(", ")))
        })?;
        let step: u64 = parse_int(keys::STEP, get(keys::STEP)?)?;
        let dataset_hash = non_empty(keys::DATASET_HASH, get(keys::DATASET_HASH)?)?;
        let precision = match map.get(keys::PRECISION) {
            None => Precision::Fp32,
            Some(v) => Precision::parse(v).ok_or_else(|| invalid(keys::PRECISION, v, "expected `fp32` or `int8`"))?,
        };

        let contract = ModelContract {
            version,
            kind,
            input_name,
            output_name,
            rotations,
            heightmap_size,
            padded_size,
            output_stride,
            normalisation: Normalisation { color_mean, color_std, height_mean, height_std },
            provenance: Provenance { run_id, reward_type, step, dataset_hash },
            precision,
        };
        contract.check_consistency()?;
        if input_shape != contract.input_shape() {
            return Err(ContractViolation::new(
                Rule::Shape,
                format!(
                    "`{}` is {input_shape:?} but rotations/padded size give {:?} ([rotations, 4, P, P])",
                    keys::INPUT_SHAPE,
                    contract.input_shape()
                ),
            ));
        }
        if output_shape != contract.output_shape() {
            return Err(ContractViolation::new(
                Rule::Shape,
                format!(
                    "`{}` is {output_shape:?} but rotations/padded size/stride give {:?} ([rotations, 1, P/stride, P/stride])",
                    keys::OUTPUT_SHAPE,
                    contract.output_shape()
                ),
            ));
        }
        Ok(contract)
    }

    /// Rule 3 of the module docs: rotations, geometry, normalisation.
    pub fn check_consistency(&self) -> Result<(), ContractViolation> {
        if self.rotations != ROTATIONS {
            return Err(ContractViolation::new(
                Rule::Rotations,
                format!(
                    "`{}` is {}, contract v1 requires {ROTATIONS} (22.5 deg yaw bins)",
                    keys::ROTATIONS,
                    self.rotations
                ),
            ));
        }
        let (s, p, st) = (self.heightmap_size, self.padded_size, self.output_stride);
        let geometry = |msg: String| Err(ContractViolation::new(Rule::Geometry, msg));
        if s != HEIGHTMAP_SIZE {
            return geometry(format!(
                "`{}` is {s}, the cell's heightmap is {HEIGHTMAP_SIZE}x{HEIGHTMAP_SIZE}",
                keys::HEIGHTMAP_SIZE
            ));
        }
        if p < min_padded_size(s) {
            return geometry(format!(
                "`{}` is {p}, at least {} is needed so that every heightmap pixel stays inside the frame under rotation (S*sqrt(2)+2)",
                keys::PADDED_SIZE,
                min_padded_size(s)
            ));
        }
        if p % 2 != 0 || (p - s) % 2 != 0 {
            return geometry(format!(
                "`{}` is {p}: P and P - S must be even (symmetric padding, rotation centre on a pixel)",
                keys::PADDED_SIZE
            ));
        }
        if st == 0 || p % st != 0 {
            return geometry(format!("`{}` is {st}, it must divide the padded size {p}", keys::OUTPUT_STRIDE));
        }
        if p / st < 2 {
            return geometry(format!(
                "`{}` is {st}: the output map P/stride must be at least 2x2",
                keys::OUTPUT_STRIDE
            ));
        }
        let n = &self.normalisation;
        for (i, (&m, &sd)) in n.color_mean.iter().zip(&n.color_std).enumerate() {
            check_norm(keys::COLOR_MEAN, keys::COLOR_STD, i, m, sd)?;
        }
        check_norm(keys::HEIGHT_MEAN, keys::HEIGHT_STD, 0, n.height_mean, n.height_std)?;
        Ok(())
    }
}

/// Smallest padded size that keeps every rotated heightmap pixel inside the frame:
/// corner pixels lie `S/2 * sqrt(2)` from the centre pixel `P/2`, and bilinear sampling
/// needs one more pixel of margin on each side.
pub fn min_padded_size(heightmap_size: usize) -> usize {
    ((heightmap_size as f64) * std::f64::consts::SQRT_2).ceil() as usize + 2
}

/// The default padded size: the smallest multiple of 32 that is at least
/// [`min_padded_size`] (VPG rounds the diagonal up to a multiple of 32 so that any
/// stride up to 32 divides it). 224 gives 320.
pub fn default_padded_size(heightmap_size: usize) -> usize {
    min_padded_size(heightmap_size).div_ceil(32) * 32
}

fn check_norm(mean_key: &str, std_key: &str, i: usize, mean: f32, std: f32) -> Result<(), ContractViolation> {
    if !mean.is_finite() {
        return Err(ContractViolation::new(
            Rule::Normalisation,
            format!("`{mean_key}`[{i}] is {mean}, it must be finite"),
        ));
    }
    if !(std.is_finite() && std > 0.0) {
        return Err(ContractViolation::new(
            Rule::Normalisation,
            format!("`{std_key}`[{i}] is {std}, it must be finite and > 0"),
        ));
    }
    Ok(())
}

fn invalid(key: &str, value: &str, why: &str) -> ContractViolation {
    ContractViolation::new(Rule::MetadataValid, format!("metadata `{key}` = {value:?} is invalid: {why}"))
}

fn non_empty(key: &str, value: &str) -> Result<String, ContractViolation> {
    if value.trim().is_empty() { Err(invalid(key, value, "must not be empty")) } else { Ok(value.to_owned()) }
}

fn parse_int<T: std::str::FromStr>(key: &str, value: &str) -> Result<T, ContractViolation> {
    value.trim().parse().map_err(|_| invalid(key, value, "expected a non-negative integer"))
}

fn parse_float(key: &str, value: &str) -> Result<f32, ContractViolation> {
    value.trim().parse().map_err(|_| invalid(key, value, "expected a number"))
}

fn parse_floats3(key: &str, value: &str) -> Result<[f32; 3], ContractViolation> {
    let parts: Vec<&str> = value.split(',').collect();
    if parts.len() != 3 {
        return Err(invalid(key, value, "expected 3 comma-separated numbers (r,g,b)"));
    }
    let mut out = [0.0; 3];
    for (o, p) in out.iter_mut().zip(parts) {
        *o = parse_float(key, p)?;
    }
    Ok(out)
}

fn parse_shape(key: &str, value: &str) -> Result<[usize; 4], ContractViolation> {
    let parts: Vec<&str> = value.split(',').collect();
    if parts.len() != 4 {
        return Err(ContractViolation::new(
            Rule::Rank,
            format!("metadata `{key}` = {value:?} has {} dimensions, the contract requires rank 4 (NCHW)", parts.len()),
        ));
    }
    let mut out = [0; 4];
    for (o, p) in out.iter_mut().zip(parts) {
        *o = parse_int(key, p)?;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> ModelContract {
        ModelContract::new(
            ModelKind::Policy,
            8,
            Provenance {
                run_id: "unit".into(),
                reward_type: RewardType::Binary,
                step: 20_000,
                dataset_hash: "none".into(),
            },
        )
    }

    #[test]
    fn metadata_round_trip() {
        let c = sample();
        let md = c.to_metadata();
        assert_eq!(md.len(), keys::ALL.len());
        assert_eq!(ModelContract::from_metadata(&md).unwrap(), c);
        let int8 = ModelContract { precision: Precision::Int8, ..sample() };
        assert_eq!(int8.to_metadata().len(), keys::ALL.len() + 1);
        assert_eq!(ModelContract::from_metadata(&int8.to_metadata()).unwrap(), int8);
    }

    #[test]
    fn precision_is_optional_and_fp32_when_absent() {
        let md = sample().to_metadata();
        assert!(md.iter().all(|(k, _)| k != keys::PRECISION));
        assert_eq!(ModelContract::from_metadata(&md).unwrap().precision, Precision::Fp32);
        let with_precision = |v: &str| {
            let mut md = sample().to_metadata();
            md.push((keys::PRECISION.to_owned(), v.to_owned()));
            md
        };
        assert_eq!(ModelContract::from_metadata(&with_precision("fp32")).unwrap().precision, Precision::Fp32);
        assert_eq!(ModelContract::from_metadata(&with_precision("int8")).unwrap().precision, Precision::Int8);
        let err = ModelContract::from_metadata(&with_precision("fp16")).unwrap_err();
        assert_eq!(err.rule, Rule::MetadataValid);
        assert!(err.detail.contains(keys::PRECISION) && err.detail.contains("fp16"), "{err}");
    }

    #[test]
    fn default_geometry_is_vpg_like() {
        assert_eq!(min_padded_size(224), 319);
        assert_eq!(default_padded_size(224), 320);
        let c = sample();
        assert_eq!(c.input_shape(), [8, 4, 320, 320]);
        assert_eq!(c.output_shape(), [8, 1, 40, 40]);
        assert_eq!(c.pad(), 48);
    }

    fn with(key: &str, value: &str) -> Vec<(String, String)> {
        let mut md = sample().to_metadata();
        for e in &mut md {
            if e.0 == key {
                e.1 = value.to_owned();
            }
        }
        md
    }

    #[test]
    fn each_metadata_rule_is_named() {
        let cases: &[(&str, &str, Rule)] = &[
            (keys::CONTRACT_VERSION, "2", Rule::ContractVersion),
            (keys::CONTRACT_VERSION, "one", Rule::MetadataValid),
            (keys::KIND, "critic", Rule::MetadataValid),
            (keys::ROTATIONS, "16", Rule::Rotations),
            (keys::PADDED_SIZE, "256", Rule::Geometry),
            (keys::PADDED_SIZE, "321", Rule::Geometry),
            (keys::OUTPUT_STRIDE, "7", Rule::Geometry),
            (keys::HEIGHTMAP_SIZE, "112", Rule::Geometry),
            (keys::COLOR_STD, "0.2,0,0.2", Rule::Normalisation),
            (keys::HEIGHT_STD, "NaN", Rule::Normalisation),
            (keys::COLOR_MEAN, "0.5,0.5", Rule::MetadataValid),
            (keys::INPUT_SHAPE, "8,4,320", Rule::Rank),
            (keys::INPUT_SHAPE, "8,3,320,320", Rule::Shape),
            (keys::OUTPUT_SHAPE, "8,1,80,80", Rule::Shape),
            (keys::INPUT_CHANNELS, "height,r,g,b", Rule::MetadataValid),
            (keys::REWARD_TYPE, "sparse", Rule::MetadataValid),
            (keys::RUN_ID, " ", Rule::MetadataValid),
        ];
        for (key, value, rule) in cases {
            let err = ModelContract::from_metadata(&with(key, value)).unwrap_err();
            assert_eq!(err.rule, *rule, "{key}={value}: {err}");
            assert!(err.to_string().contains(key), "message names the key: {err}");
        }
    }

    #[test]
    fn missing_and_unknown_keys() {
        let mut md = sample().to_metadata();
        md.retain(|(k, _)| k != keys::OUTPUT_STRIDE);
        let err = ModelContract::from_metadata(&md).unwrap_err();
        assert_eq!(err.rule, Rule::MetadataPresent);
        assert!(err.detail.contains(keys::OUTPUT_STRIDE));

        let mut md = sample().to_metadata();
        md.push(("hpsg.output_strid".into(), "8".into()));
        assert_eq!(ModelContract::from_metadata(&md).unwrap_err().rule, Rule::MetadataKnownKeys);

        let mut md = sample().to_metadata();
        md.push(("exporter.note".into(), "ignored".into()));
        assert!(ModelContract::from_metadata(&md).is_ok());

        let mut md = sample().to_metadata();
        md.push((keys::KIND.into(), "policy".into()));
        assert_eq!(ModelContract::from_metadata(&md).unwrap_err().rule, Rule::MetadataValid);

        assert_eq!(ModelContract::from_metadata(&[]).unwrap_err().rule, Rule::MetadataPresent);
    }
}
