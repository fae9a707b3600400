//! Hardware in the loop against the MuJoCo twin: the real pipeline in two processes
//! (`hpsg sim` = controller, `hpsg sim serve` = twin), real iceoryx2 frames, real ONNX
//! Runtime, real MuJoCo physics and rendering, the device link over TCP.
//!
//! Every limit on a wait here is a hang guard, not a timing assertion.

use hpsg_e2e::{ChildGuard, attempt_outcomes, hpsg, repo_root};
use std::path::Path;
use std::time::Duration;

const HANG_GUARD: Duration = Duration::from_secs(600);

fn read_report(dir: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(dir.join("report.json")).expect("report.json written");
    serde_json::from_str(&text).expect("report.json parses")
}

fn sim(args: &[&str], out: &Path) -> std::process::Output {
    ChildGuard::spawn(hpsg().arg("sim").args(args).arg("--out").arg(out)).wait_output(HANG_GUARD)
}

#[test]
fn an_episode_on_the_twin_reports_the_simulators_ground_truth_and_stays_in_the_envelope() {
    let dir = tempfile::tempdir().unwrap();
    let out = sim(&["--episodes", "1", "--max-attempts", "4", "--seed", "3"], dir.path());
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "hpsg sim failed\nstdout:\n{stdout}\nstderr:\n{stderr}");
    let r = read_report(dir.path());
    let attempts = r["attempts"].as_array().expect("attempts");
    assert!(!attempts.is_empty() && attempts.len() <= 4, "{r}");
    // Every attempt was judged by the simulator, and the metrics are exactly its verdicts.
    let n = attempts.len() as f64;
    let truth = |a: &serde_json::Value, k: &str| a["truth"][k].as_bool().unwrap_or_else(|| panic!("no truth in {a}"));
    let successes = attempts.iter().filter(|a| truth(a, "success")).count() as f64;
    let collisions = attempts.iter().filter(|a| truth(a, "collision")).count() as f64;
    let s = &r["summary"];
    assert_eq!(s["attempts"].as_u64().unwrap() as f64, n, "{s}");
    assert!((s["grasp_success_rate"].as_f64().unwrap() - successes / n).abs() < 1e-12, "{s}");
    assert!((s["collision_rate"].as_f64().unwrap() - collisions / n).abs() < 1e-12, "{s}");
    // Commands went through the envelope check, and none was refused or outside.
    assert!(r["safety"]["commands_checked"].as_u64().unwrap() > n as u64, "{r}");
    assert_eq!(r["safety"]["envelope_refusals"], 0, "{r}");
    // Real frames crossed the transport and every stage was timed.
    assert!(r["frames"]["accepted"].as_u64().unwrap() >= n as u64, "{r}");
    let stages = r["stages"].as_array().unwrap();
    let infer = stages.iter().find(|s| s["stage"] == "infer").unwrap();
    // One inference per attempt, plus one per cycle thrown away because a stage ran over
    // its budget (a late plan never moves the arm; on a loaded machine a debug build's
    // pose stage can pass its 20 ms): each such cycle has at least one budget miss.
    let misses: u64 = stages.iter().map(|s| s["budget_misses"].as_u64().unwrap_or(0)).sum();
    let inferred = infer["count"].as_u64().unwrap();
    assert!(inferred >= n as u64 && inferred <= n as u64 + misses, "{n} attempts, stages {stages:?}");
    // The human report and a Q-map picture per attempt exist.
    assert!(dir.path().join("report.html").is_file());
    for a in attempts.iter().filter(|a| a["frame_sequence"].is_u64()) {
        let picture = a["picture"].as_str().unwrap_or_else(|| panic!("no picture in {a}"));
        assert_eq!(picture, format!("frame-{:08}.png", a["frame_sequence"].as_u64().unwrap()));
        assert!(dir.path().join(picture).is_file(), "{picture}");
    }
    // One terminal line per attempt, then the summary.
    assert!(stdout.contains("ep 0 #01"), "{stdout}");
    assert!(stdout.contains("grasp success"), "{stdout}");
}

