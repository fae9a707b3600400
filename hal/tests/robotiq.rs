//! The Robotiq 2F-85 driver against the fake 2F-85 over real pseudo-terminals, and both
//! against an independent peer: pymodbus (the venv made by scripts/setup.sh) as a Modbus
//! RTU client of the fake and as a Modbus RTU server the driver talks to.

use hpsg_hal::gripper::{ActivationStatus, Gripper, GripperError, GripperFault, ObjectDetection};
use hpsg_hal::robotiq::frame::ExceptionCode;
use hpsg_hal::robotiq::{FakeConfig, FakeInjection, FakeRobotiq, Robotiq2f85, Robotiq2f85Config};
mod common;

use common::{Kill, peer_json, peer_python, script};
use serialport::{SerialPort, TTYPort};
use std::io::{Read, Write};
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

fn fake(object_at: Option<u8>) -> FakeRobotiq {
    FakeRobotiq::spawn(FakeConfig { object_at, ..FakeConfig::default() }).expect("fake 2F-85 on a PTY")
}

fn driver(path: &str) -> Robotiq2f85 {
    Robotiq2f85::open(Robotiq2f85Config::new(path)).expect("driver opens the PTY slave path")
}

/// `serialport` is pinned (=4.10.1) because 4.7.1 failed to open PTY paths with ENOTTY
/// (serialport-rs #262): the driver opens the fake's slave path as it would /dev/ttyUSB0.
#[test]
fn pinned_serialport_opens_a_pty_slave_path() {
    let fake = fake(None);
    assert!(fake.path().starts_with("/dev/pts/"), "{}", fake.path());
    let mut gripper = driver(fake.path());
    let status = gripper.status().expect("status over the PTY");
    assert_eq!(status.activation, ActivationStatus::Reset);
}

#[test]
fn activate_close_on_object_open_and_status() {
    let fake = fake(Some(150));
    let mut gripper = driver(fake.path());
    assert_eq!(gripper.close(1.0, 1.0), Err(GripperError::NotActivated));

    let s = gripper.activate().expect("activation");
    assert!(s.ready(), "{s:?}");
    // Idempotent: already activated, nothing is reset.
    assert!(gripper.activate().expect("second activation").ready());

    let s = gripper.close(1.0, 1.0).expect("close");
    assert!(s.object_held(), "{s:?}");
    assert_eq!(s.object, ObjectDetection::ContactClosing);
    assert!((s.position - 150.0 / 255.0).abs() < 1e-9, "{s:?}");
    assert_eq!(s.requested_position, 1.0);
    assert_eq!(fake.status().position, 150);

    let s = gripper.open(1.0, 0.5).expect("open");
    assert_eq!(s.object, ObjectDetection::AtPosition);
    assert_eq!(s.position, 0.0);

    // Nothing between the fingers: they travel to the end, gOBJ 3.
    fake.set_object(None);
    let s = gripper.close(0.5, 0.5).expect("close on nothing");
    assert_eq!((s.object, s.position), (ObjectDetection::AtPosition, 1.0));

    let s = gripper.status().expect("status");
    assert!(s.ready() && !s.object_held(), "{s:?}");
    let regs = gripper.registers().expect("registers");
    assert!(regs.activated && regs.go_to && regs.requested_position == 255, "{regs:?}");
}

#[test]
fn a_silent_gripper_is_a_clear_communication_error() {
    let fake = fake(None);
    let mut gripper = driver(fake.path());
    gripper.activate().expect("activation");
    fake.set_injection(FakeInjection::Silent);
    let start = Instant::now();
    let err = gripper.status().expect_err("no answer");
    let GripperError::Communication(msg) = &err else { panic!("not a communication error: {err:?}") };
    assert!(msg.contains("no valid answer from unit 9 after 3 attempt(s)"), "{msg}");
    assert!(msg.contains("no answer within 100 ms"), "{msg}");
    assert!(start.elapsed() < Duration::from_secs(2), "bounded retry took {:?}", start.elapsed());
    assert!(matches!(gripper.close(1.0, 1.0), Err(GripperError::Communication(_))));
    // The link recovers when the device answers again.
    fake.set_injection(FakeInjection::None);
    assert!(gripper.status().expect("answers again").ready());
}

#[test]
fn a_bad_crc_is_retried_then_reported() {
    // Keep-alive and watchdog out of the way so the request counts are this test's own.
    let fake = FakeRobotiq::spawn(FakeConfig { comm_timeout: Duration::from_secs(60), ..FakeConfig::default() })
        .expect("fake");
    let config = Robotiq2f85Config { keepalive_period: Duration::from_secs(60), ..Robotiq2f85Config::new(fake.path()) };
    let mut gripper = Robotiq2f85::open(config).expect("driver");
    gripper.status().expect("status");

    fake.set_injection(FakeInjection::BadCrcOnce);
    let before = fake.requests();
    gripper.status().expect("one bad CRC is retried");
    assert_eq!(fake.requests() - before, 2);

    fake.set_injection(FakeInjection::BadCrc);
    let before = fake.requests();
    let err = gripper.status().expect_err("every answer corrupted");
    assert_eq!(fake.requests() - before, 3, "three attempts");
    let GripperError::Communication(msg) = &err else { panic!("{err:?}") };
    assert!(msg.contains("CRC mismatch"), "{msg}");
}

