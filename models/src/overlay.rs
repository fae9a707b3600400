//! `hpsg model run`'s picture: the heightmap, its 8 Q maps as heat overlays, and the
//! chosen grasp drawn as an oriented gripper.
//!
//! Layout: a 3 x 3 grid of `S x S` tiles separated by 4-pixel gutters.
//!
//! ```text
//! +-----------+-----------+-----------+
//! | heightmap | rot 0 0°  | rot 1 22.5|   tile 0: colour heightmap, every grasp drawn
//! +-----------+-----------+-----------+   tiles 1..8: rotation i = yaw i*22.5 deg
//! | rot 2 45° | rot 3     | rot 4 90° |
//! +-----------+-----------+-----------+
//! | rot 5     | rot 6     | rot 7     |
//! +-----------+-----------+-----------+
//! ```
//!
//! * Heat: one colour scale ("inferno"-like, dark = low, yellow = high) over the min..max
//!   of all unmasked Q values of all rotations, so the tiles compare directly; blended
//!   over a darkened heightmap. Masked cells are flat grey.
//! * Each rotation tile shows its yaw as a short white line in its top-left corner
//!   (closing direction; image x = base x to the right, image y = base y downwards).
//! * The chosen grasp: a line along the closing axis, the gripper's opening long, with
//!   a short bar per finger, in white on tile 0 and on its rotation's tile, whose border
//!   is drawn yellow. Other actions (e.g. exploration candidates) in cyan.

use std::path::Path;

use hpsg_calib::heightmap::Heightmap;

use crate::contract::ROTATIONS;
use crate::error::ModelError;
use crate::preprocess::check_heightmap;
use crate::qmaps::QMaps;
use crate::select::GraspAction;

const GUTTER: usize = 4;
const COLS: usize = 3;
const INFERNO: [[f32; 3]; 5] =
    [[0.0, 0.0, 4.0], [87.0, 16.0, 110.0], [188.0, 55.0, 84.0], [249.0, 142.0, 9.0], [252.0, 255.0, 164.0]];

/// Drawing parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OverlayStyle {
    /// Length of the closing line in cells (2F-85: 85 mm at 2 mm/cell = 42.5).
    pub gripper_span_cells: f64,
    /// Length of each finger bar in cells.
    pub finger_cells: f64,
}

impl Default for OverlayStyle {
    fn default() -> Self {
        Self { gripper_span_cells: 42.5, finger_cells: 10.0 }
    }
}

/// An 8-bit RGB image, row-major.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RgbImage {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// `width * height * 3` bytes.
    pub data: Vec<u8>,
}

impl RgbImage {
    fn new(width: usize, height: usize, fill: [u8; 3]) -> Self {
        let mut data = Vec::with_capacity(width * height * 3);
        for _ in 0..width * height {
            data.extend_from_slice(&fill);
        }
        Self { width, height, data }
    }

    fn put(&mut self, x: i64, y: i64, c: [u8; 3]) {
        if x >= 0 && y >= 0 && (x as usize) < self.width && (y as usize) < self.height {
            let i = 3 * (y as usize * self.width + x as usize);
            self.data[i..i + 3].copy_from_slice(&c);
        }
    }

    /// Pixel at `(x, y)`; `None` outside.
    pub fn get(&self, x: usize, y: usize) -> Option<[u8; 3]> {
        (x < self.width && y < self.height).then(|| {
            let i = 3 * (y * self.width + x);
            [self.data[i], self.data[i + 1], self.data[i + 2]]
        })
    }
}

/// Renders the overlay grid (see the module docs).
pub fn render_overlay(
    hm: &Heightmap,
    q: &QMaps,
    chosen: Option<&GraspAction>,
    others: &[GraspAction],
    style: &OverlayStyle,
) -> Result<RgbImage, ModelError> {
    let s = q.size();
    check_heightmap(hm, s)?;
    let rows = (ROTATIONS + 1).div_ceil(COLS);
    let mut img = RgbImage::new(COLS * s + (COLS + 1) * GUTTER, rows * s + (rows + 1) * GUTTER, [24, 24, 24]);
    let origin =
        |tile: usize| ((GUTTER + (tile % COLS) * (s + GUTTER)) as i64, (GUTTER + (tile / COLS) * (s + GUTTER)) as i64);

    let (lo, hi) = q
        .as_slice()
        .iter()
        .filter(|v| v.is_finite())
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &v| (lo.min(v), hi.max(v)));
    let range = if hi > lo { hi - lo } else { 1.0 };

    for tile in 0..=ROTATIONS {
        let (ox, oy) = origin(tile);
        for row in 0..s {
            for col in 0..s {
                let i = row * s + col;
                let rgb = [hm.color[3 * i], hm.color[3 * i + 1], hm.color[3 * i + 2]];
                let px = if tile == 0 {
                    rgb
                } else {
                    let v = q.rotation(tile - 1)[i];
                    if v.is_finite() {
                        let heat = inferno((v - lo) / range);
                        let mut out = [0u8; 3];
                        for k in 0..3 {
                            out[k] = (0.3 * 0.5 * f32::from(rgb[k]) + 0.7 * heat[k]).round().clamp(0.0, 255.0) as u8;
                        }
                        out
                    } else {
                        [90, 90, 90]
                    }
                };
                img.put(ox + col as i64, oy + row as i64, px);
            }
        }
        if tile > 0 {
            let (sin, cos) = crate::rotation::yaw_rad(tile - 1).sin_cos();
            let c = (ox as f64 + 14.0, oy as f64 + 14.0);
            line(&mut img, (c.0 - 10.0 * cos, c.1 - 10.0 * sin), (c.0 + 10.0 * cos, c.1 + 10.0 * sin), [255, 255, 255]);
        }
    }

    let mut draw = |a: &GraspAction, color: [u8; 3], highlight: bool| {
        if a.rotation >= ROTATIONS {
            return;
        }
        for tile in [0, a.rotation + 1] {
            let (ox, oy) = origin(tile);
            gripper(&mut img, (ox as f64 + a.col as f64, oy as f64 + a.row as f64), a.rotation, style, color);
            if highlight && tile > 0 {
                border(&mut img, ox, oy, s as i64, [250, 220, 40]);
            }
        }
    };
    for a in others {
        draw(a, [60, 230, 230], false);
    }
    if let Some(a) = chosen {
        draw(a, [255, 255, 255], true);
    }
    Ok(img)
}

