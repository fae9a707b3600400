//! Rotations 0 and 4 of the input batch, straight from the heightmap, channel by channel.
//!
//! Rotation 0 turns by 0 deg (`cos`/`sin` are snapped to exactly 1/0, see
//! [`crate::rotation`]), so every rotated pixel of it reads the padded heightmap at an
//! integer position, where the bilinear weights are exactly `(1, 0, 0, 0)`: the sampled
//! value is the cell's own, and rotation 0 is the normalised heightmap placed in the middle
//! of the canvas. Written cell by cell from the heightmap it needs neither the bordered,
//! interleaved source buffer that [`Preprocessor::load`](super::Preprocessor) packs nor the
//! four-tap gathers, and gives the same numbers to the bit (`(a*1 + b*0) + (c*0 + d*0)` is
//! `a`; then the same multiply and add). Rotation 4 is its quarter turn, copied plane by
//! plane as for every other pair.
//!
//! Each channel's two planes (rotation 0's and its quarter turn) depend on nothing but the
//! heightmap, so the pair can be written by two threads at once, each a range of channels:
//! the pipelined front end does that ([`crate::pipelined`]).

use std::ops::Range;

use hpsg_calib::heightmap::Heightmap;

use super::{INPUT_CHANNELS, Px, check_heightmap, quarter_turn, raw_height};
use crate::error::ModelError;

/// Writes rotations 0 and 4 of a heightmap (see the module docs). Built by the
/// pre-processor, with its geometry, normalisation and tiles of rotation 4.
#[derive(Debug, Clone)]
pub(crate) struct FirstPair {
    /// Heightmap side `S`, padded side `P`, and `pad = (P - S) / 2`.
    size: usize,
    padded: usize,
    pad: usize,
    scale: Px,
    offset: Px,
    /// The tiles of rotation 4 that meet the rotated heightmap (the pre-processor's).
    tiles: Vec<(u16, u16)>,
}

impl FirstPair {
    pub(super) fn new(size: usize, padded: usize, pad: usize, scale: Px, offset: Px, tiles: Vec<(u16, u16)>) -> Self {
        Self { size, padded, pad, scale, offset, tiles }
    }

    /// Rotation 0 of `hm` into `rotation` and rotation 4 into `turned`, two prepared
    /// `[4, P, P]` buffers (only the pixels that depend on the heightmap are written).
    pub(crate) fn write(&self, hm: &Heightmap, rotation: &mut [f32], turned: &mut [f32]) -> Result<(), ModelError> {
        self.write_channels(hm, 0..INPUT_CHANNELS, rotation, turned)
    }

    /// Channels `channels` of rotations 0 and 4: `rotation` and `turned` hold those
    /// channels' prepared `P x P` planes, in order.
    pub(crate) fn write_channels(
        &self,
        hm: &Heightmap,
        channels: Range<usize>,
        rotation: &mut [f32],
        turned: &mut [f32],
    ) -> Result<(), ModelError> {
        check_heightmap(hm, self.size)?;
        let pp = self.padded * self.padded;
        let len = channels.len() * pp;
        if channels.end > INPUT_CHANNELS || rotation.len() != len || turned.len() != len {
            return Err(ModelError::Config(format!(
                "channels {channels:?} of rotation pair 0 into buffers of {} and {} elements, {} planes of {pp} needed",
                rotation.len(),
                turned.len(),
                channels.len()
            )));
        }
        let planes = rotation.chunks_exact_mut(pp).zip(turned.chunks_exact_mut(pp));
        for (k, (plane, turned)) in channels.zip(planes) {
            self.write_plane(hm, k, plane);
            quarter_turn(self.padded, &self.tiles, plane, turned);
        }
        Ok(())
    }

    /// Channel `k` of rotation 0 into its `P x P` plane.
    fn write_plane(&self, hm: &Heightmap, k: usize, plane: &mut [f32]) {
        let (s, p) = (self.size, self.padded);
        let (scale, offset) = (self.scale[k], self.offset[k]);
        for row in 0..s {
            let (cells, first) = (row * s..(row + 1) * s, (row + self.pad) * p + self.pad);
            let out = &mut plane[first..first + s];
            if k == 3 {
                let heights = hm.height[cells.clone()].iter().zip(&hm.valid[cells]);
                for (out, (&height, &valid)) in out.iter_mut().zip(heights) {
                    *out = raw_height(valid, height) * scale + offset;
                }
            } else {
                let colors = hm.color[3 * cells.start..3 * cells.end].chunks_exact(3);
                for (out, rgb) in out.iter_mut().zip(colors) {
                    *out = f32::from(rgb[k]) * scale + offset;
                }
            }
        }
    }
}
