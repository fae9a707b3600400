//! `hpsg bench compare`: the cell's perception loop and a VPG-style Python pipeline
//! (`models/python/vpg_pipeline.py`: numpy heightmap, OpenCV rotations, the onnxruntime
//! package) side by side in one run, on the same model, the same recorded frames and the
//! same thread count.
//!
//! 1. **Frames**: `--frames DIR` (`frames.json` + `NAME.color.png` / `NAME.depth.png`), or
//!    recorded now from the MuJoCo twin's camera, one per scene (`--scenes K` seeds from
//!    `--seed`), into `OUT/frames`.
//! 2. **Rust**: [`Perception::process_frame`] on the frames in turn, the cell's own stages
//!    from validation to the planned grasp (IK included); each frame is stamped as
//!    captured just before its cycle, so `frame_to_grasp` is the processing time with no
//!    transport in it.
//! 3. **Python**: the script over the same frames, model, calibration and threads.
//! 4. **Output** in `OUT`: `compare.json` (every sample's summary), `compare.md` and
//!    `compare.png` (p50 / p99 per stage), with the Python/Rust ratios and the Rust
//!    overhead over the bare ONNX Runtime run (`frame_to_grasp` p99 / `infer` p99).
//!
//! Stage times are percentiles of HDR histograms ([`StageStats`]); run it on a quiet
//! machine (nothing else on the cores) for numbers worth committing.

use crate::cli::bench_chart::write_chart;
use crate::cli::recorded::{FrameManifest, record_frames};
use crate::cli::sim::{default_cell, repo_path};
use crate::config::CellConfig;
use crate::perception::{Perception, PerceptionRequest};
use crate::telemetry::Stage;
use anyhow::{Context, bail, ensure};
use clap::Args;
use hpsg_calib::config::Calibration;
use hpsg_hal::frame::monotonic_now_ns;
use hpsg_models::Pipeline;
use hpsg_models::bench::StageStats;
use hpsg_models::contract::ModelKind;
use hpsg_models::runtime::RotationRuns;
use hpsg_models::select::GraspAction;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode};
use std::time::Duration;

#[derive(Debug, Args)]
pub struct CompareArgs {
    /// Cell file (calibration, model, thread count).
    #[arg(long)]
    pub cell: Option<PathBuf>,
    /// Override the cell's model.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Recorded frames to use (frames.json + PNG pairs); default: record from the twin.
    #[arg(long)]
    pub frames: Option<PathBuf>,
    /// Scenes to record from the twin (one frame each).
    #[arg(long, default_value_t = 8)]
    pub scenes: u64,
    /// Scene seed of the first recorded scene.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Timed cycles per side.
    #[arg(long, default_value_t = 1000)]
    pub cycles: u32,
    /// Untimed cycles first, per side.
    #[arg(long, default_value_t = 20)]
    pub warmup: u32,
    /// The Python interpreter with numpy, OpenCV and onnxruntime (default: the set-up's venv).
    #[arg(long)]
    pub python: Option<PathBuf>,
    /// Override the cell's `policy.rotation_runs`: `batched` (one ORT run, one thread
    /// besides ORT's, like the Python side) or `pipelined` (four runs of a rotation
    /// pair, pre-processing on a second thread).
    #[arg(long)]
    pub rotation_runs: Option<RotationRuns>,
    /// Output folder.
    #[arg(long, default_value = "runs/bench-compare")]
    pub out: PathBuf,
}

/// What the Python script writes.
#[derive(Debug, Deserialize)]
struct PythonRun {
    implementation: String,
    versions: BTreeMap<String, String>,
    stages_ms: BTreeMap<String, Vec<f64>>,
    argmax_per_frame: Vec<[usize; 3]>,
}

/// One row of the comparison: a stage's statistics on both sides (ms).
#[derive(Debug, Clone, Serialize)]
pub struct CompareRow {
    pub stage: &'static str,
    pub rust: Option<Percentiles>,
    pub python: Option<Percentiles>,
    /// python p50 / rust p50, python p99 / rust p99.
    pub ratio_p50: Option<f64>,
    pub ratio_p99: Option<f64>,
}

/// p50 / p99 / max in milliseconds.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Percentiles {
    pub p50_ms: f64,
    pub p99_ms: f64,
    pub max_ms: f64,
}

impl Percentiles {
    fn of_ms(samples: &[f64]) -> Option<Self> {
        if samples.is_empty() {
            return None;
        }
        let d: Vec<Duration> = samples.iter().map(|&ms| Duration::from_secs_f64(ms.max(0.0) / 1e3)).collect();
        Some(Self::of_durations(&d))
    }

