//! Integration tests against real MuJoCo physics and headless EGL rendering.
//!
//! Each test builds its own cell (they run in parallel threads; MuJoCo data and EGL
//! contexts are per test). Nothing here asserts wall-clock time.

use hpsg_hal::devices::{
    Arm, ArmError, GraspCommand, Gripper, MotionLimits, MoveOptions, ObjectDetection, ProtectiveStopCause,
};
use hpsg_hal::frame::{FrameLimits, FrameValidator, RgbdFrame, monotonic_now_ns};
use hpsg_hal::geometry::Pose;
use hpsg_hal::geometry::top_down;
use hpsg_hal::kinematics::{Joints, KinematicsError, UrParams};
use hpsg_sim::prelude::*;
use hpsg_sim::{BlockShape, EpisodeRules, ObjectSpec};
use nalgebra::{Point3, Vector3};

const IDENTITY: [f64; 4] = [1.0, 0.0, 0.0, 0.0];

/// The sim calibration (calib/cells/sim.toml): the planner and envelope of every grasp.
fn calibration() -> hpsg_calib::Calibration {
    hpsg_calib::Calibration::from_file(concat!(env!("CARGO_MANIFEST_DIR"), "/../calib/cells/sim.toml")).unwrap()
}

/// Plan `pose` from home with the twin's primitive and run it behind the cell's guard.
fn grasp(env: &mut SimEnv, pose: &GraspCommand) -> Result<SimAttempt, SimError> {
    env.execute_pose(pose, &calibration())
}

/// IK of a TCP target nearest the arm's joints (what a planner does for these low-level
/// motion tests).
fn ik(arm: &mut SimArm, base_from_tcp: &Pose) -> Result<Joints, KinematicsError> {
    let q = arm.state().unwrap().joints;
    UrParams::sim().ik_nearest(&(base_from_tcp * hpsg_sim::flange_from_tcp().inverse()), &q)
}

fn cube(side: f64) -> ObjectSpec {
    ObjectSpec::block(0, BlockShape::Cube, [side; 3])
}

/// An environment with one cube of `side` resting at `(x, y)`.
fn env_with_cube(x: f64, y: f64, side: f64) -> SimEnv {
    let mut env = SimEnv::new(EnvConfig::default()).expect("env");
    env.reset_with(vec![cube(side)], &[([x, y, side / 2.0], IDENTITY)]).expect("reset");
    env
}

#[test]
fn scripted_grasp_at_block_centre_succeeds() {
    let mut env = env_with_cube(0.5, 0.05, 0.04);
    let p = env.cell().objects()[0].position;
    assert!((p[2] - 0.02).abs() < 1e-3, "cube resting on the table: {p:?}");
    let a = grasp(&mut env, &GraspCommand::new(p[0], p[1], p[2], 0.3).unwrap()).unwrap();
    let r = &a.record;
    assert!(r.success, "{a:#?}");
    assert!(!r.collision, "{a:#?}");
    assert_eq!(r.scene_changed, Some(true));
    assert!(r.report.object_detected_after_close && r.report.object_detected_after_lift);
    assert!(r.report.device_success(), "gripper flag agrees with ground truth");
    assert_eq!(a.carried, vec!["obj0".to_string()]);
    assert_eq!(a.objects_remaining, 0);
    assert_eq!(a.episode, EpisodeStatus::Cleared);
    assert!(a.sim_time_s > 3.0 && a.sim_time_s < 20.0, "{}", a.sim_time_s);
    // The arm is back home.
    let q = env.cell().arm().state().unwrap().joints;
    for j in 0..6 {
        assert!((q[j] - hpsg_sim::HOME_JOINTS[j]).abs() < 0.01, "{q:?}");
    }
}

#[test]
fn scripted_grasps_succeed_on_a_random_blocks10_scene() {
    // A scripted policy with ground-truth poses: grasp each block at its centre, across
    // its narrow side. Not every block is graspable this way (a brick standing on end),
    // but most are.
    let mut env = SimEnv::new(EnvConfig::default()).unwrap();
    env.reset(11).unwrap();
    let start = env.objects_remaining();
    assert!(start >= 8, "blocks landed in the workspace: {start}");
    let mut successes = 0;
    for _ in 0..4 {
        let cmd = env.oracle_grasp().expect("blocks left");
        let a = grasp(&mut env, &cmd).unwrap();
        successes += a.record.success as u32;
        if a.episode.is_over() {
            break;
        }
    }
    assert!(successes >= 2, "{successes} of 4 scripted grasps succeeded");
}

