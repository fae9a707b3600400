//! Parity: the Rust pipeline's input batch and Q maps equal an independent numpy
//! implementation of the same conventions plus the same model run through the
//! onnxruntime Python package (`models/python/reference_pipeline.py`), to 1e-4.
//!
//! Needs the venv from `scripts/setup.sh` (numpy + onnxruntime) at
//! `$HPSG_DEPS_DIR/venv/bin/python`; `.cargo/config.toml` sets `HPSG_DEPS_DIR`. These
//! heightmaps are synthetic toy-block scenes; `sim-hal/tests/parity_sim.rs` runs the same
//! comparison on a heightmap rendered by the MuJoCo twin.

use hpsg_calib::heightmap::Heightmap;
use hpsg_models::parity::{peer_python, python_parity};
use hpsg_models::prelude::*;
use hpsg_models::reference::write_reference_model;
use hpsg_models::synthetic::blocks_heightmap;

const TOLERANCE: f32 = 1e-4;

/// The parity checks shared with the sim-hal test on MuJoCo heightmaps: values within
/// 1e-4, identical masking (inside `python_parity`), a Q map that is not flat, and the same
/// preference candidates unless an exact tie was broken differently.
fn parity_case(cfg: ReferenceNetConfig, seed: u64, hm: &Heightmap, workspace: &[bool]) {
    let dir = tempfile::tempdir().unwrap();
    let model = dir.path().join("model.onnx");
    write_reference_model(&model, seed, &cfg).unwrap();
    let python = peer_python().unwrap();
    let r = python_parity(&python, &model, hm, workspace).unwrap();
    let (lo, hi) = r.q_range;
    eprintln!(
        "stride {} seed {seed}: max |input diff| = {:.3e}, max |Q diff| = {:.3e} (Q range {lo:.3}..{hi:.3})",
        cfg.output_stride, r.input_diff, r.q_diff
    );
    assert!(r.input_diff <= TOLERANCE, "input batch differs by {}", r.input_diff);
    assert!(r.q_diff <= TOLERANCE, "Q maps differ by {}", r.q_diff);
    assert!(hi - lo > 0.1, "Q maps are nearly constant ({lo}..{hi}): the test would prove little");
    assert_eq!(r.rust_candidates.len(), r.python_candidates.len());
    for (a, &(rot, row, col, py_q)) in r.rust_candidates.iter().zip(&r.python_candidates) {
        assert!((a.q - py_q).abs() <= TOLERANCE, "candidate Q {} vs python {py_q}", a.q);
        let g = a.action;
        if (g.rotation, g.row, g.col) != (rot, row, col) {
            // Only a tie may reorder; later candidates then depend on the tie-break too.
            let at = r.python_q[(g.rotation * 224 + g.row) * 224 + g.col];
            assert!((at - py_q).abs() <= TOLERANCE, "candidate {a:?} differs from python without a tie");
            break;
        }
    }
}

#[test]
fn parity_stride_8_with_workspace_mask() {
    let hm = blocks_heightmap(224, 10, 21);
    // A workspace mask that cuts off a border strip and a corner, as a calibrated
    // reachable area would.
    let mut ws = vec![true; 224 * 224];
    for row in 0..224 {
        for col in 0..224 {
            if row < 6 || col + row > 400 {
                ws[row * 224 + col] = false;
            }
        }
    }
    parity_case(ReferenceNetConfig::default(), 5, &hm, &ws);
}

#[test]
fn parity_stride_4() {
    let hm = blocks_heightmap(224, 10, 22);
    let cfg = ReferenceNetConfig { output_stride: 4, ..ReferenceNetConfig::default() };
    parity_case(cfg, 6, &hm, &vec![true; 224 * 224]);
}
