//! `hpsg ur state` and `hpsg ur dashboard` as an integrator runs them, against the fake UR
//! controller on loopback (ephemeral ports; it speaks RTDE and the dashboard protocol byte
//! for byte and is checked against ur_rtde in hal's tests).

use hpsg_e2e::hpsg;
use hpsg_hal::ur::modes::SafetyMode;
use hpsg_hal::ur::rtde::package::ControllerVersion;
use hpsg_hal::ur::{FakeUr, FakeUrConfig};
use std::process::Output;
use std::time::Duration;

fn json(out: &Output) -> serde_json::Value {
    assert!(out.status.success(), "hpsg ur failed ({}): {}", out.status, String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("stdout is not one JSON object ({e}): {}", String::from_utf8_lossy(&out.stdout)))
}

fn state(fake: &FakeUr, extra: &[&str]) -> Output {
    let port = fake.rtde_addr().port().to_string();
    hpsg().args(["ur", "state", "--host", "127.0.0.1", "--rtde-port", &port]).args(extra).output().expect("run hpsg")
}

fn dashboard(fake: &FakeUr, cmd: &[&str]) -> Output {
    let port = fake.dashboard_addr().port().to_string();
    hpsg().args(["ur", "dashboard", "--host", "127.0.0.1", "--port", &port]).args(cmd).output().expect("run hpsg")
}

fn arr6(v: &serde_json::Value) -> [f64; 6] {
    let a = v.as_array().unwrap_or_else(|| panic!("not an array: {v}"));
    assert_eq!(a.len(), 6, "{v}");
    std::array::from_fn(|i| a[i].as_f64().expect("number"))
}

#[test]
fn state_prints_the_fakes_joints_pose_modes_and_version() {
    let fake = FakeUr::spawn(FakeUrConfig::default()).expect("fake UR");
    let s = json(&state(&fake, &[]));
    let truth = fake.state();
    let q = arr6(&s["actual_q"]);
    for (got, want) in q.iter().zip(truth.actual_q_rad) {
        assert!((got - want).abs() < 1e-9, "actual_q {q:?} vs the fake's {:?}", truth.actual_q_rad);
    }
    let p = arr6(&s["actual_tcp_pose"]);
    let t = truth.base_from_tcp;
    for (got, want) in p.iter().zip([t.x, t.y, t.z, t.rx, t.ry, t.rz]) {
        assert!((got - want).abs() < 1e-9, "actual_tcp_pose {p:?} vs the fake's {t:?}");
    }
    assert_eq!(s["robot_mode"]["name"], "RUNNING", "{s}");
    assert_eq!(s["safety_mode"]["name"], "NORMAL", "{s}");
    assert_eq!(s["safety_stops_motion"], false);
    assert_eq!(s["controller_version"]["major"], 5);
    assert_eq!(s["frequency_hz"].as_f64(), Some(500.0), "e-Series default");
    // The state command writes nothing: no input recipe, no command.
    let session = fake.wait_session(0, Duration::from_secs(5), |l| l.output_frequency_hz.is_some()).expect("session");
    assert!(session.input_names.is_empty(), "{session:?}");
    assert!(fake.commands().is_empty());

    fake.protective_stop();
    let s = json(&state(&fake, &["--frequency", "125"]));
    assert_eq!(s["safety_mode"]["name"], "PROTECTIVE_STOP", "{s}");
    assert_eq!(s["safety_mode"]["code"], SafetyMode::ProtectiveStop.rtde_value());
    assert_eq!(s["safety_stops_motion"], true);
    assert_eq!(s["frequency_hz"].as_f64(), Some(125.0));
}

#[test]
fn a_cb_series_controller_streams_at_125_hz() {
    let version = ControllerVersion { major: 3, minor: 15, bugfix: 7, build: 0 };
    let fake = FakeUr::spawn(FakeUrConfig { version, ..FakeUrConfig::default() }).expect("fake UR");
    let s = json(&state(&fake, &[]));
    assert_eq!(s["frequency_hz"].as_f64(), Some(125.0), "{s}");
    assert_eq!(s["controller_version"]["major"], 3);
}

#[test]
fn no_controller_is_a_clear_error() {
    // A port nothing listens on: bind, read the port, close.
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port().to_string();
    let out = hpsg().args(["ur", "state", "--host", "127.0.0.1", "--rtde-port", &port]).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains(&format!("127.0.0.1:{port}")), "{err}");
    assert!(out.stdout.is_empty());
    let out = hpsg().args(["ur", "dashboard", "--host", "127.0.0.1", "--port", &port, "robotmode"]).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("dashboard"), "{out:?}");
}

#[test]
fn dashboard_replies_are_typed() {
    let fake = FakeUr::spawn(FakeUrConfig { unlock_delay: Duration::ZERO, ..FakeUrConfig::default() }).expect("fake");
    let r = json(&dashboard(&fake, &["robotmode"]));
    assert_eq!((r["command"].clone(), r["robot_mode"]["name"].clone()), ("robotmode".into(), "RUNNING".into()));
    let r = json(&dashboard(&fake, &["is-in-remote-control"]));
    assert_eq!(r["remote_control"], true, "{r}");

    fake.protective_stop();
    let r = json(&dashboard(&fake, &["safetymode"]));
    assert_eq!(r["safety_mode"]["name"], "PROTECTIVE_STOP", "{r}");
    assert_eq!(r["stops_motion"], true);
    let r = json(&dashboard(&fake, &["unlock-protective-stop"]));
    assert_eq!(r["ok"], true, "{r}");
    let r = json(&dashboard(&fake, &["safetymode"]));
    assert_eq!(r["safety_mode"]["name"], "NORMAL", "{r}");

    let r = json(&dashboard(&fake, &["raw", "PolyscopeVersion"]));
    assert_eq!(r["line"], "PolyscopeVersion");
    assert!(r["reply"].as_str().unwrap().starts_with("URSoftware 5.11"), "{r}");
    assert_eq!(
        fake.dashboard_commands(),
        ["robotmode", "is in remote control", "safetymode", "unlock protective stop", "safetymode", "PolyscopeVersion"]
    );
}

#[test]
fn a_refused_unlock_fails_with_the_controllers_reason() {
    let fake = FakeUr::spawn(FakeUrConfig::default()).expect("fake UR"); // 5 s unlock delay
    fake.protective_stop();
    let out = dashboard(&fake, &["unlock-protective-stop"]);
    assert_eq!(out.status.code(), Some(2), "{out:?}");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("unlock protective stop") && err.contains("Cannot unlock"), "{err}");
    assert!(out.stdout.is_empty());
    assert_eq!(fake.state().safety_mode, SafetyMode::ProtectiveStop);
}