#[test]
fn grasp_on_empty_table_fails_without_collision() {
    let mut env = env_with_cube(0.35, -0.15, 0.04);
    let before = env.cell().objects();
    let a = grasp(&mut env, &GraspCommand::new(0.6, 0.1, 0.02, 0.0).unwrap()).unwrap();
    assert!(!a.record.success);
    assert!(!a.record.collision, "{a:#?}");
    assert_eq!(a.record.scene_changed, Some(false));
    assert!(!a.record.report.object_detected_after_close);
    assert!(a.record.report.fault.is_none());
    assert_eq!(a.objects_remaining, 1);
    assert_eq!(a.episode, EpisodeStatus::Running);
    let after = env.cell().objects();
    assert!((Vector3::from(after[0].position) - Vector3::from(before[0].position)).norm() < 1e-3);
}

#[test]
fn descent_onto_a_block_edge_is_a_collision() {
    let mut env = env_with_cube(0.5, 0.0, 0.04);
    // One finger (4.3 cm from the TCP along tool x when open) comes down on the cube's top.
    let a = grasp(&mut env, &GraspCommand::new(0.54, 0.0, 0.02, 0.0).unwrap()).unwrap();
    assert!(a.record.collision, "{a:#?}");
    assert!(!a.record.success);
    let c = a.collision_contact.as_ref().unwrap();
    assert_eq!(c.with, "obj0");
    assert!(c.tcp_z_m > 0.035, "touched the top of the cube, not at the target height: {c:?}");
    // The contact guard stopped the descent.
    let d = a.record.report.descent.unwrap();
    assert!(matches!(d.end, hpsg_hal::devices::MoveEnd::ContactStop { .. }), "{d:?}");
}

#[test]
fn snapshot_restore_reproduces_the_same_outcome() {
    let mut env = SimEnv::new(EnvConfig::default()).unwrap();
    env.reset(5).unwrap();
    let snap = env.snapshot();
    let cmd = env.oracle_grasp().unwrap();
    let a = grasp(&mut env, &cmd).unwrap();
    let objects_a = env.cell().objects();
    env.restore(&snap).unwrap();
    assert_eq!(env.episode().attempts, 0);
    let b = grasp(&mut env, &cmd).unwrap();
    let objects_b = env.cell().objects();
    assert_eq!(a.record, b.record);
    assert_eq!(a.carried, b.carried);
    assert_eq!(a.physics_steps, b.physics_steps);
    assert_eq!(objects_a, objects_b, "physics is bit-for-bit deterministic from a snapshot");
    // A snapshot does not survive a reset.
    env.reset(6).unwrap();
    assert!(matches!(env.restore(&snap), Err(SimError::Snapshot(_))));
}

#[test]
fn same_seed_gives_the_same_scene() {
    let mut a = SimEnv::new(EnvConfig::default()).unwrap();
    let mut b = SimEnv::new(EnvConfig::default()).unwrap();
    a.reset(1234).unwrap();
    b.reset(1234).unwrap();
    assert_eq!(a.cell().object_specs(), b.cell().object_specs());
    assert_eq!(a.cell().objects(), b.cell().objects());
    b.reset(1235).unwrap();
    assert_ne!(a.cell().objects(), b.cell().objects());
    let ws = a.config().cell.scene.workspace;
    for o in a.cell().objects().iter().filter(|o| o.in_scene) {
        assert!(ws.contains(o.position[0], o.position[1], 0.0) && o.position[2] < 0.08, "{o:?}");
    }
}

#[test]
fn blocks30_drops_thirty_blocks() {
    let config = EnvConfig { scenario: Scenario::Blocks30, ..Default::default() };
    let mut env = SimEnv::new(config).unwrap();
    env.reset(3).unwrap();
    assert_eq!(env.cell().objects().len(), 30);
    assert!(env.objects_remaining() >= 25, "{}", env.objects_remaining());
}

