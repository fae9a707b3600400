//! End-to-end use of the public API with the reference model: load, infer, select,
//! inspect, overlay, bench.

use std::path::Path;

use hpsg_models::overlay::{OverlayStyle, encode_png, render_overlay};
use hpsg_models::prelude::*;
use hpsg_models::reference::reference_model_bytes;
use hpsg_models::synthetic::blocks_heightmap;

fn pipeline(threads: usize) -> Pipeline {
    let bytes = reference_model_bytes(11, &ReferenceNetConfig::default()).unwrap();
    let cfg = RuntimeConfig { intra_threads: threads, ..RuntimeConfig::default() };
    Pipeline::from_bytes(&bytes, Path::new("<memory:reference-11>"), ModelKind::Policy, &cfg).unwrap()
}

#[test]
fn infer_select_and_mask() {
    let mut p = pipeline(1);
    assert_eq!(p.contract().input_shape(), [8, 4, 320, 320]);
    let hm = blocks_heightmap(224, 10, 5);
    let t = p.infer_timed(&hm).unwrap();
    assert!(t.ort > std::time::Duration::ZERO);
    let q = p.qmaps().unwrap();
    // Masked exactly where the heightmap has no valid depth; finite elsewhere.
    for r in 0..ROTATIONS {
        for (i, (&v, &valid)) in q.rotation(r).iter().zip(&hm.valid).enumerate() {
            assert_eq!(v == MASKED, !valid, "rotation {r} cell {i}");
            assert!(!valid || v.is_finite());
        }
    }
    // The 8 maps differ: rotation matters to the network.
    assert_ne!(q.rotation(0), q.rotation(1));
    let best = argmax(q.view()).unwrap();
    assert!(hm.valid[best.action.row * 224 + best.action.col]);

    let mut cands = Vec::with_capacity(4);
    assert_eq!(candidates(q.view(), 4, &ExplorationRule::PAPER, &mut cands), 4);
    assert_eq!(cands[0], best);

    // Same input, same output (no hidden state between calls).
    let first = q.as_slice().to_vec();
    p.infer(&blocks_heightmap(224, 3, 99)).unwrap();
    p.infer(&hm).unwrap();
    assert_eq!(p.qmaps().unwrap().as_slice(), &first[..]);
}

#[test]
fn greedy_path_gives_the_argmax_and_the_same_maps_on_demand() {
    let mut p = pipeline(1);
    for seed in [5, 6, 7] {
        let hm = blocks_heightmap(224, 10, seed);
        let full = p.infer(&hm).unwrap().clone();
        let (t, best) = p.infer_best_timed(&hm).unwrap();
        assert!(t.ort > std::time::Duration::ZERO);
        assert_eq!(best, argmax(full.view()), "seed {seed}");
        // Another frame in between: the maps asked for now are of the last frame.
        p.infer_best_timed(&blocks_heightmap(224, 3, 99)).unwrap();
        p.infer_best_timed(&hm).unwrap();
        assert_eq!(p.qmaps().unwrap(), &full, "seed {seed}");
    }
}

#[test]
fn workspace_mask_excludes_cells() {
    let mut p = pipeline(1);
    let hm = blocks_heightmap(224, 10, 5);
    let mut mask = vec![true; 224 * 224];
    for row in 0..224 {
        for col in 0..112 {
            mask[row * 224 + col] = false;
        }
    }
    p.set_workspace_mask(&mask).unwrap();
    let q = p.infer(&hm).unwrap();
    let best = argmax(q.view()).unwrap();
    assert!(best.action.col >= 112);
    assert!(matches!(p.set_workspace_mask(&[true; 10]), Err(ModelError::WorkspaceMask { found: 10, .. })));
}

#[test]
fn bad_heightmap_is_an_error() {
    let mut p = pipeline(1);
    let err = p.infer(&hpsg_calib::heightmap::Heightmap::new(200)).unwrap_err();
    assert!(matches!(err, ModelError::Heightmap(HeightmapError::Size { found: 200, expected: 224 })), "{err}");
}

#[test]
fn two_threads_give_the_same_maps() {
    let hm = blocks_heightmap(224, 10, 8);
    let mut a = pipeline(1);
    let mut b = pipeline(2);
    let qa = a.infer(&hm).unwrap().as_slice().to_vec();
    let qb = b.infer(&hm).unwrap();
    let max =
        qa.iter().zip(qb.as_slice()).filter(|(x, _)| x.is_finite()).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max);
    assert!(max < 1e-4, "max difference {max}");
}

