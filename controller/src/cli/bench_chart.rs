//! The picture of `hpsg bench compare`: p50 and p99 per stage, Rust beside Python, on a
//! logarithmic millisecond axis (`compare.png`).
//!
//! Drawn with plotters into an RGB buffer and encoded with `png`; text is rasterised with
//! `ab_glyph` from the Noto Sans bytes of the `notosans` crate, registered once per
//! process, so no system font is involved.

use crate::cli::bench_compare::{CompareRow, Percentiles};
use anyhow::{Context, anyhow};
use plotters::backend::RGBPixel;
use plotters::prelude::*;
use plotters::style::FontStyle;
use std::path::Path;

const SIZE_PX: (u32, u32) = (1100, 560);
const FONT: &str = "sans-serif";

fn ensure_font() -> anyhow::Result<()> {
    static REGISTERED: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    let ok = *REGISTERED
        .get_or_init(|| plotters::style::register_font(FONT, FontStyle::Normal, notosans::REGULAR_TTF).is_ok());
    if ok { Ok(()) } else { Err(anyhow!("the embedded Noto Sans font does not parse")) }
}

/// Writes the chart of `rows` (stages with numbers on both sides) to `path`.
pub fn write_chart(path: &Path, rows: &[CompareRow]) -> anyhow::Result<()> {
    ensure_font()?;
    let rows: Vec<&CompareRow> = rows.iter().filter(|r| r.rust.is_some() && r.python.is_some()).collect();
    let (w, h) = SIZE_PX;
    let mut rgb = vec![0u8; 3 * w as usize * h as usize];
    {
        let backend =
            BitMapBackend::<RGBPixel>::with_buffer_and_format(&mut rgb, (w, h)).map_err(|e| anyhow!("{e}"))?;
        draw(&backend.into_drawing_area(), &rows).map_err(|e| anyhow!("{e}"))?;
    }
    let file = std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), w, h);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let mut writer = enc.write_header()?;
    writer.write_image_data(&rgb)?;
    writer.finish()?;
    Ok(())
}

type Area<'a> = DrawingArea<BitMapBackend<'a, RGBPixel>, plotters::coord::Shift>;

fn draw(area: &Area<'_>, rows: &[&CompareRow]) -> Result<(), Box<dyn std::error::Error>> {
    area.fill(&WHITE)?;
    let values = rows.iter().flat_map(|r| [r.rust, r.python]).flatten().flat_map(|p: Percentiles| [p.p50_ms, p.p99_ms]);
    let (lo, hi) = values.fold((f64::MAX, f64::MIN), |(lo, hi), v| (lo.min(v), hi.max(v)));
    let (lo, hi) = ((lo / 2.0).max(1e-3), hi * 2.0);
    let n = rows.len().max(1);
    let mut chart = ChartBuilder::on(area)
        .caption("Perception per stage: Rust loop vs VPG-style Python (p50 solid, p99 light)", (FONT, 20))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(0.0..n as f64, (lo..hi).log_scale())?;
    let labels: Vec<&str> = rows.iter().map(|r| r.stage).collect();
    chart
        .configure_mesh()
        .disable_x_mesh()
        .x_labels(n * 2 + 1)
        .x_label_formatter(&|x| {
            let i = x.floor() as usize;
            if (x - i as f64 - 0.5).abs() < 0.01 {
                labels.get(i).map_or(String::new(), |s| (*s).to_owned())
            } else {
                String::new()
            }
        })
        .y_desc("ms (log)")
        .label_style((FONT, 14))
        .draw()?;
    let rust = RGBColor(200, 80, 30);
    let python = RGBColor(40, 90, 170);
    for (i, r) in rows.iter().enumerate() {
        let x = i as f64;
        for (k, (p, colour)) in [(r.rust, rust), (r.python, python)].into_iter().enumerate() {
            let Some(p) = p else { continue };
            let x0 = x + 0.12 + k as f64 * 0.38;
            chart.draw_series(std::iter::once(Rectangle::new(
                [(x0, lo), (x0 + 0.34, p.p99_ms)],
                colour.mix(0.35).filled(),
            )))?;
            chart.draw_series(std::iter::once(Rectangle::new(
                [(x0 + 0.06, lo), (x0 + 0.28, p.p50_ms)],
                colour.filled(),
            )))?;
        }
    }
    for (name, colour) in [("Rust (hpsg)", rust), ("Python (numpy + OpenCV + onnxruntime)", python)] {
        chart
            .draw_series(std::iter::empty::<Rectangle<(f64, f64)>>())?
            .label(name)
            .legend(move |(x, y)| Rectangle::new([(x, y - 6), (x + 14, y + 6)], colour.filled()));
    }
    chart
        .configure_series_labels()
        .label_font((FONT, 14))
        .background_style(WHITE.mix(0.9))
        .border_style(BLACK)
        .draw()?;
    area.present()?;
    Ok(())
}
