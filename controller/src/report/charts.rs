//! The report's SVG charts: per-stage latency bars (linear or log axis) and the
//! frame-to-grasp time per attempt.

use super::*;

/// An axis: linear from 0, or logarithmic over whole decades.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Scale {
    Linear { hi: f64, step: f64 },
    Log { lo_exp: i32, hi_exp: i32 },
}

/// 1, 2 or 5 times a power of ten, at least `x`.
pub(super) fn nice_step(x: f64) -> f64 {
    if !(x.is_finite() && x > 0.0) {
        return 1.0;
    }
    let e = 10f64.powf(x.log10().floor());
    let f = x / e;
    let n = if f <= 1.0 {
        1.0
    } else if f <= 2.0 {
        2.0
    } else if f <= 5.0 {
        5.0
    } else {
        10.0
    };
    n * e
}

impl Scale {
    /// Linear from 0 to about `max` in ~5 steps.
    fn linear(max: f64) -> Self {
        let max = if max.is_finite() && max > 0.0 { max } else { 1.0 };
        let step = nice_step(max / 5.0);
        Scale::Linear { hi: (max / step).ceil().max(1.0) * step, step }
    }

    /// Logarithmic when positive values span more than `50x`, else linear.
    pub(super) fn for_range(min_pos: f64, max: f64) -> Self {
        if min_pos > 0.0 && max.is_finite() && max / min_pos > 50.0 {
            let lo_exp = min_pos.log10().floor() as i32;
            let hi_exp = (max.log10().ceil() as i32).max(lo_exp + 1);
            Scale::Log { lo_exp, hi_exp }
        } else {
            Scale::linear(max)
        }
    }

    /// Position of `v` in [0, 1].
    pub(super) fn frac(self, v: f64) -> f64 {
        if !v.is_finite() {
            return 0.0;
        }
        let f = match self {
            Scale::Linear { hi, .. } => v / hi,
            Scale::Log { lo_exp, hi_exp } => {
                if v <= 0.0 {
                    0.0
                } else {
                    (v.log10() - f64::from(lo_exp)) / f64::from(hi_exp - lo_exp)
                }
            }
        };
        f.clamp(0.0, 1.0)
    }

    /// Tick values and their labels.
    pub(super) fn ticks(self) -> Vec<(f64, String)> {
        match self {
            Scale::Linear { hi, step } => {
                let n = ((hi / step).round() as usize).min(20);
                (0..=n)
                    .map(|k| {
                        let v = k as f64 * step;
                        let decimals = if step >= 1.0 { 0 } else { (-step.log10().floor()) as usize };
                        (v, format!("{v:.decimals$}"))
                    })
                    .collect()
            }
            Scale::Log { lo_exp, hi_exp } => (lo_exp..=hi_exp)
                .map(|e| {
                    let v = 10f64.powi(e);
                    let decimals = if e < 0 { (-e) as usize } else { 0 };
                    (v, format!("{v:.decimals$}"))
                })
                .collect(),
        }
    }

    fn is_log(self) -> bool {
        matches!(self, Scale::Log { .. })
    }
}

