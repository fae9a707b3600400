//! `hpsg bench perception`: frame-to-grasp latency of the perception loop, per stage.
//!
//! The same [`Perception`] cycle the cell runs (receive → validate → heightmap → pre →
//! infer → post → select → pose), on frames from a camera in another process over
//! iceoryx2: by default the MuJoCo twin's camera (started as `hpsg-twin`, scene reset
//! with `--seed`), or with `--live` whatever publishes on the cell's camera service (a
//! real camera on the cell PC). Nothing moves: the plans are timed and thrown away.
//!
//! Each cycle asks for a frame captured after the previous cycle's frame, so no frame is
//! timed twice. `frame_to_grasp` runs from the frame's capture time stamp (camera clock,
//! CLOCK_MONOTONIC on the same machine) to the plan being ready, so it includes the time a
//! frame waited for the perception thread to be free. Prints a table and writes JSON.

use crate::cli::sim::{Twin, default_cell};
use crate::config::CellConfig;
use crate::perception::{Perception, PerceptionRequest};
use crate::telemetry::{Stage, StageHistograms, StageSummary};
use anyhow::Context;
use clap::{Args, Subcommand};
use hpsg_calib::config::Calibration;
use hpsg_hal::link::{LinkOptions, RemoteDevices};
use hpsg_models::Pipeline;
use hpsg_models::contract::ModelKind;
use serde::Serialize;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

#[derive(Debug, Subcommand)]
pub enum BenchCmd {
    /// Frame-to-grasp latency of the perception loop, per stage (p50 / p99 / max).
    Perception(PerceptionArgs),
    /// The perception loop beside a VPG-style Python pipeline (numpy, OpenCV,
    /// onnxruntime) on the same model, recorded frames and thread count.
    Compare(crate::cli::bench_compare::CompareArgs),
    /// The simulated cell for a long run, watched from outside: memory, descriptors,
    /// shared-memory segments and latency over time, judged against stated bounds.
    Soak(crate::cli::soak::SoakArgs),
}

#[derive(Debug, Args)]
pub struct PerceptionArgs {
    /// Cell file (camera, calibration, model, budgets).
    #[arg(long)]
    pub cell: Option<PathBuf>,
    /// Override the cell's model.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Timed cycles.
    #[arg(long, default_value_t = 1000)]
    pub cycles: u32,
    /// Untimed cycles first (ORT arena, caches, page faults).
    #[arg(long, default_value_t = 20)]
    pub warmup: u32,
    /// Scene seed of the twin.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Use the camera already publishing on the cell's service instead of starting the twin.
    #[arg(long)]
    pub live: bool,
    /// Write the results here (JSON).
    #[arg(long, default_value = "runs/bench-perception.json")]
    pub out: PathBuf,
    /// Apply the cell file's [realtime] section (memory locking; the perception thread's
    /// SCHED_FIFO priority and CPUs) to this benchmark; without one, SCHED_FIFO 80, memory
    /// locked, 256 KiB stack pre-faulted.
    #[arg(long)]
    pub realtime: bool,
    /// Competing load: this many threads spinning at normal priority for the whole run.
    #[arg(long, default_value_t = 0)]
    pub load: usize,
    /// The twin camera's frame rate (default: the cell's device.camera_fps); the report
    /// counts frames dropped and cycles slower than the frame period.
    #[arg(long)]
    pub camera_hz: Option<f64>,
}

