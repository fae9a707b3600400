//! `hpsg run --cell` on a `kind = "real"` cell, end to end: the fake UR controller (RTDE,
//! script port and dashboard on loopback, in this process), the fake 2F-85 on a
//! pseudo-terminal (in this process) and a replayed camera (`hpsg camera replay`, its own
//! process), with the cell file made from `cells/ur5e.toml`.
//!
//! The run completes grasp cycles, and it stops safely on a protective stop, a dropped RTDE
//! connection and a gripper that stops answering: the report names the stop, and the
//! fakes' logs show that nothing was commanded after the fault (the fakes mark their logs
//! when a fault is injected).

use hpsg_e2e::{ChildGuard, hpsg, repo_root, unique_service};
use hpsg_hal::robotiq::{FakeConfig, FakeInjection, FakeRobotiq};
use hpsg_hal::ur::command::{Command, CommandKind};
use hpsg_hal::ur::{FakeUr, FakeUrConfig};
use std::path::{Path, PathBuf};
use std::process::Output;
use std::time::{Duration, Instant};

const HANG_GUARD: Duration = Duration::from_secs(60);
/// Exit code of a run that a fault stopped (`hpsg run --help`).
const EXIT_FAULT: i32 = 4;

struct Cell {
    _one: std::sync::MutexGuard<'static, ()>,
    ur: FakeUr,
    gripper: FakeRobotiq,
    dir: tempfile::TempDir,
    cell: PathBuf,
    service: String,
}

/// Synthetic frames, written once per test binary (the replay loops over them).
fn frames(dir: &Path) -> PathBuf {
    let frames = dir.join("frames");
    let out = hpsg().args(["camera", "synth", "--frames", "4", "--out"]).arg(&frames).output().unwrap();
    assert!(out.status.success(), "synth failed: {}", String::from_utf8_lossy(&out.stderr));
    frames
}

/// One cell at a time: each runs the policy, a camera and two fakes; in parallel on two
/// cores they would starve each other's RTDE streams.
static ONE_CELL: std::sync::Mutex<()> = std::sync::Mutex::new(());

impl Cell {
    fn new(test: &str, max_attempts: u32) -> Self {
        Self::with_unlock(test, max_attempts, false)
    }

    /// `allow_unlock`: the cell file allows unlocking a protective stop (the fake refuses
    /// for 300 ms after the stop, as a UR does for 5 s).
    fn with_unlock(test: &str, max_attempts: u32, allow_unlock: bool) -> Self {
        // The arm starts at the cell's home (cells/ur5e.toml [motion] home), inside the
        // safety envelope: the guard refuses any motion that starts outside it.
        let one = ONE_CELL.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
        let home = [-0.6560, -1.5557, -1.4450, -1.7117, std::f64::consts::FRAC_PI_2, 2.4856];
        let ur = FakeUr::spawn(FakeUrConfig {
            initial_q: home,
            unlock_delay: Duration::from_millis(300),
            ..FakeUrConfig::default()
        })
        .expect("fake UR");
        let gripper = FakeRobotiq::spawn(FakeConfig {
            activation_time: Duration::from_millis(100),
            object_at: Some(120),
            ..FakeConfig::default()
        })
        .expect("fake 2F-85");
        let dir = tempfile::tempdir().unwrap();
        let service = unique_service(test);
        let root = repo_root();
        let text = std::fs::read_to_string(root.join("cells/ur5e.toml")).unwrap();
        let replace = |text: String, from: &str, to: &str| {
            assert!(text.contains(from), "cells/ur5e.toml has no {from:?}");
            text.replace(from, to)
        };
        let mut t = text;
        t = replace(t, "\"../calib/cells/ur5e.toml\"", &format!("{:?}", root.join("calib/cells/sim.toml")));
        t = replace(
            t,
            "\"../models/shipped/hpsg-binary-blocks10.onnx\"",
            &format!("{:?}", root.join("models/shipped/hpsg-binary-blocks10.onnx")),
        );
        t = replace(t, "service = \"hpsg/camera/0/rgbd\"", &format!("service = {service:?}"));
        // The cell PC's [realtime] settings stay out of this test: here the controller
        // shares 2 cores with its fake devices, and SCHED_FIFO would starve them. Applying
        // them is tested in controller/src/realtime.rs and measured by `hpsg bench perception --realtime`.
        t = replace(t, "[realtime]\nperception_priority = 80\nmotion_priority = 70\nlock_memory = true", "[realtime]");
        t = replace(t, "host = \"192.168.56.101\"", "host = \"127.0.0.1\"");
        t = replace(t, "rtde_port = 30004", &format!("rtde_port = {}", ur.rtde_addr().port()));
        t = replace(t, "script_port = 30002", &format!("script_port = {}", ur.script_addr().port()));
        t = replace(t, "dashboard_port = 29999", &format!("dashboard_port = {}", ur.dashboard_addr().port()));
        // 125 Hz (CB-series rate) and a 10-period watchdog (80 ms): a loaded 2-core test
        // machine running this process, hpsg and the camera keeps that pace; the 6 ms of
        // 500 Hz x 3 fire spuriously there (48 ms gaps were seen).
        t = replace(t, "frequency_hz = 500.0", "frequency_hz = 125.0");
        t = replace(t, "watchdog_periods = 3", "watchdog_periods = 10");
        t = replace(t, "port = \"/dev/ttyUSB0\"", &format!("port = {:?}", gripper.path()));
        t = replace(
            t,
            "allow_unlock_protective_stop = false",
            &format!("allow_unlock_protective_stop = {allow_unlock}"),
        );
        t = replace(t, "max_attempts = 30", &format!("max_attempts = {max_attempts}"));
        // Debug builds on a shared machine: budgets that never make a cycle stale.
        t = replace(t, "infer = 1000.0", "infer = 20000.0");
        for stage in ["validate", "heightmap", "preprocess", "postprocess", "select", "pose"] {
            let line = t.lines().find(|l| l.starts_with(&format!("{stage} = "))).unwrap().to_string();
            t = t.replace(&line, &format!("{stage} = 20000.0"));
        }
        t = replace(t, "max_frame_age_ms = 500", "max_frame_age_ms = 5000");
        let cell = dir.path().join("cell.toml");
        std::fs::write(&cell, t).unwrap();
        Self { _one: one, ur, gripper, dir, cell, service }
    }

