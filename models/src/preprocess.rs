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
//! The sampling geometry is built once ([`Preprocessor::new`]): for every rotated row, the
//! one interval of pixels whose four bilinear taps touch the heightmap (the rotated square
//! is convex), cut into vertical strips, each stored as its first pixel's source position
//! in 32.32 fixed point. Along a rotated row the source position moves by the constant
//! `(cos, sin)`, so per pixel one integer add gives the tap and its fractional offsets
//! exactly (to 2^-32 px), with no per-pixel table to stream from memory. About half of each
//! rotated image is pure padding; those pixels are written once ([`Preprocessor::prepare`])
//! and never again, because the input buffer lives as long as the session.
//!
//! Per call the heightmap is packed into a buffer with a one-cell zero border (so taps just
//! outside the heightmap read 0 without a branch) with the four channels interleaved (one
//! tap = one 16-byte load), and the strips are replayed. On x86_64, four pixels are
//! interpolated as four 4-channel SSE registers, transposed, and stored as four 4-pixel
//! runs into the r, g, b and height planes. Nothing is allocated per call.
//!
//! Only the first half of the rotations is sampled. Rotation `i + 4` is rotation `i` turned
//! by a further 90 deg about the centre pixel `c = (P/2, P/2)`, so
//! `canvas_{i+4}(qx, qy) = canvas_i(c + R(90 deg)(q - c)) = canvas_i(P - qy, qx)`: with an
//! integer centre that is an exact permutation of pixels (a transpose and a flip), not a
//! resampling. Rotations 4..8 are therefore copied from 0..4 in 16 x 16 tiles (only the
//! tiles that meet the rotated heightmap; the rest is padding and stays as prepared). Row
//! 0 of a copied rotation would read column `P`, beyond the canvas, which is padding at
//! distance `P/2` from the centre, outside the rotated square for every angle.
//!
//! Rotation 0 is not sampled either: at 0 deg every tap weight but the first is exactly 0,
//! so it is the normalised heightmap itself, written cell by cell without the packed source
//! ([`FirstPair`], the same numbers to the bit).

use hpsg_calib::heightmap::Heightmap;

use crate::contract::{INPUT_CHANNELS, ModelContract, Normalisation, ROTATIONS};
use crate::error::{ContractViolation, HeightmapError, ModelError};
use crate::rotation::RotationFrame;

mod first_pair;
pub(crate) use first_pair::FirstPair;

/// Width of the vertical strips the rotated images are written in (see `new`).
const STRIP: usize = 32;

/// Rotations `0..SAMPLED` are sampled; rotation `i + SAMPLED` is rotation `i` plus 90 deg
/// (8 bins of 22.5 deg), copied as a pixel permutation (see the module docs).
const SAMPLED: usize = ROTATIONS / 2;
// Bins are 180 deg / ROTATIONS apart, so half of them is a quarter turn.
const _: () = assert!(ROTATIONS == 2 * SAMPLED, "rotation i + R/2 must be rotation i plus 90 deg");

/// Side of the square tiles the quarter-turn copies are made in.
const TILE: usize = 16;

/// Fractional bits of the fixed-point source positions.
const FRAC_BITS: u32 = 32;
const ONE: f64 = (1u64 << FRAC_BITS) as f64;
const FRAC_MASK: i64 = (1i64 << FRAC_BITS) - 1;
const INV_ONE: f32 = 1.0 / (1u64 << FRAC_BITS) as f32;

/// A contiguous run of heightmap-dependent pixels in one rotated row (the rotated
/// heightmap square is convex, so each row meets it in one interval), cut into strips.
#[derive(Debug, Clone, Copy)]
struct PreSpan {
    /// First pixel, `qy * P + qx_start`.
    dst: u32,
    /// Number of pixels.
    len: u32,
    /// Source position of the first pixel in the bordered heightmap (x = column + 1,
    /// y = row + 1), 32.32 fixed point.
    x: i64,
    y: i64,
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
    spans: Vec<PreSpan>,
    /// Per sampled rotation: `spans[ranges[i].0..ranges[i].1]`, and the source step per
    /// rotated pixel along a row, `(cos, sin)` in 32.32 fixed point.
    ranges: [(usize, usize); SAMPLED],
    steps: [(i64, i64); SAMPLED],
    /// Per copied rotation `i + SAMPLED`: the top-left pixels `(row, col)` of the tiles
    /// that meet the rotated heightmap.
    tiles: [Vec<(u16, u16)>; SAMPLED],
    /// Rotations 0 and 4, written straight from the heightmap.
    first: FirstPair,
}

