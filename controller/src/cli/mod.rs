//! Argument parsing and dispatch for the `hpsg` binary.

mod bench;
mod bench_chart;
mod bench_compare;
mod calib;
mod camera;
mod cell;
mod chart;
mod demo;
mod frames;
mod gripper;
mod kin;
mod model;
mod quantize;
mod recorded;
mod report;
mod sim;
mod soak;
mod soak_chart;
mod ur;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

/// Default iceoryx2 service of the cell's camera (see `hpsg_hal::transport`).
pub const DEFAULT_SERVICE: &str = hpsg_hal::transport::DEFAULT_CAMERA_SERVICE;

/// `hpsg --version`: the crate version and the commit it was built from (build.rs).
pub const VERSION: &str = concat!(env!("CARGO_PKG_VERSION"), " (", env!("HPSG_GIT_COMMIT"), ")");

#[derive(Debug, Parser)]
#[command(
    name = "hpsg",
    version = VERSION,
    about = "HPSG grasping cell: camera transport, policy runtime, simulated and real cell"
)]
pub struct Cli {
    /// More log output (-v debug, -vv trace). RUST_LOG overrides.
    #[arg(short, long, global = true, action = clap::ArgAction::Count)]
    pub verbose: u8,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Camera side of the frame transport.
    #[command(subcommand)]
    Camera(camera::CameraCmd),
    /// Controller side of the frame transport.
    #[command(subcommand)]
    Frames(frames::FramesCmd),
    /// Robotiq 2F-85 bring-up on its serial port: activate, open, close, status (JSON).
    #[command(subcommand)]
    Gripper(gripper::GripperCmd),
    /// UR controller bring-up: one RTDE state, one dashboard command (JSON).
    #[command(subcommand)]
    Ur(ur::UrCmd),
    /// UR5e kinematics (FK / all IK solutions) as JSON.
    #[command(subcommand)]
    Kin(kin::KinCmd),
    /// Calibration files: check, solve the camera pose.
    #[command(subcommand)]
    Calib(calib::CalibCmd),
    /// Cell files: check one (file, calibration, model contract) before anything moves.
    #[command(subcommand)]
    Cell(cell::CellCmd),
    /// Policy models: inspect the contract, run on a frame, benchmark.
    #[command(subcommand)]
    Model(model::ModelCmd),
    /// The simulated cell: start the MuJoCo twin and run episodes with the shipped model.
    Sim(Box<sim::SimArgs>),
    /// Run the cell on its devices: a real cell's (UR arm, 2F-85) from its file, or a sim
    /// cell's over the device link (`--device ADDR`).
    Run(sim::RunArgs),
    /// Run reports after the fact: merge shards' reports into one.
    #[command(subcommand)]
    Report(report::ReportCmd),
    /// Frame-transport demo: a synthetic camera process and a watcher, over iceoryx2.
    Demo(demo::DemoArgs),
    /// Benchmarks of the running loop (`hpsg bench perception`: frame-to-grasp latency).
    #[command(subcommand)]
    Bench(bench::BenchCmd),
}

pub fn init_tracing(verbose: u8) {
    use tracing_subscriber::EnvFilter;
    let default = match verbose {
        0 => "info",
        1 => "debug",
        _ => "trace",
    };
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new(default));
    tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr).with_target(false).init();
}

pub fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    match cli.command {
        Command::Camera(cmd) => camera::run(cmd),
        Command::Frames(cmd) => frames::run(cmd),
        Command::Demo(args) => demo::run(args),
        Command::Gripper(cmd) => gripper::run(cmd),
        Command::Ur(cmd) => ur::run(cmd),
        Command::Kin(cmd) => kin::run(cmd),
        Command::Calib(cmd) => calib::run(cmd),
        Command::Cell(cmd) => cell::run(cmd),
        Command::Model(cmd) => model::run(cmd),
        Command::Sim(args) => sim::run_sim(*args),
        Command::Run(args) => sim::run_real(args),
        Command::Bench(cmd) => bench::run(cmd),
        Command::Report(cmd) => report::run(cmd),
    }
}