#[test]
fn a_model_that_breaks_the_contract_is_refused_before_anything_moves() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("broken.onnx");
    let bytes = std::fs::read(repo_root().join("models/shipped/reference-fcn.onnx")).unwrap();
    std::fs::write(&bad, &bytes[..bytes.len() - 1000]).unwrap();
    let out = sim(&["--model", bad.to_str().unwrap()], dir.path());
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("broken.onnx") && stderr.contains("refused"), "{stderr}");
    // The cause is stated once (it was printed twice, once per layer of the error chain).
    assert_eq!(stderr.matches("refused").count(), 1, "{stderr}");
    assert_eq!(stderr.matches("onnx-decodable").count(), 1, "{stderr}");
    // It failed before the twin started: no report, no twin log.
    assert!(!dir.path().join("report.json").exists());
    assert!(!stderr.contains("MuJoCo twin ready"), "{stderr}");
}

#[test]
fn when_the_camera_dies_mid_episode_the_cell_stops_safely_and_says_why() {
    let dir = tempfile::tempdir().unwrap();
    // The twin's camera stops publishing after 40 frames (about 3 s at 15 fps), during the
    // first attempts; the controller must stop instead of acting on old frames.
    let out = sim(&["--max-attempts", "30", "--camera-frames", "40", "--no-pictures"], dir.path());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(4), "{stderr}");
    assert!(stderr.contains("camera process gone"), "{stderr}");
    let r = read_report(dir.path());
    let ep = &r["episodes"][0];
    assert_eq!(ep["end"], "stopped", "{ep}");
    assert_eq!(ep["stop_fault"], "camera_gone", "{ep}");
    // Every grasp that was executed came from a frame the validator accepted.
    for a in r["attempts"].as_array().unwrap() {
        if a["command"].is_object() {
            assert!(a["frame_sequence"].as_u64().unwrap() >= 1, "{a}");
        }
    }
}

#[test]
fn a_calibration_the_arm_cannot_reach_is_refused_before_anything_moves() {
    let dir = tempfile::tempdir().unwrap();
    // A calibration whose shoulder may only turn 0..10 deg: the workspace is out of reach.
    let cal_src = std::fs::read_to_string(repo_root().join("calib/cells/sim.toml")).unwrap();
    let cal = cal_src.replace(
        "kinematics = \"sim\"",
        "kinematics = \"sim\"\njoint_limits_deg = [[0.0, 10.0], [-360.0, 360.0], [-180.0, 180.0], [-360.0, 360.0], [-360.0, 360.0], [-360.0, 360.0]]",
    );
    assert_ne!(cal, cal_src);
    std::fs::write(dir.path().join("cal.toml"), cal).unwrap();
    let cell_src = std::fs::read_to_string(repo_root().join("cells/sim.toml")).unwrap();
    let model = repo_root().join("models/shipped/hpsg-binary-blocks10.onnx");
    let cell = cell_src.replace("calibration = \"../calib/cells/sim.toml\"", "calibration = \"cal.toml\"").replace(
        "model = \"../models/shipped/hpsg-binary-blocks10.onnx\"",
        &format!("model = {:?}", model.to_str().unwrap()),
    );
    std::fs::write(dir.path().join("cell.toml"), cell).unwrap();
    let out = sim(&["--cell", dir.path().join("cell.toml").to_str().unwrap()], &dir.path().join("run"));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("cal.toml") && stderr.contains("outside the arm's reach"), "{stderr}");
    assert!(!stderr.contains("MuJoCo twin ready"), "the twin must not even start: {stderr}");
    assert!(!dir.path().join("run/report.json").exists());
}

#[test]
fn frames_without_valid_depth_are_rejected_and_the_loop_carries_on() {
    let dir = tempfile::tempdir().unwrap();
    // Only every 3rd frame of the twin's camera has depth; the others are sensor dropouts.
    let out = sim(&["--max-attempts", "3", "--valid-depth-every", "3", "--no-pictures"], dir.path());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let r = read_report(dir.path());
    assert!(r["frames"]["rejected"]["no_valid_depth"].as_u64().unwrap() >= 1, "{}", r["frames"]);
    assert!(stderr.contains("frame rejected"), "{stderr}");
    // The episode went on with valid frames: three grasps were planned and executed.
    let attempts = r["attempts"].as_array().unwrap();
    assert_eq!(attempts.len(), 3, "{r}");
    assert!(attempts.iter().all(|a| a["command"].is_object() && a["frame_sequence"].as_u64().unwrap() > 0));
}

