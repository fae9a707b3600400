//! Post-processing: the network's `[8, 1, L, L]` output (`L = P / stride`) → Q maps
//! `[8][S][S]` in the heightmap frame, masked.
//!
//! The paper's three steps — rotate each map back, upsample by the output stride
//! (bilinear), crop the padding — are done as **one** precomputed sampling map per
//! rotation, so every Q value is interpolated once rather than twice:
//!
//! 1. crop: heightmap cell `(row, col)` is padded-frame point `p = (col + pad, row + pad)`;
//! 2. rotate back: it appears in rotated frame `i` at `q = c + R(-theta_i)(p - c)`
//!    ([`crate::rotation::RotationFrame::padded_to_rotated`]);
//! 3. upsample: the bilinear upsampling of the `L x L` output to `P x P` is evaluated at
//!    `q` directly, with the half-pixel convention of PyTorch's
//!    `Upsample(mode="bilinear", align_corners=False)`: output coordinate `u` reads input
//!    coordinate `(u + 0.5) / stride - 0.5`, clamped to `[0, L - 1]` (edge values repeat).
//!
//! This is exactly "bilinear upsample, then sample the upsampled map at the rotated-back
//! position" — without the second interpolation an explicit rotate-after-upsample would
//! add. Because each output value is a fixed 4-tap weighted sum of network outputs,
//! training can back-propagate through it with [`Postprocessor::taps`].
//!
//! Masking: a cell is [`MASKED`] when the heightmap has no valid depth there, or when the
//! workspace mask (default: everything allowed) excludes it. Masked cells can never be
//! selected.
//!
//! # The argmax without the maps
//!
//! The greedy path needs only the best action ([`Postprocessor::best`]), and a bilinear
//! value never exceeds the largest of its four taps. So the cells are grouped once by the
//! 2 x 2 window of network outputs they interpolate (per rotation), each window's bound is
//! the max of its four outputs (12,800 values, not 401,408), and windows are searched in
//! descending order of bound until the next bound is below the best value found: every
//! cell left out is then strictly worse, so the result (ties to the lowest flat index
//! included) is exactly the argmax of the maps [`Postprocessor::run`] writes. Should more
//! than [`SEARCHED_WINDOWS`] windows be needed (most of the maps masked, or flat), the
//! rest is evaluated in full.

use crate::contract::{ModelContract, ROTATIONS};
use crate::error::{ContractViolation, ModelError, Rule};
use crate::qmaps::{MASKED, QMaps};
use crate::rotation::RotationFrame;
use crate::select::{GraspAction, ScoredAction};

/// One precomputed bilinear sample of the post-processing map.
#[derive(Debug, Clone, Copy)]
struct PostTap {
    /// Index of the top-left tap in the `[8][L][L]` network output.
    base: u32,
    /// Fractional x offset in [0, 1].
    fx: f32,
    /// Fractional y offset in [0, 1].
    fy: f32,
}

/// Windows [`Postprocessor::best`] visits in order of bound before it evaluates the rest
/// in full.
pub const SEARCHED_WINDOWS: usize = 256;

/// Turns network outputs into masked Q maps. See the module docs.
#[derive(Debug, Clone)]
pub struct Postprocessor {
    frame: RotationFrame,
    stride: usize,
    side: usize,
    taps: Vec<PostTap>,
    workspace: Vec<bool>,
    /// Per-call scratch: `valid && workspace`, kept to avoid an allocation per call.
    mask: Vec<bool>,
    /// The cells of each network-output window: per rotation `i` and window `w = y0 * L +
    /// x0`, `cells[starts[i * L * L + w]..starts[i * L * L + w + 1]]` (flat `row * S +
    /// col` within the rotation, ascending).
    cells: Vec<u32>,
    starts: Vec<u32>,
    /// Scratch of [`Self::best`]: `(bound, rotation * L * L + window)` per window.
    bounds: Vec<(f32, u32)>,
}