impl Preprocessor {
    /// Builds the sampling geometry for a frame and a normalisation (a few ms; done once).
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

        let mut spans = Vec::with_capacity(SAMPLED * p * p.div_ceil(STRIP));
        let mut ranges = [(0, 0); SAMPLED];
        let mut steps = [(0, 0); SAMPLED];
        let mut tiles: [Vec<(u16, u16)>; SAMPLED] = Default::default();
        // Bordered source position of rotated pixel (qx, qy) in f64.
        let position = |i: usize, qx: usize, qy: usize| {
            let (px, py) = frame.rotated_to_padded(i, qx as f64, qy as f64);
            (px - pad + 1.0, py - pad + 1.0)
        };
        // Whether a fixed-point position has its top-left tap inside the bordered source
        // (`0..=S` on both axes), i.e. at least one of its four taps on the heightmap.
        let inside =
            |x: i64, y: i64| (0..=s as i64).contains(&(x >> FRAC_BITS)) && (0..=s as i64).contains(&(y >> FRAC_BITS));
        let fixed = |v: f64| (v * ONE).round() as i64;
        for i in 0..SAMPLED {
            let (cos, sin) = frame.cos_sin(i);
            let step = (fixed(cos), fixed(sin));
            steps[i] = step;
            let at = |qx: usize, qy: usize| {
                let (x, y) = position(i, qx, qy);
                (fixed(x), fixed(y))
            };
            let start = spans.len();
            // The pixels of each rotated row whose taps touch the heightmap form one
            // interval [first, end) (convexity).
            let rows: Vec<Option<(usize, usize)>> = (0..p)
                .map(|qy| {
                    let hit = |qx: usize| {
                        let (x, y) = at(qx, qy);
                        inside(x, y)
                    };
                    let first = (0..p).find(|&qx| hit(qx))?;
                    let end = (first..p).rev().find(|&qx| hit(qx)).map_or(first, |e| e + 1);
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
                    let (x, y) = at(a, qy);
                    // Stepping from the strip's first pixel lands where the direct
                    // computation does to a few 2^-32 px; the interval is convex, so if
                    // its last pixel is inside, every pixel is. Should rounding put the
                    // last one a hair outside, it is left as padding (its taps on the
                    // heightmap then weigh ~2^-32).
                    let mut len = b - a;
                    while len > 0 && !inside(x + (len - 1) as i64 * step.0, y + (len - 1) as i64 * step.1) {
                        len -= 1;
                    }
                    if len > 0 {
                        spans.push(PreSpan { dst: (qy * p + a) as u32, len: len as u32, x, y });
                    }
                }
            }
            ranges[i] = (start, spans.len());
            tiles[i] = quarter_turn_tiles(p, &spans[start..]);
        }
        spans.shrink_to_fit();
        let first = FirstPair::new(s, p, frame.pad(), scale, offset, tiles[0].clone());
        Self {
            first,
            frame,
            scale,
            offset,
            src_stride,
            src: vec![[0.0; INPUT_CHANNELS]; src_stride * src_stride],
            spans,
            ranges,
            steps,
            tiles,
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
        let rotation_len = self.rotation_len();
        let (sampled, copied) = out.split_at_mut(SAMPLED * rotation_len);
        let rotations = sampled.chunks_exact_mut(rotation_len).zip(copied.chunks_exact_mut(rotation_len));
        for (i, (rotation, turned)) in rotations.enumerate() {
            if i == 0 {
                self.first.write(hm, rotation, turned)?;
            } else {
                self.write_pair(i, rotation, turned)?;
            }
        }
        Ok(())
    }