#[test]
fn the_scripted_policy_clears_objects_through_the_real_motion_path() {
    let dir = tempfile::tempdir().unwrap();
    let out = sim(&["--policy", "oracle", "--max-attempts", "6", "--seed", "1"], dir.path());
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let r = read_report(dir.path());
    let successes = r["summary"]["successes"].as_u64().unwrap();
    assert!(successes >= 3, "the oracle should clear most of what it tries: {}", r["summary"]);
    // Objects really left the table, per the simulator.
    let left: Vec<u64> =
        r["attempts"].as_array().unwrap().iter().map(|a| a["truth"]["objects_remaining"].as_u64().unwrap()).collect();
    assert!(left.windows(2).all(|w| w[1] <= w[0]) && left.last() < left.first().map(|f| f + 1).as_ref(), "{left:?}");
    assert_eq!(r["safety"]["envelope_refusals"], 0);
    assert!(dir.path().join("episode-000-front.png").is_file());
    assert!(stdout.contains("truth: success"), "{stdout}");
}

/// An OBJ box of `a x b x c` metres (outward triangles).
fn box_obj(a: f64, b: f64, c: f64) -> String {
    let mut s = String::new();
    for i in 0..8 {
        s += &format!("v {} {} {}\n", a * (i & 1) as f64, b * ((i >> 1) & 1) as f64, c * ((i >> 2) & 1) as f64);
    }
    for q in [[1, 3, 4, 2], [5, 6, 8, 7], [1, 2, 6, 5], [3, 7, 8, 4], [1, 5, 7, 3], [2, 4, 8, 6]] {
        s += &format!("f {} {} {}\nf {} {} {}\n", q[0], q[1], q[2], q[0], q[2], q[3]);
    }
    s
}

#[test]
fn an_episode_on_a_folder_of_meshes_runs_through_the_cell() {
    let meshes = tempfile::tempdir().unwrap();
    std::fs::write(meshes.path().join("brick.obj"), box_obj(0.06, 0.03, 0.03)).unwrap();
    std::fs::write(meshes.path().join("crate.obj"), box_obj(40.0, 35.0, 30.0)).unwrap();
    std::fs::write(meshes.path().join("crate.toml"), "scale = 0.001\nrgba = [0.2, 0.7, 0.2, 1.0]\n").unwrap();
    std::fs::write(meshes.path().join("broken.obj"), "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n").unwrap();
    let scenario = format!("objects:{}", meshes.path().display());
    let dir = tempfile::tempdir().unwrap();
    let out = sim(
        &["--scenario", &scenario, "--objects", "3", "--policy", "oracle", "--max-attempts", "3", "--seed", "2"],
        dir.path(),
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    // The broken mesh was skipped with its file and cause; the others made the scene.
    assert!(stderr.contains("broken.obj") && stderr.contains("not a closed surface"), "{stderr}");
    let r = read_report(dir.path());
    let attempts = r["attempts"].as_array().unwrap();
    assert!(!attempts.is_empty(), "{r}");
    let left: Vec<u64> = attempts.iter().map(|a| a["truth"]["objects_remaining"].as_u64().unwrap()).collect();
    assert!(left[0] <= 3, "{left:?}");
    assert!(r["summary"]["successes"].as_u64().unwrap() >= 1, "{}", r["summary"]);
    assert_eq!(r["safety"]["envelope_refusals"], 0);
    assert!(dir.path().join("episode-000-front.png").is_file());
}

/// One short episode of each of the paper's cross-domain scenes (Table II), with the
/// shipped policy: the scene is what the report says, the episode starts with the
/// scenario's objects, and the policy's grasps reach the devices.
#[test]
fn an_episode_on_each_cross_domain_scene_runs_through_the_cell() {
    for scenario in ["blocks30", "dexnet", "daily"] {
        let dir = tempfile::tempdir().unwrap();
        // `--pictures episodes`, as the Table II evaluations run: the front view, no overlays.
        let out =
            sim(&["--scenario", scenario, "--max-attempts", "2", "--seed", "4", "--pictures", "episodes"], dir.path());
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "{scenario}: {stderr}");
        let r = read_report(dir.path());
        assert_eq!(r["scene"], scenario);
        let episode = &r["episodes"][0];
        let want = if scenario == "blocks30" { 30 } else { 10 };
        assert_eq!(episode["objects_at_start"], want, "{scenario}: {episode}");
        assert_eq!(r["attempts"].as_array().unwrap().len(), 2, "{scenario}: {r}");
        assert_eq!(r["safety"]["envelope_refusals"], 0, "{scenario}");
        assert!(dir.path().join("episode-000-front.png").is_file(), "{scenario}: the front view is kept");
        let overlays: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .filter_map(|e| e.ok()?.file_name().into_string().ok())
            .filter(|n| n.starts_with("frame-"))
            .collect();
        assert!(overlays.is_empty(), "{scenario}: no per-attempt overlays, found {overlays:?}");
        assert!(r["attempts"].as_array().unwrap().iter().all(|a| a["picture"].is_null()), "{scenario}: {r}");
    }
}

