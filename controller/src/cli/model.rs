//! `hpsg model …`: inspect, run and benchmark exported policy / reward models.

use anyhow::{Context, bail};
use clap::{Args, Subcommand};
use hpsg_calib::config::Calibration;
use hpsg_calib::projection::HeightmapProjector;
use hpsg_hal::frame::{FrameHeader, FrameLimits, FrameValidator, RgbdFrame, monotonic_now_ns};
use hpsg_hal::frame_png::FramePair;
use hpsg_models::contract::ModelKind;
use hpsg_models::runtime::RuntimeConfig;
use hpsg_models::select::{ExplorationRule, Explorer, argmax};
use hpsg_models::{Pipeline, prelude::*};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(Debug, Subcommand)]
pub enum ModelCmd {
    /// Print a model's contract as JSON; exit 3 if the model breaks it.
    Inspect { file: PathBuf },
    /// Run a model on one RGB-D frame and write the heightmap with its 8 maps and the best
    /// grasp: Q maps of a policy, or reward maps (2σ of the logits) of a reward model.
    Run(RunArgs),
    /// Per-stage latency (pre, ORT, post, argmax; median and p99) on a synthetic blocks heightmap.
    Bench(BenchArgs),
    /// An int8 copy of an fp32 model (ONNX Runtime static quantisation, calibrated on
    /// recorded frames), with its argmax agreement and speed-up on other frames.
    Quantize(crate::cli::quantize::QuantizeArgs),
    /// Write the untrained, seeded reference network (the demo model until trained ones exist).
    WriteReference {
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
}

#[derive(Debug, Args)]
pub struct RunArgs {
    pub file: PathBuf,
    /// Frame as DIR/NAME: reads NAME.color.png and NAME.depth.png (depth in millimetres).
    #[arg(long)]
    pub frame: PathBuf,
    /// Calibration of the camera that took the frame.
    #[arg(long, default_value = "calib/cells/sim.toml")]
    pub calib: PathBuf,
    /// Metres per depth unit of the PNG.
    #[arg(long, default_value_t = 0.001)]
    pub depth_scale: f32,
    /// Output PNG.
    #[arg(long, default_value = "qmaps.png")]
    pub out: PathBuf,
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
}

#[derive(Debug, Args)]
pub struct BenchArgs {
    pub file: PathBuf,
    #[arg(long, default_value_t = 200)]
    pub runs: usize,
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
}

fn load(file: &Path, threads: usize) -> anyhow::Result<Pipeline> {
    let cfg = RuntimeConfig { intra_threads: threads, ..RuntimeConfig::default() };
    Pipeline::load_any(file, &cfg).with_context(|| format!("loading model {}", file.display()))
}

pub fn run(cmd: ModelCmd) -> anyhow::Result<ExitCode> {
    match cmd {
        ModelCmd::Inspect { file } => {
            let report = inspect(&file)?;
            println!("{}", serde_json::to_string_pretty(&report)?);
            if !report.accepted {
                let v = report.violation.as_ref().map(|v| format!("{v:?}")).unwrap_or_default();
                eprintln!("error: {} breaks the model contract: {v}", file.display());
                return Ok(ExitCode::from(3));
            }
        }
        ModelCmd::Run(a) => run_on_frame(a)?,
        ModelCmd::Bench(a) => {
            let mut p = load(&a.file, a.threads)?;
            let hm = hpsg_models::synthetic::blocks_heightmap(p.contract().heightmap_size, 10, 7);
            let report = bench(&mut p, &hm, a.runs, 10).context("benchmarking")?;
            println!("{}", serde_json::to_string_pretty(&report)?);
        }
        ModelCmd::Quantize(a) => crate::cli::quantize::quantize(a)?,
        ModelCmd::WriteReference { out, seed } => {
            write_reference_model(&out, seed, &ReferenceNetConfig::default())
                .with_context(|| format!("writing {}", out.display()))?;
            tracing::info!(out = %out.display(), seed, "reference model written");
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn run_on_frame(a: RunArgs) -> anyhow::Result<()> {
    let cal = Calibration::from_file(&a.calib).with_context(|| format!("loading calibration {}", a.calib.display()))?;
    let dir = a.frame.parent().unwrap_or(Path::new("."));
    let Some(name) = a.frame.file_name().and_then(|n| n.to_str()) else {
        bail!("--frame must be DIR/NAME (of NAME.color.png + NAME.depth.png)");
    };
    let pair = FramePair::load(dir, name).context("reading the frame")?;
    let mut frame = RgbdFrame::new_boxed();
    pair.write_into(&mut frame, FrameHeader::new(1, monotonic_now_ns(), 0, 0, a.depth_scale));
    let limits = FrameLimits { max_age_ms: f64::INFINITY, ..FrameLimits::default() };
    let view = FrameValidator::new(limits).validate(&frame, monotonic_now_ns()).context("validating the frame")?;
    let projector = HeightmapProjector::new(&cal).context("preparing the projection")?;
    let mut hm = projector.new_heightmap();
    projector.project(&view, &mut hm).context("projecting the frame into the heightmap")?;
    let mut p = load(&a.file, a.threads)?;
    let times = p.infer_timed(&hm).context("running the model")?;
    let kind = p.contract().kind;
    // A reward model's maps are logits; its rewards are the contract's reward_of_logit.
    let maps = p.qmaps()?;
    let mut rewards;
    let q = match kind {
        ModelKind::Policy => maps,
        ModelKind::Reward => {
            rewards = maps.clone();
            for v in rewards.as_mut_slice() {
                if v.is_finite() {
                    *v = hpsg_models::contract::reward_of_logit(*v);
                }
            }
            &rewards
        }
    };
    let best = argmax(q.view());
    let mut scored = Vec::with_capacity(4);
    Explorer::new(0, ExplorationRule::default()).candidates(q.view(), 4, &mut scored);
    let others = &scored[1.min(scored.len())..];
    let positions: Vec<_> = others.iter().map(|c| c.action).collect();
    write_overlay_png(&a.out, &hm, q, best.as_ref().map(|b| &b.action), &positions)?;
    println!(
        "{}",
        serde_json::json!({
            "out": a.out,
            "kind": kind.as_str(),
            "maps": match kind { ModelKind::Policy => "Q values", ModelKind::Reward => "rewards 2σ(logit)" },
            "best": best,
            "candidates": others,
            "ms": { "pre": times.pre.as_secs_f64() * 1e3, "ort": times.ort.as_secs_f64() * 1e3, "post": times.post.as_secs_f64() * 1e3 },
        })
    );
    Ok(())
}
