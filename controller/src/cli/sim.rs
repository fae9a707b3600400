//! `hpsg sim`, `hpsg sim serve`, `hpsg run`: the cell, on the twin or on devices.
//!
//! The twin is its own binary, `hpsg-twin` (crate `hpsg-sim`), found next to this one:
//! `hpsg` never links MuJoCo or EGL. `hpsg sim serve ARGS` runs `hpsg-twin ARGS`.

use crate::config::CellConfig;
use crate::config::DeviceConfig;
use crate::run::{DeviceChoice, Pictures, RunOptions, StopScope, require_sim, run_cell};
use anyhow::{Context, bail};
use clap::{Args, Subcommand};
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode, Stdio};

/// The example cell shipped with the repository (found from the source tree when the
/// binary runs from `target/`).
pub fn default_cell() -> PathBuf {
    repo_path("cells/sim.toml")
}

/// A file of this repository: relative to the working directory when run from the
/// repository root, otherwise next to the sources this binary was built from.
pub fn repo_path(rel: &str) -> PathBuf {
    let local = PathBuf::from(rel);
    if local.is_file() {
        return local;
    }
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(rel)
}

/// Where the simulated cell's grasps come from (`hpsg sim --policy`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum GraspSource {
    /// The cell's policy model.
    Model,
    /// The twin's scripted ground-truth policy: a baseline that shows the cell clearing
    /// the table.
    Oracle,
}

#[derive(Debug, Args)]
pub struct SimArgs {
    #[command(subcommand)]
    pub serve: Option<SimSub>,
    /// Cell file (default: cells/sim.toml).
    #[arg(long)]
    pub cell: Option<PathBuf>,
    /// Episodes to run.
    #[arg(long, default_value_t = 1)]
    pub episodes: u32,
    /// Seed of the first episode's scene.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Override the cell's model.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Override the object scenario: blocks10, blocks30, blocksN, dexnet, daily (the
    /// held-out objects of Table II's sets; dexnet:train, daily:train), or objects:DIR (a folder
    /// of OBJ/STL meshes, each with an optional NAME.toml).
    #[arg(long)]
    pub scenario: Option<String>,
    /// Objects per episode of an objects:DIR scenario (default 10).
    #[arg(long)]
    pub objects: Option<u32>,
    /// Report directory (default: runs/sim-<unix time>).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Pictures in the report folder: per-attempt Q-map overlays and episode front views
    /// (`all`), front views only (`episodes`, for long evaluations), or `none`.
    #[arg(long, value_enum, default_value_t = Pictures::All)]
    pub pictures: Pictures,
    /// The same as `--pictures none` (and it wins over `--pictures`).
    #[arg(long)]
    pub no_pictures: bool,
    /// Where grasps come from.
    #[arg(long, value_enum, default_value_t = GraspSource::Model)]
    pub policy: GraspSource,
    /// Override the episode's attempt limit (the paper's 30).
    #[arg(long)]
    pub max_attempts: Option<u32>,
    /// What a second protective stop in one episode ends: the run (as on a real cell) or,
    /// for long evaluations in the twin, only the episode.
    #[arg(long, value_enum, default_value_t = StopScope::Run)]
    pub stop_scope: StopScope,
    /// Twin fault injection (tests): the camera stops after this many frames.
    #[arg(long, hide = true)]
    pub camera_frames: Option<u64>,
    /// Twin fault injection (tests): only every k-th frame has valid depth.
    #[arg(long, hide = true)]
    pub valid_depth_every: Option<u64>,
    /// Twin fault injection (tests): `protective-stop@N` or `gripper-fault@N` (repeatable;
    /// checked by the twin).
    #[arg(long, hide = true)]
    pub inject: Vec<String>,
}

#[derive(Debug, Subcommand)]
pub enum SimSub {
    /// Run only the twin (`hpsg-twin`: camera on iceoryx2 + devices on TCP) for a controller
    /// elsewhere; every argument goes to `hpsg-twin` (see `hpsg-twin --help`).
    Serve(ServeArgs),
}

#[derive(Debug, Args)]
pub struct ServeArgs {
    /// Arguments of `hpsg-twin`.
    #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
    pub args: Vec<String>,
}

/// The `hpsg-twin` binary next to this one (the same build puts both in one directory).
pub fn twin_binary() -> anyhow::Result<PathBuf> {
    let exe = std::env::current_exe().context("locating the hpsg binary")?;
    let dir = exe.parent().context("the hpsg binary has no directory")?;
    // Test harnesses run from target/*/deps; the binaries are one level up.
    for candidate in [dir.join("hpsg-twin"), dir.join("../hpsg-twin")] {
        if candidate.is_file() {
            return Ok(candidate);
        }
    }
    bail!(
        "hpsg-twin not found next to {} (build it: cargo build -p hpsg-sim --bin hpsg-twin, same profile)",
        exe.display()
    )
}

