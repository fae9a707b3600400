//! Parity against an independent implementation: the same conventions written in numpy
//! and the same model run through the onnxruntime **Python** package
//! (`models/python/reference_pipeline.py`). Used by the parity tests here and in sim-hal
//! (on heightmaps rendered by the MuJoCo twin), and handy when porting the pipeline.

use crate::contract::ModelKind;
use crate::pipeline::Pipeline;
use crate::qmaps::MASKED;
use crate::runtime::RuntimeConfig;
use crate::select::{ExplorationRule, ScoredAction, candidates};
use hpsg_calib::heightmap::Heightmap;
use std::path::{Path, PathBuf};
use std::process::Command;

/// The reference script shipped in this crate.
pub fn reference_script() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("python/reference_pipeline.py")
}

/// The test peers' Python (`$HPSG_DEPS_DIR/venv/bin/python`, made by scripts/setup.sh).
pub fn peer_python() -> Result<PathBuf, String> {
    let deps = std::env::var_os("HPSG_DEPS_DIR")
        .map(PathBuf::from)
        .or_else(|| option_env!("HPSG_DEPS_DIR").map(PathBuf::from))
        .ok_or("HPSG_DEPS_DIR is not set (it comes from .cargo/config.toml; run through cargo)")?;
    let py = deps.join("venv/bin/python");
    if !py.exists() {
        return Err(format!("{} is missing: run scripts/setup.sh", py.display()));
    }
    Ok(py)
}

/// How far the two implementations are apart.
#[derive(Debug, Clone)]
pub struct ParityReport {
    /// Max |Rust - Python| over the `[8][4][P][P]` input batch.
    pub input_diff: f32,
    /// Max |Rust - Python| over the unmasked Q values (masking must be identical).
    pub q_diff: f32,
    /// Range of the Rust Q values (a near-constant map would prove little).
    pub q_range: (f32, f32),
    /// The first 4 preference candidates of both sides (Rust, Python `(rotation, row, col, q)`).
    pub rust_candidates: Vec<ScoredAction>,
    pub python_candidates: Vec<(usize, usize, usize, f32)>,
    /// Python's Q maps, for tie checks.
    pub python_q: Vec<f32>,
}

fn read_f32(path: &Path) -> Result<Vec<f32>, String> {
    let bytes = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
    Ok(bytes.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect())
}

fn max_diff(what: &str, a: &[f32], b: &[f32]) -> Result<f32, String> {
    if a.len() != b.len() {
        return Err(format!("{what}: {} values vs {}", a.len(), b.len()));
    }
    let mut max = 0.0f32;
    for (i, (&x, &y)) in a.iter().zip(b).enumerate() {
        if (x == MASKED) != (y == MASKED) {
            return Err(format!("{what}: masking differs at {i} (rust {x}, python {y})"));
        }
        if !(x.is_finite() || x == MASKED) {
            return Err(format!("{what}: non-finite {x} at {i}"));
        }
        if x != MASKED {
            max = max.max((x - y).abs());
        }
    }
    Ok(max)
}

/// Run `model` on `hm` (with `workspace` mask) through this crate's pipeline and through
/// the Python reference, and compare.
pub fn python_parity(python: &Path, model: &Path, hm: &Heightmap, workspace: &[bool]) -> Result<ParityReport, String> {
    let nanos = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_nanos()).unwrap_or(0);
    let dir = std::env::temp_dir().join(format!("hpsg-parity-{}-{nanos}", std::process::id()));
    std::fs::create_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let result = (|| {
        let write = |name: &str, bytes: Vec<u8>| std::fs::write(dir.join(name), bytes).map_err(|e| e.to_string());
        write("color.u8", hm.color.clone())?;
        write("height.f32", hm.height.iter().flat_map(|v| v.to_le_bytes()).collect())?;
        write("valid.u8", hm.valid.iter().map(|&v| u8::from(v)).collect())?;
        write("workspace.u8", workspace.iter().map(|&v| u8::from(v)).collect())?;
        let out_dir = dir.join("py");
        let output = Command::new(python)
            .arg(reference_script())
            .arg("--model")
            .arg(model)
            .arg("--heightmap-dir")
            .arg(&dir)
            .arg("--out-dir")
            .arg(&out_dir)
            .output()
            .map_err(|e| format!("cannot start {}: {e}", python.display()))?;
        if !output.status.success() {
            return Err(format!("reference_pipeline.py failed: {}", String::from_utf8_lossy(&output.stderr)));
        }
        let mut p = Pipeline::load(model, ModelKind::Policy, &RuntimeConfig::default()).map_err(|e| e.to_string())?;
        p.set_workspace_mask(workspace).map_err(|e| e.to_string())?;
        p.infer(hm).map_err(|e| e.to_string())?;
        let input_diff = max_diff(
            "input batch",
            p.input_batch().ok_or("the batched pipeline keeps its batch")?,
            &read_f32(&out_dir.join("input.f32"))?,
        )?;
        let python_q = read_f32(&out_dir.join("q.f32"))?;
        let q = p.qmaps().map_err(|e| e.to_string())?;
        let q_diff = max_diff("q maps", q.as_slice(), &python_q)?;
        let finite = q.as_slice().iter().filter(|v| v.is_finite());
        let q_range = finite.fold((f32::MAX, f32::MIN), |(lo, hi), &v| (lo.min(v), hi.max(v)));
        let summary: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(out_dir.join("summary.json")).map_err(|e| format!("summary.json: {e}"))?,
        )
        .map_err(|e| format!("summary.json: {e}"))?;
        let python_candidates = summary["candidates"]
            .as_array()
            .ok_or("summary.json has no candidates")?
            .iter()
            .map(|c| {
                let u = |k: &str| c[k].as_u64().unwrap_or(u64::MAX) as usize;
                (u("rotation"), u("row"), u("col"), c["q"].as_f64().unwrap_or(f64::NAN) as f32)
            })
            .collect();
        let mut rust_candidates = Vec::new();
        candidates(q.view(), 4, &ExplorationRule::PAPER, &mut rust_candidates);
        Ok(ParityReport { input_diff, q_diff, q_range, rust_candidates, python_candidates, python_q })
    })();
    let _ = std::fs::remove_dir_all(&dir);
    result
}
