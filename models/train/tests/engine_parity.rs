//! The acting engine (ONNX Runtime, through the controller's pipeline) and burn agree on
//! the same weights: the same argmax action and Q maps to float tolerance, for a net with
//! and without batch norm, after the weights changed (the snapshot rewrites the traced
//! graph's initializers rather than tracing again).

use burn::module::Module;
use burn::tensor::{Device, Tensor, TensorData};
use hpsg_calib::heightmap::Heightmap;
use hpsg_models::contract::{INPUT_CHANNELS, Normalisation, ROTATIONS};
use hpsg_models::postprocess::Postprocessor;
use hpsg_models::preprocess::Preprocessor;
use hpsg_models::qmaps::QMaps;
use hpsg_models::rotation::RotationFrame;
use hpsg_models::select::argmax;
use hpsg_train::dqn::Geometry;
use hpsg_train::engine::{OnnxTemplate, OrtQ, training_contract};
use hpsg_train::net::{QNet, QNetConfig};
use rand::{Rng, SeedableRng};

fn scene(seed: u64, size: usize) -> Heightmap {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut hm = Heightmap::new(size);
    hm.valid.fill(true);
    for _ in 0..5 {
        let (r, c, h) = (rng.gen_range(0..size - 10), rng.gen_range(0..size - 10), rng.gen_range(0.01..0.05));
        let colour = [rng.r#gen::<u8>(), rng.r#gen::<u8>(), rng.r#gen::<u8>()];
        for y in r..r + 10 {
            for x in c..c + 10 {
                hm.height[y * size + x] = h;
                hm.color[3 * (y * size + x)..3 * (y * size + x) + 3].copy_from_slice(&colour);
            }
        }
    }
    hm
}

/// burn's Q maps of `hm`: the same hpsg-models pre/post-processing around burn's forward.
fn burn_q(net: &QNet, cfg: &QNetConfig, g: Geometry, hm: &Heightmap) -> QMaps {
    let frame = RotationFrame::new(g.heightmap_size, g.padded_size).unwrap();
    let mut pre = Preprocessor::new(frame.clone(), &Normalisation::VPG);
    let mut post = Postprocessor::new(frame, cfg.output_stride).unwrap();
    let mut input = vec![0.0; pre.input_len()];
    pre.process(hm, &mut input).unwrap();
    let p = g.padded_size;
    let x = Tensor::<4>::from_data(TensorData::new(input, [ROTATIONS, INPUT_CHANNELS, p, p]), &Device::flex());
    let raw = net.valid().forward(x).into_data().try_to_vec::<f32>().unwrap();
    let mut q = QMaps::new(g.heightmap_size);
    post.run(&raw, &hm.valid, &mut q).unwrap();
    q
}

#[test]
fn burn_and_onnx_runtime_choose_the_same_action() {
    let g = Geometry::CELL;
    for batch_norm in [false, true] {
        let cfg = QNetConfig { base_width: 4, output_stride: 8, trunk_depth: 2, batch_norm };
        let device = Device::flex();
        let first = cfg.init(1, &device).unwrap();
        let template = OnnxTemplate::trace(&first, &training_contract(&cfg, g)).unwrap();
        // Other weights than the traced ones: the snapshot must carry them.
        let net = cfg.init(7, &device).unwrap();
        let mut ort = OrtQ::new(&template.snapshot(&net, 3).unwrap()).unwrap();
        assert_eq!(ort.version(), 3);
        for seed in 0..4 {
            let hm = scene(seed, g.heightmap_size);
            let b = burn_q(&net, &cfg, g, &hm);
            let o = ort.q_maps(&hm).unwrap();
            let (ab, ao) = (argmax(b.view()).unwrap(), argmax(o.view()).unwrap());
            assert_eq!(ab.action, ao.action, "batch norm {batch_norm}, scene {seed}: burn {ab:?}, ORT {ao:?}");
            let worst = b.as_slice().iter().zip(o.as_slice()).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
            assert!(worst < 1e-4, "batch norm {batch_norm}, scene {seed}: Q maps differ by {worst}");
        }
        // The traced weights are not the snapshot's: a stale graph would be caught.
        let hm = scene(9, g.heightmap_size);
        let stale = burn_q(&first, &cfg, g, &hm);
        let o = ort.q_maps(&hm).unwrap();
        assert!(stale.as_slice().iter().zip(o.as_slice()).any(|(x, y)| (x - y).abs() > 1e-3));
    }
}
