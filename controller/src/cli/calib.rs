//! `hpsg calib …`: check a calibration file; solve the camera pose from observations.

use anyhow::Context;
use clap::{Args, Subcommand};
use hpsg_calib::config::Calibration;
use hpsg_calib::solve::{SolveOptions, solve_file};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Debug, Subcommand)]
pub enum CalibCmd {
    /// Validate a calibration file and print its summary as JSON.
    Check { file: PathBuf },
    /// Solve base_from_camera (and the depth scale) from paired observations.
    Solve(SolveArgs),
}

#[derive(Debug, Args)]
pub struct SolveArgs {
    /// CSV or JSON observations: base_x,base_y,base_z,cam_x,cam_y,cam_z or
    /// base_x,base_y,base_z,u,v,depth_m (the latter needs --calib for the intrinsics).
    #[arg(long)]
    pub observations: PathBuf,
    /// Calibration whose intrinsics turn pixels into rays (and which --write updates).
    #[arg(long)]
    pub calib: Option<PathBuf>,
    /// Fix the depth scale at 1 (rigid transform only).
    #[arg(long)]
    pub rigid: bool,
    /// Inlier threshold (mm); automatic by default.
    #[arg(long)]
    pub inlier_mm: Option<f64>,
    /// Write the calibration with the solved pose to this file.
    #[arg(long, requires = "calib")]
    pub write: Option<PathBuf>,
}

pub fn run(cmd: CalibCmd) -> anyhow::Result<ExitCode> {
    match cmd {
        CalibCmd::Check { file } => {
            let summary = hpsg_calib::check_file(&file).with_context(|| format!("checking {}", file.display()))?;
            println!("{}", serde_json::to_string_pretty(&summary)?);
        }
        CalibCmd::Solve(a) => {
            let cal = a.calib.as_ref().map(Calibration::from_file).transpose().context("loading --calib")?;
            let opts = SolveOptions {
                estimate_depth_scale: !a.rigid,
                inlier_threshold_m: a.inlier_mm.map(|mm| mm / 1e3),
                ..SolveOptions::default()
            };
            let solution = solve_file(&a.observations, cal.as_ref().map(|c| c.camera()), &opts)
                .with_context(|| format!("solving the camera pose from {}", a.observations.display()))?;
            if let (Some(out), Some(cal)) = (&a.write, &cal) {
                let updated = cal.with_camera_pose(&solution.pose, solution.depth_scale)?;
                std::fs::write(out, updated.to_toml_string()?).with_context(|| format!("writing {}", out.display()))?;
                tracing::info!(out = %out.display(), "calibration with the solved camera pose written");
            }
            println!("{}", serde_json::to_string_pretty(&solution)?);
        }
    }
    Ok(ExitCode::SUCCESS)
}
