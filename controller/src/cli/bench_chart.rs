//! The picture of `hpsg bench compare`: p50 and p99 per stage, Rust beside Python, on a
//! logarithmic millisecond axis (`compare.png`).
//!
//! Drawn with plotters through [`crate::cli::chart`].

use crate::cli::bench_compare::{CompareRow, Percentiles};
use crate::cli::chart::{Area, FONT, write_png};
use plotters::prelude::*;
use std::path::Path;

const SIZE_PX: (u32, u32) = (1100, 560);

/// Writes the chart of `rows` (stages with numbers on both sides) to `path`.
pub fn write_chart(path: &Path, rows: &[CompareRow]) -> anyhow::Result<()> {
    let rows: Vec<&CompareRow> = rows.iter().filter(|r| r.rust.is_some() && r.python.is_some()).collect();
    write_png(path, SIZE_PX, |area| draw(area, &rows))
}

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
