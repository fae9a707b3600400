//! Tests of the link against a kinematic test device and against hand-written peers that
//! misbehave (late answers, silence, garbage).

use super::wire::{RequestFrame, gripper_error_of, gripper_wire_error};
use super::*;
use crate::arm::{
    Arm, ArmError, ArmState, MotionLimits, MoveEnd, MoveOptions, MoveReport, ProtectiveStop, ProtectiveStopCause,
};
use crate::geometry::Pose;
use crate::grasp::GraspPhase;
use crate::gripper::{
    ActivationStatus, Gripper, GripperCommand, GripperError, GripperFault, GripperStatus, ObjectDetection,
};
use crate::kinematics::Joints;
use std::io::{BufRead, BufReader, Write};
use std::net::TcpStream;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

#[derive(Debug)]
struct Inner {
    joints: Joints,
    gripper: GripperStatus,
    phases: Vec<GraspPhase>,
    /// A move takes this long (wall clock) and can be halted by `stop`.
    move_ms: u64,
    moving: bool,
    halt: bool,
}

/// A kinematic stand-in: moves after `move_ms`, stops protectively when joint 0 exceeds
/// 3 rad. Clones share one state (the command and the status handle).
#[derive(Clone)]
struct TestDevice(Arc<Mutex<Inner>>);

impl TestDevice {
    fn new(move_ms: u64) -> Self {
        Self(Arc::new(Mutex::new(Inner {
            joints: [0.0; 6],
            gripper: GripperStatus {
                activation: ActivationStatus::Reset,
                object: ObjectDetection::AtPosition,
                fault: GripperFault::None,
                requested_position: 0.0,
                position: 0.0,
            },
            phases: vec![],
            move_ms,
            moving: false,
            halt: false,
        })))
    }
    fn inner(&self) -> std::sync::MutexGuard<'_, Inner> {
        self.0.lock().unwrap()
    }
}

impl Arm for TestDevice {
    fn state(&mut self) -> Result<ArmState, ArmError> {
        let i = self.inner();
        Ok(ArmState {
            joints: i.joints,
            joint_velocities: [if i.moving { 1.0 } else { 0.0 }; 6],
            base_from_flange: Pose::identity(),
            base_from_tcp: Pose::translation(0.0, 0.0, 0.15),
            external_force_n: 0.0,
            protective_stop: None,
        })
    }
    fn flange_from_tcp(&self) -> Pose {
        Pose::translation(0.0, 0.0, 0.15)
    }
    fn clock_s(&mut self) -> f64 {
        1.5
    }
    fn move_joints(&mut self, target: &Joints, _o: &MoveOptions) -> Result<MoveReport, ArmError> {
        if target[0] > 3.0 {
            return Err(ArmError::ProtectiveStop(ProtectiveStop {
                cause: ProtectiveStopCause::JointLimit { joint: 0, value_rad: target[0] },
                joints: self.inner().joints,
                time_s: 1.5,
            }));
        }
        let ms = {
            let mut i = self.inner();
            i.moving = true;
            i.halt = false;
            i.move_ms
        };
        for _ in 0..ms / 10 {
            std::thread::sleep(Duration::from_millis(10));
            if self.inner().halt {
                break;
            }
        }
        let mut i = self.inner();
        i.moving = false;
        if i.halt {
            return Err(ArmError::Communication("halted by stop".into()));
        }
        i.joints = *target;
        Ok(MoveReport {
            end: MoveEnd::Reached,
            duration_s: 0.5,
            joints: *target,
            base_from_tcp: Pose::translation(0.4, 0.1, 0.2),
            max_external_force_n: 2.0,
        })
    }
    fn move_linear(&mut self, target: &Joints, _o: &MoveOptions) -> Result<MoveReport, ArmError> {
        Ok(MoveReport {
            end: MoveEnd::ContactStop { force_n: 12.0 },
            duration_s: 0.25,
            joints: *target,
            base_from_tcp: Pose::translation(0.5, -0.1, 0.05),
            max_external_force_n: 12.0,
        })
    }
    fn stop(&mut self) -> Result<(), ArmError> {
        self.inner().halt = true;
        Ok(())
    }
    fn protective_stop(&mut self) -> Result<Option<ProtectiveStop>, ArmError> {
        Ok(None)
    }
    fn clear_protective_stop(&mut self) -> Result<(), ArmError> {
        Ok(())
    }
}