/// Pixel (u, v) of a base-frame point, and its planar depth.
fn project(cam: &TopCameraAlias, p: [f64; 3]) -> (usize, usize, f64) {
    let (fx, fy, cx, cy) = cam.intrinsics();
    let pc = cam.base_from_camera().inverse() * Point3::new(p[0], p[1], p[2]);
    ((fx * pc.x / pc.z + cx).round() as usize, (fy * pc.y / pc.z + cy).round() as usize, pc.z)
}
type TopCameraAlias = hpsg_sim::TopCamera;

#[test]
fn rendered_depth_matches_geometry_and_the_arm_is_out_of_view() {
    let side = 0.05;
    let mut env = env_with_cube(0.6, 0.1, side);
    let cam = env.config().cell.scene.top_camera;
    let mut frame = RgbdFrame::new_boxed();
    frame.header.sequence = 1;
    env.observe(&mut frame).unwrap();
    let mut v = FrameValidator::new(FrameLimits::default());
    let view = v.validate(&frame, monotonic_now_ns()).expect("frame satisfies the contract");
    assert_eq!((view.width(), view.height()), (640, 480));
    assert_eq!(frame.header.depth_scale_m, 0.0001);
    // Cube top centre: planar depth 1.0 - 0.05 = 0.95 m.
    let (u, vv, z) = project(&cam, [0.6, 0.1, side]);
    let d = view.depth_m(vv, u).unwrap() as f64;
    assert!((d - z).abs() < 1e-3, "cube top depth {d} vs {z}");
    // The cube's colour (palette blue) at its top.
    let px = &view.color[(vv * 640 + u) * 3..(vv * 640 + u) * 3 + 3];
    assert!(px[2] > px[0] && px[2] > px[1], "blue-ish cube pixel {px:?}");
    // Table everywhere else in the workspace: 1.0 m, and nothing of the arm in view.
    let ws = env.config().cell.scene.workspace;
    let mut worst: f64 = 0.0;
    for i in 0..=20 {
        for j in 0..=20 {
            let x = ws.x_m[0] + (ws.x_m[1] - ws.x_m[0]) * i as f64 / 20.0;
            let y = ws.y_m[0] + (ws.y_m[1] - ws.y_m[0]) * j as f64 / 20.0;
            if (x - 0.6).abs() < 0.05 && (y - 0.1).abs() < 0.05 {
                continue; // the cube (and its edge pixels)
            }
            let (u, vv, z) = project(&cam, [x, y, 0.0]);
            let d = view.depth_m(vv, u).expect("valid depth on the table") as f64;
            worst = worst.max((d - z).abs());
        }
    }
    assert!(worst < 1e-3, "table depth error {worst} m");
    // Metric, unquantised depth agrees too.
    let (_, metric) = env.camera_mut().unwrap().capture_metric().unwrap();
    let (u, vv, _) = project(&cam, [0.4, -0.1, 0.0]);
    assert!((metric[vv * 640 + u] as f64 - 1.0).abs() < 5e-4);
}

#[test]
fn front_view_png_is_written() {
    let mut env = SimEnv::new(EnvConfig::default()).unwrap();
    env.reset(2).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("front.png");
    env.save_front_png(&path).unwrap();
    let (w, h, rgb) = hpsg_hal::frame_png::read_color_png(&path).unwrap();
    assert_eq!((w, h), (640, 480));
    let distinct: std::collections::HashSet<&[u8]> = rgb.chunks(3).collect();
    assert!(distinct.len() > 50, "a real picture, not a blank: {} colours", distinct.len());
}

#[test]
fn episode_stuck_rule_and_attempt_limit() {
    let mut config = EnvConfig { rules: EpisodeRules { max_attempts: 30, stuck_after: 3 }, ..Default::default() };
    let mut env = SimEnv::new(config.clone()).unwrap();
    env.reset_with(vec![cube(0.04)], &[([0.35, -0.15, 0.02], IDENTITY)]).unwrap();
    let miss = GraspCommand::new(0.65, 0.15, 0.03, 0.0).unwrap();
    for k in 1..=3 {
        let a = grasp(&mut env, &miss).unwrap();
        assert_eq!(a.episode, if k < 3 { EpisodeStatus::Running } else { EpisodeStatus::Stuck });
    }
    assert_eq!(env.episode().unchanged_streak, 3);
    assert!(matches!(grasp(&mut env, &miss), Err(SimError::EpisodeOver(_))));

    config.rules = EpisodeRules { max_attempts: 2, stuck_after: 10 };
    let mut env = SimEnv::new(config).unwrap();
    env.reset_with(vec![cube(0.04)], &[([0.35, -0.15, 0.02], IDENTITY)]).unwrap();
    grasp(&mut env, &miss).unwrap();
    let a = grasp(&mut env, &miss).unwrap();
    assert_eq!(a.episode, EpisodeStatus::AttemptLimit);
    assert_eq!(a.record.attempt, 2);
}

