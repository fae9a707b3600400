//! UR5e kinematics per call and a full grasp plan (pixel -> pose -> IK of every waypoint
//! for both symmetric yaws -> the guard's path checks), DESIGN §3, step 7.
//!
//! `cargo bench -p hpsg-calib --bench grasp`

use criterion::{Criterion, black_box, criterion_group, criterion_main};
use hpsg_calib::prelude::*;
use hpsg_hal::geometry::UrPose;
use hpsg_hal::grasp::GraspPrimitiveConfig;
use hpsg_hal::kinematics::UrParams;
use std::f64::consts::PI;

/// The sim cell's home (cells/sim.toml `[motion]`).
const HOME: [f64; 6] = [-0.6560, -1.5557, -1.4450, -1.7117, PI / 2.0, 2.4856];

fn bench(c: &mut Criterion) {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/cells/sim.toml");
    let cal = Calibration::from_file(path).unwrap_or_else(|e| panic!("{path}: {e}"));
    for ur in [UrParams::official(), UrParams::sim()] {
        let pose = ur.fk(&HOME);
        c.bench_function(&format!("kinematics/{}/fk", ur.name), |b| b.iter(|| ur.fk(black_box(&HOME))));
        c.bench_function(&format!("kinematics/{}/ik_all", ur.name), |b| {
            b.iter(|| ur.ik(black_box(&pose)).expect("reachable"))
        });
        c.bench_function(&format!("kinematics/{}/ik_nearest", ur.name), |b| {
            b.iter(|| ur.ik_nearest(black_box(&pose), &HOME).expect("reachable"))
        });
    }
    let mut heightmap = Heightmap::new(HEIGHTMAP_SIZE);
    heightmap.valid.fill(true);
    heightmap.height.fill(0.03);
    let action = GraspAction { rotation: 5, row: 60, col: 170 };
    let primitive = GraspPrimitiveConfig::standard(HOME, UrPose::from_array([0.45, -0.53, 0.22, PI, 0.0, 0.0]));
    // Both yaws, four waypoints each, every segment checked by the guard.
    c.bench_function("grasp/plan_action", |b| {
        b.iter(|| plan_action(&cal, black_box(&heightmap), action, &HOME, &primitive).expect("plan"))
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
