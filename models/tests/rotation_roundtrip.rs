//! Rotation round trip: rotating a heightmap into frame `i` with the pre-processing maps
//! and back with the post-processing maps is exact at the rotation centre and moves
//! nothing by more than 1 cell elsewhere, for all 8 rotations.
//!
//! The round trip runs through the real [`Preprocessor`] and [`Postprocessor`] (stride 1,
//! so the "network output" is the rotated height channel itself).

use hpsg_calib::heightmap::Heightmap;
use hpsg_models::contract::{Normalisation, ROTATIONS};
use hpsg_models::postprocess::Postprocessor;
use hpsg_models::preprocess::Preprocessor;
use hpsg_models::qmaps::QMaps;
use hpsg_models::rotation::RotationFrame;

const S: usize = 224;
const P: usize = 320;

/// Heightmap → pre (8 rotations) → height channel as a stride-1 output → post → back.
/// Returns the round-tripped height (metres) per rotation.
fn round_trip(hm: &Heightmap) -> Vec<Vec<f32>> {
    let frame = RotationFrame::new(S, P).unwrap();
    let norm = Normalisation::VPG;
    let mut pre = Preprocessor::new(frame.clone(), &norm);
    let mut batch = vec![0.0; pre.input_len()];
    pre.process(hm, &mut batch).unwrap();
    let raw: Vec<f32> = (0..ROTATIONS).flat_map(|i| batch[(i * 4 + 3) * P * P..(i * 4 + 4) * P * P].to_vec()).collect();
    let mut post = Postprocessor::new(frame, 1).unwrap();
    let mut q = QMaps::new(S);
    post.run(&raw, &vec![true; S * S], &mut q).unwrap();
    (0..ROTATIONS).map(|i| q.rotation(i).iter().map(|v| v * norm.height_std + norm.height_mean).collect()).collect()
}

fn heightmap(height: impl Fn(usize, usize) -> f32) -> Heightmap {
    let mut hm = Heightmap::new(S);
    hm.valid.fill(true);
    for row in 0..S {
        for col in 0..S {
            hm.height[row * S + col] = height(row, col);
        }
    }
    hm
}

#[test]
fn centre_is_exact_for_every_rotation() {
    // A rough random surface: any interpolation error at the centre would show.
    let hm = heightmap(|r, c| ((r * 7919 + c * 104_729) % 1000) as f32 * 1e-4);
    let frame = RotationFrame::new(S, P).unwrap();
    assert_eq!(frame.cell_to_padded(S / 2, S / 2), (frame.centre(), frame.centre()));
    let centre = (S / 2) * S + S / 2;
    let rt = round_trip(&hm);
    let rt0 = rt[0][centre];
    for (i, img) in rt.iter().enumerate() {
        // Bit-identical across rotations (the same arithmetic on the same single tap) and
        // equal to the original up to the normalise/denormalise float rounding.
        assert_eq!(img[centre].to_bits(), rt0.to_bits(), "rotation {i}");
        assert!(
            (img[centre] - hm.height[centre]).abs() < 1e-6,
            "rotation {i}: {} vs {}",
            img[centre],
            hm.height[centre]
        );
    }
}

#[test]
fn features_move_by_at_most_one_cell() {
    // Isolated single-cell spikes on a grid 8 cells apart (the round trip's support is
    // < 3 cells, so spikes don't interact), at two grid phases to cover more positions,
    // including cells next to the heightmap's border.
    for phase in [0usize, 4] {
        let spike = |r: usize, c: usize| r % 8 == phase && c % 8 == phase;
        let hm = heightmap(|r, c| if spike(r, c) { 0.05 } else { 0.0 });
        let rt = round_trip(&hm);
        for (i, img) in rt.iter().enumerate() {
            let mut worst = 0usize;
            for r0 in (phase..S).step_by(8) {
                for c0 in (phase..S).step_by(8) {
                    // Peak of the round-tripped spike within the 7x7 window around it.
                    let (mut best, mut at) = (f32::MIN, (r0, c0));
                    for r in r0.saturating_sub(3)..(r0 + 4).min(S) {
                        for c in c0.saturating_sub(3)..(c0 + 4).min(S) {
                            if img[r * S + c] > best {
                                best = img[r * S + c];
                                at = (r, c);
                            }
                        }
                    }
                    let d = at.0.abs_diff(r0).max(at.1.abs_diff(c0));
                    worst = worst.max(d);
                    assert!(best > 0.005, "rotation {i}: spike at ({r0}, {c0}) vanished (peak {best})");
                }
            }
            assert!(worst <= 1, "rotation {i}, phase {phase}: a spike moved by {worst} cells");
            if i % 4 == 0 {
                // Quarter turns are exact permutations: nothing moves, nothing blurs.
                assert_eq!(worst, 0);
                for (a, b) in img.iter().zip(&hm.height) {
                    assert!((a - b).abs() < 1e-6);
                }
            }
        }
    }
}

#[test]
fn linear_ramps_come_back_exactly() {
    // Bilinear sampling reproduces affine functions, and the two maps are inverse affine
    // maps, so away from the border (where zero padding enters) a ramp survives the
    // round trip: the round trip's centre of mass is the cell itself, to float precision.
    for name in ["x", "y"] {
        let hm = heightmap(|r, c| if name == "x" { c as f32 * 1e-3 } else { r as f32 * 1e-3 });
        let rt = round_trip(&hm);
        for (i, img) in rt.iter().enumerate() {
            let mut worst = 0.0f32;
            for r in 3..S - 3 {
                for c in 3..S - 3 {
                    worst = worst.max((img[r * S + c] - hm.height[r * S + c]).abs() / 1e-3);
                }
            }
            assert!(worst < 0.01, "ramp {name}, rotation {i}: off by {worst} cells");
        }
    }
}

#[test]
fn coordinate_maps_round_trip_within_one_cell() {
    // Continuous post map, rounded to the rotated pixel grid, then the pre map back.
    let frame = RotationFrame::new(S, P).unwrap();
    for i in 0..ROTATIONS {
        let mut worst = 0.0f64;
        for row in 0..S {
            for col in 0..S {
                let (px, py) = frame.cell_to_padded(row, col);
                let (qx, qy) = frame.padded_to_rotated(i, px, py);
                assert!((0.0..(P - 1) as f64).contains(&qx) && (0.0..(P - 1) as f64).contains(&qy), "inside the frame");
                let (bx, by) = frame.rotated_to_padded(i, qx.round(), qy.round());
                let d = ((bx - px).powi(2) + (by - py).powi(2)).sqrt();
                if (row, col) == (S / 2, S / 2) {
                    assert_eq!((bx, by), (px, py), "rotation {i}: the centre is exact");
                }
                worst = worst.max(d);
            }
        }
        assert!(worst <= std::f64::consts::FRAC_1_SQRT_2 + 1e-9, "rotation {i}: {worst}");
    }
}