    /// The writer of rotations 0 and 4 straight from the heightmap, which needs no
    /// [`Self::load`] (see [`FirstPair`]); [`Self::write`] uses it for the first pair.
    pub(crate) fn first_pair(&self) -> &FirstPair {
        &self.first
    }

    /// Elements of one rotation's input, `4 * P * P`.
    pub(crate) fn rotation_len(&self) -> usize {
        INPUT_CHANNELS * self.frame.padded_size().pow(2)
    }

    /// [`Self::prepare`] for one rotation's `[4, P, P]` input (length [`Self::rotation_len`]).
    pub(crate) fn prepare_rotation(&self, out: &mut [f32]) -> Result<(), ModelError> {
        if out.len() != self.rotation_len() {
            return Err(ModelError::Config(format!(
                "rotation input buffer has {} elements, the contract's [4,P,P] needs {}",
                out.len(),
                self.rotation_len()
            )));
        }
        let pp = self.frame.padded_size().pow(2);
        for (k, plane) in out.chunks_exact_mut(pp).enumerate() {
            plane.fill(self.offset[k]);
        }
        Ok(())
    }

    /// Rotations `i` and `i + 4` (`i < 4`) of the heightmap last loaded, into two
    /// prepared `[4, P, P]` buffers: rotation `i` is sampled, rotation `i + 4` copied from
    /// it while its planes are still in cache.
    pub(crate) fn write_pair(&self, i: usize, rotation: &mut [f32], turned: &mut [f32]) -> Result<(), ModelError> {
        let pp = self.frame.padded_size().pow(2);
        let len = self.rotation_len();
        if i >= SAMPLED || rotation.len() != len || turned.len() != len {
            return Err(ModelError::Config(format!(
                "rotation pair {i} (of {SAMPLED}) into buffers of {} and {} elements, [4,P,P] needs {len}",
                rotation.len(),
                turned.len()
            )));
        }
        let kernel = Kernel {
            src: &self.src,
            stride: self.src_stride,
            max: self.frame.heightmap_size() as i64,
            scale: self.scale,
            offset: self.offset,
        };
        let p = self.frame.padded_size();
        let (r, rest) = rotation.split_at_mut(pp);
        let (g, rest) = rest.split_at_mut(pp);
        let (b, h) = rest.split_at_mut(pp);
        let (start, end) = self.ranges[i];
        for span in &self.spans[start..end] {
            let (d, n) = (span.dst as usize, span.len as usize);
            let planes = [&mut r[d..d + n], &mut g[d..d + n], &mut b[d..d + n], &mut h[d..d + n]];
            kernel.span(span.x, span.y, self.steps[i], planes);
        }
        for (src, dst) in rotation.chunks_exact(pp).zip(turned.chunks_exact_mut(pp)) {
            quarter_turn(p, &self.tiles[i], src, dst);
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

    /// Packs the heightmap into the bordered, interleaved source buffer (validates it
    /// first): what [`Self::write`] and the next [`Self::write_pair`] calls read.
    pub(crate) fn load(&mut self, hm: &Heightmap) -> Result<(), HeightmapError> {
        let s = self.frame.heightmap_size();
        check_heightmap(hm, s)?;
        let w = self.src_stride;
        for row in 0..s {
            let dst = &mut self.src[(row + 1) * w + 1..(row + 1) * w + 1 + s];
            let base = row * s;
            let colors = hm.color[3 * base..3 * (base + s)].chunks_exact(3);
            let cells = dst.iter_mut().zip(colors).zip(&hm.height[base..base + s]).zip(&hm.valid[base..base + s]);
            for (((d, rgb), &height), &valid) in cells {
                *d = [f32::from(rgb[0]), f32::from(rgb[1]), f32::from(rgb[2]), raw_height(valid, height)];
            }
        }
        Ok(())
    }
}

type Px = [f32; INPUT_CHANNELS];

/// The height a cell is read as: 0 where it saw no valid depth or is not finite, and never
/// below 0 (see the module docs).
#[inline(always)]
fn raw_height(valid: bool, height: f32) -> f32 {
    if valid && height.is_finite() { height.max(0.0) } else { 0.0 }
}

/// The per-call sampling of one strip: bordered source, normalisation.
struct Kernel<'a> {
    src: &'a [Px],
    stride: usize,
    /// Largest top-left tap coordinate, `S` (bordered).
    max: i64,
    scale: Px,
    offset: Px,
}

impl Kernel<'_> {
    /// The top-left tap of a fixed-point position and the four bilinear weights. The
    /// clamp keeps every read inside the bordered source whatever the position (the build
    /// keeps positions inside, so it never changes a value).
    #[inline(always)]
    fn taps(&self, x: i64, y: i64) -> (usize, [f32; 4]) {
        let (x0, y0) = ((x >> FRAC_BITS).clamp(0, self.max), (y >> FRAC_BITS).clamp(0, self.max));
        let fx = (x & FRAC_MASK) as f32 * INV_ONE;
        let fy = (y & FRAC_MASK) as f32 * INV_ONE;
        let base = y0 as usize * self.stride + x0 as usize;
        (base, [(1.0 - fx) * (1.0 - fy), fx * (1.0 - fy), (1.0 - fx) * fy, fx * fy])
    }

