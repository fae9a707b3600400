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
