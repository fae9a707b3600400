//! `hpsg-train eval`: an exported policy evaluated through the real controller (`hpsg
//! sim`: two processes, iceoryx2, ONNX Runtime, MuJoCo), the paper's metrics as JSON and
//! Markdown.

use hpsg_e2e::{ChildGuard, repo_root, workspace_bin};
use std::time::Duration;

#[test]
fn eval_runs_the_controller_and_reports_the_papers_three_metrics() {
    let dir = tempfile::tempdir().unwrap();
    let model = repo_root().join("models/shipped/reference-fcn.onnx");
    let out = ChildGuard::spawn(
        std::process::Command::new(workspace_bin("hpsg-train"))
            .args(["eval", "--episodes", "1", "--seed", "3", "--scenario", "blocks4", "--model"])
            .arg(&model)
            .arg("--hpsg")
            .arg(workspace_bin("hpsg"))
            .arg("--out")
            .arg(dir.path()),
    )
    .wait_output(Duration::from_secs(900));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    let e: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.path().join("eval.json")).unwrap()).unwrap();
    // The numbers are the controller's report, not recomputed.
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("controller/report.json")).unwrap()).unwrap();
    let s = &report["summary"];
    for k in ["grasp_success_rate", "completion_rate", "collision_rate"] {
        assert_eq!(e[k], s[k], "{k}: {e} vs {s}");
        let v = e[k].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&v), "{k} = {v}");
    }
    assert_eq!(e["episodes"], 1);
    assert!(e["attempts"].as_u64().unwrap() >= 1);
    let md = std::fs::read_to_string(dir.path().join("eval.md")).unwrap();
    assert!(md.contains("| this model (all attempts) |") && md.contains("| Binary (paper) | 84.90"), "{md}");
    // A missing model is a clear error before anything starts.
    let bad = std::process::Command::new(workspace_bin("hpsg-train"))
        .args(["eval", "--model", "/nonexistent.onnx", "--out"])
        .arg(dir.path().join("bad"))
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("does not exist"));
}
