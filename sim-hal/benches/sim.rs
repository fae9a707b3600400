//! Benchmarks of the twin: one physics step (blocks10 scene, arm holding), one 640x480
//! RGB-D frame into the frame contract, and one full grasp primitive (arm motion through
//! IK, gripper, carry, return) from a snapshot. Prints the simulated time per attempt once.
//!
//! `cargo bench -p hpsg-sim` (release profile: LTO; the first build takes a while).

use criterion::{Criterion, criterion_group, criterion_main};
use hpsg_sim::prelude::*;
use hpsg_sim::{BlockShape, ObjectSpec};
use std::time::Duration;

fn blocks10() -> SimEnv {
    let mut env = SimEnv::new(EnvConfig::default()).expect("env");
    env.reset(11).expect("reset");
    env
}

fn step(c: &mut Criterion) {
    let env = blocks10();
    let cell = env.cell().clone();
    c.bench_function("step/blocks10", |b| b.iter(|| cell.step(1)));
}

fn render(c: &mut Criterion) {
    let mut env = blocks10();
    let mut frame = RgbdFrame::new_boxed();
    c.bench_function("render/rgbd_640x480", |b| b.iter(|| env.observe(&mut frame).expect("render")));
    c.bench_function("render/front_640x480", |b| b.iter(|| env.front_view().expect("render")));
}

fn grasp(c: &mut Criterion) {
    grasp_in(c, hpsg_sim::DriveMode::Arm, "full_arm");
    grasp_in(c, hpsg_sim::DriveMode::Mocap, "mocap");
}

fn grasp_in(c: &mut Criterion, drive: hpsg_sim::DriveMode, label: &str) {
    let mut config = EnvConfig::default();
    config.cell.scene.drive = drive;
    let mut env = SimEnv::new(config).expect("env");
    let cube = ObjectSpec::block(0, BlockShape::Cube, [0.04; 3]);
    env.reset_with(vec![cube], &[([0.5, 0.05, 0.02], [1.0, 0.0, 0.0, 0.0])]).expect("reset");
    let snap = env.snapshot();
    // Planned once (the planner has its own bench in hpsg-calib): this measures the primitive.
    let cal = hpsg_calib::Calibration::from_file(concat!(env!("CARGO_MANIFEST_DIR"), "/../calib/cells/sim.toml"))
        .expect("calib/cells/sim.toml");
    let guard = hpsg_calib::guard::MotionGuard::for_calibration(&cal);
    let primitive = env.config().primitive;
    let plan = |pose: GraspCommand| {
        hpsg_calib::grasp::plan_pose(&cal, &pose, &primitive.home, &primitive).expect("plannable grasp")
    };
    let hit = plan(GraspCommand::new(0.5, 0.05, 0.02, 0.0).expect("command"));
    let miss = plan(GraspCommand::new(0.62, -0.12, 0.02, 0.0).expect("command"));
    for (name, cmd) in [("success", hit), ("miss", miss)] {
        env.restore(&snap).expect("restore");
        let a = env.execute_grasp(&cmd, &guard).expect("grasp");
        eprintln!(
            "grasp/{label}_{name}: success {} collision {} sim time {:.2} s, {} physics steps, wall {:.3} s",
            a.record.success, a.record.collision, a.sim_time_s, a.physics_steps, a.wall_time_s
        );
    }
    let mut group = c.benchmark_group("grasp");
    group.sample_size(10).measurement_time(Duration::from_secs(20));
    for (name, cmd) in [("success", hit), ("miss", miss)] {
        group.bench_function(format!("{label}_{name}"), |b| {
            b.iter(|| {
                env.restore(&snap).expect("restore");
                env.execute_grasp(&cmd, &guard).expect("grasp")
            })
        });
    }
    group.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(5));
    targets = step, render, grasp
}
criterion_main!(benches);
