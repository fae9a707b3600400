//! What the learners feed the network for a batch of (state, action) pairs: for each
//! pair, the executed rotation's pre-processed image (or a window of it) and the weights
//! of the four bilinear taps that turn the network's output into the value of that action.
//! One implementation, used by the DQN learner ([`crate::dqn`]) and the reward-model
//! trainer ([`crate::reward_model`]), so a reward and a Q value are read from the output
//! exactly as the cell's post-processing reads them.
//!
//! ```text
//! heightmap ──Preprocessor──► 8 rotations [8][4][P][P] ──window around a's taps──► image [4][w·stride]²
//!                                                                   tap weights ─► w [cells]
//! value(s, a) = Σ_cells net(image) · w
//! ```
//!
//! A net without batch norm is local, so a window as large as its receptive field around
//! the taps gives the value of the full image (`tests/learn_crop.rs`); a window as large as
//! the map is the full image.

use burn::tensor::{Device, Tensor, TensorData};
use hpsg_calib::heightmap::Heightmap;
use hpsg_models::contract::{INPUT_CHANNELS, Normalisation};
use hpsg_models::postprocess::Postprocessor;
use hpsg_models::preprocess::Preprocessor;
use hpsg_models::rotation::RotationFrame;
use hpsg_models::select::GraspAction;

use crate::error::TrainError;
use crate::net::{QNet, QNetConfig};

/// The output cells fed for each action: a `cells x cells` window of the `side x side`
/// output map (the whole map when `cells == side`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LearnWindow {
    /// Output side L.
    pub side: usize,
    /// Window side, cells.
    pub cells: usize,
    /// Cells kept on each side of the taps.
    pub margin: usize,
}

impl LearnWindow {
    /// The whole output map of a `padded`-pixel image.
    pub fn full(padded: usize, stride: usize) -> Self {
        let side = padded / stride;
        Self { side, cells: side, margin: 0 }
    }

    /// The smallest window whose value equals the full image's for a net of shape `net`
    /// without batch norm: half the receptive field in cells, plus one for the offset of a
    /// cell's centre, on each side of the (at most 2 x 2) taps.
    pub fn receptive(padded: usize, net: &QNetConfig) -> Self {
        let side = padded / net.output_stride;
        let margin = net.receptive_field().div_ceil(2 * net.output_stride) + 1;
        Self { side, cells: (2 + 2 * margin).min(side), margin }
    }

    /// Whether this is the whole map.
    pub fn is_full(&self) -> bool {
        self.cells == self.side
    }

    /// Top-left cell of the window holding `taps` (row, col, weight) with `margin` cells
    /// around them, clamped to the map (where the map's edge is the window's, the
    /// convolutions see the same zero padding as on the full image).
    pub fn origin(&self, taps: &[(usize, usize, f32)]) -> (usize, usize) {
        let lo = |f: fn(&(usize, usize, f32)) -> usize| taps.iter().map(f).min().unwrap_or(0);
        let clamp = |v: usize| v.saturating_sub(self.margin).min(self.side - self.cells);
        (clamp(lo(|t| t.0)), clamp(lo(|t| t.1)))
    }
}

/// A batch of action images and tap weights under construction (buffers reused).
#[derive(Debug)]
pub struct ActionImages {
    pre: Preprocessor,
    post: Postprocessor,
    stride: usize,
    window: LearnWindow,
    input: Vec<f32>,
    images: Vec<f32>,
    weights: Vec<f32>,
    /// Per action: the rotation and the window's origin (row, col) in output cells.
    placed: Vec<(usize, usize, usize)>,
    loaded: bool,
}

impl ActionImages {
    /// A builder for heightmaps of `frame`, a net of output stride `stride`, feeding `window`.
    pub fn new(frame: RotationFrame, stride: usize, window: LearnWindow) -> Result<Self, TrainError> {
        let post =
            Postprocessor::new(frame.clone(), stride).map_err(|v| TrainError::Config(format!("geometry: {v}")))?;
        let pre = Preprocessor::new(frame, &Normalisation::VPG);
        Ok(Self {
            input: vec![0.0; pre.input_len()],
            pre,
            post,
            stride,
            window,
            images: Vec::new(),
            weights: Vec::new(),
            placed: Vec::new(),
            loaded: false,
        })
    }