impl Gripper for TestDevice {
    fn activate(&mut self) -> Result<GripperStatus, GripperError> {
        let mut i = self.inner();
        i.gripper.activation = ActivationStatus::Activated;
        Ok(i.gripper)
    }
    fn status(&mut self) -> Result<GripperStatus, GripperError> {
        Ok(self.inner().gripper)
    }
    fn move_to(&mut self, c: &GripperCommand) -> Result<GripperStatus, GripperError> {
        let mut i = self.inner();
        if i.gripper.activation != ActivationStatus::Activated {
            return Err(GripperError::NotActivated);
        }
        i.gripper.requested_position = c.position;
        Ok(i.gripper)
    }
}

impl DeviceServer for TestDevice {
    type Arm = Self;
    type Gripper = Self;
    fn arm(&mut self) -> &mut Self {
        self
    }
    fn gripper(&mut self) -> &mut Self {
        self
    }
    fn phase(&mut self, phase: GraspPhase) {
        self.inner().phases.push(phase);
    }
}

/// A device process: acceptor thread + the owner serving command connections in turn.
fn start_server(device: TestDevice) -> (String, Arc<AtomicBool>, std::thread::JoinHandle<()>) {
    let listener = bind("127.0.0.1:0").unwrap();
    let addr = listener.local_addr().unwrap().to_string();
    let stop = Arc::new(AtomicBool::new(false));
    let (tx, rx) = std::sync::mpsc::channel();
    let status_device = device.clone();
    let acceptor = spawn_acceptor(
        listener,
        "test-device".into(),
        Arc::clone(&stop),
        move || Box::new((status_device.clone(), status_device.clone())),
        tx,
    )
    .unwrap();
    let stop2 = Arc::clone(&stop);
    let handle = std::thread::spawn(move || {
        let mut dev = device;
        while !stop2.load(Ordering::Relaxed) {
            if let Ok(conn) = rx.recv_timeout(Duration::from_millis(20)) {
                let _ = serve_connection(&mut dev, conn, Duration::from_millis(20), &|| stop2.load(Ordering::Relaxed));
            }
        }
        acceptor.join().unwrap();
    });
    (addr, stop, handle)
}

#[test]
fn gripper_faults_cross_the_wire_as_faults() {
    for e in [
        GripperError::Fault(GripperFault::Overcurrent),
        GripperError::Fault(GripperFault::Other(0x42)),
        GripperError::Timeout { timeout_s: 6.0 },
    ] {
        let json = serde_json::to_string(&gripper_wire_error(&e)).unwrap();
        assert_eq!(gripper_error_of(serde_json::from_str(&json).unwrap()), e, "{json}");
    }
    let other = gripper_error_of(gripper_wire_error(&GripperError::NotActivated));
    assert!(matches!(other, GripperError::Communication(m) if m.contains("not activated")));
}

#[test]
fn remote_devices_forward_every_call_and_keep_error_kinds() {
    let (addr, stop, handle) = start_server(TestDevice::new(0));
    let dev = RemoteDevices::connect(&addr, LinkOptions::default()).unwrap();
    assert_eq!(dev.device(), "test-device");
    let (mut arm, mut gripper, twin) = dev.split();
    assert!((arm.flange_from_tcp().translation.z - 0.15).abs() < 1e-12);
    let opts = MoveOptions::new(MotionLimits::TRANSIT);
    let r = arm.move_joints(&[0.5, -1.0, 1.0, 0.0, 0.1, 0.2], &opts).unwrap();
    assert_eq!(r.joints, [0.5, -1.0, 1.0, 0.0, 0.1, 0.2]);
    assert!((r.base_from_tcp.translation.x - 0.4).abs() < 1e-12);
    assert_eq!(arm.state().unwrap().joints, [0.5, -1.0, 1.0, 0.0, 0.1, 0.2]);
    // A protective stop arrives as a protective stop, with its cause.
    match arm.move_joints(&[3.5, 0.0, 0.0, 0.0, 0.0, 0.0], &opts) {
        Err(ArmError::ProtectiveStop(s)) => {
            assert!(matches!(s.cause, ProtectiveStopCause::JointLimit { joint: 0, .. }))
        }
        other => panic!("expected a protective stop, got {other:?}"),
    }
    let m = arm.move_linear(&[0.1; 6], &MoveOptions::guarded(MotionLimits::FINE, 20.0)).unwrap();
    assert!(matches!(m.end, MoveEnd::ContactStop { .. }));
    assert_eq!(m.joints, [0.1; 6]);
    // The gripper refuses commands before activation, with the device's reason.
    let err = gripper.close(0.5, 0.5).unwrap_err().to_string();
    assert!(err.contains("not activated"), "{err}");
    gripper.activate().unwrap();
    assert_eq!(gripper.close(0.5, 0.5).unwrap().requested_position, 1.0);
    twin.phase(GraspPhase::Descend).unwrap();
    // A device that is no twin refuses twin requests with a typed error.
    match twin.reset(3) {
        Err(LinkError::Refused(w)) => assert_eq!(w.kind, WireErrorKind::Twin),
        other => panic!("expected a twin refusal, got {other:?}"),
    }
    stop.store(true, Ordering::Relaxed);
    drop((arm, gripper, twin));
    handle.join().unwrap();
}