#[test]
fn gripper_reports_the_2f85_object_flag() {
    let env = env_with_cube(0.5, 0.0, 0.04);
    let cell = env.cell();
    let mut arm = cell.arm();
    let mut gripper = cell.gripper();
    assert!(gripper.status().unwrap().ready());
    // Empty close: at the requested position (gOBJ 3).
    let s = gripper.close(1.0, 1.0).unwrap();
    assert_eq!(s.object, ObjectDetection::AtPosition);
    assert!(s.position > 0.95);
    let s = gripper.open(1.0, 1.0).unwrap();
    assert_eq!(s.object, ObjectDetection::AtPosition);
    assert!(s.position < 0.05);
    // Around the cube: contact while closing (gOBJ 2).
    let above = top_down(Vector3::new(0.5, 0.0, 0.15), 0.0);
    let q = ik(&mut arm, &above).unwrap();
    arm.move_joints(&q, &MoveOptions::new(MotionLimits::TRANSIT)).unwrap();
    let at = top_down(Vector3::new(0.5, 0.0, 0.02), 0.0);
    let q = ik(&mut arm, &at).unwrap();
    let r = arm.move_linear(&q, &MoveOptions::guarded(MotionLimits::FINE, 25.0)).unwrap();
    assert!((r.base_from_tcp.translation.z - 0.02).abs() < 2e-3, "{:?}", r.base_from_tcp.translation);
    let s = gripper.close(0.5, 0.5).unwrap();
    assert_eq!(s.object, ObjectDetection::ContactClosing);
    assert!(s.position > 0.3 && s.position < 0.8, "fingers stopped on a 4 cm cube: {}", s.position);
    // Holding it: the net external force is about its weight, not the grip force.
    let f = arm.state().unwrap().external_force_n;
    assert!(f < 5.0, "internal grip forces cancel: {f} N");
    // Bad commands are refused, not clamped.
    assert!(gripper.move_to(&hpsg_hal::devices::GripperCommand { position: 2.0, speed: 1.0, force: 1.0 }).is_err());
}

#[test]
fn arm_refuses_bad_targets_and_protective_stops_on_hard_contact() {
    let env = env_with_cube(0.35, -0.15, 0.04);
    let mut arm = env.cell().arm();
    let transit = MoveOptions::new(MotionLimits::TRANSIT);
    let q = arm.state().unwrap().joints;
    assert!(matches!(arm.move_joints(&[0.0, 0.0, 4.0, 0.0, 0.0, 0.0], &transit), Err(ArmError::OutsideJointLimits(_))));
    assert!(matches!(arm.move_joints(&[f64::NAN; 6], &transit), Err(ArmError::NotFinite { .. })));
    let far = top_down(Vector3::new(2.0, 0.0, 0.2), 0.0);
    assert!(ik(&mut arm, &far).is_err(), "2 m away is out of reach");
    let mut too_fast = MotionLimits::TRANSIT;
    too_fast.tcp_speed_m_s = 5.0;
    assert!(matches!(arm.move_joints(&q, &MoveOptions::new(too_fast)), Err(ArmError::InvalidLimits { .. })));
    // Nothing moved.
    let q2 = arm.state().unwrap().joints;
    assert!((0..6).all(|j| (q[j] - q2[j]).abs() < 1e-3));

    // Drive the TCP 2 cm into the table without a contact guard: protective stop.
    let above = top_down(Vector3::new(0.6, 0.1, 0.1), 0.0);
    let q_above = ik(&mut arm, &above).unwrap();
    arm.move_joints(&q_above, &transit).unwrap();
    let into = top_down(Vector3::new(0.6, 0.1, -0.03), 0.0);
    let q_into = ik(&mut arm, &into).unwrap();
    let err = arm.move_linear(&q_into, &MoveOptions::new(MotionLimits::FINE)).unwrap_err();
    let ArmError::ProtectiveStop(stop) = err else { panic!("expected a protective stop, got {err:?}") };
    assert!(matches!(stop.cause, ProtectiveStopCause::Collision { force_n } if force_n > 150.0));
    assert!(arm.protective_stop().unwrap().is_some());
    assert!(matches!(arm.move_joints(&q, &transit), Err(ArmError::ProtectiveStop(_))));
    arm.clear_protective_stop().unwrap();
    arm.move_linear(&q_above, &MoveOptions::new(MotionLimits::FINE)).unwrap();
    arm.move_joints(&q, &transit).unwrap();
}

