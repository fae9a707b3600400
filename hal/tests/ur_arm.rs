//! [`UrArm`] (the `Arm` of the real UR5e) against the fake UR controller: the motion script
//! is uploaded on connect, motions are confirmed by the controller's state, the contact
//! guard, protective stops, a dropped connection mid-motion, a motion timeout, and no
//! command after a fault.

use hpsg_hal::arm::{Arm, ArmError, MotionLimits, MoveEnd, MoveOptions};
use hpsg_hal::geometry::UrPose;
use hpsg_hal::ur::command::CommandKind;
use hpsg_hal::ur::{DashboardClient, FakeUr, FakeUrConfig, SafetyMode, UrArm, UrArmConfig};
use std::time::Duration;

fn fake() -> FakeUr {
    FakeUr::spawn(FakeUrConfig { unlock_delay: Duration::ZERO, ..FakeUrConfig::default() }).expect("fake UR")
}

fn arm_config(fake: &FakeUr) -> UrArmConfig {
    let mut c = UrArmConfig::new("127.0.0.1");
    c.rtde.port = fake.rtde_addr().port();
    c.rtde.watchdog_periods = 25; // 50 ms: a loaded test machine must not trip it
    c.script_port = fake.script_addr().port();
    c.dashboard_port = Some(fake.dashboard_addr().port());
    c.flange_from_tcp = UrPose { z: 0.15, ..UrPose::default() };
    c.motion_timeout = Duration::from_secs(5);
    c
}

fn arm(fake: &FakeUr) -> UrArm {
    UrArm::connect(arm_config(fake)).expect("arm connects and starts the motion script")
}

fn offset(q: [f64; 6], by: [f64; 6]) -> [f64; 6] {
    std::array::from_fn(|i| q[i] + by[i])
}

#[test]
fn connect_uploads_the_motion_script_and_motions_end_when_the_controller_says_so() {
    let fake = fake();
    let mut arm = arm(&fake);
    let programs = fake.programs();
    assert_eq!(programs.len(), 1);
    let text = programs[0].as_ref().expect("a valid program");
    assert!(text.starts_with("def hpsg_motion():") && text.contains("set_tcp(p[0.000000, 0.000000, 0.150000"));

    let start = arm.state().expect("state").joints;
    let target = offset(start, [0.3, 0.0, -0.1, 0.0, 0.0, 0.0]);
    let report = arm.move_joints(&target, &MoveOptions::new(MotionLimits::TRANSIT)).expect("movej");
    assert_eq!(report.end, MoveEnd::Reached);
    assert_eq!(report.joints, target);
    // 0.3 rad at 1.5 rad/s: the call returned when the state said done, not before.
    assert!(report.duration_s >= 0.19, "{report:?}");
    let s = arm.state().expect("state");
    assert_eq!(s.joints, target);
    assert_eq!(s.protective_stop, None);
    let tcp = arm.flange_from_tcp();
    assert!((s.base_from_flange * tcp).translation.vector.metric_distance(&s.base_from_tcp.translation.vector) < 1e-12);

    let report = arm.move_linear(&start, &MoveOptions::new(MotionLimits::FINE)).expect("movel");
    assert_eq!((report.end, report.joints), (MoveEnd::Reached, start));
    let kinds: Vec<(CommandKind, f64)> = fake.commands().iter().map(|c| (c.kind, c.speed)).collect();
    assert_eq!(
        kinds,
        [
            (CommandKind::MoveJ, MotionLimits::TRANSIT.joint_speed_rad_s),
            (CommandKind::MoveL, MotionLimits::FINE.tcp_speed_m_s)
        ]
    );
    arm.stop().expect("stopj");
    assert_eq!(fake.commands().last().map(|c| c.kind), Some(CommandKind::StopJ));
    // Targets outside the joint limits are refused before anything is sent.
    let n = fake.commands().len();
    let err = arm
        .move_joints(&[0.0, 0.0, 4.0, 0.0, 0.0, 0.0], &MoveOptions::new(MotionLimits::TRANSIT))
        .expect_err("elbow beyond 180 deg");
    assert!(matches!(err, ArmError::OutsideJointLimits(_)), "{err:?}");
    assert_eq!(fake.commands().len(), n);
}

