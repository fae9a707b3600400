//! RGB-D frame -> heightmap projection (DESIGN §3, the VPG recipe), allocation-free.
//!
//! At load ([`HeightmapProjector::new`]) every pixel's viewing ray is undistorted and turned
//! into the base frame once, scaled by the calibration's depth-scale correction, so that a
//! pixel with metric depth `z` lands at `origin + ray * z`. Per frame
//! ([`HeightmapProjector::project`]) that is three multiply-adds, a cell lookup and a
//! compare: for each pixel with valid depth, the point is binned into the workspace grid and
//! the **highest point per cell wins** (its colour too). Heights are `z - z_bottom`, clamped
//! at 0 (points below the table are table noise); points above `z_top` or outside the
//! workspace footprint are ignored, as in VPG.
//!
//! **Invalid depth is explicit.** Depth 0 is "no measurement" and is skipped; a cell that no
//! valid pixel reached stays `valid = false` with height 0 and black colour, and the policy
//! masks it out. [`ProjectionStats`] counts each kind of skipped pixel.
//!
//! Depth in metres is `units x frame.header.depth_scale_m` (per frame, from the header) x
//! the calibration's unitless `camera.depth_scale`.
//!
//! Pixels whose rays cannot reach the workspace footprint below its top (for a camera
//! 0.95 m up with a 640x480, fx = 600 lens, about half the image) are skipped without being
//! read; the per-row spans are precomputed with the rays.
//!
//! **Two threads.** [`HeightmapProjector::halves`] splits the image rows into two parts of
//! equal work; each part is projected into a heightmap of its own
//! ([`HeightmapProjector::project_rows`], one per thread) and [`HeightmapProjector::merge`]
//! joins them into exactly the heightmap one [`HeightmapProjector::project`] makes. The
//! pipelined model front end does this with its pre-processing worker, which is idle while
//! the frame is projected.

use crate::camera::CameraModel;
use crate::config::Calibration;
use crate::error::CalibError;
use crate::heightmap::Heightmap;
use crate::workspace::Workspace;
use hpsg_hal::frame::FrameView;
use serde::Serialize;
use std::ops::Range;

/// Why a frame could not be projected (the calibration and the frame disagree).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ProjectionError {
    /// The frame is not the calibrated image size.
    #[error("frame is {got_width}x{got_height}, the calibration is for {width}x{height}")]
    FrameSize { width: usize, height: usize, got_width: usize, got_height: usize },
    /// Colour/depth slices do not cover the image.
    #[error("frame payload has {color} colour bytes and {depth} depth values for {pixels} pixels")]
    Payload { pixels: usize, color: usize, depth: usize },
    /// The output heightmap has the wrong size.
    #[error("heightmap has {got} cells a side, the workspace grid {expected}")]
    HeightmapSize { expected: usize, got: usize },
    /// The header's depth scale is not a positive number.
    #[error("frame depth_scale_m = {0} is not a positive number")]
    DepthScale(f32),
    /// A part of the image to project is not a range of its rows.
    #[error("rows {start}..{end} are not a range of the image's {height} rows")]
    Rows { start: usize, end: usize, height: usize },
}

/// What happened to the pixels of one frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct ProjectionStats {
    /// Pixels with a depth measurement that landed in a cell.
    pub used: usize,
    /// Pixels with depth 0 (no measurement).
    pub invalid_depth: usize,
    /// Valid pixels outside the workspace footprint.
    pub outside: usize,
    /// Valid pixels above the workspace top.
    pub above_top: usize,
    /// Pixels whose ray could not be computed at load (distortion); 0 for a sane model.
    pub no_ray: usize,
    /// Pixels never read: their rays cannot reach the workspace below its top (precomputed
    /// at load, the same for every frame).
    pub outside_roi: usize,
    /// Cells that received at least one point.
    pub valid_cells: usize,
}

/// Precomputed per-pixel rays in the base frame and the grid parameters.
#[derive(Debug, Clone)]
pub struct HeightmapProjector {
    width: usize,
    height: usize,
    /// Per pixel: base-frame ray for one metre of raw depth, with the depth-scale correction
    /// folded in. NaN for pixels without a ray.
    rays: Vec<[f32; 3]>,
    /// Camera origin relative to the grid corner: (x - x_min, y - y_min, z - z_bottom).
    origin: [f32; 3],
    inv_resolution: f32,
    size: usize,
    max_height: f32,
    no_ray: usize,
    /// Per image row, the pixel columns `[start, end)` whose rays can land in the workspace.
    spans: Vec<(usize, usize)>,
    outside_roi: usize,
}

