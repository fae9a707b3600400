//! The exported ONNX model meets the contract and ONNX Runtime reproduces the burn
//! forward pass (through the full hpsg-models pipeline: pre-processing, ORT, post-processing).

use std::path::Path;

use burn::module::Module;
use burn::tensor::{Device, Tensor, TensorData};
use hpsg_models::contract::{ModelKind, Provenance, RewardType};
use hpsg_models::postprocess::Postprocessor;
use hpsg_models::preprocess::Preprocessor;
use hpsg_models::qmaps::QMaps;
use hpsg_models::runtime::RuntimeConfig;
use hpsg_models::synthetic::blocks_heightmap;
use hpsg_models::{Pipeline, onnx};
use hpsg_train::export::{export_onnx, policy_contract};
use hpsg_train::net::QNetConfig;

fn provenance() -> Provenance {
    Provenance { run_id: "parity".into(), reward_type: RewardType::Binary, step: 42, dataset_hash: "none".into() }
}

#[test]
fn export_meets_contract_and_matches_ort() {
    for width in [4, 8] {
        parity(QNetConfig { base_width: width, output_stride: 8, trunk_depth: 2, batch_norm: true });
    }
    parity(QNetConfig { base_width: 4, output_stride: 4, trunk_depth: 3, batch_norm: true });
    parity(QNetConfig { base_width: 4, output_stride: 8, trunk_depth: 2, batch_norm: false });
}

fn parity(net_cfg: QNetConfig) {
    let net = net_cfg.init(11, &Device::flex()).unwrap();
    let contract = policy_contract(&net_cfg, provenance());
    let t = std::time::Instant::now();
    let bytes = export_onnx(&net, &contract).unwrap();
    eprintln!("export: {:.2} s, {} bytes", t.elapsed().as_secs_f64(), bytes.len());
    let parsed = onnx::validate_model(&onnx::decode(&bytes).unwrap(), Some(ModelKind::Policy)).unwrap();
    assert_eq!(parsed, contract);
    assert_eq!(parsed.provenance.step, 42);

    let hm = blocks_heightmap(224, 10, 3);
    let mut pipeline =
        Pipeline::from_bytes(&bytes, Path::new("export.onnx"), ModelKind::Policy, &RuntimeConfig::default())
            .expect("ONNX Runtime loads the export");
    let ort = pipeline.infer(&hm).unwrap().clone();

    let mut pre = Preprocessor::from_contract(&contract).unwrap();
    let mut post = Postprocessor::from_contract(&contract).unwrap();
    let mut input = vec![0.0; pre.input_len()];
    pre.process(&hm, &mut input).unwrap();
    let x = Tensor::<4>::from_data(TensorData::new(input, contract.input_shape()), &Device::flex());
    let raw = net.valid().forward(x).into_data().try_to_vec::<f32>().unwrap();
    let mut burn_q = QMaps::new(224);
    post.run(&raw, &hm.valid, &mut burn_q).unwrap();

    let mut max = 0.0f32;
    let mut scale = 0.0f32;
    for (a, b) in ort.as_slice().iter().zip(burn_q.as_slice()) {
        if a.is_finite() || b.is_finite() {
            max = max.max((a - b).abs());
            scale = scale.max(b.abs());
        } else {
            assert_eq!(a, b, "masks agree");
        }
    }
    eprintln!("parity {net_cfg:?}: max |ORT - burn| over the Q maps = {max:e} (max |Q| {scale})");
    assert!(max <= 1e-5, "parity error {max}");
}