    fn camera(&self) -> ChildGuard {
        ChildGuard::spawn(
            hpsg()
                .args(["camera", "replay", "--loop", "--rate", "10", "--wait-for-subscriber", "30", "--dir"])
                .arg(frames(self.dir.path()))
                .args(["--service", &self.service]),
        )
    }

    fn out(&self) -> PathBuf {
        self.dir.path().join("run")
    }

    fn run(&self) -> ChildGuard {
        ChildGuard::spawn(hpsg().args(["run", "--cell"]).arg(&self.cell).arg("--out").arg(self.out()))
    }

    fn report(&self) -> serde_json::Value {
        let bytes = std::fs::read(self.out().join("report.json")).expect("report.json");
        serde_json::from_slice(&bytes).expect("report.json is JSON")
    }

    /// Waits until the arm has received `n` motion commands (movej/movel).
    fn wait_motions(&self, n: usize, run: &mut ChildGuard) {
        let deadline = Instant::now() + HANG_GUARD;
        while motions(&self.ur.commands()).len() < n {
            if let Some(child) = run.0.as_mut()
                && let Ok(Some(status)) = child.try_wait()
            {
                let out = run.0.take().unwrap().wait_with_output().unwrap();
                panic!(
                    "hpsg run ended ({status}) before {n} motions:\n{}\n{}",
                    String::from_utf8_lossy(&out.stdout),
                    String::from_utf8_lossy(&out.stderr)
                );
            }
            assert!(Instant::now() < deadline, "no {n} motions within {HANG_GUARD:?}: {:?}", self.ur.commands());
            std::thread::sleep(Duration::from_millis(5));
        }
    }
}

fn motions(commands: &[Command]) -> Vec<Command> {
    commands.iter().filter(|c| matches!(c.kind, CommandKind::MoveJ | CommandKind::MoveL)).copied().collect()
}