impl HeightmapProjector {
    /// Precomputes the ray table of a validated calibration.
    pub fn new(calibration: &Calibration) -> Result<Self, CalibError> {
        Self::from_parts(calibration.camera(), calibration.workspace())
    }

    /// Precomputes the ray table from a camera model and workspace.
    pub fn from_parts(camera: &CameraModel, workspace: &Workspace) -> Result<Self, CalibError> {
        let (width, height) = (camera.intrinsics.width as usize, camera.intrinsics.height as usize);
        let rotation = camera.base_from_camera.rotation;
        let mut rays = Vec::with_capacity(width * height);
        let mut no_ray = 0;
        for v in 0..height {
            for u in 0..width {
                match camera.ray(u as f64, v as f64) {
                    Some(r) => {
                        let d = rotation * (r * camera.depth_scale);
                        rays.push([d.x as f32, d.y as f32, d.z as f32]);
                    }
                    None => {
                        no_ray += 1;
                        rays.push([f32::NAN; 3]);
                    }
                }
            }
        }
        // A handful of corner pixels may fail for a wild lens; most of the image must not.
        if no_ray > width * height / 100 {
            return Err(CalibError::invalid(
                "camera.distortion",
                format!("{no_ray} of {} pixels have no invertible ray", width * height),
            ));
        }
        let t = camera.base_from_camera.translation.vector;
        let (spans, outside_roi) = roi_spans(camera, workspace, width, height);
        Ok(Self {
            width,
            height,
            rays,
            origin: [(t.x - workspace.x_min) as f32, (t.y - workspace.y_min) as f32, (t.z - workspace.z_bottom) as f32],
            inv_resolution: (1.0 / workspace.resolution) as f32,
            size: workspace.size,
            max_height: (workspace.z_top - workspace.z_bottom) as f32,
            no_ray,
            spans,
            outside_roi,
        })
    }

    /// Image size the projector was built for.
    pub fn image_size(&self) -> (usize, usize) {
        (self.width, self.height)
    }

    /// A heightmap of the right size, to allocate once and reuse for every frame.
    pub fn new_heightmap(&self) -> Heightmap {
        Heightmap::new(self.size)
    }

    /// Projects one registered RGB-D frame into `out` (fully overwritten). No allocation.
    pub fn project(&self, frame: &FrameView<'_>, out: &mut Heightmap) -> Result<ProjectionStats, ProjectionError> {
        self.project_rows(frame, 0..self.height, out)
    }

    /// The image rows split in two parts of about equal work (pixels inside the row
    /// spans), for projecting a frame on two threads: [`Self::project_rows`] of each part
    /// into its own heightmap, then [`Self::merge`]. [`Self::split`] at one half.
    pub fn halves(&self) -> [Range<usize>; 2] {
        self.split(0.5)
    }

    /// The image rows split in two parts, the first the fewest rows that hold at least
    /// `share` of the pixels read (those inside the row spans); `share` is clamped to
    /// `0..=1`, and one that is not a number reads as one half. Pixels of equal count are
    /// not of equal cost (those outside the footprint are dropped early), so a caller that
    /// measures both parts can move the split to where they take equal time.
    pub fn split(&self, share: f64) -> [Range<usize>; 2] {
        let share = if share.is_nan() { 0.5 } else { share.clamp(0.0, 1.0) };
        let total: usize = self.spans.iter().map(|&(a, b)| b - a).sum();
        let wanted = share * total as f64;
        let mut seen = 0;
        let split = self
            .spans
            .iter()
            .position(|&(a, b)| {
                seen += b - a;
                seen as f64 >= wanted
            })
            .map_or(self.height, |row| row + 1);
        [0..split, split..self.height]
    }

