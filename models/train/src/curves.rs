//! Training curves as a PNG (`curves.png` in the run directory), redrawn at every
//! checkpoint: three stacked panels sharing the step axis, each a moving average over
//! `window` steps, auto-scaled to its own range (no text: the numbers are in
//! metrics.jsonl, this is for a glance).
//!
//! 1. loss (Huber TD, steps that learned), red;
//! 2. grasp success rate, green;
//! 3. reward, blue, with ε as a grey line on the same (0..1 clamped) scale.
//!
//! [`write_curves_svg`] draws the same panels with axes, tick labels and titles, plus the
//! greedy evaluations of `eval.jsonl` as points on the success panel (`curves.svg`, for
//! reports and browsers).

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

/// One SVG panel: title, y ticks at lo/mid/hi, x ticks every quarter, polylines and points.
struct SvgPanel<'a> {
    title: &'a str,
    range: (f64, f64),
    lines: Vec<(Vec<(u64, f64)>, &'a str)>,
    points: Vec<(u64, f64)>,
}

/// The curves with axes and labels as SVG; `evals` are `(step, grasp success)` of the
/// greedy evaluations.
pub fn write_curves_svg(
    metrics: &[StepMetrics],
    evals: &[(u64, f64)],
    window: usize,
    path: &Path,
) -> Result<(), TrainError> {
    use std::fmt::Write as _;
    let max_step = metrics.last().map_or(1, |m| m.step.max(1)).max(evals.last().map_or(1, |e| e.0));
    let loss: Vec<_> = metrics.iter().filter_map(|m| m.loss.map(|l| (m.step, f64::from(l)))).collect();
    let loss = smooth(&loss, window);
    let success: Vec<_> = metrics.iter().map(|m| (m.step, f64::from(u8::from(m.success)))).collect();
    let reward: Vec<_> = metrics.iter().map(|m| (m.step, f64::from(m.reward))).collect();
    let reward = smooth(&reward, window);
    let eps: Vec<_> = metrics.iter().map(|m| (m.step, m.epsilon)).collect();
    let (rlo, rhi) = range(&reward);
    let panels = [
        SvgPanel {
            title: &format!("Huber TD loss ({window}-step mean)"),
            range: range(&loss),
            lines: vec![(loss.clone(), "#c81e1e")],
            points: vec![],
        },
        SvgPanel {
            title: &format!("grasp success: training ({window}-step mean, line) and greedy evaluations (dots)"),
            range: (0.0, 1.0),
            lines: vec![(smooth(&success, window), "#1e9632")],
            points: evals.to_vec(),
        },
        SvgPanel {
            title: &format!("reward ({window}-step mean, blue) and exploration ε (grey)"),
            range: (rlo.min(0.0), rhi.max(1.0)),
            lines: vec![(eps, "#969696"), (reward, "#2846c8")],
            points: vec![],
        },
    ];
    let (w, ph, left, top, gap) = (820.0, 170.0, 60.0, 24.0, 46.0);
    let plot_w = w - left - 20.0;
    let height = top + 3.0 * (ph + gap);
    let mut svg = String::new();
    let _ = write!(
        svg,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{height}" font-family="sans-serif" font-size="11">"#
    );
    svg.push_str(r#"<rect width="100%" height="100%" fill="white"/>"#);
    for (k, p) in panels.iter().enumerate() {
        let y0 = top + k as f64 * (ph + gap);
        let (lo, hi) = p.range;
        let span = if hi > lo { hi - lo } else { 1.0 };
        let x = |s: u64| left + s as f64 / max_step as f64 * plot_w;
        let y = |v: f64| y0 + (1.0 - ((v - lo) / span).clamp(0.0, 1.0)) * ph;
        let _ =
            write!(svg, r#"<text x="{left}" y="{}" font-size="12" font-weight="bold">{}</text>"#, y0 - 6.0, p.title);
        let _ =
            write!(svg, r##"<rect x="{left}" y="{y0}" width="{plot_w}" height="{ph}" fill="none" stroke="#888"/>"##);
        for v in [lo, lo + span / 2.0, hi] {
            let _ = write!(
                svg,
                r##"<line x1="{left}" x2="{}" y1="{yy}" y2="{yy}" stroke="#eee"/><text x="{}" y="{}" text-anchor="end">{v:.3}</text>"##,
                left + plot_w,
                left - 4.0,
                y(v) + 4.0,
                yy = y(v)
            );
        }
        for q in 0..=4 {
            let s = max_step * q / 4;
            let _ = write!(svg, r#"<text x="{}" y="{}" text-anchor="middle">{s}</text>"#, x(s), y0 + ph + 14.0);
        }
        for (pts, colour) in &p.lines {
            let coords: Vec<String> =
                pts.iter().filter(|p| p.1.is_finite()).map(|&(s, v)| format!("{:.1},{:.1}", x(s), y(v))).collect();
            let _ = write!(
                svg,
                r#"<polyline fill="none" stroke="{colour}" stroke-width="1.2" points="{}"/>"#,
                coords.join(" ")
            );
        }
        for &(s, v) in &p.points {
            let _ = write!(
                svg,
                r##"<circle cx="{:.1}" cy="{:.1}" r="4" fill="#0b5d1e"><title>step {s}: {:.1} %</title></circle>"##,
                x(s),
                y(v),
                100.0 * v
            );
        }
    }
    let _ = write!(
        svg,
        r#"<text x="{}" y="{}" text-anchor="middle">env step</text></svg>"#,
        left + plot_w / 2.0,
        height - 6.0
    );
    std::fs::write(path, svg).map_err(|e| TrainError::io(path, e))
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
        let svg = dir.path().join("c.svg");
        write_curves_svg(&m, &[(10, 0.25), (20, 0.5)], 5, &svg).unwrap();
        let text = std::fs::read_to_string(&svg).unwrap();
        assert!(text.starts_with("<svg") && text.ends_with("</svg>"));
        assert_eq!(text.matches("<polyline").count(), 4, "loss, success, epsilon, reward");
        assert!(text.contains("step 20: 50.0 %") && text.contains("Huber TD loss"));
        write_curves_svg(&[], &[], 5, &svg).unwrap();
    }
}
