//! `hpsg-train bench`: what one env step and one learning step cost, by part.
//!
//! The bench runs the real training loop (actor and learner threads, the MuJoCo cell,
//! ONNX Runtime acting, burn learning) for a number of steps in a scratch run directory,
//! then reads the run's own `metrics.jsonl`, skips the warm-up steps, and reports each
//! part's median and 99th percentile (through [`StageStats`], the HDR-histogram statistics
//! of `hpsg model bench` and the controller's telemetry), plus the end-to-end rate in env
//! steps per second of wall time. [`summarize`] reads any run's metrics the same way, so a
//! run made before the parts were recorded still gives its env and learn totals.
//!
//! Never run it beside another heavy process: the two threads need both cores.

use std::path::Path;
use std::time::Duration;

use hpsg_models::bench::StageStats;
use serde::Serialize;

use crate::error::TrainError;
use crate::run::StepMetrics;

/// One row of the report.
#[derive(Debug, Clone, Serialize)]
pub struct PartRow {
    /// Which loop the part belongs to (`env` or `learn`).
    pub side: &'static str,
    /// Part name.
    pub part: &'static str,
    /// Statistics over the measured steps, microseconds.
    pub stats: StageStats,
}

/// The bench's result.
#[derive(Debug, Clone, Serialize)]
pub struct TrainBench {
    /// What was measured (net shape, lag, environment), free text.
    pub label: String,
    /// Steps measured (after the warm-up).
    pub steps: usize,
    /// Steps skipped at the start.
    pub warmup: usize,
    /// Env steps per second of wall time over the measured steps (0 if unknown).
    pub steps_per_s: f64,
    /// Per-part statistics.
    pub parts: Vec<PartRow>,
}

/// Reads `metrics.jsonl` of the run in `dir` and summarises the steps after `warmup`.
pub fn summarize(dir: &Path, warmup: usize, label: &str) -> Result<TrainBench, TrainError> {
    let path = dir.join("metrics.jsonl");
    let text = std::fs::read_to_string(&path).map_err(|e| TrainError::io(&path, e))?;
    let lines = text
        .lines()
        .map(|l| {
            serde_json::from_str::<StepMetrics>(l)
                .map_err(|e| TrainError::Parse { path: path.clone(), reason: e.to_string() })
        })
        .collect::<Result<Vec<_>, _>>()?;
    if lines.len() <= warmup {
        return Err(TrainError::Config(format!(
            "{} has {} steps, not more than the {warmup} warm-up steps",
            path.display(),
            lines.len()
        )));
    }
    let measured = &lines[warmup..];
    type Pick = fn(&StepMetrics) -> f64;
    let columns: [(&'static str, &'static str, Pick); 11] = [
        ("env", "render", |m| m.parts.render_s),
        ("env", "heightmap", |m| m.parts.heightmap_s),
        ("env", "act (ONNX Runtime + exploration)", |m| m.parts.act_s),
        ("env", "plan (IK + envelope)", |m| m.parts.plan_s),
        ("env", "primitive (simulated grasp)", |m| m.parts.primitive_s),
        ("env", "waiting for the policy", |m| m.wait_s),
        ("env", "env step total", |m| m.env_s),
        ("learn", "target forward (TD bootstrap)", |m| m.learn.target_s),
        ("learn", "online forward + backward", |m| m.learn.forward_backward_s),
        ("learn", "optimiser", |m| m.learn.optimiser_s),
        ("learn", "learning step total", |m| m.learn_s),
    ];
    let mut parts = Vec::new();
    for (side, part, pick) in columns {
        let samples: Vec<Duration> = measured.iter().map(|m| Duration::from_secs_f64(pick(m).max(0.0))).collect();
        if samples.iter().all(Duration::is_zero) {
            continue;
        }
        parts.push(PartRow { side, part, stats: StageStats::from_samples(&samples) });
    }
    // Wall time: the learner stamps each line when the step is fully done.
    let (first, last) = (measured.first().map_or(0.0, |m| m.done_at_s), measured.last().map_or(0.0, |m| m.done_at_s));
    let steps_per_s =
        if last > first && measured.len() > 1 { (measured.len() - 1) as f64 / (last - first) } else { 0.0 };
    if steps_per_s > 0.0 {
        let gaps: Vec<Duration> =
            measured.windows(2).map(|w| Duration::from_secs_f64((w[1].done_at_s - w[0].done_at_s).max(0.0))).collect();
        parts.push(PartRow { side: "loop", part: "wall time per step", stats: StageStats::from_samples(&gaps) });
    }
    Ok(TrainBench { label: label.to_owned(), steps: measured.len(), warmup, steps_per_s, parts })
}

/// The report as a Markdown table.
pub fn markdown(b: &TrainBench) -> String {
    let mut s = format!(
        "### {}\n\n{} steps measured after {} warm-up steps; end to end: **{}**\n\n\
         | loop | part | median (ms) | p99 (ms) | mean (ms) |\n|---|---|---:|---:|---:|\n",
        b.label,
        b.steps,
        b.warmup,
        if b.steps_per_s > 0.0 { format!("{:.2} env steps/s", b.steps_per_s) } else { "not recorded".to_owned() }
    );
    for r in &b.parts {
        s.push_str(&format!(
            "| {} | {} | {:.1} | {:.1} | {:.1} |\n",
            r.side,
            r.part,
            r.stats.median_us / 1e3,
            r.stats.p99_us / 1e3,
            r.stats.mean_us / 1e3
        ));
    }
    s
}