/// The colour heightmap alone (`S x S`, row 0 at the top) with `chosen` drawn in white
/// and `others` in cyan: one candidate's picture for people ranking candidates.
pub fn render_grasps(
    hm: &Heightmap,
    chosen: &GraspAction,
    others: &[GraspAction],
    style: &OverlayStyle,
) -> Result<RgbImage, ModelError> {
    check_heightmap(hm, hm.size)?;
    let s = hm.size;
    let mut img = RgbImage { width: s, height: s, data: hm.color.clone() };
    for (a, color) in others.iter().map(|a| (a, [60, 230, 230])).chain([(chosen, [255, 255, 255])]) {
        if a.rotation < ROTATIONS {
            gripper(&mut img, (a.col as f64, a.row as f64), a.rotation, style, color);
        }
    }
    Ok(img)
}

/// Encodes an image as PNG bytes.
pub fn encode_png(img: &RgbImage) -> Result<Vec<u8>, ModelError> {
    let mut out = Vec::new();
    let err = |e: png::EncodingError| ModelError::Write { path: "<png>".into(), reason: e.to_string() };
    {
        let mut enc = png::Encoder::new(&mut out, img.width as u32, img.height as u32);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut writer = enc.write_header().map_err(err)?;
        writer.write_image_data(&img.data).map_err(err)?;
    }
    Ok(out)
}

/// Renders and writes the overlay PNG to `path`.
pub fn write_overlay_png(
    path: &Path,
    hm: &Heightmap,
    q: &QMaps,
    chosen: Option<&GraspAction>,
    others: &[GraspAction],
) -> Result<(), ModelError> {
    let img = render_overlay(hm, q, chosen, others, &OverlayStyle::default())?;
    let bytes = encode_png(&img)?;
    std::fs::write(path, bytes).map_err(|e| ModelError::Write { path: path.to_owned(), reason: e.to_string() })
}

fn inferno(t: f32) -> [f32; 3] {
    let t = t.clamp(0.0, 1.0) * (INFERNO.len() - 1) as f32;
    let i = (t.floor() as usize).min(INFERNO.len() - 2);
    let f = t - i as f32;
    let (a, b) = (INFERNO[i], INFERNO[i + 1]);
    [a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1]), a[2] + f * (b[2] - a[2])]
}

fn gripper(img: &mut RgbImage, c: (f64, f64), rotation: usize, style: &OverlayStyle, color: [u8; 3]) {
    let (sin, cos) = crate::rotation::yaw_rad(rotation).sin_cos();
    let h = style.gripper_span_cells / 2.0;
    let f = style.finger_cells / 2.0;
    let (a, b) = ((c.0 - h * cos, c.1 - h * sin), (c.0 + h * cos, c.1 + h * sin));
    line(img, a, b, color);
    // Finger bars are perpendicular to the closing axis: normal (-sin, cos).
    for end in [a, b] {
        line(img, (end.0 + f * sin, end.1 - f * cos), (end.0 - f * sin, end.1 + f * cos), color);
    }
    for (dx, dy) in [(0, 0), (1, 0), (-1, 0), (0, 1), (0, -1)] {
        img.put(c.0.round() as i64 + dx, c.1.round() as i64 + dy, [255, 40, 40]);
    }
}

fn line(img: &mut RgbImage, a: (f64, f64), b: (f64, f64), color: [u8; 3]) {
    let steps = ((b.0 - a.0).abs().max((b.1 - a.1).abs()).ceil() as usize).max(1);
    for i in 0..=steps {
        let t = i as f64 / steps as f64;
        let (x, y) = (a.0 + t * (b.0 - a.0), a.1 + t * (b.1 - a.1));
        img.put(x.round() as i64, y.round() as i64, color);
    }
}

fn border(img: &mut RgbImage, ox: i64, oy: i64, s: i64, color: [u8; 3]) {
    for k in -2..s + 2 {
        for w in [-2, -1, s, s + 1] {
            img.put(ox + k, oy + w, color);
            img.put(ox + w, oy + k, color);
        }
    }
}