    /// The percentiles of timed samples (HDR histogram, as every stage table here).
    pub fn of_durations(samples: &[Duration]) -> Self {
        let s = StageStats::from_samples(samples);
        Self { p50_ms: s.median_us / 1e3, p99_ms: s.p99_us / 1e3, max_ms: s.max_us / 1e3 }
    }
}

/// `compare.json`.
#[derive(Debug, Serialize)]
pub struct CompareReport {
    pub model: String,
    pub frames: String,
    pub frame_count: usize,
    pub cycles: u32,
    pub threads: usize,
    /// How the Rust side ran the rotations (pipelined: one more thread, for pre-processing).
    pub rotation_runs: RotationRuns,
    pub cpus: usize,
    pub loadavg_before: Option<f64>,
    pub python_implementation: String,
    pub python_versions: BTreeMap<String, String>,
    pub rows: Vec<CompareRow>,
    /// Rust frame_to_grasp p99 / Rust infer p99 (issue target: <= 1.15).
    pub rust_overhead_p99: f64,
    /// p50 / p99 / max over cycles of (frame_to_grasp - infer) of the same cycle: what the
    /// loop adds to ONNX Runtime, without the runtime's own jitter.
    pub rust_added: Option<Percentiles>,
    /// Python frame_to_grasp p99 / Rust frame_to_grasp p99 (issue target: >= 4).
    pub speedup_p99: f64,
    pub speedup_p50: f64,
    /// Frames on which both sides chose the same (rotation, row, col); and within one cell
    /// with the same rotation.
    pub argmax_same: usize,
    pub argmax_within_one_cell: usize,
}

fn loadavg() -> Option<f64> {
    std::fs::read_to_string("/proc/loadavg").ok()?.split_whitespace().next()?.parse().ok()
}

pub fn compare(a: CompareArgs) -> anyhow::Result<ExitCode> {
    ensure!(a.cycles >= 1, "--cycles must be at least 1");
    ensure!(a.scenes >= 1, "--scenes must be at least 1");
    let mut cell = CellConfig::load(&a.cell.clone().unwrap_or_else(default_cell))?;
    if let Some(m) = &a.model {
        cell.model_path.clone_from(m);
    }
    if let Some(runs) = a.rotation_runs {
        cell.file.policy.rotation_runs = runs;
    }
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let frames_dir = match &a.frames {
        Some(d) => d.clone(),
        None => {
            let d = a.out.join("frames");
            record_frames(&cell, a.seed, a.scenes, &d)?;
            d
        }
    };
    let manifest = FrameManifest::load(&frames_dir)?;
    let threads = cell.file.policy.intra_threads;
    let load_before = loadavg();

    let (rust, rust_argmax) = rust_side(&cell, &frames_dir, &manifest, a.cycles, a.warmup)?;
    let python = python_side(&a, &cell, &frames_dir, threads)?;

    let report = build_report(&cell, &frames_dir, &manifest, &a, threads, load_before, &rust, &rust_argmax, python)?;
    let md = markdown(&report);
    std::fs::write(a.out.join("compare.json"), serde_json::to_vec_pretty(&report)?)?;
    std::fs::write(a.out.join("compare.md"), &md)?;
    write_chart(&a.out.join("compare.png"), &report.rows).context("drawing compare.png")?;
    print!("{md}");
    println!("wrote {}/compare.{{json,md,png}}", a.out.display());
    Ok(ExitCode::SUCCESS)
}

/// The Rust loop's stage times (ms) per timed cycle, in [`Stage::ALL`] order (the
/// cycle's own `PlannedGrasp::stage_ms`).
type CycleTimes = Vec<[f64; 9]>;

