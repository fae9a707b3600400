//! `hpsg model quantize`: an int8 copy of an fp32 model, and how far it can be trusted.
//!
//! 1. **Calibration batches**: every frame of `--calibration-frames` (recorded with
//!    `hpsg frames record`) is projected through the calibration and pre-processed by the
//!    cell's own [`Pipeline`]; its `[8, 4, P, P]` input batch is written as raw
//!    little-endian float32 into a scratch folder beside `--out`.
//! 2. **Quantisation**: `models/python/quantize.py` (ONNX Runtime's `quantize_static`,
//!    QDQ, int8 per-channel weights, uint8 activations, min/max ranges from those
//!    batches) writes `--out` with `hpsg.precision = int8` and the fp32 model's contract.
//! 3. **Load**: the int8 file is loaded like any model (every contract rule, the
//!    `precision` rule included), and its contract must equal the fp32 one but for the
//!    precision.
//! 4. **Agreement** on `--check-frames`, which must be other frames than the calibration
//!    ones: per frame the greedy argmax `(rotation, row, col)` of both models; the same
//!    action, the same yaw within one cell, and the fp32 model's own Q loss of the int8
//!    choice (`Q32(best32) - Q32(best8)`, 0 when they agree).
//! 5. **Speed**: `--cycles` alternating cycles of both models on the check frames (the
//!    greedy path, as the cell runs it): ONNX Runtime run and pre + run + post, p50 / p99.
//!
//! Output: the model and `NAME.quantize.json` / `NAME.quantize.md` beside it.

use crate::cli::bench_compare::Percentiles;
use crate::cli::recorded::FrameManifest;
use crate::cli::sim::repo_path;
use anyhow::{Context, bail, ensure};
use clap::Args;
use hpsg_calib::config::Calibration;
use hpsg_calib::heightmap::Heightmap;
use hpsg_models::Pipeline;
use hpsg_models::contract::{ModelContract, Precision};
use hpsg_models::runtime::RuntimeConfig;
use hpsg_models::select::ScoredAction;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

#[derive(Debug, Args)]
pub struct QuantizeArgs {
    /// The fp32 model (policy or reward).
    pub model: PathBuf,
    /// Recorded frames whose input batches set the activation ranges (`hpsg frames record`).
    #[arg(long)]
    pub calibration_frames: PathBuf,
    /// Other recorded frames, on which both models' argmax and speed are compared.
    #[arg(long)]
    pub check_frames: PathBuf,
    /// The int8 model to write; the report goes beside it (NAME.quantize.json / .md).
    #[arg(long)]
    pub out: PathBuf,
    /// Calibration of the camera that took the frames.
    #[arg(long, default_value = "calib/cells/sim.toml")]
    pub calib: PathBuf,
    /// Timed cycles per model (alternating) on the check frames.
    #[arg(long, default_value_t = 200)]
    pub cycles: u32,
    /// ONNX Runtime threads of both sessions.
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
    /// Quantise weights to 7 bits: for x86 CPUs without VNNI, whose u8 x s8 multiply-add
    /// (`vpmaddubsw`) can saturate with full 8-bit weights.
    #[arg(long)]
    pub reduce_range: bool,
    /// The Python interpreter with onnx and onnxruntime (default: the set-up's venv).
    #[arg(long)]
    pub python: Option<PathBuf>,
}

/// What `quantize.py` prints.
#[derive(Debug, Serialize, Deserialize)]
pub struct QuantizerSummary {
    pub calibration_batches: usize,
    pub fp32_bytes: u64,
    pub int8_bytes: u64,
    pub reduce_range: bool,
    pub ops: BTreeMap<String, usize>,
    pub onnx: String,
}

/// One check frame.
#[derive(Debug, Serialize)]
pub struct FrameAgreement {
    pub frame: String,
    pub fp32: Option<ScoredAction>,
    pub int8: Option<ScoredAction>,
    pub same: bool,
    pub same_yaw_within_one_cell: bool,
    /// `Q32(best32) - Q32(best8)`: what the int8 choice costs by the fp32 model's values.
    pub fp32_q_loss: Option<f32>,
}

/// One model's times on the greedy path.
#[derive(Debug, Serialize)]
pub struct ModelTimes {
    pub ort: Percentiles,
    pub pre_ort_post: Percentiles,
}

