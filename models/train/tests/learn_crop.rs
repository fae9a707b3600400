//! Learning on crops around the executed action is learning on the full image: for a net
//! without batch norm, the loss, the prediction and the updated weights agree.

mod common;

use hpsg_calib::heightmap::Heightmap;
use hpsg_models::select::GraspAction;
use hpsg_train::dqn::{Agent, DqnConfig, Geometry};
use hpsg_train::net::{QNetConfig, flat_params};
use hpsg_train::replay::{ReplayBuffer, Transition};
use rand::{Rng, SeedableRng};

fn scene(rng: &mut impl Rng, size: usize) -> Heightmap {
    common::block_scene(rng, size, 6, 8)
}

#[test]
fn crop_and_full_image_learning_steps_agree() {
    // The cell's 224 x 224 heightmaps padded to 320: a 40-cell output, the crop 12 cells.
    let geometry = Geometry::CELL;
    let net = QNetConfig { base_width: 4, output_stride: 8, trunk_depth: 2, batch_norm: false };
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let mut replay = ReplayBuffer::in_memory(16);
    for k in 0..8 {
        // Actions near the edges too: there the crop is clamped to the map.
        let (row, col) = match k {
            0 => (0, 0),
            1 => (223, 223),
            2 => (0, 60),
            _ => (rng.gen_range(0..224), rng.gen_range(0..224)),
        };
        replay
            .push(Transition {
                state: scene(&mut rng, 224),
                action: GraspAction { rotation: k % 8, row, col },
                reward: (k % 2) as f32,
                next_state: scene(&mut rng, 224),
                done: k % 3 == 0,
            })
            .unwrap();
    }
    let mut crop =
        Agent::new(net.clone(), DqnConfig { learn_crop: true, ..DqnConfig::default() }, geometry, 5).unwrap();
    let mut full = Agent::new(net.clone(), DqnConfig::default(), geometry, 5).unwrap();
    assert!(crop.learn_window().cells < full.learn_window().cells, "the crop is smaller than the map");
    for step in 0..3 {
        let idx: Vec<usize> = (0..4).map(|i| (i * 3 + step) % 8).collect();
        let (a, _) = crop.learn(&replay, &idx, 1e-3).unwrap();
        let (b, _) = full.learn(&replay, &idx, 1e-3).unwrap();
        assert!((a.loss - b.loss).abs() <= 1e-5 * b.loss.abs().max(1.0), "step {step}: loss {} vs {}", a.loss, b.loss);
        assert!((a.mean_q - b.mean_q).abs() <= 1e-5, "step {step}: Q {} vs {}", a.mean_q, b.mean_q);
    }
    let (pa, pb) = (flat_params(crop.online()), flat_params(full.online()));
    let worst = pa.iter().zip(&pb).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
    assert!(worst < 1e-5, "weights after 3 steps differ by {worst}");
    // Batch norm couples every pixel: refused.
    let bn = QNetConfig { batch_norm: true, ..net };
    assert!(Agent::new(bn, DqnConfig { learn_crop: true, ..DqnConfig::default() }, geometry, 5).is_err());
}