#[test]
fn a_guarded_move_ends_in_a_contact_stop_on_the_controller() {
    let fake = fake();
    let mut arm = arm(&fake);
    let start = arm.state().expect("state").joints;
    let target = offset(start, [0.0, 0.3, 0.0, 0.0, 0.0, 0.0]);
    let report = std::thread::scope(|scope| {
        scope.spawn(|| {
            std::thread::sleep(Duration::from_millis(150));
            fake.set_external_force(30.0);
        });
        arm.move_linear(&target, &MoveOptions::guarded(MotionLimits::FINE, 20.0)).expect("guarded movel")
    });
    let MoveEnd::ContactStop { force_n } = report.end else { panic!("{report:?}") };
    assert_eq!(force_n, 30.0);
    assert_eq!(report.max_external_force_n, 30.0);
    assert!(report.joints != target && report.joints != start, "stopped on the way: {:?}", report.joints);
    assert_eq!(fake.commands().last().map(|c| c.force_limit_n), Some(20.0));
    // Unguarded, the same force does not stop the motion.
    let report = arm.move_joints(&target, &MoveOptions::new(MotionLimits::TRANSIT)).expect("movej");
    assert_eq!((report.end, report.joints), (MoveEnd::Reached, target));
}

#[test]
fn a_protective_stop_mid_motion_is_latched_and_unlocking_needs_the_cell_files_permission() {
    let fake = fake();
    let mut arm = arm(&fake);
    let start = arm.state().expect("state").joints;
    let target = offset(start, [0.5, 0.0, 0.0, 0.0, 0.0, 0.0]);
    let err = std::thread::scope(|scope| {
        scope.spawn(|| {
            std::thread::sleep(Duration::from_millis(100));
            fake.protective_stop();
        });
        arm.move_joints(&target, &MoveOptions::new(MotionLimits::FINE)).expect_err("stopped")
    });
    let ArmError::ProtectiveStop(stop) = err else { panic!("{err:?}") };
    assert!(stop.joints != start && stop.joints != target, "{stop:?}");
    assert_eq!(arm.protective_stop().expect("state"), Some(stop));
    arm.stop().expect("harmless while stopped");
    // The link's own stopj on the fault reaches the controller; nothing after it.
    let deadline = std::time::Instant::now() + Duration::from_secs(2);
    while fake.commands().last().map(|c| c.kind) != Some(CommandKind::StopJ) {
        assert!(std::time::Instant::now() < deadline, "no stopj after the protective stop");
        std::thread::sleep(Duration::from_millis(2));
    }
    let n = fake.commands().len();
    assert!(matches!(
        arm.move_joints(&start, &MoveOptions::new(MotionLimits::TRANSIT)),
        Err(ArmError::ProtectiveStop(_))
    ));
    let err = arm.clear_protective_stop().expect_err("not allowed by the cell file");
    assert!(matches!(&err, ArmError::SafetyRefused { reason } if reason.contains("cell file")), "{err:?}");
    assert_eq!(fake.state().safety_mode, SafetyMode::ProtectiveStop, "the cell did not unlock it");
    assert_eq!(fake.commands().len(), n, "no command during the stop");

    // An operator unlocks it (here through the dashboard); then the arm may clear its latch.
    let mut dash =
        DashboardClient::connect("127.0.0.1", fake.dashboard_addr().port(), Duration::from_secs(1)).expect("dash");
    dash.unlock_protective_stop().expect("unlock");
    std::thread::sleep(Duration::from_millis(20));
    arm.clear_protective_stop().expect("cleared once the controller is normal again");
    let report = arm.move_joints(&start, &MoveOptions::new(MotionLimits::TRANSIT)).expect("moves again");
    assert_eq!(report.joints, start);

    // With the cell file's permission, the arm unlocks through the dashboard itself.
    drop(arm);
    let mut arm = UrArm::connect(UrArmConfig { allow_unlock_protective_stop: true, ..arm_config(&fake) }).expect("arm");
    fake.protective_stop();
    std::thread::sleep(Duration::from_millis(20));
    assert!(arm.protective_stop().expect("state").is_some());
    arm.clear_protective_stop().expect("unlocked through the dashboard");
    assert_eq!(fake.state().safety_mode, SafetyMode::Normal);
    assert!(fake.dashboard_commands().iter().filter(|c| *c == "unlock protective stop").count() == 2);
}

