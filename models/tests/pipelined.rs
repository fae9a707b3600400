//! The pipelined front end (`RotationRuns::Pipelined`: four runs of a rotation pair,
//! fed by a worker thread) gives the batched front end's numbers, refuses graphs whose rotations
//! might not be independent, survives bad frames, and projects frames on both threads
//! into the one-thread heightmap.

use std::path::{Path, PathBuf};

use hpsg_calib::prelude::{Calibration, HeightmapProjector, ProjectionError};
use hpsg_calib::synthetic::{Scene, SceneBox, render};
use hpsg_hal::frame::FrameHeader;
use hpsg_models::prelude::*;
use hpsg_models::reference::reference_model;
use hpsg_models::runtime::RotationRuns;
use hpsg_models::synthetic::blocks_heightmap;

fn config(rotation_runs: RotationRuns) -> RuntimeConfig {
    RuntimeConfig { rotation_runs, ..RuntimeConfig::default() }
}

fn shipped(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("shipped").join(name)
}

/// Q maps and the greedy choice of both front ends on the same frames.
fn assert_same_numbers(batched: &mut Pipeline, pipelined: &mut Pipeline, what: &str) {
    for (blocks, seed) in [(10, 5), (3, 99), (20, 7), (0, 1)] {
        let hm = blocks_heightmap(224, blocks, seed);
        let want = batched.infer(&hm).unwrap().clone();
        let got = pipelined.infer(&hm).unwrap();
        assert_eq!(got, &want, "{what}: Q maps of scene ({blocks} blocks, seed {seed})");
        let (times, best) = pipelined.infer_best_timed(&hm).unwrap();
        assert_eq!(best, argmax(want.view()), "{what}: greedy choice, scene ({blocks}, {seed})");
        assert!(times.ort > std::time::Duration::ZERO && times.pre > std::time::Duration::ZERO);
    }
}

#[test]
fn pipelined_runs_give_the_batched_numbers() {
    for name in ["hpsg-binary-blocks10.onnx", "hpsg-binary-blocks10.int8.onnx"] {
        let path = shipped(name);
        let mut batched = Pipeline::load(&path, ModelKind::Policy, &config(RotationRuns::Batched)).unwrap();
        let mut pipelined = Pipeline::load(&path, ModelKind::Policy, &config(RotationRuns::Pipelined)).unwrap();
        assert_eq!(pipelined.config().rotation_runs, RotationRuns::Pipelined);
        assert!(pipelined.input_batch().is_none());
        assert_same_numbers(&mut batched, &mut pipelined, name);
    }
    let bytes = hpsg_models::onnx::encode(&reference_model(11, &ReferenceNetConfig::default()).unwrap());
    let label = Path::new("<memory:reference-11>");
    let mut batched = Pipeline::from_bytes(&bytes, label, ModelKind::Policy, &config(RotationRuns::Batched)).unwrap();
    let mut pipelined =
        Pipeline::from_bytes(&bytes, label, ModelKind::Policy, &config(RotationRuns::Pipelined)).unwrap();
    assert_same_numbers(&mut batched, &mut pipelined, "reference model");
}

#[test]
fn a_graph_with_an_operator_outside_the_per_element_set_is_refused_only_when_pipelined() {
    // Softplus is elementwise, so the graph is fine batched, but it is not in the set the
    // per-rotation proof knows, and the pipelined load must say so rather than guess.
    let mut model = reference_model(3, &ReferenceNetConfig::default()).unwrap();
    let graph = model.graph.as_mut().unwrap();
    let relu = graph.node.iter_mut().find(|n| n.op_type() == "Relu").expect("the reference net has a Relu");
    relu.op_type = Some("Softplus".to_owned());
    relu.name = Some("soft".to_owned());
    let bytes = hpsg_models::onnx::encode(&model);
    let label = Path::new("<memory:softplus>");
    Pipeline::from_bytes(&bytes, label, ModelKind::Policy, &config(RotationRuns::Batched)).expect("batched is fine");
    let err = Pipeline::from_bytes(&bytes, label, ModelKind::Policy, &config(RotationRuns::Pipelined)).unwrap_err();
    assert_eq!(err.rule(), Some(Rule::RotationsIndependent), "{err}");
    assert!(err.to_string().contains("`soft` is a `Softplus`"), "{err}");
}

#[test]
fn a_bad_frame_is_refused_and_the_next_good_one_runs() {
    let mut p =
        Pipeline::load(&shipped("hpsg-binary-blocks10.onnx"), ModelKind::Policy, &config(RotationRuns::Pipelined))
            .unwrap();
    let good = blocks_heightmap(224, 10, 5);
    let want = p.infer(&good).unwrap().clone();
    let err = p.infer(&blocks_heightmap(200, 10, 5)).unwrap_err();
    assert!(matches!(err, ModelError::Heightmap(_)), "{err}");
    let mut short = blocks_heightmap(224, 10, 5);
    short.height.pop();
    assert!(matches!(p.infer(&short).unwrap_err(), ModelError::Heightmap(_)));
    assert_eq!(p.infer(&good).unwrap(), &want, "the pipeline runs on after refused frames");
    // Loading and dropping pipelines starts and joins their workers.
    for _ in 0..3 {
        drop(p);
        p = Pipeline::load(&shipped("hpsg-binary-blocks10.onnx"), ModelKind::Policy, &config(RotationRuns::Pipelined))
            .unwrap();
    }
    assert_eq!(p.infer(&good).unwrap(), &want);
}