/// What `hpsg bench perception` writes.
#[derive(Debug, Serialize)]
pub struct PerceptionBench {
    pub cycles: u64,
    /// Cycles thrown away because a stage missed its budget (they are in the histograms).
    pub stale_cycles: u64,
    /// Frames the camera published that no cycle looked at (the reader takes the newest).
    pub frames_never_seen: u64,
    pub frames_rejected: u64,
    pub wall_s: f64,
    pub model: String,
    pub camera: String,
    pub intra_threads: usize,
    /// 1-minute load average before and after (this machine may be shared).
    pub loadavg_before: Option<f64>,
    pub loadavg_after: Option<f64>,
    pub cpus: usize,
    /// Camera frame rate and period of the run (twin: the rate asked for).
    pub camera_hz: Option<f64>,
    pub frame_period_ms: Option<f64>,
    /// Cycles whose frame_to_grasp exceeded the frame period.
    pub cycles_over_period: Option<u64>,
    /// frame_to_grasp p99.9 - p50 (ms).
    pub jitter_ms: f64,
    /// The [realtime] settings applied or refused (empty without --realtime).
    pub realtime: Vec<crate::realtime::RtOutcome>,
    /// Competing spinning threads.
    pub load_threads: usize,
    pub stages: Vec<StageSummary>,
}

fn loadavg() -> Option<f64> {
    std::fs::read_to_string("/proc/loadavg").ok()?.split_whitespace().next()?.parse().ok()
}

pub fn run(cmd: BenchCmd) -> anyhow::Result<ExitCode> {
    match cmd {
        BenchCmd::Perception(a) => perception(a),
        BenchCmd::Compare(a) => crate::cli::bench_compare::compare(a),
        BenchCmd::Soak(a) => crate::cli::soak::soak(a),
    }
}

