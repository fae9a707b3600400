//! The geometry chain against the twin's physics (issue 4): a frame rendered by the twin's
//! camera → heightmap (calib) → heightmap pixel + rotation → TCP pose → UR5e IK (hal) →
//! joint motion in MuJoCo → where the physical TCP site really is. Landing within 2 mm of
//! the heightmap cell's centre proves the calibration file, the projection, the grasp-pose
//! convention, the kinematics and the twin agree.

use hpsg_calib::config::Calibration;
use hpsg_calib::grasp::{GraspAction, plan_action};
use hpsg_calib::projection::HeightmapProjector;
use hpsg_hal::devices::{Arm, MotionLimits, MoveOptions};
use hpsg_hal::frame::{FrameLimits, FrameValidator, RgbdFrame, monotonic_now_ns};
use hpsg_hal::geometry::yaw_of;
use hpsg_sim::env::{EnvConfig, SimEnv};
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
        let primitive = env.config().primitive;
        let plan = plan_action(&cal, &hm, GraspAction { rotation, row, col }, &current, &primitive).unwrap();
        // The plan's pre-grasp joints: straight above the grasp point, clear of the table.
        arm.move_joints(&plan.pre_grasp, &MoveOptions::new(MotionLimits::TRANSIT)).unwrap();
        let tcp = arm.state().unwrap().base_from_tcp;
        let (x, y) = cal.workspace().cell_center(row, col).unwrap();
        let err_mm = ((tcp.translation.x - x).hypot(tcp.translation.y - y)) * 1e3;
        eprintln!("cell ({row}, {col}) rotation {rotation}: TCP {err_mm:.3} mm from the cell centre");
        assert!(err_mm < 2.0, "cell ({row}, {col}): TCP landed {err_mm:.2} mm from the cell centre");
        // Exactly the plan's yaw (not merely the same grasp modulo the half-turn symmetry):
        // nobody downstream of the planner changes it.
        let dyaw = hpsg_hal::geometry::wrap_angle(yaw_of(&tcp) - plan.grasp.yaw).abs().to_degrees();
        assert!(dyaw < 1.0, "cell ({row}, {col}) rotation {rotation}: yaw off by {dyaw:.2} deg");
        let above = plan.grasp.z + primitive.pre_grasp_height_m;
        assert!((tcp.translation.z - above).abs() < 0.002, "z {}", tcp.translation.z);
    }
}