    /// The window fed per action.
    pub fn window(&self) -> LearnWindow {
        self.window
    }

    /// The post-processing whose taps the weights are.
    pub fn postprocessor(&self) -> &Postprocessor {
        &self.post
    }

    /// Actions in the batch.
    pub fn len(&self) -> usize {
        self.placed.len()
    }

    /// Whether the batch is empty.
    pub fn is_empty(&self) -> bool {
        self.placed.is_empty()
    }

    /// Rotation and window origin of each action, in push order.
    pub fn placed(&self) -> &[(usize, usize, usize)] {
        &self.placed
    }

    /// Empties the batch (keeps the buffers).
    pub fn clear(&mut self) {
        self.images.clear();
        self.weights.clear();
        self.placed.clear();
    }

    /// Pre-processes `hm` into its 8 rotations; the next [`Self::push_action`] calls take
    /// their images from it.
    pub fn load_state(&mut self, hm: &Heightmap) -> Result<(), TrainError> {
        self.pre.process(hm, &mut self.input)?;
        self.loaded = true;
        Ok(())
    }

    /// Appends the image of `a` in the loaded state and its tap weights.
    pub fn push_action(&mut self, a: GraspAction) -> Result<(), TrainError> {
        if !self.loaded {
            return Err(TrainError::Config("an action was pushed before its state was loaded".into()));
        }
        let p = self.pre.frame().padded_size();
        let (stride, l) = (self.stride, self.window.side);
        let image = INPUT_CHANNELS * p * p;
        let taps = self
            .post
            .taps(a.rotation, a.row, a.col)
            .ok_or_else(|| TrainError::Config(format!("action {a:?} outside the Q maps")))?;
        // Taps index the [8][L][L] output; keep this rotation's (row, col) cells.
        let cells: Vec<(usize, usize, f32)> =
            taps.into_iter().map(|(idx, w)| ((idx % (l * l)) / l, idx % l, w)).collect();
        let (r0, c0) = self.window.origin(&cells);
        let side = self.window.cells * stride;
        let rot = &self.input[a.rotation * image..(a.rotation + 1) * image];
        for ch in 0..INPUT_CHANNELS {
            for y in r0 * stride..r0 * stride + side {
                let row = ch * p * p + y * p + c0 * stride;
                self.images.extend_from_slice(&rot[row..row + side]);
            }
        }
        let n = self.window.cells;
        let at = self.weights.len();
        self.weights.resize(at + n * n, 0.0);
        for (i, j, w) in cells {
            self.weights[at + (i - r0) * n + (j - c0)] += w;
        }
        self.placed.push((a.rotation, r0, c0));
        Ok(())
    }

    /// Loads `hm` and pushes `a` (one action per state, as the DQN learner does).
    pub fn push(&mut self, hm: &Heightmap, a: GraspAction) -> Result<(), TrainError> {
        self.load_state(hm)?;
        self.push_action(a)
    }

    /// The batch as tensors on `device`: images `[n, 4, side, side]` and tap weights
    /// `[n, cells²]`.
    pub fn tensors(&self, device: &Device) -> (Tensor<4>, Tensor<2>) {
        let (n, side, cells) = (self.len(), self.window.cells * self.stride, self.window.cells * self.window.cells);
        let x = Tensor::<4>::from_data(TensorData::new(self.images.clone(), [n, INPUT_CHANNELS, side, side]), device);
        let w = Tensor::<2>::from_data(TensorData::new(self.weights.clone(), [n, cells]), device);
        (x, w)
    }
}

/// The network's output on a batch (`[n, cells²]`) and each action's value (`[n]`).
pub fn forward_values(net: &QNet, x: Tensor<4>, w: Tensor<2>) -> (Tensor<2>, Tensor<1>) {
    let [n, cells] = w.dims();
    let out = net.forward(x).reshape([n, cells]);
    let values = (out.clone() * w).sum_dim(1).reshape([n]);
    (out, values)
}