    /// [`Self::project`] of the pixels of image rows `rows` only: `out` is the heightmap of
    /// that part of the frame (fully overwritten). The pixel counts are the part's;
    /// `no_ray` and `outside_roi`, which are the whole image's, are 0 until [`Self::merge`].
    pub fn project_rows(
        &self,
        frame: &FrameView<'_>,
        rows: Range<usize>,
        out: &mut Heightmap,
    ) -> Result<ProjectionStats, ProjectionError> {
        let (w, h) = (frame.width(), frame.height());
        if w != self.width || h != self.height {
            return Err(ProjectionError::FrameSize {
                width: self.width,
                height: self.height,
                got_width: w,
                got_height: h,
            });
        }
        let pixels = w * h;
        // The row slices below index within `pixels`; this check makes them infallible.
        if frame.color.len() < pixels * 3 || frame.depth.len() < pixels {
            return Err(ProjectionError::Payload { pixels, color: frame.color.len(), depth: frame.depth.len() });
        }
        let n = self.size;
        self.check_heightmap(out)?;
        let scale = frame.header.depth_scale_m;
        if !(scale > 0.0 && scale.is_finite()) {
            return Err(ProjectionError::DepthScale(scale));
        }
        if rows.start > rows.end || rows.end > h {
            return Err(ProjectionError::Rows { start: rows.start, end: rows.end, height: h });
        }

        // Empty cells hold a negative sentinel during the pass, so "highest wins" is a single
        // compare (every real height is >= 0); a final pass over the cells turns it into the
        // contract's `valid = false, height = 0`.
        const EMPTY: f32 = -1.0;
        out.height.fill(EMPTY);
        out.color.fill(0);

        let whole = rows == (0..h);
        let mut stats = ProjectionStats::default();
        if whole {
            (stats.no_ray, stats.outside_roi) = (self.no_ray, self.outside_roi);
        }
        let [ox, oy, oz] = self.origin;
        let inv_res = self.inv_resolution;
        let limit = n as f32;
        let max_height = self.max_height;
        let heights = &mut out.height[..n * n];
        let colors = &mut out.color[..n * n * 3];
        for (v, &(u0, u1)) in self.spans.iter().enumerate().take(rows.end).skip(rows.start) {
            let row = v * w;
            let depth_row = &frame.depth[row + u0..row + u1];
            let ray_row = &self.rays[row + u0..row + u1];
            let color_row = &frame.color[(row + u0) * 3..(row + u1) * 3];
            for ((&d, ray), rgb) in depth_row.iter().zip(ray_row).zip(color_row.chunks_exact(3)) {
                if d == 0 {
                    stats.invalid_depth += 1;
                    continue;
                }
                let z = d as f32 * scale;
                let hgt = oz + ray[2] * z;
                // Columns follow x, rows follow y (VPG); NaN rays fail every comparison below.
                let cx = (ox + ray[0] * z) * inv_res;
                let cy = (oy + ray[1] * z) * inv_res;
                if !(cx >= 0.0 && cx < limit && cy >= 0.0 && cy < limit) {
                    // Pixels without a ray are already counted in `no_ray`.
                    if !ray[0].is_nan() {
                        stats.outside += 1;
                    }
                    continue;
                }
                if hgt > max_height {
                    stats.above_top += 1;
                    continue;
                }
                let hgt = hgt.max(0.0);
                let cell = cy as usize * n + cx as usize;
                stats.used += 1;
                // Highest point wins (the first point of an empty cell beats the sentinel; of
                // equal heights the first stays).
                if hgt > heights[cell] {
                    heights[cell] = hgt;
                    colors[cell * 3..cell * 3 + 3].copy_from_slice(rgb);
                }
            }
        }
        let mut valid_cells = 0;
        for (h, valid) in heights.iter_mut().zip(out.valid.iter_mut()) {
            *valid = *h >= 0.0;
            valid_cells += *valid as usize;
            *h = h.max(0.0);
        }
        stats.valid_cells = valid_cells;
        Ok(stats)
    }

    /// Whether `hm` is this projector's grid, every buffer included.
    fn check_heightmap(&self, hm: &Heightmap) -> Result<(), ProjectionError> {
        let n = self.size;
        if hm.size != n || hm.height.len() != n * n || hm.color.len() != n * n * 3 || hm.valid.len() != n * n {
            return Err(ProjectionError::HeightmapSize { expected: n, got: hm.size });
        }
        Ok(())
    }

    /// Merges the heightmap of the second part of [`Self::halves`] into that of the first,
    /// so `first` becomes the whole frame's heightmap, to the bit what [`Self::project`]
    /// makes: per cell the higher point wins, and of equal heights the first part's (its
    /// pixels come first in row-major order). Returns the whole frame's counts.
    pub fn merge(
        &self,
        first: &mut Heightmap,
        first_stats: &ProjectionStats,
        second: &Heightmap,
        second_stats: &ProjectionStats,
    ) -> Result<ProjectionStats, ProjectionError> {
        self.check_heightmap(first)?;
        self.check_heightmap(second)?;
        let mut valid_cells = 0;
        let cells = first.height.iter_mut().zip(first.valid.iter_mut()).zip(&second.height).zip(&second.valid);
        for (cell, (((height, valid), &other), &other_valid)) in cells.enumerate() {
            if other_valid && (!*valid || other > *height) {
                (*height, *valid) = (other, true);
                first.color[cell * 3..cell * 3 + 3].copy_from_slice(&second.color[cell * 3..cell * 3 + 3]);
            }
            valid_cells += usize::from(*valid);
        }
        Ok(ProjectionStats {
            used: first_stats.used + second_stats.used,
            invalid_depth: first_stats.invalid_depth + second_stats.invalid_depth,
            outside: first_stats.outside + second_stats.outside,
            above_top: first_stats.above_top + second_stats.above_top,
            no_ray: self.no_ray,
            outside_roi: self.outside_roi,
            valid_cells,
        })
    }
}