    /// One pixel, all four channels, normalised (portable arithmetic).
    #[inline(always)]
    fn pixel(&self, x: i64, y: i64) -> Px {
        let (base, w) = self.taps(x, y);
        // One bounds check for all four taps: the window from the top-left to the
        // bottom-right tap is `stride + 2` long.
        let quad = &self.src[base..base + self.stride + 2];
        let (a, b, c, d) = (&quad[0], &quad[1], &quad[self.stride], &quad[self.stride + 1]);
        std::array::from_fn(|k| {
            (a[k] * w[0] + b[k] * w[1] + c[k] * w[2] + d[k] * w[3]) * self.scale[k] + self.offset[k]
        })
    }

    /// Fills one strip of the four planes (`out[k]` = channel `k`, all the same length),
    /// starting at source position `(x, y)` and moving by `step` per pixel.
    #[inline(always)]
    fn span(&self, x: i64, y: i64, step: (i64, i64), out: [&mut [f32]; INPUT_CHANNELS]) {
        #[cfg(target_arch = "x86_64")]
        self.span_sse(x, y, step, out);
        #[cfg(not(target_arch = "x86_64"))]
        self.span_portable(x, y, step, out);
    }

    /// [`Self::span`] pixel by pixel, lane by lane: the arithmetic of non-x86 targets, and
    /// the reference the SSE path is tested against.
    #[cfg_attr(target_arch = "x86_64", allow(dead_code))]
    fn span_portable(&self, mut x: i64, mut y: i64, step: (i64, i64), out: [&mut [f32]; INPUT_CHANNELS]) {
        let [r, g, b, h] = out;
        for (((r, g), b), h) in r.iter_mut().zip(g.iter_mut()).zip(b.iter_mut()).zip(h.iter_mut()) {
            let v = self.pixel(x, y);
            (*r, *g, *b, *h) = (v[0], v[1], v[2], v[3]);
            x += step.0;
            y += step.1;
        }
    }

