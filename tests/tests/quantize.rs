//! `hpsg model quantize` on the shipped policy, with frames recorded from the twin by
//! `hpsg frames record`: the int8 file declares `int8`, keeps the fp32 contract otherwise,
//! is smaller, holds quantisation operators, and its report is consistent (the fp32 model's
//! own Q loss of the int8 choice is never negative and is 0 where both agree). Checking on
//! the calibration frames, and quantising an int8 model again, are refused.

use hpsg_e2e::{hpsg, read_json, repo_root};
use std::path::Path;

fn record(seed: u64, out: &Path) {
    let o = hpsg()
        .args(["frames", "record", "--seed", &seed.to_string(), "--scenes", "3", "--out"])
        .arg(out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let manifest = read_json(&out.join("frames.json"));
    assert_eq!(manifest["frames"].as_array().unwrap().len(), 3);
}

fn inspect(model: &Path) -> serde_json::Value {
    let o = hpsg().args(["model", "inspect"]).arg(model).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_slice(&o.stdout).unwrap()
}

#[test]
fn a_quantised_model_declares_int8_keeps_its_contract_and_is_checked_on_other_frames() {
    let dir = tempfile::tempdir().unwrap();
    let (cal, chk, out) = (dir.path().join("cal"), dir.path().join("chk"), dir.path().join("policy.int8.onnx"));
    record(100, &cal);
    record(0, &chk);
    let fp32 = repo_root().join("models/shipped/hpsg-binary-blocks10.onnx");
    let quantize = |model: &Path, check: &Path| {
        hpsg()
            .args(["model", "quantize"])
            .arg(model)
            .arg("--calibration-frames")
            .arg(&cal)
            .arg("--check-frames")
            .arg(check)
            .arg("--out")
            .arg(&out)
            .args(["--cycles", "3", "--reduce-range"])
            .current_dir(repo_root())
            .output()
            .unwrap()
    };
    let o = quantize(&fp32, &chk);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));

    let report = read_json(&dir.path().join("policy.int8.quantize.json"));
    assert!(dir.path().join("policy.int8.quantize.md").is_file());
    let q = &report["quantizer"];
    assert_eq!(q["calibration_batches"], 3);
    assert!(q["ops"]["QuantizeLinear"].as_u64().unwrap() > 0 && q["ops"]["DequantizeLinear"].as_u64().unwrap() > 0);
    assert!(q["int8_bytes"].as_u64().unwrap() * 2 < q["fp32_bytes"].as_u64().unwrap(), "{q}");
    let frames = report["frames"].as_array().unwrap();
    assert_eq!(frames.len(), 3);
    let same = frames.iter().filter(|f| f["same"] == true).count();
    assert_eq!(report["argmax_same"], same);
    for f in frames {
        let loss = f["fp32_q_loss"].as_f64().unwrap();
        assert!(loss >= 0.0, "the fp32 argmax is the fp32 maximum: {f}");
        if f["same"] == true {
            assert_eq!(loss, 0.0, "{f}");
            for k in ["rotation", "row", "col"] {
                assert_eq!(f["fp32"][k], f["int8"][k], "{f}");
            }
        }
    }
    for model in ["fp32", "int8"] {
        assert!(report[model]["ort"]["p50_ms"].as_f64().unwrap() > 0.0);
    }

    // The loader accepted it; its contract is the fp32 one but for the precision.
    let (a, b) = (inspect(&fp32), inspect(&out));
    assert_eq!(b["accepted"], true);
    assert_eq!(b["contract"]["precision"], "int8");
    assert_eq!(a["contract"]["precision"], "fp32");
    let mut c = b["contract"].clone();
    c["precision"] = "fp32".into();
    assert_eq!(c, a["contract"]);

    // Refusals: the check frames are the calibration frames; the model is already int8;
    // the output is the model itself.
    let o = quantize(&fp32, &cal);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("other frames than the calibration frames"));
    let int8 = dir.path().join("again.onnx");
    std::fs::copy(&out, &int8).unwrap();
    let o = quantize(&int8, &chk);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("already int8"), "{}", String::from_utf8_lossy(&o.stderr));
    let copy = dir.path().join("policy.int8.onnx");
    std::fs::copy(&fp32, &copy).unwrap();
    let before = std::fs::read(&copy).unwrap();
    let o = quantize(&copy, &chk);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("is the fp32 model itself"));
    assert_eq!(std::fs::read(&copy).unwrap(), before, "the model was not touched");
}

/// The shipped int8 policy (docs/bench/quantize) is accepted as int8 and runs on a
/// recorded frame through the cell's pipeline.
#[test]
fn the_shipped_int8_policy_is_accepted_and_runs() {
    let model = repo_root().join("models/shipped/hpsg-binary-blocks10.int8.onnx");
    let report = inspect(&model);
    assert_eq!(report["accepted"], true);
    assert_eq!(report["contract"]["precision"], "int8");
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("q.png");
    let o = hpsg()
        .args(["model", "run"])
        .arg(&model)
        .arg("--frame")
        .arg(repo_root().join("docs/bench/compare/frames/seed-0000"))
        .args(["--depth-scale", "0.0001", "--out"])
        .arg(&out)
        .current_dir(repo_root())
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let summary: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(summary["best"]["q"].as_f64().unwrap().is_finite(), "{summary}");
    assert!(out.is_file());
}