fn text(out: &Output) -> String {
    format!("stdout:\n{}\nstderr:\n{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr))
}

/// After the arm fault: no new motion reached the controller (a repeat of a command it
/// already had, with its sequence, is the same command; a stop is the safe reaction).
fn assert_no_motion_after_fault(ur: &FakeUr) {
    let after = ur.commands_since_mark().expect("a fault was injected");
    let before = ur.commands();
    let before = &before[..before.len() - after.len()];
    for c in motions(&after) {
        assert!(
            before.iter().any(|b| b.sequence == c.sequence),
            "a new motion was sent after the fault: {c:?} (after the fault: {after:?})"
        );
    }
}

#[test]
fn the_real_cell_completes_grasp_cycles_on_the_fakes() {
    let cell = Cell::new("real-ok", 2);
    let _camera = cell.camera();
    let out = cell.run().wait_output(HANG_GUARD);
    assert!(out.status.success(), "hpsg run failed ({}):\n{}", out.status, text(&out));
    let report = cell.report();
    let attempts = report["attempts"].as_array().expect("attempts");
    assert_eq!(attempts.len(), 2, "{}", text(&out));
    for a in attempts {
        assert!(a["fault"].is_null(), "{a}");
        assert_eq!(a["device_success"], true, "the fake's object is held: {a}");
        assert!(a["truth"].is_null(), "a real cell has no ground truth: {a}");
    }
    assert_eq!(report["episodes"][0]["end"], "attempt_limit");
    assert_eq!(report["summary"]["ground_truth"], false, "{}", report["summary"]);
    let devices = report["devices"].as_str().expect("devices");
    assert!(devices.starts_with("real cell: UR arm at 127.0.0.1") && devices.contains("no ground truth"), "{devices}");
    let html = std::fs::read_to_string(cell.out().join("report.html")).unwrap();
    assert!(html.contains("no ground truth"), "the HTML report says it too");
    // The arm ran the primitive: approach, descent, lift, carry and return per attempt,
    // confirmed by the fake controller's own command log.
    assert!(motions(&cell.ur.commands()).len() >= 2 * 5, "{:?}", cell.ur.commands());
    assert_eq!(cell.ur.sessions().len(), 1, "one RTDE connection for the whole run");
    let programs = cell.ur.programs();
    assert!(matches!(programs.as_slice(), [Ok(_)]), "one motion script uploaded: {programs:?}");
}

#[test]
fn a_protective_stop_ends_the_run_without_another_command() {
    let cell = Cell::new("real-pstop", 3);
    let _camera = cell.camera();
    let mut run = cell.run();
    cell.wait_motions(2, &mut run); // homing done, approaching
    cell.ur.protective_stop();
    cell.gripper.mark_writes();
    let out = run.wait_output(HANG_GUARD);
    assert_eq!(out.status.code(), Some(EXIT_FAULT), "{}", text(&out));
    let report = cell.report();
    let ep = &report["episodes"][0];
    assert_eq!((ep["end"].as_str(), ep["stop_fault"].as_str()), (Some("stopped"), Some("protective_stop")), "{ep}");
    assert_no_motion_after_fault(&cell.ur);
    assert_eq!(cell.gripper.writes_since_mark(), Some(Vec::new()), "the gripper was commanded after the stop");
    // Not unlocked: the cell file does not allow it.
    assert!(!cell.ur.dashboard_commands().iter().any(|c| c.contains("unlock")), "{:?}", cell.ur.dashboard_commands());
}

#[test]
fn a_dropped_rtde_connection_mid_motion_ends_the_run_without_another_command() {
    let cell = Cell::new("real-drop", 3);
    let _camera = cell.camera();
    let mut run = cell.run();
    cell.wait_motions(2, &mut run);
    cell.ur.drop_connections();
    cell.gripper.mark_writes();
    let out = run.wait_output(HANG_GUARD);
    assert_eq!(out.status.code(), Some(EXIT_FAULT), "{}", text(&out));
    let report = cell.report();
    let ep = &report["episodes"][0];
    assert_eq!((ep["end"].as_str(), ep["stop_fault"].as_str()), (Some("stopped"), Some("device_link")), "{ep}");
    assert_eq!(cell.ur.commands_since_mark(), Some(Vec::new()), "commands after the drop");
    assert_eq!(cell.ur.sessions().len(), 1, "the cell must not reconnect and carry on");
    assert_eq!(cell.gripper.writes_since_mark(), Some(Vec::new()), "the gripper was commanded after the drop");
}

#[test]
fn stalled_rtde_packages_trip_the_watchdog_and_end_the_run_without_another_command() {
    let cell = Cell::new("real-stall", 3);
    let _camera = cell.camera();
    let mut run = cell.run();
    cell.wait_motions(2, &mut run);
    cell.ur.set_stalled(true); // the connection stays open, the packages stop
    cell.gripper.mark_writes();
    let out = run.wait_output(HANG_GUARD);
    assert_eq!(out.status.code(), Some(EXIT_FAULT), "{}", text(&out));
    let report = cell.report();
    let ep = &report["episodes"][0];
    assert_eq!((ep["end"].as_str(), ep["stop_fault"].as_str()), (Some("stopped"), Some("device_link")), "{ep}");
    let last = report["attempts"].as_array().and_then(|a| a.last()).expect("an attempt").clone();
    assert!(last["fault_message"].as_str().is_some_and(|m| m.contains("watchdog")), "{last}");
    // The link's one stopj on the fault is the only thing the controller may see.
    let after = cell.ur.commands_since_mark().expect("marked");
    assert!(after.iter().all(|c| c.kind == CommandKind::StopJ), "commands after the stall: {after:?}");
    assert_eq!(cell.gripper.writes_since_mark(), Some(Vec::new()), "the gripper was commanded after the stall");
}

#[test]
fn a_gripper_that_stops_answering_ends_the_run_without_another_command() {
    let cell = Cell::new("real-gripper", 3);
    let _camera = cell.camera();
    let mut run = cell.run();
    // Homing, approach, descent: the close is next (the gripper is not asked anything
    // else while the arm descends but the keep-alive's status reads).
    cell.wait_motions(3, &mut run);
    cell.gripper.set_injection(FakeInjection::Silent);
    cell.ur.mark_commands();
    let out = run.wait_output(HANG_GUARD);
    assert_eq!(out.status.code(), Some(EXIT_FAULT), "{}", text(&out));
    let report = cell.report();
    let ep = &report["episodes"][0];
    assert_eq!((ep["end"].as_str(), ep["stop_fault"].as_str()), (Some("stopped"), Some("device_link")), "{ep}");
    let last = report["attempts"].as_array().and_then(|a| a.last()).expect("an attempt").clone();
    assert_eq!(last["fault_device"], "gripper", "{last}");
    // The request that found the gripper silent, and its retries: one command, no other.
    let writes = cell.gripper.writes_since_mark().expect("marked");
    assert!(writes.windows(2).all(|w| w[0] == w[1]), "new gripper commands after it went silent: {writes:?}");
    assert_no_motion_after_fault(&cell.ur);
    let after = cell.ur.commands_since_mark().unwrap_or_default();
    assert!(motions(&after).is_empty(), "the arm moved after the gripper went silent: {after:?}");
}

#[test]
fn a_cell_allowed_to_unlock_recovers_from_one_protective_stop_and_goes_on() {
    let cell = Cell::with_unlock("real-unlock", 2, true);
    let _camera = cell.camera();
    let mut run = cell.run();
    cell.wait_motions(2, &mut run);
    cell.ur.protective_stop();
    let out = run.wait_output(HANG_GUARD);
    assert!(out.status.success(), "one protective stop per episode is recovered:\n{}", text(&out));
    let report = cell.report();
    let attempts = report["attempts"].as_array().expect("attempts");
    assert_eq!(attempts.len(), 2, "{}", text(&out));
    assert_eq!(attempts[0]["fault"], "protective_stop", "{}", attempts[0]);
    assert!(attempts[1]["fault"].is_null() && attempts[1]["device_success"] == true, "{}", attempts[1]);
    assert_eq!(report["episodes"][0]["end"], "attempt_limit");
    let unlocks = cell.ur.dashboard_commands().iter().filter(|c| *c == "unlock protective stop").count();
    assert!(unlocks >= 1, "unlocked through the dashboard: {:?}", cell.ur.dashboard_commands());
    // After the unlock the arm went home and ran the second attempt.
    let after = motions(&cell.ur.commands_since_mark().expect("marked"));
    assert!(after.len() >= 5, "{after:?}");
}

#[test]
fn a_camera_killed_mid_stream_ends_the_run_with_a_camera_fault_and_a_new_camera_runs_again() {
    let cell = Cell::new("real-camera-kill", 4);
    let mut camera = cell.camera();
    let mut run = cell.run();
    cell.wait_motions(2, &mut run);
    // SIGKILL, mid-stream: the camera process never removes its iceoryx2 node itself.
    camera.kill_hard();
    let out = run.wait_output(HANG_GUARD);
    assert_eq!(out.status.code(), Some(EXIT_FAULT), "{}", text(&out));
    let report = cell.report();
    let ep = &report["episodes"][0];
    assert_eq!(ep["end"], "stopped", "{ep}");
    assert!(matches!(ep["stop_fault"].as_str(), Some("camera_gone" | "frame_timeout")), "{ep}\n{}", text(&out));
    // The controller removed the dead camera's node when its frame wait timed out, and said so.
    assert!(text(&out).contains("dead iceoryx2 node"), "{}", text(&out));
    // The next start, with a new camera process on the same service, runs to the end.
    let _camera = cell.camera();
    let again = cell.dir.path().join("run2");
    let out = ChildGuard::spawn(hpsg().args(["run", "--cell"]).arg(&cell.cell).arg("--out").arg(&again))
        .wait_output(HANG_GUARD);
    assert!(out.status.success(), "the next start failed:\n{}", text(&out));
    let r: serde_json::Value = serde_json::from_slice(&std::fs::read(again.join("report.json")).unwrap()).unwrap();
    assert_eq!(r["attempts"].as_array().map(Vec::len), Some(4), "{}", text(&out));
}