#[test]
fn inspect_overlay_and_bench() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("reference.onnx");
    write_reference_model(&path, 3, &ReferenceNetConfig::default()).unwrap();

    let report = inspect(&path).unwrap();
    assert!(report.accepted, "{report:?}");
    let json = serde_json::to_value(&report).unwrap();
    assert_eq!(json["contract"]["kind"], "policy");
    assert_eq!(json["contract"]["output_stride"], 8);
    assert_eq!(json["graph"]["ops"]["Conv"], 6);

    let cfg = RuntimeConfig::default();
    let mut p = Pipeline::load(&path, ModelKind::Policy, &cfg).unwrap();
    let hm = blocks_heightmap(224, 10, 1);
    p.infer(&hm).unwrap();
    let mut explorer = Explorer::new(1, ExplorationRule::PAPER);
    let sel = explorer.select(p.qmaps().unwrap().view(), 0.0).unwrap();
    let mut cands = Vec::new();
    explorer.candidates(p.qmaps().unwrap().view(), 4, &mut cands);
    let others: Vec<_> = cands[1..].iter().map(|c| c.action).collect();
    let img =
        render_overlay(&hm, p.qmaps().unwrap(), Some(&sel.action.action), &others, &OverlayStyle::default()).unwrap();
    assert_eq!((img.width, img.height), (3 * 224 + 16, 3 * 224 + 16));
    let png = encode_png(&img).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    let png_path = dir.path().join("overlay.png");
    write_overlay_png(&png_path, &hm, p.qmaps().unwrap(), Some(&sel.action.action), &others).unwrap();
    assert!(std::fs::metadata(&png_path).unwrap().len() > 1000);

    let report = bench(&mut p, &hm, 5, 1).unwrap();
    assert_eq!(report.runs, 5);
    assert!(report.end_to_end.median_us >= report.ort.median_us);
    assert!(serde_json::to_string(&report).unwrap().contains("p99_us"));
}

#[test]
fn pipeline_moves_to_another_thread() {
    fn assert_send<T: Send>() {}
    assert_send::<Pipeline>();
    let mut p = pipeline(1);
    let hm = blocks_heightmap(224, 2, 3);
    let best = std::thread::spawn(move || argmax(p.infer(&hm).unwrap().view())).join().unwrap();
    assert!(best.is_some());
}

#[test]
fn runtime_configuration_errors_are_reported() {
    let bytes = reference_model_bytes(11, &ReferenceNetConfig::default()).unwrap();
    let label = Path::new("<memory>");
    let cfg = RuntimeConfig { intra_threads: 0, ..RuntimeConfig::default() };
    assert!(matches!(Pipeline::from_bytes(&bytes, label, ModelKind::Policy, &cfg), Err(ModelError::Config(_))));
    // A library path that does not exist (or differs from the one already loaded in this
    // process) is an error, never a panic inside `ort`.
    let cfg = RuntimeConfig { dylib_path: Some("/nonexistent/libonnxruntime.so".into()), ..RuntimeConfig::default() };
    let err = Pipeline::from_bytes(&bytes, label, ModelKind::Policy, &cfg).unwrap_err();
    assert!(matches!(err, ModelError::RuntimeLibrary { .. }), "{err}");
    assert!(err.to_string().contains("/nonexistent/libonnxruntime.so"), "{err}");
    // The default still works afterwards.
    Pipeline::from_bytes(&bytes, label, ModelKind::Policy, &RuntimeConfig::default()).unwrap();
}

#[test]
fn dylib_resolution_prefers_config_then_env_then_build_time() {
    use hpsg_models::error::DylibSource;
    use hpsg_models::runtime::{BUILD_TIME_DYLIB, resolve_dylib};
    let (p, src) = resolve_dylib(Some(Path::new("/opt/ort/libonnxruntime.so")));
    assert_eq!((p.as_path(), src), (Path::new("/opt/ort/libonnxruntime.so"), DylibSource::Config));
    // Under cargo, ORT_DYLIB_PATH is set both at build time and at run time.
    assert!(BUILD_TIME_DYLIB.is_some(), ".cargo/config.toml should bake ORT_DYLIB_PATH in");
    let (_, src) = resolve_dylib(None);
    assert_eq!(src, DylibSource::EnvVar);
}
