//! `hpsg kin` and `hpsg calib` as a user runs them: JSON out, clear errors, exit codes.

use hpsg_e2e::{hpsg, repo_root};

fn run(args: &[&str]) -> (i32, serde_json::Value, String) {
    let out = hpsg().args(args).output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    let json = serde_json::from_str(&stdout).unwrap_or(serde_json::Value::Null);
    (out.status.code().unwrap_or(-1), json, String::from_utf8_lossy(&out.stderr).to_string())
}

#[test]
fn fk_then_ik_round_trips_through_the_cli() {
    let q = "2.871,-1.590,1.693,-1.672,-1.571,0.3";
    let (code, fk, err) = run(&["kin", "fk", "--joints", q, "--params", "sim", "--tcp", "0,0,0.15,0,0,0"]);
    assert_eq!(code, 0, "{err}");
    let t = &fk["tcp"];
    let pose = format!("{},{},{},{},{},{}", t["x"], t["y"], t["z"], t["rx"], t["ry"], t["rz"]);
    let (code, ik, err) =
        run(&["kin", "ik", "--pose", &pose, "--params", "sim", "--tcp", "0,0,0.15,0,0,0", "--near", q]);
    assert_eq!(code, 0, "{err}");
    // The nearest solution is the one we started from.
    let best: Vec<f64> =
        ik["solutions"][0]["joints_rad"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
    let want: Vec<f64> = q.split(',').map(|v| v.parse().unwrap()).collect();
    for (a, b) in best.iter().zip(&want) {
        assert!((a - b).abs() < 1e-6, "{best:?} vs {want:?}\n{ik}");
    }
}

#[test]
fn unreachable_pose_is_a_clear_error() {
    let (code, _, err) = run(&["kin", "ik", "--pose", "2,0,0.3,3.14159,0,0"]);
    assert_eq!(code, 2);
    assert!(err.contains("unreachable"), "{err}");
}

#[test]
fn calib_check_accepts_the_sim_cell_and_names_what_is_wrong_in_a_bad_file() {
    let good = repo_root().join("calib/cells/sim.toml");
    let (code, summary, err) = run(&["calib", "check", good.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    assert_eq!(summary["image"], serde_json::json!([640, 480]));
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.toml");
    let text = std::fs::read_to_string(&good).unwrap().replace("fx = 600.0", "fx = -600.0");
    std::fs::write(&bad, text).unwrap();
    let (code, _, err) = run(&["calib", "check", bad.to_str().unwrap()]);
    assert_eq!(code, 2);
    assert!(err.contains("bad.toml") && err.contains("fx"), "{err}");
}
