//! `cell.toml`: everything the controller needs to run one cell, validated at start-up.
//!
//! Paths inside the file (calibration, model) are relative to the file itself, so a cell
//! directory can be copied as a whole. Unknown keys are errors (a typo must not silently
//! fall back to a default on a real robot). See `cells/sim.toml` (the twin) and
//! `cells/ur5e.toml` (a UR5e and a 2F-85, [`real`]) for annotated examples.

pub mod real;

use anyhow::{Context, bail, ensure};
use hpsg_hal::devices::GraspPrimitiveConfig;
use hpsg_models::runtime::{RotationRuns, RuntimeConfig};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Version of the cell file format this build reads.
pub const CELL_FILE_VERSION: u32 = 1;

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CellFile {
    pub version: u32,
    #[serde(default)]
    pub name: String,
    /// Calibration TOML (hpsg-calib), relative to this file.
    pub calibration: PathBuf,
    /// Policy model (ONNX, kind `policy`), relative to this file.
    pub model: PathBuf,
    pub camera: CameraConfig,
    #[serde(default)]
    pub budgets_ms: StageBudgets,
    #[serde(default)]
    pub policy: PolicyConfig,
    #[serde(default)]
    pub episode: EpisodeConfig,
    /// The grasp primitive: home (out of the camera's view), drop-off, heights, speeds.
    pub motion: GraspPrimitiveConfig,
    pub device: DeviceConfig,
    /// SCHED_FIFO, CPU affinity, memory locking (crate::realtime); absent: none.
    #[serde(default)]
    pub realtime: crate::realtime::RealtimeConfig,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    /// iceoryx2 service of the camera.
    pub service: String,
    /// Only frames of this camera id are accepted.
    #[serde(default)]
    pub camera_id: u32,
    /// No frame for this long = camera gone (fault `FrameTimeout`).
    #[serde(default = "default_frame_timeout_ms")]
    pub frame_timeout_ms: u64,
    /// Frames older than this at validation are rejected.
    #[serde(default = "default_max_frame_age_ms")]
    pub max_frame_age_ms: f64,
    /// Frames with less valid depth than this fraction are rejected.
    #[serde(default = "default_min_valid_depth")]
    pub min_valid_depth_fraction: f64,
}

fn default_frame_timeout_ms() -> u64 {
    3000
}
fn default_max_frame_age_ms() -> f64 {
    250.0
}
fn default_min_valid_depth() -> f64 {
    0.2
}

/// Per-stage budgets of the perception half, milliseconds. A stage over its budget makes
/// the cycle's result stale: it is logged, counted and never executed.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct StageBudgets {
    pub validate: f64,
    pub heightmap: f64,
    pub preprocess: f64,
    pub infer: f64,
    pub postprocess: f64,
    pub select: f64,
    pub pose: f64,
}

impl Default for StageBudgets {
    /// Generous defaults for a shared 2-core PC: about 5x the measured medians
    /// (README, "Latency"). A dedicated cell PC should tighten them.
    fn default() -> Self {
        Self {
            validate: 10.0,
            heightmap: 30.0,
            preprocess: 100.0,
            infer: 800.0,
            postprocess: 100.0,
            select: 20.0,
            pose: 10.0,
        }
    }
}

impl StageBudgets {
    fn validate_values(&self) -> anyhow::Result<()> {
        for (name, v) in self.named() {
            ensure!(v.is_finite() && v > 0.0, "budgets_ms.{name} must be a positive number of milliseconds, got {v}");
        }
        Ok(())
    }

    /// (stage name, budget ms) in pipeline order.
    /// The budget of `stage` (ms); `None` for stages without one (the wait for a frame and
    /// the end-to-end time).
    pub fn of(&self, stage: crate::telemetry::Stage) -> Option<f64> {
        use crate::telemetry::Stage;
        match stage {
            Stage::Validate => Some(self.validate),
            Stage::Heightmap => Some(self.heightmap),
            Stage::Preprocess => Some(self.preprocess),
            Stage::Infer => Some(self.infer),
            Stage::Postprocess => Some(self.postprocess),
            Stage::Select => Some(self.select),
            Stage::Pose => Some(self.pose),
            Stage::Wait | Stage::FrameToGrasp => None,
        }
    }

