//! Pre-processing: one heightmap → the network's `[8, 4, P, P]` input batch.
//!
//! This is the only implementation; training uses it too, so what the network saw while
//! learning is exactly what it sees in the cell.
//!
//! For rotation `i` (see [`crate::rotation`] for the conventions), rotated-frame pixel
//! `q` shows the padded heightmap at `p = c + R(theta_i)(q - c)`, sampled **bilinearly**
//! with "nothing" (colour 0, height 0) outside the heightmap. Then each channel is
//! normalised:
//!
//! ```text
//! channel 0..3 = r, g, b:  x = (byte / 255 - color_mean[k]) / color_std[k]
//! channel 3    = height:   x = (metres    - height_mean)   / height_std
//! ```
//!
//! Because normalisation is affine and bilinear weights sum to 1, sampling the raw values
//! and normalising afterwards equals normalising first; the padding is the normalised
//! value of "nothing", `-mean/std`, everywhere outside the heightmap. (VPG padded the raw
//! heightmap with 0 but let `grid_sample` fill with normalised 0 beyond the padded square;
//! here the canvas is consistent everywhere.)
//!
//! Height of a cell that saw no valid depth, or that is not finite, is read as 0; negative
//! heights are clamped to 0 (the heightmap contract says heights are >= 0).
//!
//! # How it is fast
//!
//! The sampling maps are built once ([`Preprocessor::new`]): for every rotated pixel whose
//! four bilinear taps touch the heightmap, the flat index of the top-left tap and the two
//! fractional offsets, grouped in one contiguous run per rotated row (so the four output
//! planes are written sequentially). About half of each rotated image is pure padding;
//! those pixels are written once ([`Preprocessor::prepare`]) and never again, because the
//! input buffer lives as long as the session. Per call the heightmap is packed into a buffer with a
//! one-cell zero border (so taps just outside the heightmap read 0 without a branch) with
//! the four channels interleaved (one tap = one 16-byte load), and the maps are replayed.
//! Nothing is allocated per call.

use hpsg_calib::heightmap::Heightmap;

use crate::contract::{INPUT_CHANNELS, ModelContract, Normalisation, ROTATIONS};
use crate::error::{ContractViolation, HeightmapError, ModelError};
use crate::rotation::RotationFrame;

/// Width of the vertical strips the rotated images are written in (see `new`).
const STRIP: usize = 32;

/// One precomputed bilinear sample of the pre-processing map.
#[derive(Debug, Clone, Copy)]
struct PreTap {
    /// Index of the top-left tap in the bordered source (`(y0 + 1) * (S + 2) + (x0 + 1)`).
    src: u32,
    /// Fractional x offset in [0, 1).
    fx: f32,
    /// Fractional y offset in [0, 1).
    fy: f32,
}

/// A contiguous run of heightmap-dependent pixels in one rotated row (the rotated
/// heightmap square is convex, so each row meets it in one interval), cut into strips.
#[derive(Debug, Clone, Copy)]
struct PreSpan {
    /// First pixel, `qy * P + qx_start`.
    dst: u32,
    /// Number of pixels (and taps).
    len: u32,
    /// Index of the span's first tap in `taps`.
    tap: u32,
}

/// Builds the `[8, 4, P, P]` input batch from a heightmap. See the module docs.
#[derive(Debug, Clone)]
pub struct Preprocessor {
    frame: RotationFrame,
    scale: [f32; INPUT_CHANNELS],
    offset: [f32; INPUT_CHANNELS],
    /// Row length of the bordered source, `S + 2`.
    src_stride: usize,
    /// Bordered, channel-interleaved raw values; the border is always 0.
    src: Vec<[f32; INPUT_CHANNELS]>,
    taps: Vec<PreTap>,
    spans: Vec<PreSpan>,
    /// `spans[ranges[i].0..ranges[i].1]` belong to rotation `i`.
    ranges: [(usize, usize); ROTATIONS],
}

