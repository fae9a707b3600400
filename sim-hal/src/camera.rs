//! The simulated cameras: the top-down RGB-D camera that feeds the controller (rendered
//! into the frame contract, `hpsg_hal::frame::RgbdFrame`) and a front view for humans.
//!
//! # Depth
//!
//! MuJoCo renders **registered** colour and depth from one pinhole (one grid, one set of
//! intrinsics: [`crate::scene::TopCamera::intrinsics`]). mujoco-rs linearises the depth
//! buffer to metres of **planar depth** (z along the optical axis, not ray length), which
//! is what an Azure Kinect or RealSense reports. It is quantised to `u16` units of
//! [`CameraOptions::depth_scale_m`] (default [`DEFAULT_DEPTH_SCALE_M`] = 0.1 mm, so 1 m is
//! 10 000 units and the range ends at 6.55 m). Pixels at the far plane (nothing there),
//! at the near plane, or beyond the `u16` range are 0 = invalid, as in the contract.
//!
//! # Threading
//!
//! An `MjRenderer` owns an EGL context and is `!Send`: create a [`SimCamera`] on the thread
//! that renders. It keeps its own `MjData` copy of the world's visual state, taken under
//! the lock in a few microseconds (`mjv_copyData`), so rendering never blocks physics.
//!
//! # Cost
//!
//! CPU rendering (Mesa llvmpipe) of the collision-mesh scene: a few milliseconds for a
//! 640x480 RGB-D frame; see the crate's benches.

use crate::cell::SimCell;
use crate::error::{SimError, SimResult};
use crate::scene::{STAT_EXTENT, TopCamera, ZFAR, ZNEAR};
use hpsg_hal::frame::{FrameHeader, RgbdFrame, monotonic_now_ns};
use hpsg_hal::transport::{FramePublisher, PublisherOptions};
use mujoco_rs::prelude::*;
use mujoco_rs::renderer::MjRenderer;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// Metres per depth unit of published frames: 0.1 mm.
pub const DEFAULT_DEPTH_SCALE_M: f32 = 0.0001;

/// Options of the top camera's frames.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraOptions {
    /// Metres per depth unit (0.0001 = 0.1 mm; 0.001 = the Kinect's millimetres).
    pub depth_scale_m: f32,
    /// Seal each frame with the contract's CRC-32 (costs ~1 ms at 640x480).
    pub checksum: bool,
}

impl Default for CameraOptions {
    fn default() -> Self {
        Self { depth_scale_m: DEFAULT_DEPTH_SCALE_M, checksum: false }
    }
}

/// Near and far clip planes of the depth buffer (m), pinned by the scene's extent.
pub fn clip_planes() -> (f32, f32) {
    ((ZNEAR * STAT_EXTENT) as f32, (ZFAR * STAT_EXTENT) as f32)
}

fn render_err(e: RendererError) -> SimError {
    SimError::Render(format!("{e}"))
}

struct View {
    renderer: MjRenderer,
    width: usize,
    height: usize,
}

/// Renders the cell's top RGB-D camera and its front view.
pub struct SimCamera {
    cell: SimCell,
    data: Option<MjData<Arc<MjModel>>>,
    generation: u64,
    top: View,
    front: Option<View>,
    top_config: TopCamera,
    options: CameraOptions,
    near: f32,
    far: f32,
}

impl std::fmt::Debug for SimCamera {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SimCamera")
            .field("top", &self.top_config)
            .field("options", &self.options)
            .finish_non_exhaustive()
    }
}

impl SimCamera {
    /// A camera on `cell` (creates the EGL context and uploads the meshes).
    pub fn new(cell: &SimCell, options: CameraOptions) -> SimResult<Self> {
        if !(options.depth_scale_m.is_finite() && options.depth_scale_m > 0.0) {
            return Err(SimError::InvalidConfig(format!("depth scale {} m must be > 0", options.depth_scale_m)));
        }
        let top_config = cell.config().scene.top_camera;
        let (model, cam, generation) = {
            let w = cell.lock();
            (w.model.clone(), w.ids.top_cam, w.generation)
        };
        let renderer = MjRenderer::builder()
            .width(top_config.width)
            .height(top_config.height)
            .rgb(true)
            .depth(true)
            .camera(MjvCamera::new_fixed(cam))
            .build(&model)
            .map_err(render_err)?;
        let (near, far) = clip_planes();
        Ok(Self {
            cell: cell.clone(),
            data: None,
            generation,
            top: View { renderer, width: top_config.width as usize, height: top_config.height as usize },
            front: None,
            top_config,
            options,
            near,
            far,
        })
    }

    /// The options.
    pub fn options(&self) -> &CameraOptions {
        &self.options
    }