fn rust_side(
    cell: &CellConfig,
    frames_dir: &Path,
    manifest: &FrameManifest,
    cycles: u32,
    warmup: u32,
) -> anyhow::Result<(CycleTimes, Vec<GraspAction>)> {
    let file = &cell.file;
    let calibration = Calibration::from_file(&cell.calibration_path)
        .with_context(|| format!("loading calibration {}", cell.calibration_path.display()))?;
    let runtime = file.policy.runtime();
    let pipeline = Pipeline::load(&cell.model_path, ModelKind::Policy, &runtime)?;
    let mut frames = manifest.frames(frames_dir)?;
    // A private service name: nothing publishes on it; frames come from memory.
    let mut camera = file.camera.clone();
    camera.service = format!("hpsg/bench-compare/{}/unused", std::process::id());
    let mut p = Perception::for_cell(&camera, file.budgets_ms, file.policy.seed, calibration, file.motion, pipeline)?;
    let req = PerceptionRequest { not_before_ns: 0, joints: file.motion.home, epsilon: 0.0 };
    let mut times = Vec::with_capacity(cycles as usize);
    let mut argmax = vec![None; frames.len()];
    let bar = indicatif::ProgressBar::new(u64::from(warmup + cycles));
    for i in 0..warmup + cycles {
        let k = i as usize % frames.len();
        let frame = &mut frames[k];
        frame.header.sequence = u64::from(i) + 1;
        frame.header.capture_time_ns = monotonic_now_ns();
        let plan = p
            .process_frame(frame, &req)
            .with_context(|| format!("Rust cycle {i} on frame {}", manifest.frames[k]))?
            .with_context(|| {
                format!("Rust cycle {i}: frame {} gave no grasp (rejected or over budget)", manifest.frames[k])
            })?;
        if i >= warmup {
            times.push(plan.stage_ms);
            argmax[k].get_or_insert(plan.selection.greedy.action);
        }
        bar.inc(1);
    }
    bar.finish_and_clear();
    Ok((times, argmax.into_iter().flatten().collect()))
}

fn python_side(a: &CompareArgs, cell: &CellConfig, frames_dir: &Path, threads: usize) -> anyhow::Result<PythonRun> {
    let python = a.python.clone().unwrap_or_else(|| repo_path(".deps/venv/bin/python"));
    let script = repo_path("models/python/vpg_pipeline.py");
    let out = a.out.join("python.json");
    let status = Command::new(&python)
        .arg(&script)
        .arg("--frames")
        .arg(frames_dir)
        .arg("--calibration")
        .arg(&cell.calibration_path)
        .arg("--model")
        .arg(&cell.model_path)
        .args(["--cycles", &a.cycles.to_string(), "--warmup", &a.warmup.to_string(), "--threads", &threads.to_string()])
        .arg("--out")
        .arg(&out)
        .status()
        .with_context(|| {
            format!("starting {} (run scripts/setup.sh for the venv, or pass --python)", python.display())
        })?;
    ensure!(status.success(), "the Python pipeline failed ({status}); its error is above");
    let text = std::fs::read(&out).with_context(|| format!("reading {}", out.display()))?;
    serde_json::from_slice(&text).with_context(|| format!("parsing {}", out.display()))
}

