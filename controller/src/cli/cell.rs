//! `hpsg cell check FILE`: everything `hpsg run` / `hpsg sim` check of a cell file before
//! anything moves, without devices: the file itself (versions, budgets, camera, motion,
//! real-time settings, the arm's limits), its calibration, the model's contract in ONNX
//! Runtime, and that the calibration's grid is the model's input size. Prints a summary as
//! JSON; a broken rule is an error naming the file and the rule (exit 1).

use std::path::PathBuf;

use anyhow::Context;
use clap::Subcommand;
use hpsg_calib::config::Calibration;
use hpsg_calib::projection::HeightmapProjector;
use hpsg_models::Pipeline;
use hpsg_models::contract::ModelKind;
use serde::Serialize;

use crate::config::{CellConfig, DeviceConfig};

#[derive(Debug, Subcommand)]
pub enum CellCmd {
    /// Check a cell file, its calibration and its model; print a summary as JSON.
    Check { file: PathBuf },
}

/// What a checked cell file holds.
#[derive(Debug, Serialize)]
struct CellSummary {
    file: String,
    name: String,
    device: &'static str,
    calibration: hpsg_calib::CalibSummary,
    model: String,
    model_contract: hpsg_models::contract::ModelContract,
    heightmap_cells: usize,
    max_attempts: u32,
}

pub fn run(cmd: CellCmd) -> anyhow::Result<std::process::ExitCode> {
    let CellCmd::Check { file } = cmd;
    let cell = CellConfig::load(&file)?;
    let calibration = hpsg_calib::check_file(&cell.calibration_path)
        .with_context(|| format!("{}: calibration {}", file.display(), cell.calibration_path.display()))?;
    let grid = HeightmapProjector::new(&Calibration::from_file(&cell.calibration_path)?)
        .context("precomputing the heightmap projection")?
        .new_heightmap()
        .size;
    let runtime = cell.file.policy.runtime();
    let pipeline = Pipeline::load(&cell.model_path, ModelKind::Policy, &runtime)
        .with_context(|| format!("{}: model {}", file.display(), cell.model_path.display()))?;
    let contract = pipeline.contract().clone();
    anyhow::ensure!(
        grid == contract.heightmap_size,
        "{}: the calibration's grid is {grid} cells a side, the model expects {}",
        file.display(),
        contract.heightmap_size
    );
    let summary = CellSummary {
        file: file.display().to_string(),
        name: cell.file.name.clone(),
        device: match cell.file.device {
            DeviceConfig::Sim(_) => "sim (the MuJoCo twin)",
            DeviceConfig::Real(_) => "real (UR arm over RTDE, 2F-85 over Modbus RTU)",
        },
        calibration,
        model: cell.model_path.display().to_string(),
        model_contract: contract,
        heightmap_cells: grid,
        max_attempts: cell.file.episode.max_attempts,
    };
    println!("{}", serde_json::to_string_pretty(&summary)?);
    Ok(std::process::ExitCode::SUCCESS)
}
