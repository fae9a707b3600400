//! `hpsg-twin`: the MuJoCo twin of the cell as its own process — the top RGB-D camera on
//! iceoryx2 and the arm and gripper on the device link (TCP). `hpsg sim` starts it; a test
//! engineer can start it by hand for a controller elsewhere (hardware-in-the-loop).
//!
//! The first line on stdout is `{"listening": "127.0.0.1:PORT", "service": "…"}`.

use clap::Parser;
use hpsg_sim::twin::{Injection, ServeOptions, serve};
use std::process::ExitCode;

#[derive(Debug, Parser)]
#[command(name = "hpsg-twin", about = "The MuJoCo twin of the HPSG cell as a device process")]
struct Args {
    /// blocks10, blocks30, blocksN, dexnet, daily (Table II's held-out objects; dexnet:train,
    /// daily:train) or objects:DIR (a folder of OBJ/STL meshes).
    #[arg(long, default_value = "blocks10")]
    scenario: String,
    /// Objects per episode of an objects:DIR scenario (default 10).
    #[arg(long)]
    objects: Option<u32>,
    /// Device link address; port 0 picks a free one (printed on stdout).
    #[arg(long, default_value = "127.0.0.1:0")]
    listen: String,
    #[arg(long, default_value = hpsg_hal::transport::DEFAULT_CAMERA_SERVICE)]
    service: String,
    #[arg(long, default_value_t = 15.0)]
    camera_fps: f64,
    /// Exit after this many controller connections.
    #[arg(long)]
    connections: Option<u32>,
    /// Fault injection: the camera stops publishing after this many frames (as if its
    /// process died).
    #[arg(long)]
    camera_frames: Option<u64>,
    /// Fault injection: only every k-th frame has valid depth.
    #[arg(long)]
    valid_depth_every: Option<u64>,
    /// Fault injection: `protective-stop@N` (latched as attempt N descends) or
    /// `gripper-fault@N` (over-current as attempt N closes); repeatable.
    #[arg(long)]
    inject: Vec<Injection>,
    /// Attempts per episode at most (the controller's `[episode] max_attempts`; `hpsg sim`
    /// passes it).
    #[arg(long, default_value_t = 30)]
    max_attempts: u32,
    /// Consecutive attempts without a scene change that end an episode as stuck (the
    /// controller's `[episode] stuck_after`).
    #[arg(long, default_value_t = 10)]
    stuck_after: u32,
    /// More log output (-v debug, -vv trace).
    #[arg(short, long, action = clap::ArgAction::Count)]
    verbose: u8,
}

fn main() -> ExitCode {
    let args = Args::parse();
    let level = match args.verbose {
        0 => "info",
        1 => "debug",
        _ => "trace",
    };
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(level));
    tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr).init();
    let opts = ServeOptions {
        scenario: args.scenario,
        objects: args.objects,
        listen: args.listen,
        service: args.service,
        camera_fps: args.camera_fps,
        connections: args.connections,
        camera_frames: args.camera_frames,
        valid_depth_every: args.valid_depth_every,
        inject: args.inject,
        rules: hpsg_sim::EpisodeRules { max_attempts: args.max_attempts, stuck_after: args.stuck_after },
    };
    match serve(&opts) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