    /// Copy the world's visual state (and follow a model rebuild). Returns the monotonic
    /// time of the copy: the moment the picture shows (a real camera's exposure), which is
    /// what a frame's capture time must say. Stamped after rendering instead, a frame copied
    /// while the arm was still moving (or before a scene reset) would pass a controller's
    /// "captured after the arm left the view" check with a scene that was already gone.
    fn sync(&mut self) -> SimResult<u64> {
        let w = self.cell.lock();
        let copied_ns = monotonic_now_ns();
        let rebuilt = self.generation != w.generation || self.data.is_none();
        if rebuilt {
            self.data = Some(MjData::new(w.model.clone()));
            self.generation = w.generation;
        }
        let Some(data) = self.data.as_mut() else {
            return Err(SimError::Render("camera state copy missing".into()));
        };
        w.data.copy_visual_to(data).map_err(|e| SimError::Render(format!("state copy: {e}")))?;
        let model = w.model.clone();
        drop(w);
        for view in [Some(&mut self.top), self.front.as_mut()].into_iter().flatten() {
            view.renderer.sync_data(data).map_err(render_err)?;
            if rebuilt {
                // Same layout does not mean same meshes (block sizes differ per episode).
                view.renderer.update_meshes_from(&model).map_err(render_err)?;
            }
        }
        Ok(copied_ns)
    }

    /// Render the top camera into the renderer's buffers; returns the capture time (the
    /// state copy's, see [`Self::sync`]).
    fn render_top(&mut self) -> SimResult<u64> {
        let copied_ns = self.sync()?;
        self.top.renderer.render().map_err(render_err)?;
        Ok(copied_ns)
    }

    /// Convert the last rendered top image into `frame` (header size, scale, time, camera id;
    /// the sequence is left to the caller or the publisher).
    fn write_frame(&self, frame: &mut RgbdFrame, capture_time_ns: u64) -> SimResult<()> {
        let (w, h) = (self.top.width, self.top.height);
        let rgb = self.top.renderer.rgb_flat().ok_or_else(|| SimError::Render("no RGB buffer".into()))?;
        let depth = self.top.renderer.depth_flat().ok_or_else(|| SimError::Render("no depth buffer".into()))?;
        let sequence = frame.header.sequence;
        frame.header = FrameHeader::new(sequence, capture_time_ns, w as u32, h as u32, self.options.depth_scale_m);
        frame.header.camera_id = self.top_config.camera_id;
        frame.color_used_mut().copy_from_slice(&rgb[..w * h * 3]);
        let inv = 1.0 / self.options.depth_scale_m;
        // Background (far plane), the near plane and anything the u16 range cannot hold are
        // "no measurement".
        let (lo, hi) = (self.near * 1.001, self.far * 0.99);
        for (dst, &d) in frame.depth_used_mut().iter_mut().zip(depth) {
            *dst = if d > lo && d < hi {
                let units = (d * inv).round();
                if units < 65535.0 { units as u16 } else { 0 }
            } else {
                0
            };
        }
        if self.options.checksum {
            frame.seal_checksum();
        }
        Ok(())
    }

    /// Render one RGB-D frame of the current state into `frame` (sequence untouched).
    pub fn capture(&mut self, frame: &mut RgbdFrame) -> SimResult<()> {
        let t = self.render_top()?;
        self.write_frame(frame, t)
    }

    /// Render and return metric depth (m, planar, 0 where invalid) and RGB of the top camera,
    /// without quantisation (tests, tooling).
    pub fn capture_metric(&mut self) -> SimResult<(Vec<u8>, Vec<f32>)> {
        self.render_top()?;
        let rgb = self.top.renderer.rgb_flat().ok_or_else(|| SimError::Render("no RGB buffer".into()))?.to_vec();
        let (lo, hi) = (self.near * 1.001, self.far * 0.99);
        let depth = self
            .top
            .renderer
            .depth_flat()
            .ok_or_else(|| SimError::Render("no depth buffer".into()))?
            .iter()
            .map(|&d| if d > lo && d < hi { d } else { 0.0 })
            .collect();
        Ok((rgb, depth))
    }