/// `NAME.quantize.json`.
#[derive(Debug, Serialize)]
pub struct QuantizeReport {
    pub fp32_model: PathBuf,
    pub int8_model: PathBuf,
    pub calibration_frames: String,
    pub check_frames: String,
    pub quantizer: QuantizerSummary,
    pub frames: Vec<FrameAgreement>,
    pub argmax_same: usize,
    pub argmax_same_yaw_within_one_cell: usize,
    pub fp32_q_loss_mean: f64,
    pub fp32_q_loss_max: f64,
    pub cycles: u32,
    pub threads: usize,
    pub cpus: usize,
    pub fp32: ModelTimes,
    pub int8: ModelTimes,
    /// fp32 / int8 of the ONNX Runtime run, at p50 and p99.
    pub ort_speedup_p50: f64,
    pub ort_speedup_p99: f64,
}

pub fn quantize(a: QuantizeArgs) -> anyhow::Result<()> {
    ensure!(a.cycles >= 1, "--cycles must be at least 1");
    let same_file = a.out.canonicalize().ok().is_some_and(|out| a.model.canonicalize().ok() == Some(out));
    ensure!(!same_file, "--out {} is the fp32 model itself: write the int8 copy elsewhere", a.out.display());
    let calibration =
        Calibration::from_file(&a.calib).with_context(|| format!("loading calibration {}", a.calib.display()))?;
    let calib_manifest = FrameManifest::load(&a.calibration_frames)?;
    let check_manifest = FrameManifest::load(&a.check_frames)?;
    let same_folder = a.calibration_frames.canonicalize().ok() == a.check_frames.canonicalize().ok();
    let shared = calib_manifest.frames.iter().any(|n| check_manifest.frames.contains(n))
        && calib_manifest.source == check_manifest.source;
    ensure!(
        !same_folder && !shared,
        "the check frames must be other frames than the calibration frames (a model is not checked on what set its ranges)"
    );
    let runtime = RuntimeConfig { intra_threads: a.threads, ..RuntimeConfig::default() };
    let mut fp32 = Pipeline::load_any(&a.model, &runtime).with_context(|| format!("loading {}", a.model.display()))?;
    ensure!(
        fp32.contract().precision == Precision::Fp32,
        "{} is already {}: only an fp32 model is quantised",
        a.model.display(),
        fp32.contract().precision
    );

    let calib_maps = calib_manifest.heightmaps(&a.calibration_frames, &calibration)?;
    let scratch = scratch_dir(&a.out);
    write_batches(&mut fp32, &calib_maps, &calib_manifest.frames, &scratch)?;
    let summary = run_quantizer(&a, &scratch);
    // The batches are only the quantiser's input (13 MB each): removed whatever happened.
    let _ = std::fs::remove_dir_all(&scratch);
    let summary = summary?;

    let mut int8 = Pipeline::load_any(&a.out, &runtime).with_context(|| format!("loading {}", a.out.display()))?;
    ensure_same_contract(fp32.contract(), int8.contract())?;

    let check_maps = check_manifest.heightmaps(&a.check_frames, &calibration)?;
    let frames = agreement(&mut fp32, &mut int8, &check_maps, &check_manifest.frames)?;
    let (t32, t8) = timings(&mut fp32, &mut int8, &check_maps, a.cycles)?;
    let losses: Vec<f64> = frames.iter().filter_map(|f| f.fp32_q_loss).map(f64::from).collect();
    let report = QuantizeReport {
        fp32_model: a.model.clone(),
        int8_model: a.out.clone(),
        calibration_frames: format!("{} ({} frames)", calib_manifest.source, calib_manifest.frames.len()),
        check_frames: format!("{} ({} frames)", check_manifest.source, check_manifest.frames.len()),
        quantizer: summary,
        argmax_same: frames.iter().filter(|f| f.same).count(),
        argmax_same_yaw_within_one_cell: frames.iter().filter(|f| f.same_yaw_within_one_cell).count(),
        fp32_q_loss_mean: if losses.is_empty() { f64::NAN } else { losses.iter().sum::<f64>() / losses.len() as f64 },
        fp32_q_loss_max: losses.iter().copied().fold(f64::NAN, f64::max),
        frames,
        cycles: a.cycles,
        threads: a.threads,
        cpus: std::thread::available_parallelism().map_or(1, |n| n.get()),
        ort_speedup_p50: t32.ort.p50_ms / t8.ort.p50_ms,
        ort_speedup_p99: t32.ort.p99_ms / t8.ort.p99_ms,
        fp32: t32,
        int8: t8,
    };
    let md = markdown(&report);
    let (json_path, md_path) = (report_path(&a.out, "json"), report_path(&a.out, "md"));
    std::fs::write(&json_path, serde_json::to_vec_pretty(&report)?)
        .with_context(|| format!("writing {}", json_path.display()))?;
    std::fs::write(&md_path, &md).with_context(|| format!("writing {}", md_path.display()))?;
    print!("{md}");
    println!("wrote {}, {} and {}", a.out.display(), json_path.display(), md_path.display());
    Ok(())
}

