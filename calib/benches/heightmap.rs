//! Heightmap projection of a 640x480 registered RGB-D frame (DESIGN §3, step 3), and the
//! one-off cost of building the per-pixel ray table at load. Two frames: a synthetic render
//! (exact depth) and a recorded MuJoCo twin frame (`docs/bench/compare/frames`, the frames
//! `hpsg bench compare` runs on: depth in 0.1 mm units, as the twin's camera sends it).
//!
//! The twin frame is also projected as the pipelined front end does on two threads: the
//! first of [`HeightmapProjector::halves`] alone, and the merge.
//!
//! `cargo bench -p hpsg-calib --bench heightmap`

use criterion::{Criterion, black_box, criterion_group, criterion_main};
use hpsg_calib::prelude::*;
use hpsg_calib::synthetic::{Scene, SceneBox, render};
use hpsg_hal::frame::{FrameHeader, FrameView};
use hpsg_hal::frame_png::FramePair;

fn sim_cell() -> Calibration {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/cells/sim.toml");
    match Calibration::from_file(path) {
        Ok(c) => c,
        Err(e) => panic!("{path}: {e}"),
    }
}

/// Ten blocks on the table, like the paper's 10-block scenes.
fn scene() -> Scene {
    let boxes = (0..10)
        .map(|i| {
            let x = 0.32 + 0.04 * i as f64;
            let y = -0.18 + 0.035 * i as f64;
            SceneBox { min: [x, y, 0.0], max: [x + 0.03, y + 0.03, 0.03], color: [200, (20 * i) as u8, 40] }
        })
        .collect();
    Scene { table_z: 0.0, table_color: [90, 90, 90], boxes }
}

fn bench(c: &mut Criterion) {
    let cal = sim_cell();
    let projector = HeightmapProjector::new(&cal).expect("ray table");
    let frame = render(cal.camera(), &scene(), 0.001);
    let view = frame.view();
    let mut heightmap = projector.new_heightmap();
    c.bench_function("heightmap/project_640x480", |b| {
        b.iter(|| projector.project(black_box(&view), &mut heightmap).expect("projection"))
    });
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../docs/bench/compare/frames");
    let twin = match FramePair::load(std::path::Path::new(dir), "seed-0000") {
        Ok(f) => f,
        Err(e) => panic!("{dir}: {e}"),
    };
    let header = FrameHeader::new(1, 0, twin.width, twin.height, 0.0001);
    let view = FrameView { header: &header, color: &twin.color, depth: &twin.depth };
    c.bench_function("heightmap/project_twin_frame", |b| {
        b.iter(|| projector.project(black_box(&view), &mut heightmap).expect("projection"))
    });
    // The two-thread split's parts: one half of the rows, and the merge of the halves.
    let [first, second] = projector.halves();
    c.bench_function("heightmap/project_rows_first_half_twin_frame", |b| {
        b.iter(|| projector.project_rows(black_box(&view), first.clone(), &mut heightmap).expect("projection"))
    });
    let mut part = projector.new_heightmap();
    let theirs = projector.project_rows(&view, second, &mut part).expect("projection");
    let mine = projector.project_rows(&view, first.clone(), &mut heightmap).expect("projection");
    c.bench_function("heightmap/merge_twin_frame", |b| {
        b.iter(|| projector.merge(&mut heightmap, &mine, black_box(&part), &theirs).expect("merge"))
    });
    c.bench_function("heightmap/build_ray_table_640x480", |b| {
        b.iter(|| HeightmapProjector::new(black_box(&cal)).expect("ray table"))
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
