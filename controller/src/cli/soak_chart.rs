//! The picture of `hpsg bench soak` (`soak.png`): resident memory, open file descriptors
//! and iceoryx2 segments over time, and frame-to-grasp latency per attempt; the warm-up is
//! shaded. Drawn with plotters through [`crate::cli::chart`].

use crate::cli::chart::{Area, FONT, write_png};
use crate::cli::soak::{AttemptLatency, Sample};
use plotters::prelude::*;
use std::path::Path;

const SIZE_PX: (u32, u32) = (1200, 800);
const CONTROLLER: RGBColor = RGBColor(200, 80, 30);
const TWIN: RGBColor = RGBColor(40, 90, 170);

type Series<'a> = (&'a str, RGBColor, Vec<(f64, f64)>);

/// Writes the soak chart to `path`.
pub fn write_chart(
    path: &Path,
    samples: &[Sample],
    latencies: &[AttemptLatency],
    warm_up_s: f64,
) -> anyhow::Result<()> {
    let series = |get: fn(&Sample) -> Option<u64>, scale: f64| -> Vec<(f64, f64)> {
        samples.iter().filter_map(|s| get(s).map(|v| (s.t_s, v as f64 * scale))).collect()
    };
    let rss = vec![
        ("controller", CONTROLLER, series(|s| s.controller_rss_kib, 1.0 / 1024.0)),
        ("twin", TWIN, series(|s| s.twin_rss_kib, 1.0 / 1024.0)),
    ];
    let fds = vec![
        ("controller", CONTROLLER, series(|s| s.controller_fds, 1.0)),
        ("twin", TWIN, series(|s| s.twin_fds, 1.0)),
    ];
    let shm = vec![("host-wide", RGBColor(60, 140, 60), series(|s| Some(s.shm_segments), 1.0))];
    let lat = vec![(
        "frame → grasp",
        RGBColor(120, 60, 160),
        latencies.iter().map(|l| (l.attempt as f64, l.frame_to_grasp_ms)).collect::<Vec<_>>(),
    )];
    write_png(path, SIZE_PX, |area| {
        area.fill(&WHITE)?;
        let panels = area.split_evenly((2, 2));
        panel(&panels[0], "resident memory (MiB)", "s", &rss, Some(warm_up_s))?;
        panel(&panels[1], "open file descriptors", "s", &fds, Some(warm_up_s))?;
        panel(&panels[2], "iceoryx2 shared-memory segments", "s", &shm, Some(warm_up_s))?;
        panel(&panels[3], "frame-to-grasp latency (ms)", "attempt", &lat, None)?;
        area.present()?;
        Ok(())
    })
}

fn panel(
    area: &Area<'_>,
    title: &str,
    x_desc: &str,
    series: &[Series<'_>],
    warm_up_s: Option<f64>,
) -> Result<(), Box<dyn std::error::Error>> {
    let points = series.iter().flat_map(|s| s.2.iter());
    let (x_max, y_min, y_max) =
        points.fold((1.0f64, f64::MAX, f64::MIN), |(x, lo, hi), &(px, py)| (x.max(px), lo.min(py), hi.max(py)));
    let (y_min, y_max) = if y_min > y_max { (0.0, 1.0) } else { (y_min, y_max) };
    let pad = ((y_max - y_min) * 0.1).max(1.0);
    let mut chart = ChartBuilder::on(area)
        .caption(title, (FONT, 18))
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..x_max, (y_min - pad).max(0.0)..y_max + pad)?;
    chart.configure_mesh().x_desc(x_desc).label_style((FONT, 13)).draw()?;
    if let Some(w) = warm_up_s {
        chart.draw_series(std::iter::once(Rectangle::new(
            [(0.0, (y_min - pad).max(0.0)), (w.min(x_max), y_max + pad)],
            RGBColor(220, 220, 220).mix(0.5).filled(),
        )))?;
    }
    for (name, colour, pts) in series {
        let colour = *colour;
        chart
            .draw_series(LineSeries::new(pts.iter().copied(), colour.stroke_width(2)))?
            .label(*name)
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 16, y)], colour.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .label_font((FONT, 13))
        .background_style(WHITE.mix(0.9))
        .border_style(BLACK)
        .draw()?;
    Ok(())
}