/// `DIR/NAME.onnx` → `DIR/NAME.quantize.EXT`.
pub fn report_path(model: &Path, ext: &str) -> PathBuf {
    model.with_extension(format!("quantize.{ext}"))
}

fn scratch_dir(out: &Path) -> PathBuf {
    out.with_extension(format!("calibration-{}", std::process::id()))
}

/// Each calibration frame's input batch, as the cell's pre-processing makes it.
fn write_batches(p: &mut Pipeline, maps: &[Heightmap], names: &[String], dir: &Path) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    for (hm, name) in maps.iter().zip(names) {
        p.infer(hm).with_context(|| format!("pre-processing calibration frame {name}"))?;
        let batch = p.input_batch().context("the calibration pipeline must run batched to keep its input batch")?;
        let bytes: Vec<u8> = batch.iter().flat_map(|v| v.to_le_bytes()).collect();
        let path = dir.join(format!("{name}.f32"));
        std::fs::write(&path, bytes).with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}

fn run_quantizer(a: &QuantizeArgs, batches: &Path) -> anyhow::Result<QuantizerSummary> {
    let python = a.python.clone().unwrap_or_else(|| repo_path(".deps/venv/bin/python"));
    let script = repo_path("models/python/quantize.py");
    let mut cmd = Command::new(&python);
    cmd.arg(&script).arg("--model").arg(&a.model).arg("--batches").arg(batches).arg("--out").arg(&a.out);
    if a.reduce_range {
        cmd.arg("--reduce-range");
    }
    let output = cmd.output().with_context(|| {
        format!("starting {} (run scripts/setup.sh for the venv, or pass --python)", python.display())
    })?;
    if !output.status.success() {
        bail!(
            "the quantiser ({}) failed ({}):\n{}",
            script.display(),
            output.status,
            String::from_utf8_lossy(&output.stderr).trim_end()
        );
    }
    let last = String::from_utf8_lossy(&output.stdout).lines().last().unwrap_or_default().to_owned();
    serde_json::from_str(&last).with_context(|| format!("parsing the quantiser's summary {last:?}"))
}

fn ensure_same_contract(fp32: &ModelContract, int8: &ModelContract) -> anyhow::Result<()> {
    ensure!(int8.precision == Precision::Int8, "the quantised model declares {}, not int8", int8.precision);
    let as_fp32 = ModelContract { precision: Precision::Fp32, ..int8.clone() };
    ensure!(&as_fp32 == fp32, "the quantised model's contract differs from the fp32 model's: {int8:?} vs {fp32:?}");
    Ok(())
}

fn agreement(
    fp32: &mut Pipeline,
    int8: &mut Pipeline,
    maps: &[Heightmap],
    names: &[String],
) -> anyhow::Result<Vec<FrameAgreement>> {
    let mut out = Vec::with_capacity(maps.len());
    for (hm, name) in maps.iter().zip(names) {
        let (_, best32) = fp32.infer_best_timed(hm).with_context(|| format!("fp32 model on {name}"))?;
        let (_, best8) = int8.infer_best_timed(hm).with_context(|| format!("int8 model on {name}"))?;
        let q32 = fp32.qmaps()?;
        let (same, near, loss) = match (best32, best8) {
            (Some(a), Some(b)) => {
                let (x, y) = (a.action, b.action);
                let near = x.rotation == y.rotation && x.row.abs_diff(y.row) <= 1 && x.col.abs_diff(y.col) <= 1;
                let loss = q32.get(y.rotation, y.row, y.col).map(|q| a.q - q);
                (x == y, near, loss)
            }
            (None, None) => (true, true, Some(0.0)),
            _ => (false, false, None),
        };
        out.push(FrameAgreement {
            frame: name.clone(),
            fp32: best32,
            int8: best8,
            same,
            same_yaw_within_one_cell: near,
            fp32_q_loss: loss,
        });
    }
    Ok(out)
}