#[test]
fn camera_publishes_frames_on_iceoryx2() {
    use hpsg_hal::transport::{FrameSubscriber, SubscriberOptions, WaitOutcome};
    use std::sync::atomic::AtomicBool;
    let service = format!("hpsg/test/sim/{}/rgbd", std::process::id());
    let cell = SimCell::new(CellConfig::default()).unwrap();
    let mut sub = FrameSubscriber::open(&service, &SubscriberOptions::default()).unwrap();
    let stop = AtomicBool::new(false);
    let config = hpsg_sim::PublisherConfig {
        service: service.clone(),
        rate_hz: 50.0,
        camera: CameraOptions { checksum: true, ..Default::default() },
        max_frames: Some(5),
        valid_depth_every: None,
    };
    let publisher_cell = cell.clone();
    let handle = std::thread::spawn(move || hpsg_sim::run_camera_publisher(&publisher_cell, &config, &stop));
    let mut validator = FrameValidator::new(FrameLimits { max_age_ms: 5_000.0, ..Default::default() });
    let mut got = 0;
    for _ in 0..50 {
        match sub.wait_for_frame(std::time::Duration::from_millis(200)).unwrap() {
            WaitOutcome::Frame(f) => {
                let view = validator.validate(&f, monotonic_now_ns()).expect("valid frame");
                assert_eq!(view.depth_m(240, 320).map(|d| (d - 1.0).abs() < 1e-3), Some(true));
                got += 1;
            }
            WaitOutcome::Timeout | WaitOutcome::Interrupted => {}
        }
        if handle.is_finished() && got > 0 {
            break;
        }
    }
    let stats = handle.join().unwrap().unwrap();
    assert_eq!(stats.frames, 5);
    assert!(got >= 1, "received {got} frames");
}

#[test]
fn devices_can_move_to_the_motion_thread() {
    fn send_sync<T: Send + Sync>() {}
    send_sync::<SimCell>();
    send_sync::<SimArm>();
    send_sync::<SimGripper>();
    // A motion thread drives the arm while the test thread reads the clock.
    let cell = SimCell::new(CellConfig::default()).unwrap();
    let mut arm = cell.arm();
    let home = hpsg_sim::HOME_JOINTS;
    let mut target = home;
    target[0] += 0.3;
    let mover = std::thread::spawn(move || {
        arm.move_joints(&target, &MoveOptions::new(MotionLimits::TRANSIT)).map(|r| r.duration_s)
    });
    let duration = mover.join().unwrap().unwrap();
    assert!(duration > 0.2 && cell.time_s() >= duration);
    let q = cell.arm().state().unwrap().joints;
    assert!((q[0] - target[0]).abs() < 2e-3);
}

#[test]
fn mocap_drive_gives_the_same_outcomes_on_the_scripted_cases() {
    let mut config = EnvConfig::default();
    config.cell.scene.drive = hpsg_sim::DriveMode::Mocap;
    let mut env = SimEnv::new(config).unwrap();
    let cases = [
        // (grasp x, expect success, expect collision)
        (0.5, true, false),
        (0.54, false, true),
        (0.62, false, false),
    ];
    for (x, success, collision) in cases {
        env.reset_with(vec![cube(0.04)], &[([0.5, 0.0, 0.02], IDENTITY)]).unwrap();
        let a = grasp(&mut env, &GraspCommand::new(x, 0.0, 0.02, 0.0).unwrap()).unwrap();
        assert_eq!((a.record.success, a.record.collision), (success, collision), "x = {x}: {a:#?}");
    }
    // No arm joints in this mode: the arm reports its set-point, at home after the attempt.
    let q = env.cell().arm().state().unwrap().joints;
    assert!((0..6).all(|j| (q[j] - hpsg_sim::HOME_JOINTS[j]).abs() < 1e-9));
}