fn perception(a: PerceptionArgs) -> anyhow::Result<ExitCode> {
    anyhow::ensure!(a.cycles >= 1, "--cycles must be at least 1");
    let mut cell = CellConfig::load(&a.cell.clone().unwrap_or_else(default_cell))?;
    if let Some(m) = a.model {
        cell.model_path = m;
    }
    let file = &cell.file;
    let calibration = Calibration::from_file(&cell.calibration_path)
        .with_context(|| format!("loading calibration {}", cell.calibration_path.display()))?;
    let runtime = file.policy.runtime();
    let mut pipeline = Pipeline::load(&cell.model_path, ModelKind::Policy, &runtime)?;
    let mut camera = file.camera.clone();
    // The twin and its device link: held for the whole run, closed at the end (the twin
    // then exits).
    let mut twin = None;
    if !a.live {
        let sim = crate::run::require_sim(&cell)?;
        camera.service = format!("hpsg/bench/{}/rgbd", std::process::id());
        let fps = a.camera_hz.unwrap_or(sim.camera_fps);
        anyhow::ensure!(fps > 0.0 && fps <= 120.0, "--camera-hz must be in (0, 120], got {fps}");
        let t = Twin::spawn(&sim.scenario, &camera.service, fps, &[])?;
        let devices = RemoteDevices::connect(&t.addr, LinkOptions::default())
            .with_context(|| format!("connecting to the twin at {}", t.addr))?;
        let devices = devices.split();
        let objects = devices.2.reset(a.seed).context("resetting the twin's scene")?;
        tracing::info!(%objects, seed = a.seed, "twin scene ready");
        twin = Some((t, devices));
    }
    let camera_hz = match (&twin, a.camera_hz) {
        (_, Some(hz)) => Some(hz),
        (Some(_), None) => crate::run::require_sim(&cell).ok().map(|s| s.camera_fps),
        (None, None) => None,
    };
    let mut realtime = Vec::new();
    if a.realtime {
        let rt = if file.realtime.is_empty() {
            tracing::info!("--realtime: the cell file has no [realtime] settings; using the bench default");
            crate::realtime::RealtimeConfig::bench_default()
        } else {
            file.realtime.clone()
        };
        realtime.extend(rt.apply_process()?);
        realtime.extend(rt.apply_thread(crate::realtime::RtThread::Perception)?);
        realtime.extend(rt.apply_preprocess_worker(&mut pipeline)?);
    }
    let stop_load = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let load: Vec<_> = (0..a.load)
        .map(|_| {
            let stop = std::sync::Arc::clone(&stop_load);
            std::thread::spawn(move || {
                let mut x = 0u64;
                while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                    x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
                }
            })
        })
        .collect();
    let mut p = Perception::for_cell(&camera, file.budgets_ms, file.policy.seed, calibration, file.motion, pipeline)?;
    let home = file.motion.home;
    let period_ms = camera_hz.map(|hz| 1e3 / hz);
    let mut over_period = 0u64;
    let mut not_before_ns = 0;
    let bar = indicatif::ProgressBar::new(u64::from(a.warmup + a.cycles));
    if !std::io::IsTerminal::is_terminal(&std::io::stderr()) {
        bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    let load_before = loadavg();
    let mut started = Instant::now();
    for i in 0..a.warmup + a.cycles {
        if i == a.warmup {
            // Timed cycles start here: forget the warm-up.
            p.histograms = StageHistograms::new();
            p.counters = Default::default();
            started = Instant::now();
        }
        let req = PerceptionRequest { not_before_ns, joints: home, epsilon: 0.0 };
        let plan = p.perceive(&req).with_context(|| format!("perception cycle {i}"))?;
        not_before_ns = plan.capture_ns + 1;
        if i >= a.warmup && period_ms.is_some_and(|t| plan.stage_ms[Stage::FrameToGrasp.index()] > t) {
            over_period += 1;
        }
        bar.inc(1);
    }
    bar.finish_and_clear();
    let wall_s = started.elapsed().as_secs_f64();
    stop_load.store(true, std::sync::atomic::Ordering::Relaxed);
    for t in load {
        let _ = t.join();
    }
    let stages = p.histograms.summary();
    let jitter_ms = stages.iter().find(|s| s.stage == Stage::FrameToGrasp).map_or(0.0, |s| s.p999_ms - s.p50_ms);
    let result = PerceptionBench {
        cycles: u64::from(a.cycles),
        stale_cycles: p.counters.stale_cycles,
        frames_never_seen: p.frame_stats().missed,
        frames_rejected: p.frame_stats().rejected_total(),
        wall_s,
        model: cell.model_path.display().to_string(),
        camera: if a.live { format!("live: {}", camera.service) } else { "MuJoCo twin (hpsg-twin)".into() },
        intra_threads: file.policy.intra_threads,
        loadavg_before: load_before,
        loadavg_after: loadavg(),
        cpus: std::thread::available_parallelism().map_or(1, |n| n.get()),
        camera_hz,
        frame_period_ms: period_ms,
        cycles_over_period: period_ms.map(|_| over_period),
        jitter_ms,
        realtime,
        load_threads: a.load,
        stages,
    };
    drop(p);
    if let Some((t, devices)) = twin {
        drop(devices);
        t.finish();
    }
    println!("{} cycles in {:.1} s ({} stale, thrown away)", result.cycles, wall_s, result.stale_cycles);
    println!(
        "{:<16} {:>8} {:>9} {:>9} {:>9} {:>9} {:>7}",
        "stage", "count", "p50 ms", "p99 ms", "p99.9 ms", "max ms", "misses"
    );
    for s in &result.stages {
        println!(
            "{:<16} {:>8} {:>9.2} {:>9.2} {:>9.2} {:>9.2} {:>7}",
            s.stage.name(),
            s.count,
            s.p50_ms,
            s.p99_ms,
            s.p999_ms,
            s.max_ms,
            s.budget_misses
        );
    }
    println!("frame_to_grasp jitter (p99.9 - p50): {:.2} ms; {} competing thread(s)", result.jitter_ms, a.load);
    if let (Some(hz), Some(t)) = (result.camera_hz, result.frame_period_ms) {
        println!(
            "camera {hz} Hz (period {t:.1} ms): {} frames dropped (never seen), {} of {} cycles slower than the period",
            result.frames_never_seen, over_period, result.cycles
        );
    }
    if let Some(dir) = a.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    std::fs::write(&a.out, serde_json::to_vec_pretty(&result)?)
        .with_context(|| format!("writing {}", a.out.display()))?;
    println!("wrote {}", a.out.display());
    Ok(ExitCode::SUCCESS)
}