    pub fn named(&self) -> [(&'static str, f64); 7] {
        [
            ("validate", self.validate),
            ("heightmap", self.heightmap),
            ("preprocess", self.preprocess),
            ("infer", self.infer),
            ("postprocess", self.postprocess),
            ("select", self.select),
            ("pose", self.pose),
        ]
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PolicyConfig {
    /// ONNX Runtime intra-op threads.
    pub intra_threads: usize,
    /// `batched` (one run of the 8 rotations, pre-processed before it) or `pipelined`
    /// (four runs of a rotation pair, pre-processed on a second thread while the runs go; same
    /// numbers, needs a second core). See `hpsg_models::pipelined`.
    pub rotation_runs: RotationRuns,
    /// Exploration probability (0 for evaluation and production).
    pub epsilon: f64,
    /// Seed of the exploration RNG.
    pub seed: u64,
}

impl Default for PolicyConfig {
    fn default() -> Self {
        Self { intra_threads: 2, rotation_runs: RotationRuns::Batched, epsilon: 0.0, seed: 0 }
    }
}

impl PolicyConfig {
    /// The ONNX Runtime settings this section asks for.
    pub fn runtime(&self) -> RuntimeConfig {
        RuntimeConfig {
            intra_threads: self.intra_threads,
            rotation_runs: self.rotation_runs,
            ..RuntimeConfig::default()
        }
    }
}

/// The paper's episode rules.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EpisodeConfig {
    pub max_attempts: u32,
    /// Episode ends when this many consecutive attempts left the scene unchanged.
    pub stuck_after: u32,
}

impl Default for EpisodeConfig {
    fn default() -> Self {
        Self { max_attempts: 30, stuck_after: 10 }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, tag = "kind", rename_all = "lowercase")]
pub enum DeviceConfig {
    /// The MuJoCo twin, in its own process (`hpsg sim serve`).
    Sim(SimDeviceConfig),
    /// A UR arm over RTDE and a Robotiq 2F-85 over Modbus RTU (`[device.arm]`,
    /// `[device.gripper]`).
    Real(real::RealDeviceConfig),
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimDeviceConfig {
    /// Object scenario (`blocks10`, `blocks30`).
    pub scenario: String,
    /// Camera frames per second (sim time).
    #[serde(default = "default_sim_fps")]
    pub camera_fps: f64,
}

fn default_sim_fps() -> f64 {
    15.0
}

/// A validated cell file with absolute paths.
#[derive(Debug, Clone)]
pub struct CellConfig {
    pub file: CellFile,
    pub path: PathBuf,
    pub calibration_path: PathBuf,
    pub model_path: PathBuf,
}

impl CellConfig {
    pub fn load(path: &Path) -> anyhow::Result<Self> {
        let text = hpsg_hal::text_file::read_bounded(path, hpsg_hal::text_file::MAX_CONFIG_BYTES)
            .with_context(|| format!("reading cell file {}", path.display()))?;
        Self::parse(&text, path)
    }

    pub fn parse(text: &str, path: &Path) -> anyhow::Result<Self> {
        let file: CellFile = toml::from_str(text).with_context(|| format!("parsing cell file {}", path.display()))?;
        if file.version != CELL_FILE_VERSION {
            bail!(
                "{}: cell file version {} is not supported (this build reads {CELL_FILE_VERSION})",
                path.display(),
                file.version
            );
        }
        let ctx = |what: &str| format!("{}: {what}", path.display());
        file.budgets_ms.validate_values().with_context(|| ctx("invalid budgets"))?;
        let c = &file.camera;
        ensure!(c.frame_timeout_ms > 0, "{}", ctx("camera.frame_timeout_ms must be > 0"));
        ensure!(c.max_frame_age_ms > 0.0, "{}", ctx("camera.max_frame_age_ms must be > 0"));
        ensure!(
            (0.0..=1.0).contains(&c.min_valid_depth_fraction),
            "{}",
            ctx("camera.min_valid_depth_fraction must be within [0, 1]")
        );
        ensure!((0.0..=1.0).contains(&file.policy.epsilon), "{}", ctx("policy.epsilon must be within [0, 1]"));
        ensure!(file.policy.intra_threads >= 1, "{}", ctx("policy.intra_threads must be >= 1"));
        ensure!(
            file.episode.max_attempts >= 1 && file.episode.stuck_after >= 1,
            "{}",
            ctx("episode.max_attempts and episode.stuck_after must be >= 1")
        );
        file.motion.validate().with_context(|| ctx("invalid [motion]"))?;
        file.realtime.check().map_err(|e| anyhow::anyhow!("{}", ctx(&e)))?;
        match &file.device {
            DeviceConfig::Sim(sim) => {
                ensure!(
                    sim.camera_fps > 0.0 && sim.camera_fps <= 120.0,
                    "{}",
                    ctx("device.camera_fps must be in (0, 120]")
                );
            }
            DeviceConfig::Real(real) => {
                let m = &file.motion;
                let profiles = [("transit", m.transit), ("fine", m.fine), ("lift", m.lift)];
                real.arm.check(&profiles).map_err(|e| anyhow::anyhow!("{}", ctx(&e)))?;
            }
        }
        let dir = path.parent().unwrap_or(Path::new("."));
        let resolve = |p: &Path| if p.is_absolute() { p.to_path_buf() } else { dir.join(p) };
        let calibration_path = resolve(&file.calibration);
        let model_path = resolve(&file.model);
        ensure!(
            calibration_path.is_file(),
            "{}",
            ctx(&format!("calibration file {} does not exist", calibration_path.display()))
        );
        ensure!(model_path.is_file(), "{}", ctx(&format!("model file {} does not exist", model_path.display())));
        Ok(Self { file, path: path.to_path_buf(), calibration_path, model_path })
    }
}

/// What the cell-file tests share: a shipped cell file pointed at stand-in files.
#[cfg(test)]
pub(crate) mod test_cell {
    use std::path::{Path, PathBuf};

    /// Writes `body` as `dir/cell.toml`, beside a stand-in calibration (`cal.toml`) and
    /// model (`m.onnx`).
    pub(crate) fn write_cell(dir: &Path, body: &str) -> PathBuf {
        std::fs::write(dir.join("cal.toml"), "x").unwrap();
        std::fs::write(dir.join("m.onnx"), "x").unwrap();
        let p = dir.join("cell.toml");
        std::fs::write(&p, body).unwrap();
        p
    }

    /// A shipped cell file's `text` with its calibration path `calibration` and the
    /// shipped model pointed at the stand-ins.
    pub(crate) fn shipped(text: &str, calibration: &str) -> String {
        text.replace(&format!("\"{calibration}\""), "\"cal.toml\"")
            .replace("\"../models/shipped/hpsg-binary-blocks10.onnx\"", "\"m.onnx\"")
    }
}

#[cfg(test)]
mod tests {
    use super::test_cell::{shipped, write_cell};
    use super::*;

    /// The shipped example cell, pointed at stand-in files.
    fn good() -> String {
        shipped(include_str!("../../../cells/sim.toml"), "../calib/cells/sim.toml")
    }

    #[test]
    fn a_minimal_file_loads_with_defaults_and_resolved_paths() {
        let dir = tempfile::tempdir().unwrap();
        let cfg = CellConfig::load(&write_cell(dir.path(), &good())).unwrap();
        assert_eq!(cfg.model_path, dir.path().join("m.onnx"));
        assert_eq!(cfg.file.episode.max_attempts, 30);
        // Sections left out take the defaults.
        let minimal: String = good().split("[budgets_ms]").next().unwrap().to_string()
            + &good().split("[motion]").nth(1).map(|m| format!("[motion]{m}")).unwrap();
        let cfg = CellConfig::load(&write_cell(dir.path(), &minimal)).unwrap();
        assert_eq!(cfg.file.budgets_ms, StageBudgets::default());
        assert_eq!(cfg.file.policy.intra_threads, PolicyConfig::default().intra_threads);
    }

    #[test]
    fn bad_files_say_what_is_wrong() {
        let dir = tempfile::tempdir().unwrap();
        let g = good();
        let cases = [
            (g.replace("version = 1", "version = 7"), "version 7"),
            (g.replace("[camera]", "[camera]\nfps = 3"), "unknown field `fps`"),
            (g.replace("infer = 1000.0", "infer = -1.0"), "budgets_ms.infer"),
            (g.replace("m.onnx", "missing.onnx"), "missing.onnx does not exist"),
            (g.replace("kind = \"sim\"", "kind = \"ur10\""), "unknown variant"),
            (g.replace("epsilon = 0.0", "epsilon = 2.0"), "policy.epsilon"),
            (g.replace("pre_grasp_height_m = 0.12", "pre_grasp_height_m = -1.0"), "invalid [motion]"),
            (g.replace("home = [", "home_typo = ["), "unknown field `home_typo`"),
        ];
        for (body, needle) in cases {
            let err = format!("{:#}", CellConfig::load(&write_cell(dir.path(), &body)).unwrap_err());
            assert!(err.contains(needle), "expected {needle:?} in: {err}");
        }
    }
}
