//! `hpsg demo`: the frame-transport demo, two processes on one machine.
//!
//! Writes a synthetic RGB-D sequence, starts `hpsg camera replay` as a separate camera
//! process, and runs `hpsg frames watch` in this one, so a newcomer sees real frames cross
//! real shared memory with per-frame latency and a summary. (It becomes `hpsg sim`, the
//! simulated cell, when that lands.)

use anyhow::Context;
use clap::Args;
use std::process::{Command, ExitCode, Stdio};

#[derive(Debug, Args)]
pub struct DemoArgs {
    /// Frames to receive.
    #[arg(long, default_value_t = 90)]
    pub frames: u64,
    /// Camera rate in frames per second.
    #[arg(long, default_value_t = 30.0)]
    pub rate: f64,
}

pub fn run(args: DemoArgs) -> anyhow::Result<ExitCode> {
    let dir = std::env::temp_dir().join(format!("hpsg-demo-{}", std::process::id()));
    super::camera::run(super::camera::CameraCmd::Synth(super::camera::SynthArgs {
        out: dir.clone(),
        frames: 30,
        width: 640,
        height: 480,
    }))?;
    let service = format!("hpsg/demo/{}/rgbd", std::process::id());
    let exe = std::env::current_exe().context("locating the hpsg binary")?;
    tracing::info!(%service, "starting the camera process (hpsg camera replay)");
    let mut camera = Command::new(exe)
        .args(["camera", "replay", "--loop", "--wait-for-subscriber", "10", "--rate"])
        .arg(args.rate.to_string())
        .args(["--service", &service, "--dir"])
        .arg(&dir)
        .stdout(Stdio::null())
        .spawn()
        .context("starting the camera process")?;
    let result = super::frames::run(super::frames::FramesCmd::Watch(super::frames::WatchArgs {
        service,
        count: Some(args.frames),
        duration: None,
        timeout_ms: 5000,
        max_age_ms: 200.0,
        work_ms: 0,
        quiet: false,
    }));
    let _ = camera.kill();
    let _ = camera.wait();
    let _ = std::fs::remove_dir_all(&dir);
    result
}