/// Attempts of a report with their fault names (`None` for a clean attempt).
fn attempt_faults(r: &serde_json::Value) -> Vec<Option<String>> {
    r["attempts"].as_array().unwrap().iter().map(|a| a["fault"].as_str().map(String::from)).collect()
}

#[test]
fn a_protective_stop_and_a_gripper_fault_are_recovered_and_the_episode_goes_on() {
    let dir = tempfile::tempdir().unwrap();
    // The twin latches a protective stop as attempt 1 descends and makes the gripper report
    // over-current as attempt 2 closes. The oracle policy makes every attempt reach the
    // devices, so both faults really happen.
    let args = ["--policy", "oracle", "--max-attempts", "4", "--seed", "1", "--no-pictures"];
    let out = sim(&[&args[..], &["--inject", "protective-stop@1", "--inject", "gripper-fault@2"]].concat(), dir.path());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "one protective stop per episode is recovered:\n{stderr}");
    let r = read_report(dir.path());
    let faults = attempt_faults(&r);
    assert_eq!(faults.len(), 4, "the episode went on to its attempt limit: {faults:?}");
    assert_eq!(faults[0].as_deref(), Some("protective_stop"), "{faults:?}");
    assert_eq!(faults[1].as_deref(), Some("gripper_fault"), "{faults:?}");
    let attempts = r["attempts"].as_array().unwrap();
    assert!(attempts[0]["fault_message"].as_str().unwrap().contains("descend"), "{}", attempts[0]);
    assert!(attempts[1]["fault_message"].as_str().unwrap().to_lowercase().contains("overcurrent"), "{}", attempts[1]);
    // Neither faulted attempt picked anything; after recovery the cell grasps again.
    assert!(attempts[..2].iter().all(|a| a["truth"]["success"] == false), "{r}");
    assert!(faults[2..].iter().all(Option::is_none), "{faults:?}");
    assert!(attempts[2..].iter().any(|a| a["truth"]["success"] == true), "no success after recovery: {r}");
    assert!(stderr.contains("clearing it and retreating home"), "{stderr}");
    assert!(stderr.contains("re-activating the gripper"), "{stderr}");
    assert_eq!(r["safety"]["envelope_refusals"], 0);
}

#[test]
fn a_second_protective_stop_in_an_episode_stops_the_cell() {
    let dir = tempfile::tempdir().unwrap();
    let args = ["--policy", "oracle", "--max-attempts", "5", "--seed", "1", "--no-pictures"];
    let out =
        sim(&[&args[..], &["--inject", "protective-stop@1", "--inject", "protective-stop@2"]].concat(), dir.path());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(4), "{stderr}");
    assert!(stderr.contains("second protective stop this episode"), "{stderr}");
    let r = read_report(dir.path());
    assert_eq!(attempt_faults(&r), [Some("protective_stop".to_owned()), Some("protective_stop".to_owned())]);
    let ep = &r["episodes"][0];
    assert_eq!(ep["end"], "stopped", "{ep}");
    assert_eq!(ep["stop_fault"], "protective_stop", "{ep}");
}

#[test]
fn with_stop_scope_episode_a_second_stop_ends_only_its_episode() {
    let dir = tempfile::tempdir().unwrap();
    let args = ["--policy", "oracle", "--max-attempts", "3", "--seed", "1", "--episodes", "2", "--no-pictures"];
    let faults = ["--inject", "protective-stop@1", "--inject", "protective-stop@2", "--stop-scope", "episode"];
    let out = sim(&[&args[..], &faults[..]].concat(), dir.path());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "the run goes on to its second episode:\n{stderr}");
    assert!(stderr.contains("protective stop ended episode 0"), "{stderr}");
    let r = read_report(dir.path());
    let (e0, e1) = (&r["episodes"][0], &r["episodes"][1]);
    assert_eq!((e0["end"].as_str(), e0["stop_fault"].as_str()), (Some("stopped"), Some("protective_stop")), "{e0}");
    assert!(e1["stop_fault"].is_null(), "{e1}");
    // The second episode grasps again after the recovery.
    let attempts = r["attempts"].as_array().unwrap();
    assert!(attempts[2..].iter().any(|a| a["truth"]["success"] == true), "no success after recovery: {r}");
    assert_eq!(r["safety"]["envelope_refusals"], 0);
}

