//! Training curves as a PNG (`curves.png` in the run directory), redrawn at every
//! checkpoint: three stacked panels sharing the step axis, each a moving average over
//! `window` steps, auto-scaled to its own range (no text: the numbers are in
//! metrics.jsonl, this is for a glance).
//!
//! 1. loss (Huber TD, steps that learned), red;
//! 2. grasp success rate, green;
//! 3. reward, blue, with ε as a grey line on the same (0..1 clamped) scale.

use std::path::Path;

use crate::error::TrainError;
use crate::run::StepMetrics;

const W: usize = 800;
const PANEL_H: usize = 160;
const GAP: usize = 8;

/// Moving average of `(step, value)` points over `window` points.
fn smooth(points: &[(u64, f64)], window: usize) -> Vec<(u64, f64)> {
    let w = window.max(1);
    let mut out = Vec::with_capacity(points.len());
    let mut sum = 0.0;
    for (i, &(s, v)) in points.iter().enumerate() {
        sum += v;
        if i >= w {
            sum -= points[i - w].1;
        }
        out.push((s, sum / (i + 1).min(w) as f64));
    }
    out
}

struct Canvas {
    px: Vec<u8>,
    h: usize,
}

impl Canvas {
    fn set(&mut self, x: usize, y: usize, c: [u8; 3]) {
        if x < W && y < self.h {
            let i = 3 * (y * W + x);
            self.px[i..i + 3].copy_from_slice(&c);
        }
    }

    /// Polyline of `pts` in panel `panel`, x over `[0, max_step]`, y over `[lo, hi]`.
    fn plot(&mut self, panel: usize, pts: &[(u64, f64)], max_step: u64, (lo, hi): (f64, f64), c: [u8; 3]) {
        let top = panel * (PANEL_H + GAP);
        let span = if hi > lo { hi - lo } else { 1.0 };
        let to_xy = |&(s, v): &(u64, f64)| {
            let x = (s as f64 / max_step.max(1) as f64 * (W - 1) as f64).round() as i64;
            let y = top as f64 + (1.0 - ((v - lo) / span).clamp(0.0, 1.0)) * (PANEL_H - 1) as f64;
            (x, y.round() as i64)
        };
        let mut prev: Option<(i64, i64)> = None;
        for p in pts.iter().filter(|p| p.1.is_finite()) {
            let (x, y) = to_xy(p);
            let (x0, y0) = prev.unwrap_or((x, y));
            // Bresenham-free: sample the segment densely enough for 1 px steps.
            let n = (x - x0).abs().max((y - y0).abs()).max(1);
            for k in 0..=n {
                let xi = x0 + (x - x0) * k / n;
                let yi = y0 + (y - y0) * k / n;
                if xi >= 0 && yi >= 0 {
                    self.set(xi as usize, yi as usize, c);
                }
            }
            prev = Some((x, y));
        }
    }
}

fn range(pts: &[(u64, f64)]) -> (f64, f64) {
    let vals = pts.iter().map(|p| p.1).filter(|v| v.is_finite());
    let lo = vals.clone().fold(f64::INFINITY, f64::min);
    let hi = vals.fold(f64::NEG_INFINITY, f64::max);
    if lo.is_finite() { (lo, hi) } else { (0.0, 1.0) }
}

/// Draws the curves of `metrics` into `path`.
pub fn write_curves(metrics: &[StepMetrics], window: usize, path: &Path) -> Result<(), TrainError> {
    let h = 3 * PANEL_H + 2 * GAP;
    let mut c = Canvas { px: vec![255; 3 * W * h], h };
    for y in [PANEL_H, 2 * PANEL_H + GAP] {
        for g in 0..GAP {
            for x in 0..W {
                c.set(x, y + g, [220, 220, 220]);
            }
        }
    }
    let max_step = metrics.last().map_or(1, |m| m.step.max(1));
    let loss: Vec<_> = metrics.iter().filter_map(|m| m.loss.map(|l| (m.step, f64::from(l)))).collect();
    let loss = smooth(&loss, window);
    c.plot(0, &loss, max_step, range(&loss), [200, 30, 30]);
    let success: Vec<_> = metrics.iter().map(|m| (m.step, f64::from(u8::from(m.success)))).collect();
    c.plot(1, &smooth(&success, window), max_step, (0.0, 1.0), [30, 150, 50]);
    let eps: Vec<_> = metrics.iter().map(|m| (m.step, m.epsilon)).collect();
    c.plot(2, &eps, max_step, (0.0, 1.0), [150, 150, 150]);
    let reward: Vec<_> = metrics.iter().map(|m| (m.step, f64::from(m.reward))).collect();
    c.plot(2, &smooth(&reward, window), max_step, (0.0, 1.0), [40, 70, 200]);

    let file = std::fs::File::create(path).map_err(|e| TrainError::io(path, e))?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), W as u32, h as u32);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let io = |e: png::EncodingError| TrainError::io(path, std::io::Error::other(e.to_string()));
    let mut w = enc.write_header().map_err(io)?;
    w.write_image_data(&c.px).map_err(io)?;
    w.finish().map_err(io)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn smoothing_and_png() {
        let s = smooth(&[(0, 1.0), (1, 3.0), (2, 5.0)], 2);
        assert_eq!(s, vec![(0, 1.0), (1, 2.0), (2, 4.0)]);
        let m: Vec<StepMetrics> = (0..30)
            .map(|i| StepMetrics {
                step: i,
                episode: 0,
                loss: (i > 3).then_some(1.0 / (i as f32)),
                reward: (i % 3 == 0) as u8 as f32,
                success: i % 3 == 0,
                collision: false,
                epsilon: 0.5,
                lr: 1e-4,
                explored: false,
                env_s: 0.0,
                learn_s: 0.0,
            })
            .collect();
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("c.png");
        write_curves(&m, 5, &p).unwrap();
        assert!(std::fs::read(&p).unwrap().starts_with(b"\x89PNG"));
        write_curves(&[], 5, &p).unwrap();
    }
}