impl Postprocessor {
    /// Builds the maps for a frame and an output stride (`P % stride == 0`, `P/stride >= 2`).
    pub fn new(frame: RotationFrame, stride: usize) -> Result<Self, ContractViolation> {
        let p = frame.padded_size();
        if stride == 0 || !p.is_multiple_of(stride) || p / stride < 2 {
            return Err(ContractViolation::new(
                Rule::Geometry,
                format!("output stride {stride} must divide the padded size {p} and leave at least 2x2 outputs"),
            ));
        }
        let s = frame.heightmap_size();
        let l = p / stride;
        let max = (l - 1) as f64;
        let mut taps = Vec::with_capacity(ROTATIONS * s * s);
        for i in 0..ROTATIONS {
            for row in 0..s {
                for col in 0..s {
                    let (px, py) = frame.cell_to_padded(row, col);
                    let (qx, qy) = frame.padded_to_rotated(i, px, py);
                    let u = ((qx + 0.5) / stride as f64 - 0.5).clamp(0.0, max);
                    let v = ((qy + 0.5) / stride as f64 - 0.5).clamp(0.0, max);
                    // x0 <= L - 2 so that x0 + 1 is a valid tap; at the clamp edge fx = 1.
                    let x0 = (u.floor() as usize).min(l - 2);
                    let y0 = (v.floor() as usize).min(l - 2);
                    taps.push(PostTap {
                        base: ((i * l + y0) * l + x0) as u32,
                        fx: (u - x0 as f64) as f32,
                        fy: (v - y0 as f64) as f32,
                    });
                }
            }
        }
        let (cells, starts) = group_by_window(&taps, s * s, l);
        Ok(Self {
            frame,
            stride,
            side: l,
            taps,
            workspace: vec![true; s * s],
            mask: vec![true; s * s],
            cells,
            starts,
            bounds: Vec::with_capacity(ROTATIONS * l * l),
        })
    }

    /// The post-processor of a (validated) contract.
    pub fn from_contract(contract: &ModelContract) -> Result<Self, ContractViolation> {
        Self::new(RotationFrame::from_contract(contract)?, contract.output_stride)
    }

    /// The frame geometry.
    pub fn frame(&self) -> &RotationFrame {
        &self.frame
    }

    /// Output stride.
    pub fn stride(&self) -> usize {
        self.stride
    }

    /// Elements of the network output, `8 * L * L`.
    pub fn raw_len(&self) -> usize {
        ROTATIONS * self.side * self.side
    }

    /// Restricts grasps to the cells where `mask` is true (`S * S`, row-major), e.g. the
    /// calibrated reachable part of the workspace. Set once; the default allows all cells.
    pub fn set_workspace_mask(&mut self, mask: &[bool]) -> Result<(), ModelError> {
        let s = self.frame.heightmap_size();
        if mask.len() != s * s {
            return Err(ModelError::WorkspaceMask { found: mask.len(), expected: s * s, size: s });
        }
        self.workspace.copy_from_slice(mask);
        Ok(())
    }

    /// The workspace mask in force.
    pub fn workspace_mask(&self) -> &[bool] {
        &self.workspace
    }

    /// Fills `out` from the network output `raw` (`[8][L][L]`), masking cells where
    /// `valid` (the heightmap's validity, `S * S`) or the workspace mask is false.
    /// Allocation-free.
    pub fn run(&mut self, raw: &[f32], valid: &[bool], out: &mut QMaps) -> Result<(), ModelError> {
        let n = self.check(raw, valid, Some(out.size()))?;
        let l = self.side;
        for (taps, q) in self.taps.chunks_exact(n).zip(out.as_mut_slice().chunks_exact_mut(n)) {
            for ((t, q), &keep) in taps.iter().zip(q.iter_mut()).zip(&self.mask) {
                *q = if keep { bilinear(raw, t, l) } else { MASKED };
            }
        }
        Ok(())
    }