    /// [`Self::span`] with SSE, which every x86_64 CPU has (part of the baseline target,
    /// no runtime detection): one 4-lane register per pixel (LLVM does not find this on
    /// its own), and four pixels at a time transposed into one 4-wide store per plane
    /// instead of sixteen scalar stores.
    #[cfg(target_arch = "x86_64")]
    fn span_sse(&self, mut x: i64, mut y: i64, step: (i64, i64), out: [&mut [f32]; INPUT_CHANNELS]) {
        use std::arch::x86_64::{
            __m128, _mm_add_ps, _mm_loadu_ps, _mm_movehl_ps, _mm_movelh_ps, _mm_mul_ps, _mm_set1_ps, _mm_storeu_ps,
            _mm_unpackhi_ps, _mm_unpacklo_ps,
        };
        let [r, g, b, h] = out;
        let n = r.len().min(g.len()).min(b.len()).min(h.len());
        let stride = self.stride;
        // SAFETY: SSE is part of the x86_64 baseline. Every load reads a whole `[f32; 4]`
        // element (of `self` or of `quad`, a bounds-checked slice of the source); every
        // store writes a 4-element slice taken (bounds checked) just before it.
        let mut k = unsafe {
            let ld = |p: &Px| -> __m128 { _mm_loadu_ps(p.as_ptr()) };
            let (scale, offset) = (ld(&self.scale), ld(&self.offset));
            let px = |x: i64, y: i64| -> __m128 {
                let (base, w) = self.taps(x, y);
                let quad = &self.src[base..base + stride + 2];
                let top = _mm_add_ps(
                    _mm_mul_ps(ld(&quad[0]), _mm_set1_ps(w[0])),
                    _mm_mul_ps(ld(&quad[1]), _mm_set1_ps(w[1])),
                );
                let bottom = _mm_add_ps(
                    _mm_mul_ps(ld(&quad[stride]), _mm_set1_ps(w[2])),
                    _mm_mul_ps(ld(&quad[stride + 1]), _mm_set1_ps(w[3])),
                );
                _mm_add_ps(_mm_mul_ps(_mm_add_ps(top, bottom), scale), offset)
            };
            let mut k = 0;
            while k + 4 <= n {
                let p0 = px(x, y);
                let p1 = px(x + step.0, y + step.1);
                let p2 = px(x + 2 * step.0, y + 2 * step.1);
                let p3 = px(x + 3 * step.0, y + 3 * step.1);
                x += 4 * step.0;
                y += 4 * step.1;
                // 4x4 transpose: rows are pixels (r g b h), columns become the planes.
                let t0 = _mm_unpacklo_ps(p0, p1); // r0 r1 g0 g1
                let t1 = _mm_unpacklo_ps(p2, p3); // r2 r3 g2 g3
                let t2 = _mm_unpackhi_ps(p0, p1); // b0 b1 h0 h1
                let t3 = _mm_unpackhi_ps(p2, p3); // b2 b3 h2 h3
                let (rs, gs, bs, hs) = (&mut r[k..k + 4], &mut g[k..k + 4], &mut b[k..k + 4], &mut h[k..k + 4]);
                _mm_storeu_ps(rs.as_mut_ptr(), _mm_movelh_ps(t0, t1));
                _mm_storeu_ps(gs.as_mut_ptr(), _mm_movehl_ps(t1, t0));
                _mm_storeu_ps(bs.as_mut_ptr(), _mm_movelh_ps(t2, t3));
                _mm_storeu_ps(hs.as_mut_ptr(), _mm_movehl_ps(t3, t2));
                k += 4;
            }
            k
        };
        while k < n {
            let v = self.pixel(x, y);
            (r[k], g[k], b[k], h[k]) = (v[0], v[1], v[2], v[3]);
            x += step.0;
            y += step.1;
            k += 1;
        }
    }
}

/// The tiles of a quarter-turn copy that meet the rotated heightmap: destination pixel
/// `(qx, qy)` shows source pixel `(P - qy, qx)`, which is written by one of `spans`
/// (rows `qy >= 1` only; row 0 reads beyond the canvas and stays padding).
fn quarter_turn_tiles(p: usize, spans: &[PreSpan]) -> Vec<(u16, u16)> {
    let n = p.div_ceil(TILE);
    let mut needed = vec![false; n * n];
    for span in spans {
        let (first, len) = (span.dst as usize, span.len as usize);
        for pixel in first..first + len {
            let (src_row, src_col) = (pixel / p, pixel % p);
            // Source (row, col) = (qx, P - qy), so the destination is qy = P - col, qx = row.
            if src_col == 0 {
                continue;
            }
            let (qy, qx) = (p - src_col, src_row);
            needed[(qy / TILE) * n + qx / TILE] = true;
        }
    }
    let tile = |t: usize| (((t / n) * TILE) as u16, ((t % n) * TILE) as u16);
    needed.iter().enumerate().filter(|&(_, &on)| on).map(|(t, _)| tile(t)).collect()
}

