//! Synthetic registered RGB-D frames of boxes on a table, rendered by ray casting through a
//! [`CameraModel`] (its own distortion and depth scale), for tests, benchmarks and
//! bring-up checks without a camera.
//!
//! Depth is quantised like a real sensor: `units = round(z_measured / depth_scale_m)` where
//! `z_measured = z_true / camera.depth_scale` (so a camera model with a depth-scale error
//! renders the error the calibration is meant to correct). Pixels whose ray hits nothing get
//! depth 0 (no measurement).

use crate::camera::CameraModel;
use hpsg_hal::frame::{FrameHeader, FrameView};
use nalgebra::Vector3;

/// An axis-aligned box in the base frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SceneBox {
    pub min: [f64; 3],
    pub max: [f64; 3],
    pub color: [u8; 3],
}

/// A table plane at `table_z` plus boxes.
#[derive(Debug, Clone, PartialEq)]
pub struct Scene {
    pub table_z: f64,
    pub table_color: [u8; 3],
    pub boxes: Vec<SceneBox>,
}

/// An owned frame; [`SyntheticFrame::view`] borrows it as the controller sees frames.
#[derive(Debug, Clone)]
pub struct SyntheticFrame {
    pub header: FrameHeader,
    pub color: Vec<u8>,
    pub depth: Vec<u16>,
}

impl SyntheticFrame {
    /// The frame as a [`FrameView`].
    pub fn view(&self) -> FrameView<'_> {
        FrameView { header: &self.header, color: &self.color, depth: &self.depth }
    }
}

/// Distance along `dir` (from `origin`) to the entry into `b`, if the ray hits it.
fn hit_box(origin: &Vector3<f64>, dir: &Vector3<f64>, b: &SceneBox) -> Option<f64> {
    let (mut t_near, mut t_far) = (f64::NEG_INFINITY, f64::INFINITY);
    for k in 0..3 {
        if dir[k].abs() < 1e-15 {
            if origin[k] < b.min[k] || origin[k] > b.max[k] {
                return None;
            }
            continue;
        }
        let (t1, t2) = ((b.min[k] - origin[k]) / dir[k], (b.max[k] - origin[k]) / dir[k]);
        t_near = t_near.max(t1.min(t2));
        t_far = t_far.min(t1.max(t2));
    }
    (t_near <= t_far && t_near > 0.0).then_some(t_near)
}

/// Renders `scene` through `camera`; `depth_scale_m` is the frame header's unit size.
pub fn render(camera: &CameraModel, scene: &Scene, depth_scale_m: f32) -> SyntheticFrame {
    let (w, h) = (camera.intrinsics.width as usize, camera.intrinsics.height as usize);
    let mut color = vec![0u8; w * h * 3];
    let mut depth = vec![0u16; w * h];
    let origin = camera.base_from_camera.translation.vector;
    for v in 0..h {
        for u in 0..w {
            let Some(ray) = camera.ray(u as f64, v as f64) else { continue };
            // The ray has z = 1 in the optical frame, so the hit distance along it is the
            // optical-frame depth.
            let dir = camera.base_from_camera.rotation * ray;
            let mut best: Option<(f64, [u8; 3])> = None;
            if dir.z < 0.0 {
                let t = (scene.table_z - origin.z) / dir.z;
                if t > 0.0 {
                    best = Some((t, scene.table_color));
                }
            }
            for b in &scene.boxes {
                if let Some(t) = hit_box(&origin, &dir, b)
                    && best.is_none_or(|(bt, _)| t < bt)
                {
                    best = Some((t, b.color));
                }
            }
            let Some((z, rgb)) = best else { continue };
            let units = (z / camera.depth_scale / depth_scale_m as f64).round();
            if units >= 1.0 && units <= u16::MAX as f64 {
                let i = v * w + u;
                depth[i] = units as u16;
                color[i * 3..i * 3 + 3].copy_from_slice(&rgb);
            }
        }
    }
    SyntheticFrame { header: FrameHeader::new(1, 0, w as u32, h as u32, depth_scale_m), color, depth }
}