    /// The highest-Q unmasked action of the maps [`Self::run`] would write, without
    /// writing them (see "The argmax without the maps" in the module docs): the same taps,
    /// the same masks, the same tie rule as [`crate::select::argmax`] (lowest flat index;
    /// masked and NaN cells never win). `Ok(None)` when every cell is masked.
    /// Allocation-free.
    pub fn best(&mut self, raw: &[f32], valid: &[bool]) -> Result<Option<ScoredAction>, ModelError> {
        let n = self.check(raw, valid, None)?;
        let (s, l) = (self.frame.heightmap_size(), self.side);
        let ll = l * l;
        self.bounds.clear();
        for w in 0..ROTATIONS * ll {
            // `w` is also the window's top-left output index (`rotation * L * L + y0 * L + x0`).
            let (y0, x0) = ((w % ll) / l, w % l);
            if y0 + 1 < l && x0 + 1 < l && self.starts[w] < self.starts[w + 1] {
                let m = raw[w].max(raw[w + 1]).max(raw[w + l]).max(raw[w + l + 1]);
                // NaN-only windows have no candidate (NaN never wins).
                if !m.is_nan() {
                    self.bounds.push((m, w as u32));
                }
            }
        }
        let by_bound = |a: &(f32, u32), b: &(f32, u32)| b.0.total_cmp(&a.0);
        let k = SEARCHED_WINDOWS.min(self.bounds.len());
        if k < self.bounds.len() {
            self.bounds.select_nth_unstable_by(k, by_bound);
        }
        self.bounds[..k].sort_unstable_by(by_bound);
        let (head, rest) = self.bounds.split_at(k);
        // The largest bound among the windows not in the head.
        let rest_bound = rest.iter().fold(f32::NEG_INFINITY, |m, w| m.max(w.0));
        let mut best = Best::default();
        for &(bound, w) in head.iter() {
            if bound < best.q {
                return Ok(best.action(n, s));
            }
            self.window(raw, w as usize, n, &mut best);
        }
        if rest_bound >= best.q {
            for &(_, w) in rest.iter() {
                self.window(raw, w as usize, n, &mut best);
            }
        }
        Ok(best.action(n, s))
    }

    /// Evaluates the unmasked cells of one window (index `rotation * L * L + window`).
    fn window(&self, raw: &[f32], w: usize, n: usize, best: &mut Best) {
        let rotation = w / (self.side * self.side);
        let cells = &self.cells[self.starts[w] as usize..self.starts[w + 1] as usize];
        for &cell in cells {
            let cell = cell as usize;
            if self.mask[cell] {
                best.offer(rotation * n + cell, bilinear(raw, &self.taps[rotation * n + cell], self.side));
            }
        }
    }

    /// Checks the buffer sizes and refreshes the combined mask; returns `S * S`.
    fn check(&mut self, raw: &[f32], valid: &[bool], maps_side: Option<usize>) -> Result<usize, ModelError> {
        let s = self.frame.heightmap_size();
        let n = s * s;
        if raw.len() != self.raw_len() {
            return Err(ModelError::Config(format!(
                "network output has {} values, the contract's [8,1,L,L] has {}",
                raw.len(),
                self.raw_len()
            )));
        }
        if valid.len() != n || maps_side.is_some_and(|side| side != s) {
            return Err(ModelError::Config(format!(
                "validity mask has {} cells and Q maps side {}, expected {n} cells and side {s}",
                valid.len(),
                maps_side.unwrap_or(s)
            )));
        }
        for ((m, &v), &w) in self.mask.iter_mut().zip(valid).zip(&self.workspace) {
            *m = v && w;
        }
        Ok(n)
    }

    /// The four network-output indices and weights whose weighted sum is
    /// `Q[rotation][row][col]` (before masking) — what training differentiates through.
    /// `None` outside the maps.
    pub fn taps(&self, rotation: usize, row: usize, col: usize) -> Option<[(usize, f32); 4]> {
        let s = self.frame.heightmap_size();
        if rotation >= ROTATIONS || row >= s || col >= s {
            return None;
        }
        let t = self.taps[(rotation * s + row) * s + col];
        let (b, l) = (t.base as usize, self.side);
        Some([
            (b, (1.0 - t.fx) * (1.0 - t.fy)),
            (b + 1, t.fx * (1.0 - t.fy)),
            (b + l, (1.0 - t.fx) * t.fy),
            (b + l + 1, t.fx * t.fy),
        ])
    }
}

/// The best cell seen so far: highest value, then lowest flat index.
#[derive(Debug, Clone, Copy)]
struct Best {
    q: f32,
    flat: usize,
}

