//! `hpsg cell check FILE`: the shipped sim cell passes (file, calibration, model contract in
//! ONNX Runtime, grid = model input); a cell whose calibration grid is not the policy's
//! input size, or whose model is not an ONNX file, or whose file breaks a rule, is refused
//! with the file and the rule named, before anything could move.

use hpsg_e2e::{hpsg, repo_root};
use std::path::Path;

fn check(file: &Path) -> (bool, String, String) {
    let out = hpsg().args(["cell", "check"]).arg(file).output().unwrap();
    (out.status.success(), String::from_utf8_lossy(&out.stdout).into(), String::from_utf8_lossy(&out.stderr).into())
}

/// `cells/sim.toml` in `dir` with absolute paths, its calibration copied there and edited
/// by `calibration`, and its text edited by `cell`.
fn variant(dir: &Path, calibration: impl Fn(String) -> String, cell: impl Fn(String) -> String) -> std::path::PathBuf {
    let root = repo_root();
    let cal = calibration(std::fs::read_to_string(root.join("calib/cells/sim.toml")).unwrap());
    std::fs::write(dir.join("cal.toml"), cal).unwrap();
    let model = root.join("models/shipped/hpsg-binary-blocks10.onnx");
    let text = std::fs::read_to_string(root.join("cells/sim.toml"))
        .unwrap()
        .replace("\"../calib/cells/sim.toml\"", "\"cal.toml\"")
        .replace("\"../models/shipped/hpsg-binary-blocks10.onnx\"", &format!("{:?}", model.display().to_string()));
    let path = dir.join("cell.toml");
    std::fs::write(&path, cell(text)).unwrap();
    path
}

#[test]
fn the_shipped_sim_cell_passes_and_broken_cells_are_refused_naming_the_rule() {
    let (ok, stdout, stderr) = check(&repo_root().join("cells/sim.toml"));
    assert!(ok, "{stderr}");
    let summary: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(summary["name"], "sim");
    assert_eq!(summary["heightmap_cells"], summary["model_contract"]["heightmap_size"]);
    assert_eq!(summary["heightmap_cells"], 224);

    let dir = tempfile::tempdir().unwrap();
    let same = variant(dir.path(), |c| c, |t| t);
    assert!(check(&same).0, "the same cell with absolute paths passes");

    let coarse = variant(dir.path(), |c| c.replace("resolution_m = 0.002", "resolution_m = 0.004"), |t| t);
    let (ok, _, stderr) = check(&coarse);
    assert!(!ok && stderr.contains("cal.toml") && stderr.contains("112.000 cells"), "{stderr}");

    let not_onnx = dir.path().join("not.onnx");
    std::fs::write(&not_onnx, b"not a model").unwrap();
    let bad_model = variant(
        dir.path(),
        |c| c,
        |t| {
            let model = repo_root().join("models/shipped/hpsg-binary-blocks10.onnx").display().to_string();
            t.replace(&format!("{model:?}"), &format!("{:?}", not_onnx.display().to_string()))
        },
    );
    let (ok, _, stderr) = check(&bad_model);
    assert!(!ok && stderr.contains("not.onnx"), "{stderr}");

    let bad_rule =
        variant(dir.path(), |c| c, |t| t.replace("min_valid_depth_fraction = 0.2", "min_valid_depth_fraction = 2.0"));
    let (ok, _, stderr) = check(&bad_rule);
    assert!(!ok && stderr.contains("min_valid_depth_fraction must be within [0, 1]"), "{stderr}");
}