impl Preprocessor {
    /// Builds the sampling maps for a frame and a normalisation (a few ms; done once).
    pub fn new(frame: RotationFrame, norm: &Normalisation) -> Self {
        let s = frame.heightmap_size();
        let p = frame.padded_size();
        let pad = frame.pad() as f64;
        let src_stride = s + 2;
        let mut scale = [0.0; INPUT_CHANNELS];
        let mut offset = [0.0; INPUT_CHANNELS];
        for k in 0..3 {
            scale[k] = 1.0 / (255.0 * norm.color_std[k]);
            offset[k] = -norm.color_mean[k] / norm.color_std[k];
        }
        scale[3] = 1.0 / norm.height_std;
        offset[3] = -norm.height_mean / norm.height_std;

        let mut taps = Vec::with_capacity(ROTATIONS * p * p * 6 / 10);
        let mut spans = Vec::with_capacity(ROTATIONS * p);
        let mut ranges = [(0, 0); ROTATIONS];
        let last = s as i64 - 1;
        // The tap of rotated pixel (qx, qy), or None where all four taps fall outside
        // the heightmap (pure padding).
        let tap = |i: usize, qx: usize, qy: usize| {
            let (px, py) = frame.rotated_to_padded(i, qx as f64, qy as f64);
            let (hx, hy) = (px - pad, py - pad);
            let (x0, y0) = (hx.floor(), hy.floor());
            let (xi, yi) = (x0 as i64, y0 as i64);
            if xi < -1 || xi > last || yi < -1 || yi > last {
                return None;
            }
            Some(PreTap {
                src: ((yi + 1) as usize * src_stride + (xi + 1) as usize) as u32,
                fx: (hx - x0) as f32,
                fy: (hy - y0) as f32,
            })
        };
        for (i, range) in ranges.iter_mut().enumerate() {
            let start = spans.len();
            // The heightmap pixels of each rotated row form one interval [first, end).
            let rows: Vec<Option<(usize, usize)>> = (0..p)
                .map(|qy| {
                    let first = (0..p).find(|&qx| tap(i, qx, qy).is_some())?;
                    let end = (first..p).rev().find(|&qx| tap(i, qx, qy).is_some()).map_or(first, |e| e + 1);
                    Some((first, end))
                })
                .collect();
            // Processing order: vertical strips STRIP pixels wide, top to bottom. A rotated
            // row walks diagonally through the heightmap and touches a new cache line at
            // almost every pixel; within a strip, consecutive rows reuse the same few
            // lines, so more gathers hit L1 (measured ~10% faster than row by row).
            for x0 in (0..p).step_by(STRIP) {
                for (qy, row) in rows.iter().enumerate() {
                    let Some((first, end)) = *row else { continue };
                    let (a, b) = (first.max(x0), end.min(x0 + STRIP));
                    if a >= b {
                        continue;
                    }
                    spans.push(PreSpan { dst: (qy * p + a) as u32, len: (b - a) as u32, tap: taps.len() as u32 });
                    // Convexity makes every pixel of [first, end) a heightmap pixel; should
                    // rounding ever leave a padding pixel inside, tap 0 with weight 1 reads
                    // the border's 0, which is exactly the padding value.
                    taps.extend((a..b).map(|qx| tap(i, qx, qy).unwrap_or(PreTap { src: 0, fx: 0.0, fy: 0.0 })));
                }
            }
            *range = (start, spans.len());
        }
        taps.shrink_to_fit();
        Self {
            frame,
            scale,
            offset,
            src_stride,
            src: vec![[0.0; INPUT_CHANNELS]; src_stride * src_stride],
            taps,
            spans,
            ranges,
        }
    }

    /// The pre-processor of a (validated) contract.
    pub fn from_contract(contract: &ModelContract) -> Result<Self, ContractViolation> {
        Ok(Self::new(RotationFrame::from_contract(contract)?, &contract.normalisation))
    }

    /// The frame geometry.
    pub fn frame(&self) -> &RotationFrame {
        &self.frame
    }

    /// Elements of the input batch, `8 * 4 * P * P`.
    pub fn input_len(&self) -> usize {
        let p = self.frame.padded_size();
        ROTATIONS * INPUT_CHANNELS * p * p
    }

    /// The normalised value of "nothing" per channel: what padding pixels hold.
    pub fn padding_values(&self) -> [f32; INPUT_CHANNELS] {
        self.offset
    }

    /// Writes the padding value into every pixel of `out` (length [`Self::input_len`]).
    /// Call once on a fresh buffer; afterwards [`Self::write`] only touches the pixels that
    /// depend on the heightmap.
    pub fn prepare(&self, out: &mut [f32]) -> Result<(), ModelError> {
        self.check_out(out)?;
        let pp = self.frame.padded_size().pow(2);
        for (plane_index, plane) in out.chunks_exact_mut(pp).enumerate() {
            plane.fill(self.offset[plane_index % INPUT_CHANNELS]);
        }
        Ok(())
    }