impl Default for Best {
    fn default() -> Self {
        Self { q: f32::NEG_INFINITY, flat: usize::MAX }
    }
}

impl Best {
    /// NaN and -inf never win; equal values go to the lower flat index.
    #[inline(always)]
    fn offer(&mut self, flat: usize, q: f32) {
        if q > self.q || (q == self.q && q > f32::NEG_INFINITY && flat < self.flat) {
            *self = Self { q, flat };
        }
    }

    fn action(self, n: usize, s: usize) -> Option<ScoredAction> {
        (self.flat != usize::MAX).then(|| ScoredAction {
            action: GraspAction { rotation: self.flat / n, row: (self.flat % n) / s, col: self.flat % s },
            q: self.q,
        })
    }
}

/// Groups the cells of each rotation by the network-output window their tap starts at:
/// `(cells, starts)` as [`Postprocessor`] keeps them.
fn group_by_window(taps: &[PostTap], n: usize, l: usize) -> (Vec<u32>, Vec<u32>) {
    let windows = ROTATIONS * l * l;
    // Tap bases index the whole [8][L][L] output, so they already are `rotation * L * L +
    // window`: a counting sort on them.
    let mut starts = vec![0u32; windows + 1];
    for t in taps {
        starts[t.base as usize + 1] += 1;
    }
    for w in 0..windows {
        starts[w + 1] += starts[w];
    }
    let mut fill = starts.clone();
    let mut cells = vec![0u32; taps.len()];
    for (k, t) in taps.iter().enumerate() {
        let slot = &mut fill[t.base as usize];
        cells[*slot as usize] = (k % n) as u32;
        *slot += 1;
    }
    (cells, starts)
}