/// Per image row, the column span of pixels whose viewing ray can put a point inside the
/// workspace footprint at or below its top (grown by one cell so f32 rounding in the
/// per-frame loop never loses a pixel), and the number of pixels outside all spans.
///
/// Below `z_top` a ray is a half-line; it can land in the footprint only if that half-line's
/// xy projection meets the footprint square (2D slab test). Rows are scanned for the first
/// and last such pixel, so a span is a superset of the pixels that can contribute.
fn roi_spans(camera: &CameraModel, ws: &Workspace, width: usize, height: usize) -> (Vec<(usize, usize)>, usize) {
    let o = camera.base_from_camera.translation.vector;
    let m = ws.resolution;
    let (lo, hi) = ([ws.x_min - m, ws.y_min - m], [ws.x_max + m, ws.y_max + m]);
    let z_top = ws.z_top + m;
    let can_land = |u: usize, v: usize| -> bool {
        let Some(r) = camera.ray(u as f64, v as f64) else { return false };
        let d = camera.base_from_camera.rotation * r;
        // Start of the half-line: where the ray passes below the top (or its origin).
        let t0 = if o.z <= z_top {
            0.0
        } else if d.z < 0.0 {
            (z_top - o.z) / d.z
        } else {
            return false;
        };
        let (mut t_min, mut t_max) = (t0, f64::INFINITY);
        for k in 0..2 {
            if d[k].abs() < 1e-15 {
                if o[k] < lo[k] || o[k] > hi[k] {
                    return false;
                }
                continue;
            }
            let (a, b) = ((lo[k] - o[k]) / d[k], (hi[k] - o[k]) / d[k]);
            t_min = t_min.max(a.min(b));
            t_max = t_max.min(a.max(b));
        }
        t_min <= t_max
    };
    let mut spans = Vec::with_capacity(height);
    let mut outside = 0;
    for v in 0..height {
        let start = (0..width).find(|&u| can_land(u, v));
        let span = match start {
            Some(s) => {
                let end = (s..width).rev().find(|&u| can_land(u, v)).map_or(s, |e| e + 1);
                (s, end)
            }
            None => (0, 0),
        };
        outside += width - (span.1 - span.0);
        spans.push(span);
    }
    (spans, outside)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::PoseSection;
    use crate::config::tests::{edited, sim};
    use crate::synthetic::{Scene, SceneBox, render};
    use hpsg_hal::frame::FrameHeader;
    use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
    use std::alloc::{GlobalAlloc, Layout, System};
    use std::cell::Cell;

    /// Counts allocations of the current thread, to prove `project` allocates nothing.
    struct CountingAlloc;
    thread_local! {
        static ALLOCS: Cell<usize> = const { Cell::new(0) };
    }
    unsafe impl GlobalAlloc for CountingAlloc {
        unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
            ALLOCS.with(|a| a.set(a.get() + 1));
            // SAFETY: forwarded unchanged to the system allocator.
            unsafe { System.alloc(layout) }
        }
        unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
            // SAFETY: forwarded unchanged to the system allocator.
            unsafe { System.dealloc(ptr, layout) }
        }
    }
    #[global_allocator]
    static GLOBAL: CountingAlloc = CountingAlloc;

    const TABLE: [u8; 3] = [90, 90, 90];

    fn scene() -> (Scene, Vec<SceneBox>) {
        let big = SceneBox { min: [0.40, -0.10, 0.0], max: [0.46, -0.05, 0.03], color: [200, 30, 30] };
        // Stacked on the big one: the higher top must win where they overlap.
        let top = SceneBox { min: [0.42, -0.09, 0.03], max: [0.44, -0.07, 0.05], color: [30, 200, 30] };
        let far = SceneBox { min: [0.60, 0.12, 0.0], max: [0.65, 0.20, 0.0415], color: [30, 30, 200] };
        let boxes = vec![big, top, far];
        (Scene { table_z: 0.0, table_color: TABLE, boxes: boxes.clone() }, boxes)
    }

    /// Expected (height, colour) of the cell centred at (x, y), or `None` within one cell of
    /// a box edge, where the footprint is only known to a cell.
    fn expected(boxes: &[SceneBox], x: f64, y: f64, margin: f64) -> Option<(f64, [u8; 3])> {
        let mut best = (0.0, TABLE);
        for b in boxes {
            let inside =
                x > b.min[0] + margin && x < b.max[0] - margin && y > b.min[1] + margin && y < b.max[1] - margin;
            let outside =
                x < b.min[0] - margin || x > b.max[0] + margin || y < b.min[1] - margin || y > b.max[1] + margin;
            if !inside && !outside {
                return None;
            }
            if inside && b.max[2] > best.0 {
                best = (b.max[2], b.color);
            }
        }
        Some(best)
    }

    /// Whether `p` is seen by the camera: the open segment camera -> p enters no box (exact
    /// slab test; a point on a box face is not hidden by its own box).
    fn visible(cal: &Calibration, boxes: &[SceneBox], p: Vector3<f64>) -> bool {
        let o = cal.camera().base_from_camera.translation.vector;
        let d = p - o;
        boxes.iter().all(|b| {
            let (mut t0, mut t1): (f64, f64) = (0.0, 1.0 - 1e-9);
            for k in 0..3 {
                if d[k].abs() < 1e-15 {
                    if o[k] <= b.min[k] || o[k] >= b.max[k] {
                        return true;
                    }
                    continue;
                }
                let (a, c) = ((b.min[k] - o[k]) / d[k], (b.max[k] - o[k]) / d[k]);
                t0 = t0.max(a.min(c));
                t1 = t1.min(a.max(c));
            }
            t0 >= t1
        })
    }

    /// Whether the whole top surface of cell (x, y) at height `h` is seen (corners + centre).
    fn cell_visible(cal: &Calibration, boxes: &[SceneBox], x: f64, y: f64, h: f64, half: f64) -> bool {
        let e = half * 0.95;
        [(0.0, 0.0), (-e, -e), (e, -e), (e, e), (-e, e)]
            .iter()
            .all(|(dx, dy)| visible(cal, boxes, Vector3::new(x + dx, y + dy, h)))
    }

    /// The sim cell's straight-down camera with a real lens's distortion.
    fn distorted() -> Calibration {
        let text = edited(
            "distortion = { k1 = 0.0, k2 = 0.0, p1 = 0.0, p2 = 0.0, k3 = 0.0 }",
            "distortion = { k1 = -0.05, k2 = 0.01, p1 = 0.0005, p2 = -0.0003, k3 = 0.0 }",
        );
        Calibration::from_toml_str(&text).unwrap()
    }

    /// Projects the rendered scene and checks every cell against the geometry.
    fn check(cal: &Calibration, depth_unit_m: f32, require_coverage: bool) -> ProjectionStats {
        let (scene, boxes) = scene();
        let frame = render(cal.camera(), &scene, depth_unit_m);
        let projector = HeightmapProjector::new(cal).unwrap();
        let mut hm = projector.new_heightmap();
        let stats = projector.project(&frame.view(), &mut hm).unwrap();
        let ws = cal.workspace();
        let (mut checked_box, mut checked_table) = (0, 0);
        for r in 0..ws.size {
            for c in 0..ws.size {
                let (x, y) = ws.cell_center(r, c).unwrap();
                let i = hm.index(r, c);
                let Some((h, rgb)) = expected(&boxes, x, y, ws.resolution) else { continue };
                if !hm.valid[i] {
                    // Only cells partly hidden behind a box may be empty (or, for a far camera,
                    // cells between sparse pixels).
                    let hidden = !cell_visible(cal, &boxes, x, y, h, ws.resolution / 2.0);
                    assert!(hidden || !require_coverage, "visible cell ({r}, {c}) at {h} m empty");
                    continue;
                }
                assert!((hm.height[i] as f64 - h).abs() < 1e-3, "({r}, {c}): {} vs {h}", hm.height[i]);
                assert_eq!(&hm.color[i * 3..i * 3 + 3], &rgb, "({r}, {c})");
                if h > 0.0 {
                    checked_box += 1;
                } else {
                    checked_table += 1;
                }
            }
        }
        assert!(checked_box > 900, "{checked_box}");
        assert!(checked_table > 40_000, "{checked_table}");
        stats
    }

    #[test]
    fn straight_down_camera_with_distortion_recovers_plane_and_boxes() {
        let cal = distorted();
        // 1 mm depth units, like a RealSense at its default scale.
        let stats = check(&cal, 0.001, true);
        assert_eq!(stats.invalid_depth, 0);
        assert!(stats.outside > 0 && stats.used > 0);
        // Every cell is seen except the table in the boxes' shadows.
        assert!(stats.valid_cells > 224 * 224 * 99 / 100, "{stats:?}");
        assert!(stats.valid_cells < 224 * 224, "{stats:?}");
    }

    #[test]
    fn tilted_camera_with_depth_scale_error_recovers_heights() {
        // 15 deg tilt about base y, looking at the workspace centre from +x; the sensor reads
        // depth 1.5 % short and the calibration knows it.
        let mut raw = sim().raw().clone();
        let tilt = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 15f64.to_radians())
            * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
        let pos = Vector3::new(0.5 + 0.9 * 15f64.to_radians().tan(), 0.02, 0.9);
        raw.camera.base_from_camera = PoseSection::from_isometry(&Isometry3::from_parts(Translation3::from(pos), tilt));
        raw.camera.depth_scale = 1.015;
        let cal = Calibration::from_raw(raw).unwrap();
        let stats = check(&cal, 0.0001, false);
        assert!(stats.valid_cells > 224 * 224 * 9 / 10, "{stats:?}");
    }

    /// Plain f64 VPG projection over every pixel (no ray table, no ROI): the reference.
    fn reference_projection(cal: &Calibration, frame: &crate::synthetic::SyntheticFrame) -> (Vec<Option<f64>>, usize) {
        let ws = cal.workspace();
        let cam = cal.camera();
        let w = frame.header.width as usize;
        let mut cells = vec![None::<f64>; ws.size * ws.size];
        let mut used = 0;
        for (i, &d) in frame.depth.iter().enumerate() {
            if d == 0 {
                continue;
            }
            let raw = d as f64 * frame.header.depth_scale_m as f64;
            let Some(p) = cam.unproject_base((i % w) as f64, (i / w) as f64, raw) else { continue };
            let Some((r, c)) = ws.cell_of(p.x, p.y) else { continue };
            if p.z > ws.z_top {
                continue;
            }
            used += 1;
            let h = (p.z - ws.z_bottom).max(0.0);
            let cell = &mut cells[r * ws.size + c];
            *cell = Some(cell.map_or(h, |old: f64| old.max(h)));
        }
        (cells, used)
    }

    #[test]
    fn matches_a_plain_reference_projection_and_skips_only_unreachable_pixels() {
        let cal = distorted();
        let (scene, _) = scene();
        let frame = render(cal.camera(), &scene, 0.0001);
        let projector = HeightmapProjector::new(&cal).unwrap();
        let mut hm = projector.new_heightmap();
        let stats = projector.project(&frame.view(), &mut hm).unwrap();
        let (reference, used) = reference_projection(&cal, &frame);
        // f32 vs f64 may move a point sitting exactly on a cell edge; nothing else differs.
        assert!(stats.used.abs_diff(used) <= used / 10_000, "{} vs {used}", stats.used);
        let mut differ = 0;
        for (i, r) in reference.iter().enumerate() {
            match (r, hm.valid[i]) {
                (Some(h), true) if (hm.height[i] as f64 - h).abs() < 1e-4 => {}
                (None, false) => {}
                _ => differ += 1,
            }
        }
        assert!(differ <= 20, "{differ} cells differ");
        // About half of this image cannot see the workspace and is never read.
        assert!(stats.outside_roi > 640 * 480 / 4 && stats.outside_roi < 640 * 480 * 3 / 4, "{stats:?}");
    }

    #[test]
    fn two_halves_merged_are_the_whole_projection_to_the_bit() {
        let cal = distorted();
        let (mut scene, _) = scene();
        // A box poking through the top and a hole in the depth, so every kind of pixel
        // occurs, and a box across the split row, so cells get points from both halves.
        scene.boxes.push(SceneBox { min: [0.30, 0.05, 0.0], max: [0.34, 0.09, 0.35], color: [7, 8, 9] });
        scene.boxes.push(SceneBox { min: [0.45, -0.03, 0.0], max: [0.55, 0.03, 0.02], color: [9, 9, 1] });
        let mut frame = render(cal.camera(), &scene, 0.001);
        for v in 200..230 {
            frame.depth[v * 640 + 280..v * 640 + 330].fill(0);
        }
        let projector = HeightmapProjector::new(&cal).unwrap();
        let mut whole = projector.new_heightmap();
        let expected = projector.project(&frame.view(), &mut whole).unwrap();
        assert!(expected.invalid_depth > 0 && expected.outside > 0 && expected.above_top > 0, "{expected:?}");

        let [top, bottom] = projector.halves();
        assert_eq!((top.start, top.end, bottom.end), (0, bottom.start, 480));
        let (mut first, mut second) = (projector.new_heightmap(), projector.new_heightmap());
        let a = projector.project_rows(&frame.view(), top.clone(), &mut first).unwrap();
        let b = projector.project_rows(&frame.view(), bottom.clone(), &mut second).unwrap();
        // Equal work: the first part is the fewest rows that hold at least half the pixels
        // read (those inside the row spans).
        let read = |s: &ProjectionStats| s.used + s.invalid_depth + s.outside + s.above_top;
        let (first_part, total) = (read(&a), read(&a) + read(&b));
        let (u0, u1) = projector.spans[top.end - 1];
        assert!(2 * first_part >= total && 2 * (first_part - (u1 - u0)) < total, "{a:?} {b:?}");

        // The halves' split and others: each pair merged is the whole projection.
        let bits = |h: &[f32]| h.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        let mut shared_cells = 0;
        for split in [top.end, 1, 150, 239, 240, 241, 333, 479] {
            let a = projector.project_rows(&frame.view(), 0..split, &mut first).unwrap();
            let b = projector.project_rows(&frame.view(), split..480, &mut second).unwrap();
            shared_cells += first.valid.iter().zip(&second.valid).filter(|(x, y)| **x && **y).count();
            let merged = projector.merge(&mut first, &a, &second, &b).unwrap();
            assert_eq!(merged, expected, "split at row {split}");
            assert_eq!(first.valid, whole.valid, "split at row {split}");
            assert_eq!(first.color, whole.color, "split at row {split}");
            assert_eq!(bits(&first.height), bits(&whole.height), "split at row {split}");
        }
        // Cells reached from both parts, so the merge had something to decide.
        assert!(shared_cells > 20, "{shared_cells}");

        let e = projector.project_rows(&frame.view(), 300..481, &mut second).unwrap_err();
        assert_eq!(e.to_string(), "rows 300..481 are not a range of the image's 480 rows");
        let mut small = Heightmap::new(100);
        assert!(matches!(
            projector.merge(&mut first, &a, &small, &b),
            Err(ProjectionError::HeightmapSize { expected: 224, got: 100 })
        ));
        assert!(projector.merge(&mut small, &a, &second, &b).is_err());
        // The right size with a short buffer is refused too, whichever buffer it is.
        for cut in 0..3 {
            let mut short = projector.new_heightmap();
            match cut {
                0 => drop(short.height.pop()),
                1 => drop(short.color.pop()),
                _ => drop(short.valid.pop()),
            }
            assert!(projector.merge(&mut first, &a, &short, &b).is_err(), "buffer {cut}");
        }
    }

    #[test]
    fn a_split_gives_the_first_part_its_share_of_the_pixels_read() {
        let projector = HeightmapProjector::new(&sim()).unwrap();
        let read = |rows: &Range<usize>| projector.spans[rows.clone()].iter().map(|&(a, b)| b - a).sum::<usize>();
        let total = read(&(0..480));
        for share in [0.1, 0.3, 0.5, 0.62, 0.9] {
            let [first, second] = projector.split(share);
            assert_eq!((first.start, first.end, second.end), (0, second.start, 480), "{share}");
            // The fewest rows that hold the share: without its last row it falls short.
            let (u0, u1) = projector.spans[first.end - 1];
            let wanted = share * total as f64;
            assert!(read(&first) as f64 >= wanted && ((read(&first) - (u1 - u0)) as f64) < wanted, "{share}");
        }
        assert_eq!(projector.split(0.5), projector.halves());
        assert_eq!(projector.split(f64::NAN), projector.halves());
        // Out of range is clamped: every pixel read to the first part (the rows below the
        // last span read nothing), or the fewest rows holding none.
        let [first, second] = projector.split(7.0);
        assert_eq!((read(&first), read(&second)), (total, 0));
        assert_eq!(projector.split(1.0), [first, second]);
        let [first, _] = projector.split(-1.0);
        assert_eq!(first, 0..1);
    }

    #[test]
    fn merge_takes_the_higher_point_and_keeps_the_first_on_equal_heights() {
        let projector = HeightmapProjector::new(&sim()).unwrap();
        let (mut first, mut second) = (projector.new_heightmap(), projector.new_heightmap());
        // Cell 0: only the first has a point; 1: only the second; 2: the second is higher;
        // 3: equal heights; 4: the first is higher; 5: neither.
        for (cell, a, b) in [
            (0, Some(0.1), None),
            (1, None, Some(0.2)),
            (2, Some(0.1), Some(0.3)),
            (3, Some(0.4), Some(0.4)),
            (4, Some(0.5), Some(0.0)),
        ] {
            for (hm, h, rgb) in [(&mut first, a, [1, 1, 1]), (&mut second, b, [2, 2, 2])] {
                if let Some(h) = h {
                    (hm.height[cell], hm.valid[cell]) = (h, true);
                    hm.color[cell * 3..cell * 3 + 3].copy_from_slice(&rgb);
                }
            }
        }
        let a = ProjectionStats { used: 4, invalid_depth: 1, outside: 2, above_top: 3, ..Default::default() };
        let b = ProjectionStats { used: 4, invalid_depth: 10, outside: 20, above_top: 30, ..Default::default() };
        let stats = projector.merge(&mut first, &a, &second, &b).unwrap();
        assert_eq!(&first.valid[..6], &[true, true, true, true, true, false]);
        assert_eq!(&first.height[..6], &[0.1, 0.2, 0.3, 0.4, 0.5, 0.0]);
        assert_eq!(&first.color[..18], &[1, 1, 1, 2, 2, 2, 2, 2, 2, 1, 1, 1, 1, 1, 1, 0, 0, 0]);
        assert_eq!((stats.used, stats.invalid_depth, stats.outside, stats.above_top), (8, 11, 22, 33));
        assert_eq!((stats.valid_cells, stats.no_ray, stats.outside_roi), (5, projector.no_ray, projector.outside_roi));
    }

    #[test]
    fn invalid_depth_is_explicit() {
        let cal = sim();
        let (scene, _) = scene();
        let mut frame = render(cal.camera(), &scene, 0.001);
        // A 40x30 pixel hole (a specular highlight) at the image centre.
        let w = frame.header.width as usize;
        for v in 225..255 {
            for u in 300..340 {
                frame.depth[v * w + u] = 0;
            }
        }
        let projector = HeightmapProjector::new(&cal).unwrap();
        let mut hm = projector.new_heightmap();
        let stats = projector.project(&frame.view(), &mut hm).unwrap();
        assert_eq!(stats.invalid_depth, 1200);
        // The hole covers ~63 x 47 mm of table around the centre: those cells are empty,
        // with height 0 and no colour, and flagged invalid for the policy's mask.
        let ws = cal.workspace();
        let (r, c) = ws.cell_of(0.5, 0.0).unwrap();
        let i = hm.index(r, c);
        assert!(!hm.valid[i]);
        assert_eq!(hm.height[i], 0.0);
        assert_eq!(&hm.color[i * 3..i * 3 + 3], &[0, 0, 0]);
        let empty = hm.valid.iter().filter(|v| !**v).count();
        assert!(empty > 600, "{empty}");
    }

    #[test]
    fn points_above_the_top_are_ignored() {
        let cal = sim();
        let tall = SceneBox { min: [0.48, -0.02, 0.0], max: [0.52, 0.02, 0.35], color: [1, 2, 3] };
        let scene = Scene { table_z: 0.0, table_color: TABLE, boxes: vec![tall] };
        let frame = render(cal.camera(), &scene, 0.0001);
        let projector = HeightmapProjector::new(&cal).unwrap();
        let mut hm = projector.new_heightmap();
        let stats = projector.project(&frame.view(), &mut hm).unwrap();
        assert!(stats.above_top > 500, "{stats:?}");
        assert!(hm.height.iter().all(|&h| h <= 0.3 + 1e-6));
    }

    #[test]
    fn projection_does_not_allocate_and_reuses_the_heightmap() {
        let cal = sim();
        let (scene, _) = scene();
        let frame = render(cal.camera(), &scene, 0.001);
        let projector = HeightmapProjector::new(&cal).unwrap();
        let mut hm = projector.new_heightmap();
        let first = projector.project(&frame.view(), &mut hm).unwrap();
        let before = ALLOCS.with(|a| a.get());
        let again = projector.project(&frame.view(), &mut hm).unwrap();
        assert_eq!(ALLOCS.with(|a| a.get()), before, "project allocated");
        assert_eq!(first, again);
    }

    #[test]
    fn mismatched_frames_are_errors() {
        let cal = sim();
        let projector = HeightmapProjector::new(&cal).unwrap();
        let mut hm = projector.new_heightmap();
        let header = FrameHeader::new(1, 0, 320, 240, 0.001);
        let (c, d) = (vec![0u8; 320 * 240 * 3], vec![0u16; 320 * 240]);
        let e = projector.project(&FrameView { header: &header, color: &c, depth: &d }, &mut hm).unwrap_err();
        assert_eq!(e.to_string(), "frame is 320x240, the calibration is for 640x480");
        let header = FrameHeader::new(1, 0, 640, 480, 0.0);
        let (c, d) = (vec![0u8; 640 * 480 * 3], vec![0u16; 640 * 480]);
        let e = projector.project(&FrameView { header: &header, color: &c, depth: &d }, &mut hm).unwrap_err();
        assert_eq!(e, ProjectionError::DepthScale(0.0));
        let header = FrameHeader::new(1, 0, 640, 480, 0.001);
        let e = projector.project(&FrameView { header: &header, color: &c[..10], depth: &d }, &mut hm).unwrap_err();
        assert!(matches!(e, ProjectionError::Payload { .. }));
        let mut small = Heightmap::new(100);
        let e = projector.project(&FrameView { header: &header, color: &c, depth: &d }, &mut small).unwrap_err();
        assert_eq!(e.to_string(), "heightmap has 100 cells a side, the workspace grid 224");
    }
}