    /// Writes the heightmap-dependent pixels of all 8 rotations into `out`, which must
    /// have been [`Self::prepare`]d (or previously written by this pre-processor).
    /// Allocation-free.
    pub fn write(&mut self, hm: &Heightmap, out: &mut [f32]) -> Result<(), ModelError> {
        self.check_out(out)?;
        self.load(hm)?;
        let pp = self.frame.padded_size().pow(2);
        let w = self.src_stride;
        let src = &self.src;
        let (scale, offset) = (self.scale, self.offset);
        for (i, batch) in out.chunks_exact_mut(INPUT_CHANNELS * pp).enumerate() {
            let (r, rest) = batch.split_at_mut(pp);
            let (g, rest) = rest.split_at_mut(pp);
            let (b, h) = rest.split_at_mut(pp);
            let (start, end) = self.ranges[i];
            for span in &self.spans[start..end] {
                let (d, n, t) = (span.dst as usize, span.len as usize, span.tap as usize);
                let outs = r[d..d + n].iter_mut().zip(&mut g[d..d + n]).zip(&mut b[d..d + n]).zip(&mut h[d..d + n]);
                for (tap, (((r, g), b), h)) in self.taps[t..t + n].iter().zip(outs) {
                    // One bounds check for all four taps: the window from the top-left to
                    // the bottom-right tap is `w + 2` long.
                    let base = tap.src as usize;
                    let quad = &src[base..base + w + 2];
                    let (a, bb, c, dd) = (&quad[0], &quad[1], &quad[w], &quad[w + 1]);
                    let (fx, fy) = (tap.fx, tap.fy);
                    let (w00, w01, w10, w11) = ((1.0 - fx) * (1.0 - fy), fx * (1.0 - fy), (1.0 - fx) * fy, fx * fy);
                    let v = bilerp4(a, bb, c, dd, [w00, w01, w10, w11], &scale, &offset);
                    *r = v[0];
                    *g = v[1];
                    *b = v[2];
                    *h = v[3];
                }
            }
        }
        Ok(())
    }

    /// [`Self::prepare`] then [`Self::write`]: a complete batch in a buffer of unknown
    /// content (training, one-off use).
    pub fn process(&mut self, hm: &Heightmap, out: &mut [f32]) -> Result<(), ModelError> {
        self.prepare(out)?;
        self.write(hm, out)
    }

    fn check_out(&self, out: &[f32]) -> Result<(), ModelError> {
        if out.len() != self.input_len() {
            return Err(ModelError::Config(format!(
                "input batch buffer has {} elements, the contract's [8,4,P,P] needs {}",
                out.len(),
                self.input_len()
            )));
        }
        Ok(())
    }

    /// Packs the heightmap into the bordered, interleaved source buffer.
    fn load(&mut self, hm: &Heightmap) -> Result<(), HeightmapError> {
        let s = self.frame.heightmap_size();
        check_heightmap(hm, s)?;
        let w = self.src_stride;
        for row in 0..s {
            let dst = &mut self.src[(row + 1) * w + 1..(row + 1) * w + 1 + s];
            let base = row * s;
            let colors = hm.color[3 * base..3 * (base + s)].chunks_exact(3);
            let cells = dst.iter_mut().zip(colors).zip(&hm.height[base..base + s]).zip(&hm.valid[base..base + s]);
            for (((d, rgb), &height), &valid) in cells {
                let h = if valid && height.is_finite() { height.max(0.0) } else { 0.0 };
                *d = [f32::from(rgb[0]), f32::from(rgb[1]), f32::from(rgb[2]), h];
            }
        }
        Ok(())
    }
}

type Px = [f32; INPUT_CHANNELS];