/// Writes the listed tiles of `dst`, the `P x P` plane `src` turned a quarter:
/// `dst[qy][qx] = src[qx][P - qy]` for `qy >= 1`. Whole tiles below the first tile row go
/// through 4 x 4 SSE transposes on x86_64 (a scalar transposed copy reads a new cache line
/// per element and cost as much as the bilinear sampling it replaces); the rest, and other
/// targets, element by element.
fn quarter_turn(p: usize, tiles: &[(u16, u16)], src: &[f32], dst: &mut [f32]) {
    for &(row0, col0) in tiles {
        let (row0, col0) = (usize::from(row0), usize::from(col0));
        #[cfg(target_arch = "x86_64")]
        if row0 >= 1 && row0 + TILE <= p && col0 + TILE <= p {
            quarter_tile_sse(p, row0, col0, src, dst);
            continue;
        }
        quarter_tile_scalar(p, row0, col0, src, dst);
    }
}

/// One tile of [`quarter_turn`], element by element (rows `qy >= 1` only).
fn quarter_tile_scalar(p: usize, row0: usize, col0: usize, src: &[f32], dst: &mut [f32]) {
    let cols = col0..(col0 + TILE).min(p);
    for qy in row0.max(1)..(row0 + TILE).min(p) {
        let column = p - qy;
        let out = &mut dst[qy * p + cols.start..qy * p + cols.end];
        for (d, qx) in out.iter_mut().zip(cols.clone()) {
            *d = src[qx * p + column];
        }
    }
}

