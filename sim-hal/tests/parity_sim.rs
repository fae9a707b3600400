//! Model parity on a real MuJoCo heightmap (issue 5): the twin renders a blocks10 scene,
//! calib projects it, and the Rust pipeline's Q maps must equal the independent numpy +
//! onnxruntime-Python reference (`models/python/reference_pipeline.py`) to 1e-4.

use hpsg_calib::config::Calibration;
use hpsg_calib::projection::HeightmapProjector;
use hpsg_hal::frame::{FrameLimits, FrameValidator, RgbdFrame, monotonic_now_ns};
use hpsg_models::parity::{peer_python, python_parity};
use hpsg_models::reference::{ReferenceNetConfig, write_reference_model};
use hpsg_sim::env::{EnvConfig, SimEnv};
use std::path::Path;

#[test]
fn rust_and_python_pipelines_agree_on_a_twin_heightmap() {
    let cal = Calibration::from_file(Path::new(env!("CARGO_MANIFEST_DIR")).join("../calib/cells/sim.toml")).unwrap();
    let mut env = SimEnv::new(EnvConfig::default()).unwrap();
    env.reset(4).unwrap();
    let mut frame = RgbdFrame::new_boxed();
    env.observe(&mut frame).unwrap();
    frame.header.sequence = 1;
    let limits = FrameLimits { max_age_ms: 60_000.0, ..FrameLimits::default() };
    let view = FrameValidator::new(limits).validate(&frame, monotonic_now_ns()).unwrap();
    let projector = HeightmapProjector::new(&cal).unwrap();
    let mut hm = projector.new_heightmap();
    projector.project(&view, &mut hm).unwrap();
    let tall = hm.height.iter().filter(|&&h| h > 0.01).count();
    assert!(tall > 500, "the blocks should be in the heightmap ({tall} cells above 1 cm)");

    let dir = tempfile::tempdir().unwrap();
    let model = dir.path().join("model.onnx");
    write_reference_model(&model, 1, &ReferenceNetConfig::default()).unwrap();
    let r = python_parity(&peer_python().unwrap(), &model, &hm, &vec![true; hm.size * hm.size]).unwrap();
    eprintln!("twin heightmap: max |input diff| {:.3e}, max |Q diff| {:.3e}", r.input_diff, r.q_diff);
    assert!(r.input_diff <= 1e-4 && r.q_diff <= 1e-4, "{r:?}");
    assert!(r.q_range.1 - r.q_range.0 > 0.1);
}
