//! `hpsg gripper …` as an integrator runs it: separate processes, each opening the port
//! by its path, against the fake 2F-85 on a pseudo-terminal (which speaks Modbus RTU byte
//! for byte; the driver and the fake are checked against pymodbus in hal's tests).

use hpsg_e2e::hpsg;
use hpsg_hal::robotiq::{FakeConfig, FakeRobotiq};
use std::process::Output;
use std::time::Duration;

fn gripper(args: &[&str], port: &str) -> Output {
    hpsg().arg("gripper").args(args).args(["--port", port]).output().expect("run hpsg gripper")
}

fn json(out: &Output) -> serde_json::Value {
    assert!(out.status.success(), "hpsg gripper failed ({}): {}", out.status, String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("stdout is not one JSON object ({e}): {}", String::from_utf8_lossy(&out.stdout)))
}

fn fake(comm_timeout: Duration) -> FakeRobotiq {
    FakeRobotiq::spawn(FakeConfig {
        comm_timeout,
        activation_time: Duration::from_millis(100),
        ..FakeConfig::default()
    })
    .expect("fake 2F-85 on a PTY")
}

#[test]
fn activate_close_on_an_object_open_and_status() {
    let fake = fake(Duration::from_secs(60));
    let port = fake.path().to_owned();

    let s = json(&gripper(&["status"], &port));
    assert_eq!(s["activated"], false, "{s}");
    assert_eq!(s["port"], port.as_str());

    // Not activated: a motion is refused and the fingers get no go-to.
    let refused = gripper(&["close"], &port);
    assert_eq!(refused.status.code(), Some(2), "{refused:?}");
    let err = String::from_utf8_lossy(&refused.stderr);
    assert!(err.contains("not ready") && err.contains("nothing was moved"), "{err}");
    assert!(!fake.status().go_to, "a go-to reached the gripper");

    let s = json(&gripper(&["activate"], &port));
    assert_eq!(s["activated"], true, "{s}");
    assert_eq!(s["fault"], "none");

    fake.set_object(Some(120));
    let s = json(&gripper(&["close", "--speed", "1", "--force", "1"], &port));
    assert_eq!(s["object"], "contact_closing", "{s}");
    assert_eq!(s["object_held"], true);
    let position = s["position"].as_f64().expect("position");
    assert!((position - 120.0 / 255.0).abs() < 0.01, "fingers at {position}, object at 120/255");
    let device = fake.status();
    assert_eq!((device.requested_position, device.position), (255, 120), "{device:?}");

    let s = json(&gripper(&["open"], &port));
    assert_eq!(s["object"], "at_position", "{s}");
    assert_eq!(s["position"].as_f64(), Some(0.0));

    let s = json(&gripper(&["status"], &port));
    assert_eq!((s["activated"].clone(), s["fault_code"].clone()), (true.into(), 0.into()), "{s}");
}

#[test]
fn a_communication_timeout_is_reported_and_cleared_only_when_asked() {
    let fake = fake(Duration::from_millis(200));
    let port = fake.path().to_owned();
    json(&gripper(&["activate"], &port));
    std::thread::sleep(Duration::from_millis(500));

    let s = json(&gripper(&["status"], &port));
    assert_eq!(s["fault"], "communication_timeout", "{s}");
    assert_eq!(s["fault_code"], 9);
    assert_eq!(s["activated"], false);

    let refused = gripper(&["close"], &port);
    assert_eq!(refused.status.code(), Some(2));
    let err = String::from_utf8_lossy(&refused.stderr);
    assert!(err.contains("0x09"), "{err}");

    let s = json(&gripper(&["close", "--activate"], &port));
    assert_eq!(s["fault"], "none", "{s}");
    assert_eq!(s["object"], "at_position");
}

#[test]
fn a_port_that_does_not_exist_is_a_clear_error() {
    let out = gripper(&["status"], "/dev/hpsg-no-such-port");
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("/dev/hpsg-no-such-port"), "{err}");
    assert!(out.stdout.is_empty());
}