    /// Render the front view (RGB, row 0 at the top): `(width, height, rgb)`.
    pub fn capture_front(&mut self) -> SimResult<(u32, u32, Vec<u8>)> {
        if self.front.is_none() {
            let fc = self.cell.config().scene.front_camera;
            let (model, cam) = {
                let w = self.cell.lock();
                (w.model.clone(), w.ids.front_cam)
            };
            let renderer = MjRenderer::builder()
                .width(fc.width)
                .height(fc.height)
                .rgb(true)
                .depth(false)
                .camera(MjvCamera::new_fixed(cam))
                .build(&model)
                .map_err(render_err)?;
            self.front = Some(View { renderer, width: fc.width as usize, height: fc.height as usize });
        }
        self.sync()?;
        let view = self.front.as_mut().ok_or_else(|| SimError::Render("front view missing".into()))?;
        view.renderer.render().map_err(render_err)?;
        let rgb = view.renderer.rgb_flat().ok_or_else(|| SimError::Render("no RGB buffer".into()))?.to_vec();
        Ok((view.width as u32, view.height as u32, rgb))
    }

    /// Render the front view and save it as an 8-bit RGB PNG.
    pub fn save_front_png(&mut self, path: &Path) -> SimResult<()> {
        let (w, h, rgb) = self.capture_front()?;
        hpsg_hal::frame_png::write_color_png(path, w, h, &rgb).map_err(|e| SimError::Render(format!("{e}")))
    }
}

/// Options of [`run_camera_publisher`].
#[derive(Debug, Clone, PartialEq)]
pub struct PublisherConfig {
    /// iceoryx2 service name (default: `hpsg_hal::transport::DEFAULT_CAMERA_SERVICE`).
    pub service: String,
    /// Frame rate (Hz); the Azure Kinect runs at 30.
    pub rate_hz: f64,
    pub camera: CameraOptions,
    /// Stop after this many frames (`None`: until `stop`).
    pub max_frames: Option<u64>,
    /// Fault injection: only every k-th frame has valid depth, the others go out with none
    /// (sensor dropouts), for tests of the controller's frame validation. Mostly-bad makes
    /// a test that must see a dropout deterministic in practice: the controller reads only
    /// the newest frame, so sparse dropouts can all be skipped.
    pub valid_depth_every: Option<u64>,
}

impl Default for PublisherConfig {
    fn default() -> Self {
        Self {
            service: hpsg_hal::transport::DEFAULT_CAMERA_SERVICE.to_string(),
            rate_hz: 30.0,
            camera: CameraOptions::default(),
            max_frames: None,
            valid_depth_every: None,
        }
    }
}

/// What a publisher run did.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PublisherStats {
    pub frames: u64,
    /// Mean render + convert time per frame (ms).
    pub mean_frame_ms: f64,
    /// Ticks where rendering took longer than the frame period.
    pub overruns: u64,
}

/// Publish the cell's top camera on iceoryx2 like a real camera process, at `rate_hz`,
/// until `stop` is set (or `max_frames`). Blocks; run it on its own thread (it creates the
/// renderer there, as EGL contexts cannot move between threads). Frames are rendered from
/// the current physics state, so they show the arm moving when a controller drives it.
pub fn run_camera_publisher(cell: &SimCell, config: &PublisherConfig, stop: &AtomicBool) -> SimResult<PublisherStats> {
    if !(config.rate_hz.is_finite() && config.rate_hz > 0.0 && config.rate_hz <= 1000.0) {
        return Err(SimError::InvalidConfig(format!("camera rate {} Hz must be within (0, 1000]", config.rate_hz)));
    }
    let mut camera = SimCamera::new(cell, config.camera)?;
    let mut publisher = FramePublisher::create(&config.service, &PublisherOptions::default())?;
    let period = Duration::from_secs_f64(1.0 / config.rate_hz);
    let mut stats = PublisherStats::default();
    let mut busy = Duration::ZERO;
    let mut next = Instant::now();
    while !stop.load(Ordering::Relaxed) && config.max_frames.is_none_or(|m| stats.frames < m) {
        let started = Instant::now();
        let capture = camera.render_top()?;
        let mut result = Ok(());
        let dropout = config.valid_depth_every.is_some_and(|k| k > 1 && (stats.frames + 1) % k != 0);
        publisher.publish_with(|frame| {
            result = camera.write_frame(frame, capture);
            if dropout {
                frame.depth_used_mut().fill(0);
                if frame.header.flags & hpsg_hal::frame::FLAG_HAS_CHECKSUM != 0 {
                    frame.seal_checksum();
                }
            }
        })?;
        result?;
        stats.frames += 1;
        busy += started.elapsed();
        next += period;
        match next.checked_duration_since(Instant::now()) {
            Some(wait) => std::thread::sleep(wait),
            None => {
                stats.overruns += 1;
                next = Instant::now();
            }
        }
    }
    if stats.frames > 0 {
        stats.mean_frame_ms = busy.as_secs_f64() * 1e3 / stats.frames as f64;
    }
    tracing::info!(
        frames = stats.frames,
        mean_ms = stats.mean_frame_ms,
        overruns = stats.overruns,
        "sim camera publisher stopped"
    );
    Ok(stats)
}
