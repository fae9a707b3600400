//! Regression tests for the twin's 2F-85 object flag (`gOBJ`) against the simulator's
//! ground truth (issue 11, part 6: closes that never reported a stop, and drop-off flags
//! that disagreed with the object actually carried).
//!
//! The grasps are a small fixed subset of `examples/gripper_audit.rs` that showed both
//! faults before the fix: fingers pressed on a block (and the table) chatter at a few
//! hundredths of a rad/s, which a speed threshold took seconds to see as a stop (or never:
//! the 6 s timeout); and a jolt during the carry flipped the flag of a firmly held block
//! from 2 to 0, where it stayed. Only simulated time is measured.

use hpsg_hal::devices::{Arm, GraspCommand, GraspPhase, Gripper, MoveOptions, ObjectDetection};
use hpsg_hal::geometry::{Pose, top_down};
use hpsg_hal::kinematics::{Joints, UrParams};
use hpsg_sim::prelude::*;
use hpsg_sim::{BlockShape, ObjectSpec};
use nalgebra::Vector3;

/// The slowest close the 2F-85 at full speed may take (s of device time): a free full
/// stroke takes 0.57 s, a stop on an object is reported within 40 ms of it.
const MAX_CLOSE_S: f64 = 1.0;

/// The sim calibration: grasps are planned and guarded as on the cell.
fn calibration() -> hpsg_calib::Calibration {
    hpsg_calib::Calibration::from_file(concat!(env!("CARGO_MANIFEST_DIR"), "/../calib/cells/sim.toml")).unwrap()
}

/// IK of a TCP target nearest the arm's joints (the low-level motion tests' planner).
fn ik(arm: &mut SimArm, base_from_tcp: &Pose) -> Joints {
    let q = arm.state().unwrap().joints;
    UrParams::sim().ik_nearest(&(base_from_tcp * hpsg_sim::flange_from_tcp().inverse()), &q).unwrap()
}

/// `base` moved by `da_m` along the closing axis, `db_m` along the finger width, turned by
/// `dyaw_rad` (the audit's perturbations).
fn shifted(base: &GraspCommand, da_m: f64, db_m: f64, dyaw_rad: f64) -> GraspCommand {
    let (s, c) = base.yaw.sin_cos();
    GraspCommand {
        x: base.x + da_m * c - db_m * s,
        y: base.y + da_m * s + db_m * c,
        z: base.z,
        yaw: base.yaw + dyaw_rad,
    }
}

#[test]
fn device_verdict_matches_ground_truth_and_closes_end_promptly() {
    let mut env = SimEnv::new(EnvConfig::default()).expect("env");
    let cal = calibration();
    let perturbations = [
        (0.0, 0.0, 0.0),
        (0.015, 0.0, 0.0),
        (0.0, 0.02, 0.0),
        (0.0, 0.0, std::f64::consts::FRAC_PI_6),
        (0.0, 0.0, std::f64::consts::FRAC_PI_4),
    ];
    let mut failures = Vec::new();
    let mut carried = 0;
    for seed in [1, 2] {
        env.reset(seed).expect("reset");
        let base = env.oracle_grasp().expect("blocks in the scene");
        let snap = env.snapshot();
        for (da, db, dyaw) in perturbations {
            env.restore(&snap).expect("restore");
            let cmd = shifted(&base, da, db, dyaw);
            let a = env.execute_pose(&cmd, &cal).expect("attempt");
            let r = &a.record;
            let close_s = r.report.durations.get(GraspPhase::Close);
            carried += r.success as u32;
            println!(
                "seed {seed} ({da}, {db}, {dyaw:.2}): truth {} device {} close {close_s:.2} s fault {:?}",
                r.success,
                r.report.device_success(),
                r.report.fault
            );
            if r.report.device_success() != r.success {
                failures.push(format!(
                    "seed {seed} {cmd:?}: device {} but truth {}",
                    r.report.device_success(),
                    r.success
                ));
            }
            if close_s > MAX_CLOSE_S || r.report.fault.as_ref().is_some_and(|f| f.phase == GraspPhase::Close) {
                failures.push(format!("seed {seed} {cmd:?}: close took {close_s:.2} s, fault {:?}", r.report.fault));
            }
        }
    }
    assert!(carried >= 5, "most of these grasps carry their block: {carried} of 10");
    assert!(failures.is_empty(), "{failures:#?}");
}

#[test]
fn close_on_a_block_near_the_table_reports_the_stop_promptly() {
    // Low grasps (fingertips reach below the block's mid-height and drag on the table
    // while closing), across and diagonal to the faces.
    let mut failures = Vec::new();
    for (side, z, yaw) in [(0.03, 0.010, 0.0), (0.03, 0.012, 0.6), (0.04, 0.012, 0.8), (0.05, 0.015, 0.3)] {
        let mut env = SimEnv::new(EnvConfig::default()).expect("env");
        let cube = ObjectSpec::block(0, BlockShape::Cube, [side; 3]);
        env.reset_with(vec![cube], &[([0.5, 0.0, side / 2.0], [1.0, 0.0, 0.0, 0.0])]).expect("reset");
        let cell = env.cell();
        let (mut arm, mut gripper) = (cell.arm(), cell.gripper());
        let above = top_down(Vector3::new(0.5, 0.0, 0.15), yaw);
        let q = ik(&mut arm, &above);
        arm.move_joints(&q, &MoveOptions::new(MotionLimits::TRANSIT)).expect("above");
        let at = top_down(Vector3::new(0.5, 0.0, z), yaw);
        let q = ik(&mut arm, &at);
        arm.move_linear(&q, &MoveOptions::guarded(MotionLimits::FINE, 25.0)).expect("descend");
        let t0 = cell.time_s();
        let s = gripper.close(1.0, 1.0);
        let close_s = cell.time_s() - t0;
        println!("cube {side} z {z} yaw {yaw}: {s:?} after {close_s:.2} s");
        match s {
            Ok(s) if s.object == ObjectDetection::ContactClosing && close_s <= MAX_CLOSE_S => {}
            other => failures.push(format!("cube {side} z {z} yaw {yaw}: {other:?} after {close_s:.2} s")),
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

#[test]
fn a_block_turning_in_the_fingers_during_the_carry_keeps_the_flag() {
    // Seed 0, after the oracle's first grasp: the next block taken at 45 deg to the
    // oracle's yaw turns in the fingers on the way to the drop-off (they close 0.05 rad
    // further in bursts). An intermediate fix that dropped the flag to 0 while the
    // fingers moved on reported this carried block as lost.
    let mut env = SimEnv::new(EnvConfig::default()).expect("env");
    env.reset(0).expect("reset");
    let cal = calibration();
    let first = env.oracle_grasp().expect("blocks");
    env.execute_pose(&first, &cal).expect("first attempt");
    let base = env.oracle_grasp().expect("blocks left");
    let a = env.execute_pose(&shifted(&base, 0.0, 0.0, std::f64::consts::FRAC_PI_4), &cal).expect("attempt");
    let r = &a.record;
    println!("truth {} device {} {:?}", r.success, r.report.device_success(), r.report);
    assert_eq!(r.report.device_success(), r.success, "{a:#?}");
}