#[allow(clippy::too_many_arguments)]
fn build_report(
    cell: &CellConfig,
    frames_dir: &Path,
    manifest: &FrameManifest,
    a: &CompareArgs,
    threads: usize,
    loadavg_before: Option<f64>,
    rust: &CycleTimes,
    rust_argmax: &[GraspAction],
    python: PythonRun,
) -> anyhow::Result<CompareReport> {
    // Rows: (name, Rust stages summed per cycle, Python stage).
    let layout: [(&'static str, &[Stage], Option<&str>); 7] = [
        ("validate", &[Stage::Validate], None),
        ("heightmap", &[Stage::Heightmap], Some("heightmap")),
        ("preprocess", &[Stage::Preprocess], Some("preprocess")),
        ("infer", &[Stage::Infer], Some("infer")),
        ("postprocess + argmax", &[Stage::Postprocess, Stage::Select], Some("postprocess")),
        ("pose", &[Stage::Pose], Some("pose")),
        ("frame_to_grasp", &[Stage::FrameToGrasp], Some("frame_to_grasp")),
    ];
    let mut rows = Vec::new();
    for (stage, rust_parts, py) in layout {
        let summed: Vec<f64> = rust.iter().map(|ms| rust_parts.iter().map(|s| ms[s.index()]).sum()).collect();
        let r = Percentiles::of_ms(&summed);
        let p = py.and_then(|k| python.stages_ms.get(k)).and_then(|v| Percentiles::of_ms(v));
        let ratio = |f: fn(&Percentiles) -> f64| match (r, p) {
            (Some(r), Some(p)) if f(&r) > 0.0 => Some(f(&p) / f(&r)),
            _ => None,
        };
        rows.push(CompareRow {
            stage,
            rust: r,
            python: p,
            ratio_p50: ratio(|x| x.p50_ms),
            ratio_p99: ratio(|x| x.p99_ms),
        });
    }
    let get = |name: &str| rows.iter().find(|r| r.stage == name).cloned();
    let (Some(f2g), Some(infer)) = (get("frame_to_grasp"), get("infer")) else {
        bail!("no frame_to_grasp or infer row");
    };
    let (Some(rf), Some(ri)) = (f2g.rust, infer.rust) else { bail!("the Rust side has no samples") };
    let same =
        rust_argmax.iter().zip(&python.argmax_per_frame).filter(|(r, p)| [r.rotation, r.row, r.col] == **p).count();
    let near = rust_argmax
        .iter()
        .zip(&python.argmax_per_frame)
        .filter(|(r, p)| r.rotation == p[0] && r.row.abs_diff(p[1]) <= 1 && r.col.abs_diff(p[2]) <= 1)
        .count();
    Ok(CompareReport {
        model: cell.model_path.display().to_string(),
        frames: format!("{} ({})", frames_dir.display(), manifest.source),
        frame_count: manifest.frames.len(),
        cycles: a.cycles,
        threads,
        rotation_runs: cell.file.policy.rotation_runs,
        cpus: std::thread::available_parallelism().map_or(1, |n| n.get()),
        loadavg_before,
        python_implementation: python.implementation,
        python_versions: python.versions,
        rust_overhead_p99: rf.p99_ms / ri.p99_ms,
        rust_added: Percentiles::of_ms(
            &rust.iter().map(|ms| ms[Stage::FrameToGrasp.index()] - ms[Stage::Infer.index()]).collect::<Vec<_>>(),
        ),
        speedup_p99: f2g.ratio_p99.unwrap_or(f64::NAN),
        speedup_p50: f2g.ratio_p50.unwrap_or(f64::NAN),
        argmax_same: same,
        argmax_within_one_cell: near,
        rows,
    })
}

fn markdown(r: &CompareReport) -> String {
    let cell =
        |p: Option<Percentiles>, f: fn(&Percentiles) -> f64| p.map_or("—".to_owned(), |p| format!("{:.2}", f(&p)));
    let ratio = |x: Option<f64>| x.map_or("—".to_owned(), |x| format!("{x:.1}×"));
    let mut s = format!(
        "# Perception: the Rust loop and a VPG-style Python pipeline\n\n\
         Model `{}`, {} recorded frames ({}), {} timed cycles per side, {} ONNX Runtime thread(s), \
         Rust rotations {}, {} CPUs, load average before {}. Python: {} ({}).\n\n\
         | stage | Rust p50 ms | Rust p99 ms | Rust max ms | Python p50 ms | Python p99 ms | Python max ms | Python/Rust p50 | Python/Rust p99 |\n\
         |---|---:|---:|---:|---:|---:|---:|---:|---:|\n",
        r.model,
        r.frame_count,
        r.frames,
        r.cycles,
        r.threads,
        match r.rotation_runs {
            RotationRuns::Batched => "batched (one run; no thread besides ORT's and the caller's)",
            RotationRuns::Pipelined =>
                "pipelined (four runs of a rotation pair; one more thread pre-processes while ORT runs)",
        },
        r.cpus,
        r.loadavg_before.map_or("?".to_owned(), |l| format!("{l:.2}")),
        r.python_implementation,
        r.python_versions.iter().map(|(k, v)| format!("{k} {v}")).collect::<Vec<_>>().join(", "),
    );
    for row in &r.rows {
        s += &format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} |\n",
            row.stage,
            cell(row.rust, |p| p.p50_ms),
            cell(row.rust, |p| p.p99_ms),
            cell(row.rust, |p| p.max_ms),
            cell(row.python, |p| p.p50_ms),
            cell(row.python, |p| p.p99_ms),
            cell(row.python, |p| p.max_ms),
            ratio(row.ratio_p50),
            ratio(row.ratio_p99),
        );
    }
    s += &format!(
        "\n- **Rust frame → grasp p99 / ORT p99: {:.2}×** (target ≤ 1.15×). Per cycle, the loop adds \
         {} ms to ORT at p50, {} ms at p99 (frame → grasp − infer of the same cycle).\n\
         - **Python / Rust frame → grasp: {:.1}× at p50, {:.1}× at p99** (target ≥ 4× at p99).\n\
         - Same argmax on {} of {} frames ({} within one cell, same yaw): OpenCV's 5-bit \
         interpolation weights and VPG's two-step post-processing move near-ties.\n\
         - Rust `frame_to_grasp` runs from validation to the planned grasp (IK included); \
         Python's from the heightmap to the pose (no IK). Rust `validate` has no Python counterpart.\n",
        r.rust_overhead_p99,
        cell(r.rust_added, |p| p.p50_ms),
        cell(r.rust_added, |p| p.p99_ms),
        r.speedup_p50,
        r.speedup_p99,
        r.argmax_same,
        r.frame_count,
        r.argmax_within_one_cell,
    );
    s
}