/// One whole tile of [`quarter_turn`] (`1 <= row0`, `row0 + TILE <= P`, `col0 + TILE <=
/// P`) in 4 x 4 blocks: block rows `r..r+4`, columns `c..c+4` of `dst` are source rows
/// `c..c+4`, columns `P-r-3..=P-r`, transposed and flipped.
#[cfg(target_arch = "x86_64")]
fn quarter_tile_sse(p: usize, row0: usize, col0: usize, src: &[f32], dst: &mut [f32]) {
    use std::arch::x86_64::{
        _mm_loadu_ps, _mm_movehl_ps, _mm_movelh_ps, _mm_storeu_ps, _mm_unpackhi_ps, _mm_unpacklo_ps,
    };
    for r in (row0..row0 + TILE).step_by(4) {
        let first = p - r - 3;
        for c in (col0..col0 + TILE).step_by(4) {
            let rows: [&[f32]; 4] = std::array::from_fn(|k| &src[(c + k) * p + first..(c + k) * p + first + 4]);
            // SAFETY: SSE is part of the x86_64 baseline; every load reads a 4-element
            // slice taken (bounds checked) above, every store writes one taken just before.
            unsafe {
                let (v0, v1, v2, v3) = (
                    _mm_loadu_ps(rows[0].as_ptr()),
                    _mm_loadu_ps(rows[1].as_ptr()),
                    _mm_loadu_ps(rows[2].as_ptr()),
                    _mm_loadu_ps(rows[3].as_ptr()),
                );
                // Transpose: t_m holds column first + m of the four source rows.
                let (a, b) = (_mm_unpacklo_ps(v0, v1), _mm_unpacklo_ps(v2, v3));
                let (e, f) = (_mm_unpackhi_ps(v0, v1), _mm_unpackhi_ps(v2, v3));
                let t = [_mm_movelh_ps(a, b), _mm_movehl_ps(b, a), _mm_movelh_ps(e, f), _mm_movehl_ps(f, e)];
                // Destination row r + j reads source column P - r - j = first + 3 - j.
                for (j, tj) in t.iter().rev().enumerate() {
                    let out = &mut dst[(r + j) * p + c..(r + j) * p + c + 4];
                    _mm_storeu_ps(out.as_mut_ptr(), *tj);
                }
            }
        }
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

    /// The direct definition, in f64: rotated pixel q reads the zero-padded heightmap at
    /// `c + R(theta)(q - c)`, bilinear, "nothing" outside; then normalised.
    fn direct(frame: &RotationFrame, hm: &Heightmap, n: &Normalisation, i: usize, qx: usize, qy: usize) -> [f64; 4] {
        let s = frame.heightmap_size() as i64;
        let pad = frame.pad() as f64;
        let (px, py) = frame.rotated_to_padded(i, qx as f64, qy as f64);
        let (hx, hy) = (px - pad, py - pad);
        let (x0, y0) = (hx.floor(), hy.floor());
        let (fx, fy) = (hx - x0, hy - y0);
        let raw = |x: i64, y: i64| -> [f64; 4] {
            if x < 0 || y < 0 || x >= s || y >= s {
                return [0.0; 4];
            }
            let c = (y * s + x) as usize;
            let h = if hm.valid[c] && hm.height[c].is_finite() { f64::from(hm.height[c].max(0.0)) } else { 0.0 };
            [f64::from(hm.color[3 * c]), f64::from(hm.color[3 * c + 1]), f64::from(hm.color[3 * c + 2]), h]
        };
        let (x0, y0) = (x0 as i64, y0 as i64);
        let (a, b, c, d) = (raw(x0, y0), raw(x0 + 1, y0), raw(x0, y0 + 1), raw(x0 + 1, y0 + 1));
        std::array::from_fn(|k| {
            let v = a[k] * (1.0 - fx) * (1.0 - fy) + b[k] * fx * (1.0 - fy) + c[k] * (1.0 - fx) * fy + d[k] * fx * fy;
            if k < 3 {
                (v / 255.0 - f64::from(n.color_mean[k])) / f64::from(n.color_std[k])
            } else {
                (v - f64::from(n.height_mean)) / f64::from(n.height_std)
            }
        })
    }

    /// A heightmap with sharp edges in every channel (worst case for position errors).
    fn busy_heightmap(size: usize) -> Heightmap {
        let mut hm = Heightmap::new(size);
        for i in 0..size * size {
            let (row, col) = (i / size, i % size);
            let on = (row / 7 + col / 5) % 2 == 0;
            hm.height[i] = if on { 0.05 + (i % 13) as f32 * 0.004 } else { 0.0 };
            hm.valid[i] = i % 31 != 0;
            hm.color[3 * i] = if on { 255 } else { 0 };
            hm.color[3 * i + 1] = (i * 7 % 256) as u8;
            hm.color[3 * i + 2] = (row * 3 % 256) as u8;
        }
        hm.height[17] = f32::INFINITY;
        hm
    }

    #[test]
    fn every_rotation_matches_the_direct_definition() {
        let frame = RotationFrame::new(224, 320).unwrap();
        let n = Normalisation::VPG;
        let mut p = Preprocessor::new(frame.clone(), &n);
        let hm = busy_heightmap(224);
        let mut out = vec![0.0; p.input_len()];
        p.process(&hm, &mut out).unwrap();
        let pp = 320 * 320;
        let mut worst = 0.0f64;
        for i in 0..ROTATIONS {
            for qy in 0..320 {
                for qx in 0..320 {
                    let want = direct(&frame, &hm, &n, i, qx, qy);
                    for (k, w) in want.iter().enumerate() {
                        let got = f64::from(out[(i * 4 + k) * pp + qy * 320 + qx]);
                        worst = worst.max((got - w).abs());
                    }
                }
            }
        }
        // The parity test's tolerance against Python is 1e-4; this leaves room for f32.
        assert!(worst < 2e-5, "largest difference from the direct definition: {worst}");
    }

    /// The first pair written from the heightmap is, to the bit, the first pair sampled
    /// from the packed source (sharp edges, invalid, infinite and NaN heights included),
    /// and leaves the padding as prepared.
    #[test]
    fn the_first_pair_from_the_heightmap_is_the_sampled_first_pair() {
        let mut p = pre();
        let mut hm = busy_heightmap(224);
        hm.height[40] = f32::NAN;
        hm.height[41] = -0.2;
        hm.valid[42] = false;
        hm.height[42] = 0.3;
        p.load(&hm).unwrap();
        let len = p.rotation_len();
        let prepared = || {
            let mut v = vec![0.0f32; 2 * len];
            p.prepare_rotation(&mut v[..len]).unwrap();
            p.prepare_rotation(&mut v[len..]).unwrap();
            v
        };
        let (mut sampled, mut direct) = (prepared(), prepared());
        let (r, t) = sampled.split_at_mut(len);
        p.write_pair(0, r, t).unwrap();
        let (r, t) = direct.split_at_mut(len);
        p.first_pair().write(&hm, r, t).unwrap();
        let differing = sampled.iter().zip(&direct).filter(|(a, b)| a.to_bits() != b.to_bits()).count();
        assert_eq!(differing, 0, "{differing} of {} values differ", 2 * len);
        // Something was written: cell (0, 1), valid and high, is not padding in rotation 0.
        assert_ne!(direct[3 * 320 * 320 + 48 * 320 + 49].to_bits(), p.padding_values()[3].to_bits());
    }

    #[test]
    fn the_first_pair_refuses_wrong_sizes() {
        let p = pre();
        let len = p.rotation_len();
        let mut v = vec![0.0f32; 2 * len];
        let (r, t) = v.split_at_mut(len);
        assert!(matches!(
            p.first_pair().write(&Heightmap::new(100), r, t),
            Err(ModelError::Heightmap(HeightmapError::Size { found: 100, expected: 224 }))
        ));
        assert!(matches!(p.first_pair().write(&Heightmap::new(224), &mut r[1..], t), Err(ModelError::Config(_))));
        assert!(matches!(p.first_pair().write(&Heightmap::new(224), r, &mut t[1..]), Err(ModelError::Config(_))));
        let pp = 320 * 320;
        assert!(matches!(
            p.first_pair().write_channels(&Heightmap::new(224), 3..5, &mut r[..2 * pp], &mut t[..2 * pp]),
            Err(ModelError::Config(_))
        ));
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn sse_and_scalar_quarter_turns_are_the_same_copy() {
        let p = 320;
        let src: Vec<f32> = (0..p * p).map(|i| i as f32).collect();
        let (mut a, mut b) = (vec![-1.0f32; p * p], vec![-1.0f32; p * p]);
        for row0 in (TILE..p).step_by(TILE) {
            for col0 in (0..p).step_by(TILE) {
                quarter_tile_sse(p, row0, col0, &src, &mut a);
                quarter_tile_scalar(p, row0, col0, &src, &mut b);
            }
        }
        assert_eq!(a, b);
        // And it is the quarter turn: dst[qy][qx] = src[qx][P - qy].
        assert_eq!(a[17 * p + 5], src[5 * p + p - 17]);
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn sse_and_portable_strips_agree() {
        let mut p = pre();
        p.load(&busy_heightmap(224)).unwrap();
        let k = Kernel { src: &p.src, stride: p.src_stride, max: 224, scale: p.scale, offset: p.offset };
        for (i, span) in p.spans.iter().enumerate().step_by(97) {
            let rotation = p.ranges.iter().position(|&(a, b)| (a..b).contains(&i)).unwrap();
            let n = span.len as usize;
            let mut a = vec![vec![0.0f32; n]; 4];
            let mut b = vec![vec![0.0f32; n]; 4];
            let [a0, a1, a2, a3] = &mut a[..] else { unreachable!() };
            k.span_sse(span.x, span.y, p.steps[rotation], [a0, a1, a2, a3]);
            let [b0, b1, b2, b3] = &mut b[..] else { unreachable!() };
            k.span_portable(span.x, span.y, p.steps[rotation], [b0, b1, b2, b3]);
            for (x, y) in a.iter().flatten().zip(b.iter().flatten()) {
                assert!((x - y).abs() <= 1e-6 * x.abs().max(1.0), "span {i}: {x} vs {y}");
            }
        }
    }
}
