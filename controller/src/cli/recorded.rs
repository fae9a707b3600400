//! Recorded RGB-D frames: a folder of `frames.json` + `NAME.color.png` / `NAME.depth.png`,
//! recorded from the MuJoCo twin's camera (`hpsg frames record`) and read back by the tools
//! that need the same frames every time (`hpsg bench compare`, `hpsg model quantize`).

use crate::cli::sim::Twin;
use crate::config::CellConfig;
use anyhow::{Context, bail, ensure};
use hpsg_calib::config::Calibration;
use hpsg_calib::heightmap::Heightmap;
use hpsg_calib::projection::HeightmapProjector;
use hpsg_hal::frame::{FrameHeader, FrameLimits, FrameValidator, RgbdFrame, monotonic_now_ns};
use hpsg_hal::frame_png::{FramePair, write_color_png, write_depth_png};
use hpsg_hal::link::{LinkOptions, RemoteDevices};
use hpsg_hal::transport::{FrameSubscriber, SubscriberOptions, WaitOutcome};
use serde::{Deserialize, Serialize};
use std::path::Path;
use std::time::Duration;

/// `frames.json`: the recorded frames and their depth unit.
#[derive(Debug, Serialize, Deserialize)]
pub struct FrameManifest {
    pub depth_scale_m: f32,
    pub frames: Vec<String>,
    /// Where they came from (free text, for the reader).
    #[serde(default)]
    pub source: String,
}

impl FrameManifest {
    /// Reads `DIR/frames.json`; refuses an empty list.
    pub fn load(dir: &Path) -> anyhow::Result<Self> {
        let path = dir.join("frames.json");
        let bytes = std::fs::read(&path).with_context(|| format!("reading {}", path.display()))?;
        let manifest: Self = serde_json::from_slice(&bytes).with_context(|| format!("parsing {}", path.display()))?;
        ensure!(!manifest.frames.is_empty(), "{} lists no frames", path.display());
        Ok(manifest)
    }

    /// Every frame of the folder, stamped with sequence 0 and capture time 0 (callers that
    /// time cycles stamp them as they use them).
    pub fn frames(&self, dir: &Path) -> anyhow::Result<Vec<Box<RgbdFrame>>> {
        self.frames
            .iter()
            .map(|name| {
                let pair =
                    FramePair::load(dir, name).with_context(|| format!("reading frame {name} in {}", dir.display()))?;
                let mut frame = RgbdFrame::new_boxed();
                pair.write_into(&mut frame, FrameHeader::new(0, 0, 0, 0, self.depth_scale_m));
                Ok(frame)
            })
            .collect()
    }

    /// Every frame validated (age not checked: they are recordings) and projected into
    /// the heightmap through `calibration`.
    pub fn heightmaps(&self, dir: &Path, calibration: &Calibration) -> anyhow::Result<Vec<Heightmap>> {
        let projector = HeightmapProjector::new(calibration).context("preparing the projection")?;
        let mut validator = FrameValidator::new(FrameLimits { max_age_ms: f64::INFINITY, ..FrameLimits::default() });
        let mut out = Vec::with_capacity(self.frames.len());
        for (k, (name, mut frame)) in self.frames.iter().zip(self.frames(dir)?).enumerate() {
            frame.header.sequence = k as u64 + 1;
            frame.header.capture_time_ns = monotonic_now_ns();
            let view =
                validator.validate(&frame, monotonic_now_ns()).with_context(|| format!("validating frame {name}"))?;
            let mut hm = projector.new_heightmap();
            projector.project(&view, &mut hm).with_context(|| format!("projecting frame {name}"))?;
            out.push(hm);
        }
        Ok(out)
    }
}

/// Records one top-camera frame per scene (seeds `seed..seed + scenes`) from the twin of
/// the cell's `[device]` into `dir`, with its `frames.json`.
pub fn record_frames(cell: &CellConfig, seed: u64, scenes: u64, dir: &Path) -> anyhow::Result<FrameManifest> {
    ensure!(scenes >= 1, "at least one scene to record");
    let sim = crate::run::require_sim(cell)?;
    let service = format!("hpsg/record/{}/rgbd", std::process::id());
    let twin = Twin::spawn(&sim.scenario, &service, sim.camera_fps, &[])?;
    let devices = RemoteDevices::connect(&twin.addr, LinkOptions::default())
        .with_context(|| format!("connecting to the twin at {}", twin.addr))?;
    let (_arm, _gripper, control) = devices.split();
    let mut sub = FrameSubscriber::open(&service, &SubscriberOptions::default())?;
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let mut names = Vec::new();
    let mut depth_scale_m = None;
    for k in 0..scenes {
        let objects = control.reset(seed + k).with_context(|| format!("resetting the twin to seed {}", seed + k))?;
        let after_ns = monotonic_now_ns();
        let frame = loop {
            match sub.wait_for_frame(Duration::from_secs(5))? {
                WaitOutcome::Frame(f) if f.header.capture_time_ns > after_ns => break f,
                WaitOutcome::Frame(_) => continue,
                WaitOutcome::Timeout | WaitOutcome::Interrupted => bail!("no frame from the twin's camera within 5 s"),
            }
        };
        let (w, h) = (frame.header.width, frame.header.height);
        let name = format!("seed-{:04}", seed + k);
        write_color_png(&dir.join(format!("{name}.color.png")), w, h, frame.color_used())?;
        write_depth_png(&dir.join(format!("{name}.depth.png")), w, h, frame.depth_used())?;
        depth_scale_m = Some(frame.header.depth_scale_m);
        tracing::info!(%name, %objects, "recorded");
        names.push(name);
    }
    drop(sub);
    drop(control);
    twin.finish();
    let Some(depth_scale_m) = depth_scale_m else { bail!("no frame recorded") };
    let manifest = FrameManifest {
        depth_scale_m,
        frames: names,
        source: format!("MuJoCo twin, scenario {}, seeds {}..{}", sim.scenario, seed, seed + scenes - 1),
    };
    std::fs::write(dir.join("frames.json"), serde_json::to_vec_pretty(&manifest)?)?;
    Ok(manifest)
}