fn timings(
    fp32: &mut Pipeline,
    int8: &mut Pipeline,
    maps: &[Heightmap],
    cycles: u32,
) -> anyhow::Result<(ModelTimes, ModelTimes)> {
    let (mut ort32, mut all32, mut ort8, mut all8) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let bar = indicatif::ProgressBar::new(u64::from(cycles));
    for c in 0..cycles as usize {
        let hm = &maps[c % maps.len()];
        let (t, _) = fp32.infer_best_timed(hm)?;
        ort32.push(t.ort);
        all32.push(t.total());
        let (t, _) = int8.infer_best_timed(hm)?;
        ort8.push(t.ort);
        all8.push(t.total());
        bar.inc(1);
    }
    bar.finish_and_clear();
    let times = |ort: &[Duration], all: &[Duration]| ModelTimes {
        ort: Percentiles::of_durations(ort),
        pre_ort_post: Percentiles::of_durations(all),
    };
    Ok((times(&ort32, &all32), times(&ort8, &all8)))
}

fn markdown(r: &QuantizeReport) -> String {
    let n = r.frames.len();
    let pct = |k: usize| 100.0 * k as f64 / n.max(1) as f64;
    let mut s = format!(
        "# int8 quantisation of `{}`\n\n\
         ONNX Runtime static quantisation (QDQ, int8 per-channel weights{}, uint8 activations, min/max ranges) \
         calibrated on {}; checked on {}. {} timed cycles per model, {} ONNX Runtime thread(s), {} CPUs.\n\n",
        r.fp32_model.display(),
        if r.quantizer.reduce_range { " in 7 bits" } else { "" },
        r.calibration_frames,
        r.check_frames,
        r.cycles,
        r.threads,
        r.cpus,
    );
    s += &format!(
        "- **Same argmax on {} of {n} check frames ({:.0} %)**; same yaw within one cell on {} ({:.0} %).\n",
        r.argmax_same,
        pct(r.argmax_same),
        r.argmax_same_yaw_within_one_cell,
        pct(r.argmax_same_yaw_within_one_cell)
    );
    s += &format!(
        "- The int8 choice loses {:.4} in fp32 Q on average ({:.4} at most).\n",
        r.fp32_q_loss_mean, r.fp32_q_loss_max
    );
    s += &format!(
        "- **ONNX Runtime run: {:.2}× at p50, {:.2}× at p99** (fp32 / int8).\n",
        r.ort_speedup_p50, r.ort_speedup_p99
    );
    s += &format!("- File: {} → {} bytes.\n\n", r.quantizer.fp32_bytes, r.quantizer.int8_bytes);
    s += "| model | ORT p50 ms | ORT p99 ms | pre + ORT + post p50 ms | p99 ms |\n|---|---:|---:|---:|---:|\n";
    for (name, t) in [("fp32", &r.fp32), ("int8", &r.int8)] {
        s += &format!(
            "| {name} | {:.2} | {:.2} | {:.2} | {:.2} |\n",
            t.ort.p50_ms, t.ort.p99_ms, t.pre_ort_post.p50_ms, t.pre_ort_post.p99_ms
        );
    }
    s += "\n| frame | fp32 (rot, row, col) | int8 (rot, row, col) | same | fp32 Q loss |\n|---|---|---|---|---:|\n";
    let cell = |a: &Option<ScoredAction>| {
        a.map_or("—".to_owned(), |a| format!("({}, {}, {})", a.action.rotation, a.action.row, a.action.col))
    };
    for f in &r.frames {
        let same = if f.same {
            "yes"
        } else if f.same_yaw_within_one_cell {
            "±1 cell"
        } else {
            "no"
        };
        let loss = f.fp32_q_loss.map_or("—".to_owned(), |l| format!("{l:.4}"));
        s += &format!("| {} | {} | {} | {same} | {loss} |\n", f.frame, cell(&f.fp32), cell(&f.int8));
    }
    s
}