/// Horizontal grouped bars: p50, p99 and max per stage (ms).
pub(super) fn stage_bar_chart(h: &mut String, stages: &[StageSummary]) -> fmt::Result {
    let values =
        || stages.iter().filter(|s| s.count > 0).flat_map(|s| [s.p50_ms, s.p99_ms, s.max_ms]).filter(|v| v.is_finite());
    let max = values().fold(0.0f64, f64::max);
    let min_pos = values().filter(|v| *v > 0.0).fold(f64::INFINITY, f64::min);
    if max <= 0.0 {
        return writeln!(h, "<p class=\"note\">No stage has latency samples yet.</p>");
    }
    let scale = Scale::for_range(min_pos, max);
    let (label_w, plot_w, value_w) = (130.0, 560.0, 70.0);
    let (bar_h, group_gap, top, bottom) = (9.0, 10.0, 10.0, 34.0);
    let group_h = 3.0 * bar_h + group_gap;
    let width = label_w + plot_w + value_w;
    let height = top + group_h * stages.len() as f64 + bottom;
    let axis = if scale.is_log() { "log scale" } else { "linear scale" };
    writeln!(
        h,
        "<p class=\"legend\">Stage latency, ms ({axis}):<span style=\"background:{}\"></span>p50\
         <span style=\"background:{}\"></span>p99<span style=\"background:{}\"></span>max</p>",
        BAR_COLOURS[0], BAR_COLOURS[1], BAR_COLOURS[2]
    )?;
    writeln!(
        h,
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{width}\" height=\"{height}\" viewBox=\"0 0 {width} {height}\" \
         role=\"img\" aria-label=\"p50, p99 and max latency per stage in milliseconds\">\n\
         <title>Stage latency (ms): p50, p99, max</title>"
    )?;
    let plot_bottom = height - bottom;
    for (v, label) in scale.ticks() {
        let x = label_w + scale.frac(v) * plot_w;
        writeln!(
            h,
            "<line x1=\"{x:.1}\" y1=\"{top}\" x2=\"{x:.1}\" y2=\"{plot_bottom}\" stroke=\"#e5e5e5\"/>\
             <text x=\"{x:.1}\" y=\"{:.1}\" text-anchor=\"middle\">{}</text>",
            plot_bottom + 16.0,
            html_escape(&label)
        )?;
    }
    writeln!(
        h,
        "<text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\">ms</text>",
        label_w + plot_w / 2.0,
        plot_bottom + 30.0
    )?;
    for (i, st) in stages.iter().enumerate() {
        let y0 = top + i as f64 * group_h;
        writeln!(
            h,
            "<text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"end\">{}</text>",
            label_w - 8.0,
            y0 + 1.5 * bar_h + 4.0,
            html_escape(st.stage.name())
        )?;
        if st.count == 0 {
            writeln!(
                h,
                "<text x=\"{:.1}\" y=\"{:.1}\" fill=\"#888\">no samples</text>",
                label_w + 4.0,
                y0 + 1.5 * bar_h + 4.0
            )?;
            continue;
        }
        for (k, (name, v)) in [("p50", st.p50_ms), ("p99", st.p99_ms), ("max", st.max_ms)].into_iter().enumerate() {
            let y = y0 + k as f64 * bar_h;
            let mut w = scale.frac(v) * plot_w;
            if v.is_finite() && v > 0.0 {
                w = w.max(1.0);
            }
            writeln!(
                h,
                "<rect x=\"{label_w}\" y=\"{y:.1}\" width=\"{w:.1}\" height=\"{:.1}\" fill=\"{}\">\
                 <title>{} {name}: {} ms</title></rect>\
                 <text x=\"{:.1}\" y=\"{:.1}\" font-size=\"10\">{}</text>",
                bar_h - 1.0,
                BAR_COLOURS[k],
                html_escape(st.stage.name()),
                fmt_ms(v),
                label_w + w + 4.0,
                y + bar_h - 1.5,
                fmt_ms(v)
            )?;
        }
    }
    writeln!(h, "<line x1=\"{label_w}\" y1=\"{top}\" x2=\"{label_w}\" y2=\"{plot_bottom}\" stroke=\"#555\"/>\n</svg>")
}