#[test]
fn status_reads_and_stop_are_not_queued_behind_a_motion() {
    let device = TestDevice::new(5_000);
    let (addr, stop, handle) = start_server(device.clone());
    let (mut arm, _gripper, _twin) = RemoteDevices::connect(&addr, LinkOptions::default()).unwrap().split();
    let mut stopper = arm.stopper();
    let mover = std::thread::spawn(move || arm.move_joints(&[1.0; 6], &MoveOptions::new(MotionLimits::TRANSIT)));
    while !device.inner().moving {
        std::thread::sleep(Duration::from_millis(5));
    }
    // Answered while the 5 s move is still running on the command channel.
    let s = stopper.state().unwrap();
    assert_eq!(s.joint_velocities[0], 1.0, "the state read ran during the motion");
    assert!(device.inner().moving);
    stopper.stop().unwrap();
    let r = mover.join().unwrap();
    assert!(r.is_err(), "the motion was halted: {r:?}");
    assert_eq!(device.inner().joints, [0.0; 6], "the halted motion never reached its target");
    stop.store(true, Ordering::Relaxed);
    handle.join().unwrap();
}

/// Answers hello and the status channel's TCP offset like a device, then gives the test the
/// command connection's raw socket.
fn fake_device(listener: &std::net::TcpListener) -> (BufReader<TcpStream>, TcpStream) {
    let (stream, _) = listener.accept().unwrap();
    let mut w = stream.try_clone().unwrap();
    let mut r = BufReader::new(stream);
    let mut line = String::new();
    r.read_line(&mut line).unwrap();
    let f: RequestFrame = serde_json::from_str(&line).unwrap();
    writeln!(w, "{{\"id\":{},\"ok\":{{\"hello\":{{\"version\":{LINK_PROTOCOL_VERSION},\"device\":\"fake\"}}}}}}", f.id)
        .unwrap();
    (r, w)
}

/// Both channels of a fake device as a client opens them (command, then status, which
/// asks for the TCP offset): the command connection, and the status one to keep open.
type FakeChannel = (BufReader<TcpStream>, TcpStream);
fn fake_device_channels(listener: &std::net::TcpListener) -> (FakeChannel, FakeChannel) {
    let command = fake_device(listener);
    let (mut st_r, mut st_w) = fake_device(listener);
    let f = read_request(&mut st_r);
    writeln!(st_w, "{{\"id\":{},\"ok\":{{\"pose\":[0,0,0.15,0,0,0]}}}}", f.id).unwrap();
    (command, (st_r, st_w))
}

fn read_request(r: &mut BufReader<TcpStream>) -> RequestFrame {
    let mut line = String::new();
    r.read_line(&mut line).unwrap();
    serde_json::from_str(&line).unwrap()
}

fn move_reply(id: u64, q0: f64) -> String {
    format!(
        "{{\"id\":{id},\"ok\":{{\"move\":{{\"end\":{{\"kind\":\"reached\"}},\"duration_s\":1.0,\"joints\":[{q0},0,0,0,0,0],\"base_from_tcp\":[0,0,0.15,0,0,0],\"max_external_force_n\":0}}}}}}"
    )
}