#[derive(Debug, Args)]
pub struct RunArgs {
    /// Cell file.
    #[arg(long)]
    pub cell: PathBuf,
    /// Device link address of a `kind = "sim"` cell's devices (a running `hpsg sim
    /// serve`). A `kind = "real"` cell's devices are in its file: no `--device`.
    #[arg(long)]
    pub device: Option<String>,
    #[arg(long, default_value_t = 1)]
    pub episodes: u32,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Ask the devices for ground truth (only the twin has it; refused on a real cell).
    #[arg(long)]
    pub truth: bool,
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// Exit code of a run that a fault stopped (the cell in its safe state, the report written).
pub const EXIT_FAULT: u8 = 4;
/// Exit code of a run ended by SIGINT / SIGTERM (after the attempt in progress, the arm
/// home, the report written): 128 + SIGINT, as shells report an interrupt.
pub const EXIT_INTERRUPTED: u8 = 130;

fn default_out(prefix: &str) -> PathBuf {
    let t = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_secs()).unwrap_or(0);
    PathBuf::from(format!("runs/{prefix}-{t}"))
}

fn finish(opts: &RunOptions, title: &str, scene: &str) -> anyhow::Result<ExitCode> {
    let outcome = run_cell(opts)?;
    let report = crate::report::RunReport {
        title: title.to_string(),
        model: opts.cell.model_path.display().to_string(),
        cell: opts.cell.path.display().to_string(),
        scene: scene.to_string(),
        devices: outcome.devices.clone(),
        started_utc: String::new(),
        wall_s: outcome.wall_s,
        episodes: &outcome.episodes,
        attempts: &outcome.attempts,
        stages: &outcome.stages,
        frames_accepted: outcome.frames.accepted,
        frames_rejected: hpsg_hal::frame::FrameErrorKind::ALL
            .iter()
            .map(|k| (k.name().to_string(), outcome.frames.rejected_of(*k)))
            .collect(),
        envelope_refusals: outcome.envelope_refusals,
        commands_checked: outcome.commands.len(),
        merge: None,
    };
    let (json, html) = crate::report::write_report(&opts.out_dir, &report)?;
    let summary = crate::report::summarize(&outcome.episodes, &outcome.attempts);
    println!("{}", crate::report::summary_line(&summary));
    println!("report: {} ({})", html.display(), json.display());
    if outcome.stopped_by_fault {
        eprintln!("error: the run was stopped by a fault (see the log above and the report)");
        return Ok(ExitCode::from(EXIT_FAULT));
    }
    if outcome.interrupted {
        eprintln!("interrupted: the attempt in progress finished, the arm is home, the report is written");
        return Ok(ExitCode::from(EXIT_INTERRUPTED));
    }
    Ok(ExitCode::SUCCESS)
}

/// A twin process (`hpsg-twin --connections 1`) this process started.
pub struct Twin {
    child: std::process::Child,
    /// Its device-link address.
    pub addr: String,
}

impl Twin {
    /// Start the twin on camera service `service` and wait for its address line.
    pub fn spawn(scenario: &str, service: &str, camera_fps: f64, extra: &[String]) -> anyhow::Result<Self> {
        let exe = twin_binary()?;
        tracing::info!(%scenario, twin = %exe.display(), "starting the MuJoCo twin");
        let mut child = Command::new(exe);
        // Its own process group: a Ctrl-C in the terminal reaches only this process, which
        // finishes the motion in progress over the link and then closes it (the twin then
        // exits); the twin is never killed under a moving arm.
        std::os::unix::process::CommandExt::process_group(&mut child, 0);
        let mut child = child
            .args(["--scenario", scenario, "--service", service, "--connections", "1"])
            .args(["--camera-fps", &camera_fps.to_string()])
            .args(extra)
            .stdout(Stdio::piped())
            .spawn()
            .context("starting the twin process")?;
        let stdout = child.stdout.take().context("twin stdout")?;
        let mut first = String::new();
        BufReader::new(stdout).read_line(&mut first).context("reading the twin's address")?;
        match serde_json::from_str::<serde_json::Value>(&first)
            .ok()
            .and_then(|v| v["listening"].as_str().map(String::from))
        {
            Some(addr) => Ok(Self { child, addr }),
            None => {
                let _ = child.kill();
                let _ = child.wait();
                bail!("the twin did not start (its first line was {first:?}); see its log above");
            }
        }
    }

    /// Wait for the twin to exit (it does once our device connection closed); kill it if
    /// it has not after 10 s, so it is never left behind.
    pub fn finish(mut self) {
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
        loop {
            match self.child.try_wait() {
                Ok(Some(_)) => return,
                _ if std::time::Instant::now() > deadline => {
                    let _ = self.child.kill();
                    let _ = self.child.wait();
                    return;
                }
                _ => std::thread::sleep(std::time::Duration::from_millis(50)),
            }
        }
    }
}

