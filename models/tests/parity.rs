//! Parity: the Rust pipeline's input batch and Q maps equal an independent numpy
//! implementation of the same conventions plus the same model run through the
//! onnxruntime Python package (`models/python/reference_pipeline.py`), to 1e-4.
//!
//! Needs the venv from `scripts/setup.sh` (numpy + onnxruntime) at
//! `$HPSG_DEPS_DIR/venv/bin/python`; `.cargo/config.toml` sets `HPSG_DEPS_DIR`. The
//! heightmaps are synthetic toy-block scenes until MuJoCo heightmaps exist.

use std::path::{Path, PathBuf};
use std::process::Command;

use hpsg_calib::heightmap::Heightmap;
use hpsg_models::prelude::*;
use hpsg_models::reference::write_reference_model;
use hpsg_models::synthetic::blocks_heightmap;

const TOLERANCE: f32 = 1e-4;

fn python() -> PathBuf {
    let deps = std::env::var_os("HPSG_DEPS_DIR")
        .map(PathBuf::from)
        .or_else(|| option_env!("HPSG_DEPS_DIR").map(PathBuf::from))
        .expect("HPSG_DEPS_DIR is not set (it comes from .cargo/config.toml; run through cargo)");
    let py = deps.join("venv/bin/python");
    assert!(py.exists(), "{} is missing: run scripts/setup.sh (it installs numpy + onnxruntime there)", py.display());
    py
}

fn script() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("python/reference_pipeline.py")
}

fn write_heightmap(dir: &Path, hm: &Heightmap, workspace: &[bool]) {
    std::fs::write(dir.join("color.u8"), &hm.color).unwrap();
    let h: Vec<u8> = hm.height.iter().flat_map(|v| v.to_le_bytes()).collect();
    std::fs::write(dir.join("height.f32"), h).unwrap();
    std::fs::write(dir.join("valid.u8"), hm.valid.iter().map(|&v| u8::from(v)).collect::<Vec<_>>()).unwrap();
    std::fs::write(dir.join("workspace.u8"), workspace.iter().map(|&v| u8::from(v)).collect::<Vec<_>>()).unwrap();
}

fn read_f32(path: &Path) -> Vec<f32> {
    std::fs::read(path).unwrap().chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect()
}

/// Max |a - b| over entries, requiring identical masking (-inf in the same places).
fn max_diff(what: &str, a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len(), "{what}: lengths differ");
    let mut max = 0.0f32;
    for (i, (&x, &y)) in a.iter().zip(b).enumerate() {
        assert_eq!(x == MASKED, y == MASKED, "{what}: masking differs at {i} (rust {x}, python {y})");
        assert!(x.is_finite() || x == MASKED, "{what}: non-finite {x} at {i}");
        if x != MASKED {
            max = max.max((x - y).abs());
        }
    }
    max
}

fn parity_case(cfg: ReferenceNetConfig, seed: u64, hm: &Heightmap, workspace: &[bool]) {
    let dir = tempfile::tempdir().unwrap();
    let model = dir.path().join("model.onnx");
    write_reference_model(&model, seed, &cfg).unwrap();
    write_heightmap(dir.path(), hm, workspace);
    let out_dir = dir.path().join("py");

    let output = Command::new(python())
        .arg(script())
        .arg("--model")
        .arg(&model)
        .arg("--heightmap-dir")
        .arg(dir.path())
        .arg("--out-dir")
        .arg(&out_dir)
        .output()
        .expect("cannot start the venv python");
    assert!(
        output.status.success(),
        "reference_pipeline.py failed ({}):\n{}",
        output.status,
        String::from_utf8_lossy(&output.stderr)
    );

    let mut p = Pipeline::load(&model, ModelKind::Policy, &RuntimeConfig::default()).unwrap();
    p.set_workspace_mask(workspace).unwrap();
    p.infer(hm).unwrap();

    let input_diff = max_diff("input batch", p.input_batch(), &read_f32(&out_dir.join("input.f32")));
    let q_py = read_f32(&out_dir.join("q.f32"));
    let q_diff = max_diff("q maps", p.qmaps().as_slice(), &q_py);
    let finite = p.qmaps().as_slice().iter().filter(|v| v.is_finite());
    let (lo, hi) = finite.fold((f32::MAX, f32::MIN), |(lo, hi), &v| (lo.min(v), hi.max(v)));
    eprintln!(
        "stride {} seed {seed}: max |input diff| = {input_diff:.3e}, max |Q diff| = {q_diff:.3e} (Q range {lo:.3}..{hi:.3})",
        cfg.output_stride
    );
    assert!(input_diff <= TOLERANCE, "input batch differs by {input_diff}");
    assert!(q_diff <= TOLERANCE, "Q maps differ by {q_diff}");
    assert!(hi - lo > 0.1, "Q maps are nearly constant ({lo}..{hi}): the test would prove little");

    // Action selection: same values; positions too, unless an exact tie was broken by noise.
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out_dir.join("summary.json")).unwrap()).unwrap();
    let py_cands = summary["candidates"].as_array().unwrap();
    let mut rust_cands = Vec::new();
    candidates(p.qmaps().view(), 4, &ExplorationRule::PAPER, &mut rust_cands);
    assert_eq!(rust_cands.len(), py_cands.len());
    for (r, py) in rust_cands.iter().zip(py_cands) {
        let py_q = py["q"].as_f64().unwrap() as f32;
        assert!((r.q - py_q).abs() <= TOLERANCE, "candidate Q {} vs python {py_q}", r.q);
        let same = [("rotation", r.rotation), ("row", r.row), ("col", r.col)]
            .iter()
            .all(|(k, v)| py[*k].as_u64() == Some(*v as u64));
        if !same {
            // Only a tie may reorder; later candidates then depend on the tie-break too.
            let at = |a: &Action| q_py[(a.rotation * 224 + a.row) * 224 + a.col];
            assert!((at(r) - py_q).abs() <= TOLERANCE, "candidate {r:?} differs from python {py} without a tie");
            break;
        }
    }
}

#[test]
fn parity_stride_8_with_workspace_mask() {
    let hm = blocks_heightmap(224, 10, 21);
    // A workspace mask that cuts off a border strip and a corner, as a calibrated
    // reachable area would.
    let mut ws = vec![true; 224 * 224];
    for row in 0..224 {
        for col in 0..224 {
            if row < 6 || col + row > 400 {
                ws[row * 224 + col] = false;
            }
        }
    }
    parity_case(ReferenceNetConfig::default(), 5, &hm, &ws);
}

#[test]
fn parity_stride_4() {
    let hm = blocks_heightmap(224, 10, 22);
    let cfg = ReferenceNetConfig { output_stride: 4, ..ReferenceNetConfig::default() };
    parity_case(cfg, 6, &hm, &vec![true; 224 * 224]);
}