/// The upsampled, rotated-back value of one tap (`raw` is `[8][L][L]`, `l = L`).
#[inline(always)]
fn bilinear(raw: &[f32], t: &PostTap, l: usize) -> f32 {
    let b = t.base as usize;
    let top = &raw[b..b + 2];
    let bottom = &raw[b + l..b + l + 2];
    let upper = top[0] + t.fx * (top[1] - top[0]);
    let lower = bottom[0] + t.fx * (bottom[1] - bottom[0]);
    upper + t.fy * (lower - upper)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn constant_output_gives_constant_maps_and_masks_apply() {
        let frame = RotationFrame::new(224, 320).unwrap();
        let mut post = Postprocessor::new(frame, 8).unwrap();
        let raw = vec![0.25f32; post.raw_len()];
        let mut valid = vec![true; 224 * 224];
        valid[5] = false;
        let mut ws = vec![true; 224 * 224];
        ws[224 * 224 - 1] = false;
        post.set_workspace_mask(&ws).unwrap();
        let mut q = QMaps::new(224);
        post.run(&raw, &valid, &mut q).unwrap();
        for i in 0..ROTATIONS {
            assert_eq!(q.get(i, 0, 5), Some(MASKED));
            assert_eq!(q.get(i, 223, 223), Some(MASKED));
            assert!((q.get(i, 100, 100).unwrap() - 0.25).abs() < 1e-7);
        }
        assert!(post.set_workspace_mask(&[true; 3]).is_err());
    }

    #[test]
    fn taps_reproduce_run() {
        let frame = RotationFrame::new(224, 320).unwrap();
        let mut post = Postprocessor::new(frame, 8).unwrap();
        let raw: Vec<f32> = (0..post.raw_len()).map(|i| ((i * 37) % 101) as f32 / 10.0).collect();
        let mut q = QMaps::new(224);
        post.run(&raw, &vec![true; 224 * 224], &mut q).unwrap();
        for &(i, r, c) in &[(0, 0, 0), (3, 17, 200), (7, 223, 1), (5, 112, 112)] {
            let taps = post.taps(i, r, c).unwrap();
            let w: f32 = taps.iter().map(|t| t.1).sum();
            assert!((w - 1.0).abs() < 1e-6);
            let v: f32 = taps.iter().map(|&(k, wk)| raw[k] * wk).sum();
            assert!((v - q.get(i, r, c).unwrap()).abs() < 1e-4);
        }
        assert!(post.taps(8, 0, 0).is_none());
    }

    #[test]
    fn bad_stride_is_refused() {
        let frame = RotationFrame::new(224, 320).unwrap();
        assert!(Postprocessor::new(frame.clone(), 7).is_err());
        assert!(Postprocessor::new(frame.clone(), 0).is_err());
        assert!(Postprocessor::new(frame, 320).is_err());
    }

    /// Smooth maps like a network's (a few bumps per rotation), and the cases that make
    /// the window search fall back or tie: a clamped plateau, NaN outputs, the peak masked,
    /// almost everything masked, half the workspace excluded.
    #[test]
    fn best_equals_the_argmax_on_smooth_tied_nan_and_masked_maps() {
        use rand::{Rng, SeedableRng};
        let frame = RotationFrame::new(224, 320).unwrap();
        let mut post = Postprocessor::new(frame, 8).unwrap();
        let l = 40;
        let mut q = QMaps::new(224);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for case in 0..30 {
            let mut raw = vec![0.0f32; post.raw_len()];
            for r in 0..ROTATIONS {
                for _ in 0..3 {
                    let (cx, cy, h, w) = (
                        rng.gen_range(0.0..40.0),
                        rng.gen_range(0.0..40.0),
                        rng.r#gen::<f32>(),
                        rng.gen_range(1.0..6.0),
                    );
                    for y in 0..l {
                        for x in 0..l {
                            let d2 = ((x as f32 - cx).powi(2) + (y as f32 - cy).powi(2)) / (w * w);
                            raw[(r * l + y) * l + x] += h * (-d2).exp();
                        }
                    }
                }
            }
            let mut valid = vec![true; 224 * 224];
            let mut workspace = vec![true; 224 * 224];
            match case % 6 {
                1 => raw.iter_mut().for_each(|v| *v = v.min(0.3)),
                2 => {
                    let n = raw.len();
                    (0..200).for_each(|_| raw[rng.gen_range(0..n)] = f32::NAN);
                }
                3 => {
                    post.set_workspace_mask(&workspace).unwrap();
                    post.run(&raw, &valid, &mut q).unwrap();
                    let top = crate::select::argmax(q.view()).unwrap().action;
                    for (c, v) in valid.iter_mut().enumerate() {
                        let (row, col) = (c / 224, c % 224);
                        *v = row.abs_diff(top.row) > 30 || col.abs_diff(top.col) > 30;
                    }
                }
                4 => valid.iter_mut().for_each(|v| *v = rng.gen_range(0..500) == 0),
                5 => workspace.iter_mut().enumerate().for_each(|(c, w)| *w = c % 224 < 112),
                _ => {}
            }
            post.set_workspace_mask(&workspace).unwrap();
            post.run(&raw, &valid, &mut q).unwrap();
            let want = crate::select::argmax(q.view());
            assert_eq!(post.best(&raw, &valid).unwrap(), want, "case {case}");
        }
    }

    #[test]
    fn best_is_the_argmax_of_the_maps_run_writes() {
        let frame = RotationFrame::new(224, 320).unwrap();
        let mut post = Postprocessor::new(frame, 8).unwrap();
        let mut raw: Vec<f32> = (0..post.raw_len()).map(|i| ((i * 7919) % 1009) as f32 / 1009.0).collect();
        let mut valid = vec![true; 224 * 224];
        let mut q = QMaps::new(224);
        for round in 0..4 {
            post.run(&raw, &valid, &mut q).unwrap();
            let want = crate::select::argmax(q.view());
            assert_eq!(post.best(&raw, &valid).unwrap(), want, "round {round}");
            // Mask the winner's cell and make a tie elsewhere: the next round must follow.
            let w = want.unwrap().action;
            valid[w.row * 224 + w.col] = false;
            raw[round * 40 + 3] = 2.0;
            raw[(round + 4) * 1600 + 3] = 2.0;
        }
        valid.fill(false);
        assert_eq!(post.best(&raw, &valid).unwrap(), None);
        raw.fill(f32::NAN);
        valid.fill(true);
        assert_eq!(post.best(&raw, &valid).unwrap(), None);
        assert!(post.best(&raw[1..], &valid).is_err());
    }
}