pub fn run_sim(args: SimArgs) -> anyhow::Result<ExitCode> {
    if let Some(SimSub::Serve(s)) = args.serve {
        let status = Command::new(twin_binary()?).args(&s.args).status().context("running hpsg-twin")?;
        return Ok(match status.code() {
            Some(0) => ExitCode::SUCCESS,
            Some(c) => ExitCode::from(u8::try_from(c).unwrap_or(1)),
            None => ExitCode::from(1),
        });
    }
    let cell_path = args.cell.unwrap_or_else(default_cell);
    let mut cell = CellConfig::load(&cell_path)?;
    if let Some(m) = args.model {
        anyhow::ensure!(m.is_file(), "model {} does not exist", m.display());
        cell.model_path = m;
    }
    if let Some(n) = args.max_attempts {
        anyhow::ensure!(n >= 1, "--max-attempts must be at least 1");
        cell.file.episode.max_attempts = n;
    }
    // Fault "model refused": checked before the twin starts, nothing ever moves.
    // (Its errors name the model and the rule.)
    let report = hpsg_models::inspect::inspect(&cell.model_path)?;
    if let Some(v) = &report.violation {
        bail!("model {} refused: it breaks the model contract ({}: {})", cell.model_path.display(), v.rule, v.detail);
    }
    hpsg_calib::config::Calibration::from_file(&cell.calibration_path)
        .with_context(|| format!("loading calibration {}", cell.calibration_path.display()))?;
    let sim = require_sim(&cell)?.clone();
    let scenario = args.scenario.unwrap_or(sim.scenario);
    // A service of our own, so two `hpsg sim` runs on one machine never see each other.
    let service = format!("hpsg/sim/{}/rgbd", std::process::id());
    cell.file.camera.service = service.clone();
    // The episode rules are the controller's; the twin is told them, never decides its own.
    let rules = &cell.file.episode;
    let mut extra: Vec<String> = vec![
        "--max-attempts".into(),
        rules.max_attempts.to_string(),
        "--stuck-after".into(),
        rules.stuck_after.to_string(),
    ];
    if let Some(n) = args.objects {
        extra.extend(["--objects".into(), n.to_string()]);
    }
    if let Some(n) = args.camera_frames {
        extra.extend(["--camera-frames".into(), n.to_string()]);
    }
    if let Some(k) = args.valid_depth_every {
        extra.extend(["--valid-depth-every".into(), k.to_string()]);
    }
    for i in &args.inject {
        extra.extend(["--inject".into(), i.clone()]);
    }
    let twin = Twin::spawn(&scenario, &service, sim.camera_fps, &extra)?;
    let addr = twin.addr.clone();
    let opts = RunOptions {
        cell,
        devices: DeviceChoice::Link { addr },
        episodes: args.episodes,
        seed: args.seed,
        out_dir: args.out.unwrap_or_else(|| default_out("sim")),
        truth: true,
        pictures: if args.no_pictures { Pictures::None } else { args.pictures },
        progress: args.episodes > 1 && std::io::IsTerminal::is_terminal(&std::io::stderr()),
        oracle: args.policy == GraspSource::Oracle,
        stop_scope: args.stop_scope,
    };
    let title = if opts.oracle { "HPSG simulated cell — scripted oracle policy" } else { "HPSG simulated cell" };
    let result = finish(&opts, title, &scenario);
    twin.finish();
    result
}

pub fn run_real(args: RunArgs) -> anyhow::Result<ExitCode> {
    let cell = CellConfig::load(&args.cell)?;
    let devices = match (&cell.file.device, args.device) {
        (DeviceConfig::Sim(_), Some(addr)) => DeviceChoice::Link { addr },
        (DeviceConfig::Sim(_), None) => {
            bail!("{}: a kind = \"sim\" cell needs --device ADDR (a running `hpsg sim serve`)", cell.path.display())
        }
        (DeviceConfig::Real(real), None) => DeviceChoice::Real(real.clone()),
        (DeviceConfig::Real(_), Some(_)) => {
            bail!("{}: a kind = \"real\" cell's devices are in the file; drop --device", cell.path.display())
        }
    };
    let opts = RunOptions {
        cell,
        devices,
        episodes: args.episodes,
        seed: args.seed,
        out_dir: args.out.unwrap_or_else(|| default_out("run")),
        truth: args.truth,
        pictures: Pictures::All,
        progress: args.episodes > 1 && std::io::IsTerminal::is_terminal(&std::io::stderr()),
        oracle: false,
        // A real cell that stops stays stopped.
        stop_scope: StopScope::Run,
    };
    finish(&opts, "HPSG cell run", "")
}
