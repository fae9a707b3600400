//! Synthetic heightmaps: toy blocks on a table, deterministic from a seed.
//!
//! Used by the parity test, the benches and `hpsg model run` without a camera, until
//! heightmaps from the MuJoCo cell are available. The scene mimics the paper's training
//! setting (10 toy blocks): rectangular blocks of 2.4–5 cm with random yaw, heights
//! 2.5–5 cm (overlaps keep the higher block, like a stack seen from above), a
//! grey-brown table at height 0 with a little colour noise, and a few patches without
//! valid depth (as behind tall objects), which must come out masked.

use hpsg_calib::heightmap::Heightmap;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const PALETTE: [[u8; 3]; 6] =
    [[200, 40, 40], [40, 160, 60], [40, 70, 200], [230, 200, 40], [230, 120, 30], [150, 60, 170]];

/// A `size x size` heightmap with `blocks` toy blocks, fully determined by `seed`.
pub fn blocks_heightmap(size: usize, blocks: usize, seed: u64) -> Heightmap {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut hm = Heightmap::new(size);
    for i in 0..size * size {
        let n: i16 = rng.gen_range(-6..=6);
        for (c, base) in hm.color[3 * i..3 * i + 3].iter_mut().zip([120i16, 105, 90]) {
            *c = (base + n).clamp(0, 255) as u8;
        }
        hm.valid[i] = true;
    }
    let s = size as f64;
    for b in 0..blocks {
        let (cx, cy) = (rng.gen_range(0.1 * s..0.9 * s), rng.gen_range(0.1 * s..0.9 * s));
        let (hw, hh): (f64, f64) = (rng.gen_range(6.0..12.5), rng.gen_range(6.0..12.5));
        let yaw: f64 = rng.gen_range(0.0..std::f64::consts::PI);
        let height: f32 = rng.gen_range(0.025..0.05);
        let color = PALETTE[b % PALETTE.len()];
        let (sin, cos) = yaw.sin_cos();
        let reach = (hw.max(hh) * std::f64::consts::SQRT_2).ceil() as i64 + 1;
        for row in (cy as i64 - reach).max(0)..(cy as i64 + reach).min(size as i64) {
            for col in (cx as i64 - reach).max(0)..(cx as i64 + reach).min(size as i64) {
                let (dx, dy) = (col as f64 - cx, row as f64 - cy);
                let (u, v) = (cos * dx + sin * dy, -sin * dx + cos * dy);
                let i = row as usize * size + col as usize;
                if u.abs() <= hw && v.abs() <= hh && height > hm.height[i] {
                    hm.height[i] = height;
                    hm.color[3 * i..3 * i + 3].copy_from_slice(&color);
                }
            }
        }
    }
    // Two small patches without valid depth (height and colour 0, as the projection leaves them).
    for _ in 0..2 {
        let (r0, c0) =
            (rng.gen_range(0..size.saturating_sub(6).max(1)), rng.gen_range(0..size.saturating_sub(6).max(1)));
        for row in r0..(r0 + 6).min(size) {
            for col in c0..(c0 + 6).min(size) {
                let i = row * size + col;
                hm.valid[i] = false;
                hm.height[i] = 0.0;
                hm.color[3 * i..3 * i + 3].fill(0);
            }
        }
    }
    hm
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn deterministic_scene_with_blocks_and_holes() {
        let a = blocks_heightmap(224, 10, 3);
        assert_eq!(a, blocks_heightmap(224, 10, 3));
        assert_ne!(a, blocks_heightmap(224, 10, 4));
        let raised = a.height.iter().filter(|&&h| h > 0.02).count();
        assert!(raised > 10 * 100, "blocks cover cells: {raised}");
        assert!(a.valid.iter().any(|v| !v));
        assert!(a.height.iter().all(|h| h.is_finite() && *h >= 0.0));
    }
}
