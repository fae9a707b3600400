//! The geometry chain against the twin's physics (issue 4): a frame rendered by the twin's
//! camera → heightmap (calib) → heightmap pixel + rotation → TCP pose → UR5e IK (hal) →
//! joint motion in MuJoCo → where the physical TCP site really is. Landing within 2 mm of
//! the heightmap cell's centre proves the calibration file, the projection, the grasp-pose
//! convention, the kinematics and the twin agree.

use hpsg_calib::config::Calibration;
use hpsg_calib::grasp::{GraspAction, plan_action};
use hpsg_calib::projection::HeightmapProjector;
use hpsg_hal::devices::{Arm, MotionLimits, MoveOptions, PathKind};
use hpsg_hal::frame::{FrameLimits, FrameValidator, RgbdFrame, monotonic_now_ns};
use hpsg_hal::geometry::yaw_of;
use hpsg_sim::env::{EnvConfig, SimEnv};
use std::f64::consts::PI;
use std::path::Path;

#[test]
fn heightmap_pixel_to_pose_to_ik_to_physics_lands_on_the_cell() {
    let cal = Calibration::from_file(Path::new(env!("CARGO_MANIFEST_DIR")).join("../calib/cells/sim.toml")).unwrap();
    let mut env = SimEnv::new(EnvConfig::default()).unwrap();
    env.reset_with(Vec::new(), &[]).unwrap(); // an empty table: every cell is table
    let mut frame = RgbdFrame::new_boxed();
    env.observe(&mut frame).unwrap();
    frame.header.sequence = 1; // observe() leaves sequencing to a publisher
    let limits = FrameLimits { max_age_ms: 60_000.0, ..FrameLimits::default() };
    let view = FrameValidator::new(limits).validate(&frame, monotonic_now_ns()).unwrap();
    let projector = HeightmapProjector::new(&cal).unwrap();
    let mut hm = projector.new_heightmap();
    projector.project(&view, &mut hm).unwrap();
    let mut arm = env.cell().arm();
    for (row, col, rotation) in [(112, 112, 0), (20, 25, 2), (200, 40, 5), (60, 200, 7), (210, 210, 3)] {
        let current = arm.state().unwrap().joints;
        let plan = plan_action(&cal, &hm, GraspAction { rotation, row, col }, &current).unwrap();
        // The planned grasp point, 2 cm higher so the fingers stay clear of the table.
        let mut target = plan.base_from_tcp;
        target.translation.z += 0.02;
        arm.move_tcp(&target, PathKind::Joint, &MoveOptions::new(MotionLimits::TRANSIT)).unwrap();
        let tcp = arm.state().unwrap().base_from_tcp;
        let (x, y) = cal.workspace().cell_center(row, col).unwrap();
        let err_mm = ((tcp.translation.x - x).hypot(tcp.translation.y - y)) * 1e3;
        eprintln!("cell ({row}, {col}) rotation {rotation}: TCP {err_mm:.3} mm from the cell centre");
        assert!(err_mm < 2.0, "cell ({row}, {col}): TCP landed {err_mm:.2} mm from the cell centre");
        // Same grasp orientation, modulo the gripper's half-turn symmetry.
        let dyaw = (yaw_of(&tcp) - plan.yaw_rad).rem_euclid(PI);
        let dyaw = dyaw.min(PI - dyaw).to_degrees();
        assert!(dyaw < 1.0, "cell ({row}, {col}) rotation {rotation}: yaw off by {dyaw:.2} deg");
        assert!((tcp.translation.z - target.translation.z).abs() < 0.002, "z {}", tcp.translation.z);
    }
}