#[test]
fn a_modbus_exception_is_reported_at_once_without_retry() {
    let fake = FakeRobotiq::spawn(FakeConfig { comm_timeout: Duration::from_secs(60), ..FakeConfig::default() })
        .expect("fake");
    let config = Robotiq2f85Config { keepalive_period: Duration::from_secs(60), ..Robotiq2f85Config::new(fake.path()) };
    let mut gripper = Robotiq2f85::open(config).expect("driver");
    fake.set_injection(FakeInjection::Exception(ExceptionCode::ServerDeviceBusy));
    let before = fake.requests();
    let err = gripper.activate().expect_err("the device refuses");
    assert_eq!(fake.requests() - before, 1, "an exception is the device's answer: no retry");
    let GripperError::Communication(msg) = &err else { panic!("{err:?}") };
    assert!(msg.contains("Modbus exception 0x06 (ServerDeviceBusy) to function 0x04"), "{msg}");
}

#[test]
fn the_keepalive_keeps_the_gripper_from_its_communication_fault() {
    let fake = fake(None);
    let mut gripper = driver(fake.path());
    gripper.activate().expect("activation");
    std::thread::sleep(Duration::from_millis(1600));
    assert_eq!(fake.status().fault, GripperFault::None);
    assert!(gripper.status().expect("status").ready());
    assert_eq!(gripper.keepalive_failures(), 0);
    assert!(gripper.close(1.0, 1.0).is_ok());
}

/// The negative control: without keep-alive traffic the fake faults with gFLT 9, which the
/// driver reports, and re-activation clears.
#[test]
fn without_traffic_the_gripper_faults_and_reactivation_clears_it() {
    let fake = fake(None);
    let config = Robotiq2f85Config { keepalive_period: Duration::from_secs(60), ..Robotiq2f85Config::new(fake.path()) };
    let mut gripper = Robotiq2f85::open(config).expect("driver");
    gripper.activate().expect("activation");
    std::thread::sleep(Duration::from_millis(1500));
    let s = gripper.status().expect("status");
    assert_eq!(s.fault, GripperFault::CommunicationTimeout);
    assert_eq!(gripper.close(1.0, 1.0), Err(GripperError::Fault(GripperFault::CommunicationTimeout)));
    assert!(gripper.activate().expect("re-activation").ready());
    assert!(gripper.close(1.0, 1.0).expect("close after re-activation").fault == GripperFault::None);
}

// ---- pymodbus peers -----------------------------------------------------------------------

#[test]
fn pymodbus_client_drives_the_fake() {
    let fake = fake(Some(200));
    let v = peer_json(Command::new(peer_python()).arg(script("robotiq_client.py")).arg(fake.path()), "pymodbus client");
    assert_eq!(v["write_echo"], serde_json::json!([0x03E8, 3]));
    assert_eq!(v["activated"]["gsta"], 3);
    assert_eq!(v["activated"]["gact"], 1);
    assert_eq!(v["closed"]["gobj"], 2);
    assert_eq!(v["closed"]["gpo"], 200);
    assert_eq!(v["closed"]["gpr"], 255);
    assert_eq!(v["closed"]["gflt"], 0);
    // FC03 answers with the same registers as FC04.
    assert_eq!(v["fc03"]["registers"], v["closed"]["registers"]);
    // A read outside the status registers: exception 02 (illegal data address).
    assert_eq!(v["exception"], 2);
}

/// Two PTY pairs whose masters are bridged (as `socat` would), so two programs that both
/// open a serial *path* can talk: one opens `a`, the other `b`.
struct PtyBridge {
    a: String,
    b: String,
    stop: Arc<AtomicBool>,
    threads: Vec<std::thread::JoinHandle<()>>,
}

impl PtyBridge {
    fn new() -> Self {
        let (ma, sa) = TTYPort::pair().expect("pty a");
        let (mb, sb) = TTYPort::pair().expect("pty b");
        let (a, b) = (sa.name().expect("a path"), sb.name().expect("b path"));
        let stop = Arc::new(AtomicBool::new(false));
        let mut threads = Vec::new();
        for (mut from, mut to, keep) in
            [(ma.try_clone_native().expect("clone"), mb.try_clone_native().expect("clone"), sa), (mb, ma, sb)]
        {
            let stop = stop.clone();
            from.set_timeout(Duration::from_millis(5)).expect("timeout");
            threads.push(std::thread::spawn(move || {
                let _keep = keep; // the slave stays open: the master never reads EIO
                let mut buf = [0u8; 256];
                while !stop.load(Ordering::Relaxed) {
                    match from.read(&mut buf) {
                        Ok(n) if n > 0 => {
                            let _ = to.write_all(&buf[..n]);
                        }
                        _ => {}
                    }
                }
            }));
        }
        Self { a, b, stop, threads }
    }
}

impl Drop for PtyBridge {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

#[test]
fn driver_drives_a_pymodbus_server() {
    let bridge = PtyBridge::new();
    let _server = Kill(
        Command::new(peer_python())
            .arg(script("robotiq_server.py"))
            .arg(&bridge.a)
            .arg("180")
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("pymodbus server"),
    );
    let mut gripper = driver(&bridge.b);
    // The server needs a moment to import pymodbus and open its port.
    let deadline = Instant::now() + Duration::from_secs(20);
    let first = loop {
        match gripper.status() {
            Ok(s) => break s,
            Err(_) if Instant::now() < deadline => {
                std::thread::sleep(Duration::from_millis(100));
            }
            Err(e) => panic!("pymodbus server never answered: {e}"),
        }
    };
    assert_eq!(first.activation, ActivationStatus::Reset);
    assert!(gripper.activate().expect("activation").ready());
    let s = gripper.close(1.0, 1.0).expect("close");
    assert!(s.object_held(), "{s:?}");
    assert!((s.position - 180.0 / 255.0).abs() < 1e-9, "{s:?}");
    let s = gripper.open(1.0, 1.0).expect("open");
    assert_eq!((s.object, s.position), (ObjectDetection::AtPosition, 0.0));
}