#[test]
fn a_dropped_connection_mid_motion_is_a_communication_error_and_nothing_is_sent_after_it() {
    let fake = fake();
    let mut arm = arm(&fake);
    let start = arm.state().expect("state").joints;
    let target = offset(start, [0.5, 0.0, 0.0, 0.0, 0.0, 0.0]);
    let err = std::thread::scope(|scope| {
        scope.spawn(|| {
            std::thread::sleep(Duration::from_millis(100));
            fake.drop_connections();
        });
        arm.move_joints(&target, &MoveOptions::new(MotionLimits::FINE)).expect_err("link lost")
    });
    assert!(matches!(&err, ArmError::Communication(m) if m.contains("connection lost")), "{err:?}");
    let n = fake.commands().len();
    assert!(matches!(
        arm.move_joints(&start, &MoveOptions::new(MotionLimits::TRANSIT)),
        Err(ArmError::Communication(_))
    ));
    assert!(matches!(arm.stop(), Err(ArmError::Communication(_))));
    assert!(matches!(arm.state(), Err(ArmError::Communication(_))));
    std::thread::sleep(Duration::from_millis(50));
    assert_eq!(fake.commands().len(), n, "no command after the fault");
}

#[test]
fn a_motion_past_its_timeout_is_stopped() {
    let fake = fake();
    let mut arm =
        UrArm::connect(UrArmConfig { motion_timeout: Duration::from_millis(200), ..arm_config(&fake) }).expect("arm");
    let start = arm.state().expect("state").joints;
    let err = arm
        .move_joints(&offset(start, [1.0, 0.0, 0.0, 0.0, 0.0, 0.0]), &MoveOptions::new(MotionLimits::FINE))
        .expect_err("too slow");
    assert!(matches!(err, ArmError::Timeout { .. }), "{err:?}");
    assert_eq!(fake.commands().last().map(|c| c.kind), Some(CommandKind::StopJ));
    let held = arm.state().expect("state").joints;
    std::thread::sleep(Duration::from_millis(50));
    assert_eq!(arm.state().expect("state").joints, held, "holds after the stop");
}

#[test]
fn an_allowed_unlock_waits_out_the_controllers_refusal_and_gives_up_after_unlock_wait() {
    let fake = FakeUr::spawn(FakeUrConfig { unlock_delay: Duration::from_millis(600), ..FakeUrConfig::default() })
        .expect("fake UR");
    let config = UrArmConfig { allow_unlock_protective_stop: true, ..arm_config(&fake) };
    let mut arm =
        UrArm::connect(UrArmConfig { unlock_wait: Duration::from_millis(200), ..config.clone() }).expect("arm");
    fake.protective_stop();
    let deadline = std::time::Instant::now() + Duration::from_secs(2);
    while arm.protective_stop().expect("state").is_none() {
        assert!(std::time::Instant::now() < deadline, "the stop never showed");
        std::thread::sleep(Duration::from_millis(2));
    }
    // Shorter than the controller's refusal: refused, with the controller's words.
    let err = arm.clear_protective_stop().expect_err("refused within the delay");
    assert!(matches!(&err, ArmError::SafetyRefused { reason } if reason.contains("Cannot unlock")), "{err:?}");
    assert_eq!(fake.state().safety_mode, SafetyMode::ProtectiveStop);
    drop(arm);
    // Long enough: asked again until the controller accepted.
    let mut arm = UrArm::connect(config).expect("arm");
    arm.clear_protective_stop().expect("unlocked once the controller accepts");
    assert_eq!(fake.state().safety_mode, SafetyMode::Normal);
    let asked = fake.dashboard_commands().iter().filter(|c| *c == "unlock protective stop").count();
    assert!(asked >= 2, "asked {asked} times");
}
