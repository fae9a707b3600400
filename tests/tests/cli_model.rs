//! `hpsg model` as a user runs it, on the shipped reference model.

use hpsg_e2e::{hpsg, repo_root};

fn shipped() -> std::path::PathBuf {
    repo_root().join("models/shipped/reference-fcn.onnx")
}

#[test]
fn shipped_reference_model_is_reproducible_from_the_project_code() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("ref.onnx");
    let st = hpsg().args(["model", "write-reference", "--seed", "1", "--out"]).arg(&out).status().unwrap();
    assert!(st.success());
    assert!(std::fs::read(&out).unwrap() == std::fs::read(shipped()).unwrap(), "shipped model differs from seed 1");
}

#[test]
fn inspect_accepts_the_shipped_model_and_refuses_a_truncated_one() {
    let out = hpsg().args(["model", "inspect"]).arg(shipped()).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(report["accepted"], true);
    assert_eq!(report["contract"]["kind"], "policy");
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("cut.onnx");
    let bytes = std::fs::read(shipped()).unwrap();
    std::fs::write(&bad, &bytes[..bytes.len() / 2]).unwrap();
    let out = hpsg().args(["model", "inspect"]).arg(&bad).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("cut.onnx"), "{err}");
}

#[test]
fn run_on_a_frame_writes_the_q_map_picture() {
    let dir = tempfile::tempdir().unwrap();
    let st = hpsg().args(["camera", "synth", "--frames", "1", "--out"]).arg(dir.path()).status().unwrap();
    assert!(st.success());
    let png = dir.path().join("q.png");
    let out = hpsg()
        .args(["model", "run"])
        .arg(shipped())
        .arg("--frame")
        .arg(dir.path().join("000000"))
        .arg("--calib")
        .arg(repo_root().join("calib/cells/sim.toml"))
        .arg("--out")
        .arg(&png)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(v["best"]["rotation"].as_u64().unwrap() < 8);
    let bytes = std::fs::read(&png).unwrap();
    assert_eq!(&bytes[1..4], b"PNG");
}

/// `hpsg bench compare` end to end, short: frames recorded from the twin, the Rust loop
/// and the Python pipeline (numpy, OpenCV, onnxruntime) on them, the report and chart.
#[test]
fn bench_compare_records_frames_and_times_both_sides() {
    let dir = tempfile::tempdir().unwrap();
    let out_dir = dir.path().join("cmp");
    let out = hpsg()
        .args(["bench", "compare", "--scenes", "2", "--cycles", "6", "--warmup", "1", "--python"])
        .arg(hpsg_e2e::peer_python())
        .arg("--out")
        .arg(&out_dir)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out_dir.join("compare.json")).unwrap()).unwrap();
    assert_eq!(report["frame_count"], 2);
    for stage in ["heightmap", "preprocess", "infer", "postprocess + argmax", "frame_to_grasp"] {
        let row = report["rows"].as_array().unwrap().iter().find(|r| r["stage"] == stage).unwrap();
        for side in ["rust", "python"] {
            let p = &row[side];
            let (p50, p99) = (p["p50_ms"].as_f64().unwrap(), p["p99_ms"].as_f64().unwrap());
            assert!(p50 > 0.0 && p99 >= p50, "{stage} {side}: {p}");
        }
    }
    // The end-to-end time contains the inference on both sides.
    let overhead = report["rust_overhead_p99"].as_f64().unwrap();
    assert!(overhead > 1.0 && overhead.is_finite(), "{overhead}");
    assert!(report["argmax_same"].as_u64().unwrap() <= 2);
    assert_eq!(&std::fs::read(out_dir.join("compare.png")).unwrap()[1..4], b"PNG");
    let md = std::fs::read_to_string(out_dir.join("compare.md")).unwrap();
    assert!(md.contains("| frame_to_grasp |"), "{md}");

    // Recorded frames can be replayed; a folder without frames.json is a clear error.
    let empty = dir.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    let out = hpsg()
        .args(["bench", "compare", "--cycles", "1", "--frames"])
        .arg(&empty)
        .arg("--out")
        .arg(dir.path().join("x"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("frames.json"), "{err}");
}