/// Line plot of each attempt's `frame_to_grasp` time over the run (attempts that were
/// perceived and planned), with the run's p50 and p99 as dashed lines.
pub(super) fn frame_to_grasp_plot(h: &mut String, attempts: &[AttemptRecord], stages: &[StageSummary]) -> fmt::Result {
    let idx = Stage::FrameToGrasp.index();
    let points: Vec<(&AttemptRecord, f64)> = attempts
        .iter()
        .filter(|a| is_attempt(a))
        .filter_map(|a| a.stage_ms.as_ref().and_then(|ms| ms.get(idx)).map(|v| (a, *v)))
        .filter(|(_, v)| v.is_finite() && *v >= 0.0)
        .collect();
    writeln!(h, "<h3>Frame to grasp, per attempt</h3>")?;
    if points.is_empty() {
        return writeln!(h, "<p class=\"note\">No attempt was planned: nothing to plot.</p>");
    }
    let summary = stages.iter().find(|s| s.stage == Stage::FrameToGrasp && s.count > 0);
    let refs: Vec<(&str, f64)> = summary
        .map(|s| vec![("p50", s.p50_ms), ("p99", s.p99_ms)])
        .unwrap_or_default()
        .into_iter()
        .filter(|(_, v)| v.is_finite() && *v > 0.0)
        .collect();
    let max = points.iter().map(|(_, v)| *v).chain(refs.iter().map(|(_, v)| *v)).fold(0.0f64, f64::max);
    let scale = Scale::linear(max);
    let (left, right, top, bottom) = (60.0, 50.0, 12.0, 42.0);
    let (width, height) = (760.0, 280.0);
    let (pw, ph) = (width - left - right, height - top - bottom);
    let n = points.len();
    let x_of = |i: usize| if n == 1 { left + pw / 2.0 } else { left + pw * i as f64 / (n - 1) as f64 };
    let y_of = |v: f64| top + ph * (1.0 - scale.frac(v));
    writeln!(
        h,
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{width}\" height=\"{height}\" viewBox=\"0 0 {width} {height}\" \
         role=\"img\" aria-label=\"frame-to-grasp latency per attempt in milliseconds\">\n\
         <title>Frame to grasp (ms) per planned attempt</title>"
    )?;
    for (v, label) in scale.ticks() {
        let y = y_of(v);
        writeln!(
            h,
            "<line x1=\"{left}\" y1=\"{y:.1}\" x2=\"{:.1}\" y2=\"{y:.1}\" stroke=\"#e5e5e5\"/>\
             <text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"end\">{}</text>",
            left + pw,
            left - 6.0,
            y + 4.0,
            html_escape(&label)
        )?;
    }
    // x ticks: about 8, at whole attempt indices (1-based, in run order).
    let x_step = nice_step(n as f64 / 8.0).max(1.0) as usize;
    for i in (0..n).filter(|i| (i + 1) % x_step == 0 || *i == 0) {
        writeln!(h, "<text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\">{}</text>", x_of(i), top + ph + 16.0, i + 1)?;
    }
    writeln!(
        h,
        "<text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\">planned attempt (run order)</text>\
         <text x=\"14\" y=\"{:.1}\" text-anchor=\"middle\" transform=\"rotate(-90 14 {:.1})\">ms</text>",
        left + pw / 2.0,
        height - 6.0,
        top + ph / 2.0,
        top + ph / 2.0
    )?;
    for (name, v) in &refs {
        let y = y_of(*v);
        writeln!(
            h,
            "<line x1=\"{left}\" y1=\"{y:.1}\" x2=\"{:.1}\" y2=\"{y:.1}\" stroke=\"#999\" stroke-dasharray=\"4 3\"/>\
             <text x=\"{:.1}\" y=\"{:.1}\" font-size=\"10\">{name} {}</text>",
            left + pw,
            left + pw + 4.0,
            y + 3.0,
            fmt_ms(*v)
        )?;
    }
    write!(h, "<polyline fill=\"none\" stroke=\"{}\" stroke-width=\"1.5\" points=\"", BAR_COLOURS[0])?;
    for (i, (_, v)) in points.iter().enumerate() {
        write!(h, "{:.1},{:.1} ", x_of(i), y_of(*v))?;
    }
    writeln!(h, "\"/>")?;
    // Dots with a tooltip each, while there are few enough to be useful.
    if n <= 1000 {
        for (i, (a, v)) in points.iter().enumerate() {
            writeln!(
                h,
                "<circle cx=\"{:.1}\" cy=\"{:.1}\" r=\"2.5\" fill=\"{}\"><title>episode {} attempt {}: {} ms</title></circle>",
                x_of(i),
                y_of(*v),
                BAR_COLOURS[0],
                a.episode,
                a.attempt,
                fmt_ms(*v)
            )?;
        }
    }
    writeln!(
        h,
        "<line x1=\"{left}\" y1=\"{top}\" x2=\"{left}\" y2=\"{:.1}\" stroke=\"#555\"/>\
         <line x1=\"{left}\" y1=\"{:.1}\" x2=\"{:.1}\" y2=\"{:.1}\" stroke=\"#555\"/>\n</svg>",
        top + ph,
        top + ph,
        left + pw,
        top + ph
    )
}