/// `(a*w0 + b*w1 + c*w2 + d*w3) * scale + offset` on whole 4-channel pixels.
///
/// On x86_64 this uses SSE, which every x86_64 CPU has (it is part of the baseline
/// target, so no runtime detection is needed): one 4-lane register per pixel instead of
/// 16 scalar lanes, which LLVM does not find on its own here (measured ~1.6x on the whole
/// pre-processing). Elsewhere the same arithmetic runs lane by lane.
#[inline(always)]
fn bilerp4(a: &Px, b: &Px, c: &Px, d: &Px, w: [f32; 4], scale: &Px, offset: &Px) -> Px {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::{__m128, _mm_add_ps, _mm_loadu_ps, _mm_mul_ps, _mm_set1_ps, _mm_storeu_ps};
        // SAFETY: every pointer comes from a reference to a `[f32; 4]`, so each 16-byte
        // unaligned load/store stays inside one valid array; SSE is enabled on all
        // x86_64 targets.
        unsafe {
            let ld = |p: &Px| -> __m128 { _mm_loadu_ps(p.as_ptr()) };
            let sum = _mm_add_ps(
                _mm_add_ps(_mm_mul_ps(ld(a), _mm_set1_ps(w[0])), _mm_mul_ps(ld(b), _mm_set1_ps(w[1]))),
                _mm_add_ps(_mm_mul_ps(ld(c), _mm_set1_ps(w[2])), _mm_mul_ps(ld(d), _mm_set1_ps(w[3]))),
            );
            let mut out = [0.0; INPUT_CHANNELS];
            _mm_storeu_ps(out.as_mut_ptr(), _mm_add_ps(_mm_mul_ps(sum, ld(scale)), ld(offset)));
            out
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        std::array::from_fn(|k| (a[k] * w[0] + b[k] * w[1] + c[k] * w[2] + d[k] * w[3]) * scale[k] + offset[k])
    }
}

/// Checks a heightmap's size and buffer lengths against the expected side.
pub fn check_heightmap(hm: &Heightmap, size: usize) -> Result<(), HeightmapError> {
    if hm.size != size {
        return Err(HeightmapError::Size { found: hm.size, expected: size });
    }
    let n = size * size;
    for (buffer, found, expected) in
        [("color", hm.color.len(), 3 * n), ("height", hm.height.len(), n), ("valid", hm.valid.len(), n)]
    {
        if found != expected {
            return Err(HeightmapError::BufferLength { buffer, found, expected });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pre() -> Preprocessor {
        Preprocessor::new(RotationFrame::new(224, 320).unwrap(), &Normalisation::VPG)
    }

    #[test]
    fn rotation_zero_is_a_shifted_copy() {
        let mut p = pre();
        let mut hm = Heightmap::new(224);
        for (i, h) in hm.height.iter_mut().enumerate() {
            *h = (i % 97) as f32 * 0.001;
        }
        hm.valid.fill(true);
        hm.color[3 * (10 * 224 + 20)] = 255;
        let mut out = vec![0.0; p.input_len()];
        p.process(&hm, &mut out).unwrap();
        let pp = 320 * 320;
        let n = Normalisation::VPG;
        // Height channel of rotation 0 at heightmap (5, 7) sits at padded (53, 55).
        let got = out[3 * pp + 53 * 320 + 55];
        let want = (hm.height[5 * 224 + 7] - n.height_mean) / n.height_std;
        assert!((got - want).abs() < 1e-5, "{got} vs {want}");
        let red = out[(10 + 48) * 320 + 20 + 48];
        assert!((red - (1.0 - n.color_mean[0]) / n.color_std[0]).abs() < 1e-5);
        // Padding holds the normalised "nothing".
        assert_eq!(out[3 * pp], -n.height_mean / n.height_std);
    }

    #[test]
    fn invalid_and_non_finite_heights_read_as_zero() {
        let mut p = pre();
        let mut hm = Heightmap::new(224);
        hm.height.fill(f32::NAN);
        hm.valid.fill(true);
        hm.height[0] = -1.0;
        let mut out = vec![0.0; p.input_len()];
        p.process(&hm, &mut out).unwrap();
        assert!(out.iter().all(|v| v.is_finite()));
        let pad = p.padding_values();
        let pp = 320 * 320;
        for r in 0..ROTATIONS {
            assert!(out[(r * 4 + 3) * pp..(r * 4 + 4) * pp].iter().all(|&v| (v - pad[3]).abs() < 1e-5));
        }
    }

    #[test]
    fn wrong_sizes_are_errors_not_panics() {
        let mut p = pre();
        let mut out = vec![0.0; p.input_len()];
        assert!(matches!(
            p.write(&Heightmap::new(100), &mut out),
            Err(ModelError::Heightmap(HeightmapError::Size { found: 100, expected: 224 }))
        ));
        let mut hm = Heightmap::new(224);
        hm.valid.pop();
        assert!(matches!(p.write(&hm, &mut out), Err(ModelError::Heightmap(HeightmapError::BufferLength { .. }))));
        assert!(matches!(p.write(&Heightmap::new(224), &mut out[1..]), Err(ModelError::Config(_))));
    }
}