#[test]
fn set_up_code_runs_on_the_worker_thread_and_only_when_pipelined() {
    let path = shipped("hpsg-binary-blocks10.onnx");
    let mut pipelined = Pipeline::load(&path, ModelKind::Policy, &config(RotationRuns::Pipelined)).unwrap();
    assert_eq!(pipelined.rotation_runs(), RotationRuns::Pipelined);
    let caller = std::thread::current().id();
    let (id, name) = pipelined
        .run_on_worker(|| (std::thread::current().id(), std::thread::current().name().map(str::to_owned)))
        .unwrap()
        .expect("a pipelined pipeline has a worker");
    assert_ne!(id, caller);
    assert_eq!(name.as_deref(), Some("hpsg-pre"));
    // The worker still serves frames afterwards.
    pipelined.infer(&blocks_heightmap(224, 10, 5)).unwrap();

    let mut batched = Pipeline::load(&path, ModelKind::Policy, &config(RotationRuns::Batched)).unwrap();
    assert_eq!(batched.rotation_runs(), RotationRuns::Batched);
    assert_eq!(batched.run_on_worker(|| 1).unwrap(), None);
}

#[test]
fn a_frame_projected_with_the_worker_is_the_one_thread_heightmap_to_the_bit() {
    let cal_path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../calib/cells/sim.toml");
    let calibration = Calibration::from_file(&cal_path).unwrap();
    let projector = HeightmapProjector::new(&calibration).unwrap();
    let path = shipped("hpsg-binary-blocks10.onnx");
    let bits = |h: &[f32]| h.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    for runs in [RotationRuns::Pipelined, RotationRuns::Batched] {
        let mut p = Pipeline::load(&path, ModelKind::Policy, &config(runs)).unwrap();
        let (mut got, mut want) = (projector.new_heightmap(), projector.new_heightmap());
        // Twelve frames, so that the worker's share of the rows moves between frames.
        for frame_index in 0..12u8 {
            let seed = frame_index % 4;
            // Blocks spread over the workspace, some across the middle rows where the
            // image is split, one tall enough to poke through the top.
            let boxes = (0..6)
                .map(|i| {
                    let (x, y) = (0.35 + 0.05 * f64::from(i), -0.15 + 0.055 * f64::from(i) + 0.01 * f64::from(seed));
                    let top = if i == 5 { 0.4 } else { 0.02 + 0.01 * f64::from((i + seed) % 4) };
                    SceneBox { min: [x, y, 0.0], max: [x + 0.04, y + 0.05, top], color: [40 * i, 200, 10 * seed] }
                })
                .collect();
            let scene = Scene { table_z: 0.0, table_color: [90, 90, 90], boxes };
            let mut frame = render(calibration.camera(), &scene, 0.0001);
            frame.depth[240 * 640..241 * 640].fill(0);
            let expected = projector.project(&frame.view(), &mut want).unwrap();
            let stats = p.project(&projector, &frame.view(), &mut got).unwrap();
            assert_eq!(stats, expected, "{runs}, seed {seed}");
            assert!(stats.above_top > 0 && stats.invalid_depth > 0, "{stats:?}");
            assert_eq!((&got.valid, &got.color), (&want.valid, &want.color), "{runs}, seed {seed}");
            assert_eq!(bits(&got.height), bits(&want.height), "{runs}, seed {seed}");
            // The heightmap feeds the model as usual.
            p.infer_best_timed(&got).unwrap();
        }
        // A frame the calibration does not fit is the projector's error, and the next one
        // projects as before.
        let header = FrameHeader::new(1, 0, 320, 240, 0.001);
        let (c, d) = (vec![0u8; 320 * 240 * 3], vec![0u16; 320 * 240]);
        let bad = hpsg_hal::frame::FrameView { header: &header, color: &c, depth: &d };
        let e = p.project(&projector, &bad, &mut got).unwrap_err();
        assert!(matches!(e, ProjectionError::FrameSize { .. }), "{e}");
        let frame = render(calibration.camera(), &Scene { table_z: 0.0, table_color: [1, 2, 3], boxes: vec![] }, 0.001);
        assert_eq!(
            p.project(&projector, &frame.view(), &mut got).unwrap(),
            projector.project(&frame.view(), &mut want).unwrap()
        );
        assert_eq!(bits(&got.height), bits(&want.height));
    }
}