#[test]
fn the_perception_benchmark_times_every_stage_of_every_cycle() {
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("bench.json");
    let out = ChildGuard::spawn(
        hpsg().args(["bench", "perception", "--cycles", "12", "--warmup", "2", "--seed", "4", "--out"]).arg(&json),
    )
    .wait_output(HANG_GUARD);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    let r: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    assert_eq!(r["cycles"], 12, "{r}");
    let stages = r["stages"].as_array().unwrap();
    let stage = |name: &str| stages.iter().find(|s| s["stage"] == name).unwrap_or_else(|| panic!("{name}: {r}"));
    // Every timed cycle appears in every stage (stale ones too, so at least 12).
    for name in ["wait", "validate", "heightmap", "preprocess", "infer", "postprocess", "select", "pose"] {
        assert!(stage(name)["count"].as_u64().unwrap() >= 12, "{name}: {r}");
    }
    // End to end includes inference: its median cannot be below inference's.
    let e2e = stage("frame_to_grasp");
    assert!(e2e["p50_ms"].as_f64().unwrap() >= stage("infer")["p50_ms"].as_f64().unwrap(), "{r}");
    assert!(e2e["max_ms"].as_f64().unwrap() >= e2e["p99_ms"].as_f64().unwrap(), "{r}");
    assert!(stdout.contains("frame_to_grasp"), "{stdout}");
}

/// The episode's rules are the controller's: a cell allowed more attempts than the twin's
/// own default (30; blocks30 episodes allow 90) runs them all. Before the twin was told the
/// controller's limit, attempt 31 was refused ("episode is over") and the run ended as a
/// device fault.
#[test]
fn the_twin_follows_the_controllers_attempt_limit_beyond_its_own_default() {
    let dir = tempfile::tempdir().unwrap();
    let out = sim(
        &["--episodes", "1", "--max-attempts", "33", "--scenario", "blocks30", "--seed", "1000", "--no-pictures"],
        dir.path(),
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "hpsg sim failed:\n{stderr}");
    let r = read_report(dir.path());
    let ep = &r["episodes"][0];
    let attempts = ep["attempts"].as_u64().unwrap();
    assert!(attempts > 30 || ep["end"] != "attempt_limit", "{ep}");
    assert!(r["summary"]["faults"].as_object().is_none_or(|f| f.is_empty()), "{}", r["summary"]);
}

/// An episode is a function of its seed, however the processes are scheduled: one run over
/// seeds 11 and 12 and two runs of one seed each, all three at once so that they load each
/// other's cores, choose the same grasps (to the bit, Q values included) with the same
/// outcomes. Two things used to break this: the twin stamped a frame when its render
/// finished, not when it copied the scene (so a frame of the arm still moving could pass as
/// taken after it left the view); and the controller accepted frames taken before a scene
/// reset, or while the twin let the scene settle to judge an attempt.
#[test]
fn an_episode_is_a_function_of_its_seed_however_the_runs_are_split() {
    let dirs: Vec<_> = (0..3).map(|_| tempfile::tempdir().unwrap()).collect();
    let common = ["--max-attempts", "4", "--no-pictures"];
    let runs = [("2", "11"), ("1", "11"), ("1", "12")];
    let children: Vec<_> = runs
        .iter()
        .zip(&dirs)
        .map(|((episodes, seed), dir)| {
            ChildGuard::spawn(
                hpsg()
                    .arg("sim")
                    .args(["--episodes", episodes, "--seed", seed])
                    .args(common)
                    .arg("--out")
                    .arg(dir.path()),
            )
        })
        .collect();
    let reports: Vec<_> = children
        .into_iter()
        .zip(&dirs)
        .map(|(child, dir)| {
            let out = child.wait_output(HANG_GUARD);
            assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
            read_report(dir.path())
        })
        .collect();
    let whole = attempt_outcomes(&reports[0]);
    let mut split = attempt_outcomes(&reports[1]);
    split.extend(attempt_outcomes(&reports[2]));
    assert!(whole.len() >= 2, "both episodes have attempts: {whole:?}");
    assert_eq!(whole.len(), split.len(), "attempt counts: whole {whole:?}\nsplit {split:?}");
    for (w, s) in whole.iter().zip(&split) {
        assert_eq!(w, s, "the same seed and attempt decided differently");
    }
    assert_eq!(
        reports[0]["summary"]["successes"],
        reports[1]["summary"]["successes"].as_u64().unwrap() + reports[2]["summary"]["successes"].as_u64().unwrap()
    );
}