#[test]
fn a_late_answer_is_never_taken_for_the_next_request() {
    let listener = bind("127.0.0.1:0").unwrap();
    let addr = listener.local_addr().unwrap().to_string();
    let device = std::thread::spawn(move || {
        let ((mut cmd_r, mut cmd_w), _status) = fake_device_channels(&listener);
        // First move: answered too late (after the client's deadline), on the old socket.
        let first = read_request(&mut cmd_r);
        std::thread::sleep(Duration::from_millis(600));
        let _ = writeln!(cmd_w, "{}", move_reply(first.id, 1.0));
        // The client reconnects for its next request: answer that one promptly.
        let (mut cmd2_r, mut cmd2_w) = fake_device(&listener);
        let second = read_request(&mut cmd2_r);
        writeln!(cmd2_w, "{}", move_reply(second.id, 2.0)).unwrap();
        (first.request, second.request)
    });
    let opts = LinkOptions { request_timeout: Duration::from_millis(250), ..Default::default() };
    let dev = RemoteDevices::connect(&addr, opts).unwrap();
    let (mut arm, _g, _t) = dev.split();
    let o = MoveOptions::new(MotionLimits::TRANSIT);
    let err = arm.move_joints(&[1.0; 6], &o).unwrap_err();
    assert!(matches!(err, ArmError::Communication(ref m) if m.contains("did not answer")), "{err}");
    std::thread::sleep(Duration::from_millis(500)); // the late answer has arrived by now
    let r = arm.move_joints(&[2.0; 6], &o).unwrap();
    assert_eq!(r.joints[0], 2.0, "the second request got its own answer, not the late one");
    let (first, second) = device.join().unwrap();
    assert!(matches!(first, Request::MoveJoints { target, .. } if target == [1.0; 6]));
    assert!(matches!(second, Request::MoveJoints { target, .. } if target == [2.0; 6]));
}

#[test]
fn an_answer_with_the_wrong_id_is_a_protocol_error() {
    let listener = bind("127.0.0.1:0").unwrap();
    let addr = listener.local_addr().unwrap().to_string();
    let device = std::thread::spawn(move || {
        let ((mut cmd_r, mut cmd_w), _status) = fake_device_channels(&listener);
        let req = read_request(&mut cmd_r);
        writeln!(cmd_w, "{}", move_reply(req.id + 7, 1.0)).unwrap();
    });
    let (mut arm, _g, _t) = RemoteDevices::connect(&addr, LinkOptions::default()).unwrap().split();
    let err = arm.move_joints(&[1.0; 6], &MoveOptions::new(MotionLimits::TRANSIT)).unwrap_err();
    assert!(err.to_string().contains("while waiting for"), "{err}");
    device.join().unwrap();
}

#[test]
fn garbage_requests_get_a_bad_request_answer() {
    let (addr, stop, handle) = start_server(TestDevice::new(0));
    let mut s = TcpStream::connect(&addr).unwrap();
    writeln!(
        s,
        "{{\"id\":1,\"request\":{{\"op\":\"hello\",\"version\":{LINK_PROTOCOL_VERSION},\"channel\":\"command\"}}}}"
    )
    .unwrap();
    s.write_all(b"{\"id\":2,\"request\":{\"op\":\"move_joints\",\"target\":[1,2]}}\nnot json\n").unwrap();
    let mut r = BufReader::new(s.try_clone().unwrap());
    let mut line = String::new();
    r.read_line(&mut line).unwrap();
    assert!(line.contains("\"hello\""), "{line}");
    for _ in 0..2 {
        let mut line = String::new();
        r.read_line(&mut line).unwrap();
        let v: serde_json::Value = serde_json::from_str(&line).unwrap();
        assert_eq!(v["err"]["kind"], "bad_request", "{line}");
    }
    stop.store(true, Ordering::Relaxed);
    drop(s);
    handle.join().unwrap();
}

#[test]
fn out_of_range_motion_and_gripper_values_are_refused_where_they_are_decoded() {
    let ok = MotionLimits::FINE;
    let line = |options: &str| {
        format!("{{\"id\":3,\"request\":{{\"op\":\"move_linear\",\"target\":[0,0,0,0,0,0],\"options\":{options}}}}}")
    };
    let limits = serde_json::to_string(&ok).unwrap();
    let good = line(&format!("{{\"limits\":{limits},\"stop_on_contact_n\":20.0}}"));
    assert!(super::decode_request_line(&good).is_ok(), "{good}");
    let too_fast = limits.replace("\"tcp_speed_m_s\":0.12", "\"tcp_speed_m_s\":3.0");
    assert_ne!(too_fast, limits);
    for (options, cause) in [
        (format!("{{\"limits\":{too_fast},\"stop_on_contact_n\":null}}"), "tcp_speed_m_s"),
        (format!("{{\"limits\":{limits},\"stop_on_contact_n\":-1.0}}"), "stop_on_contact_n"),
    ] {
        let e = super::decode_request_line(&line(&options)).unwrap_err().to_string();
        assert!(e.contains(cause), "{e}");
    }
    let gripper =
        "{\"id\":4,\"request\":{\"op\":\"gripper_move\",\"command\":{\"position\":1.5,\"speed\":1,\"force\":1}}}";
    let e = super::decode_request_line(gripper).unwrap_err().to_string();
    assert!(e.contains("position"), "{e}");
}
