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
    /// Scratch of [`Self::best`]: one row of Q values.
    row: Vec<f32>,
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
        Ok(Self {
            frame,
            stride,
            side: l,
            taps,
            workspace: vec![true; s * s],
            mask: vec![true; s * s],
            row: vec![MASKED; s],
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

    /// The highest-Q unmasked action of the maps [`Self::run`] would write, computed in
    /// the same pass without writing them: the same taps, the same masks, the same tie
    /// rule as [`crate::select::argmax`] (lowest flat index; masked and NaN cells never
    /// win). `Ok(None)` when every cell is masked. Allocation-free.
    pub fn best(&mut self, raw: &[f32], valid: &[bool]) -> Result<Option<ScoredAction>, ModelError> {
        let n = self.check(raw, valid, None)?;
        let s = self.frame.heightmap_size();
        let l = self.side;
        let row_buf = &mut self.row;
        let mut best: Option<(usize, f32)> = None;
        let mut best_q = f32::NEG_INFINITY;
        // Row by row into a small buffer that stays in L1 (the same branch-free loop as
        // `run`), then a max over the row; only a row that beats the best so far is
        // searched for its first maximum. Two tight passes beat one branchy pass here.
        for (rotation, taps) in self.taps.chunks_exact(n).enumerate() {
            for (row, (taps, mask)) in taps.chunks_exact(s).zip(self.mask.chunks_exact(s)).enumerate() {
                for ((t, q), &keep) in taps.iter().zip(row_buf.iter_mut()).zip(mask) {
                    *q = if keep { bilinear(raw, t, l) } else { MASKED };
                }
                let m = row_max(row_buf);
                // `>` keeps the earlier of equal values; NaN never wins (`max` skips it).
                if m > best_q
                    && let Some(col) = row_buf.iter().position(|&v| v == m)
                {
                    best_q = m;
                    best = Some(((rotation * s + row) * s + col, m));
                }
            }
        }
        Ok(best.map(|(flat, q)| ScoredAction {
            action: GraspAction { rotation: flat / n, row: (flat % n) / s, col: flat % s },
            q,
        }))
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

/// The largest non-NaN value (`-inf` if none), in eight independent lanes so that it
/// vectorises.
fn row_max(v: &[f32]) -> f32 {
    let mut lanes = [f32::NEG_INFINITY; 8];
    let chunks = v.chunks_exact(8);
    let tail = chunks.remainder().iter().fold(f32::NEG_INFINITY, |a, &b| a.max(b));
    for c in chunks {
        for (m, &x) in lanes.iter_mut().zip(c) {
            *m = m.max(x);
        }
    }
    lanes.iter().fold(tail, |a, &b| a.max(b))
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
