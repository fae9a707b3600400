//! Stage latency histograms and counters of the loop.
//!
//! One HDR histogram per perception stage (microsecond resolution, 3 significant
//! digits), allocated at start-up; recording never allocates. Summaries (p50, p99, max,
//! budget misses) go into the run report.

use hdrhistogram::Histogram;
use serde::{Deserialize, Serialize};
use std::time::Duration;

/// The timed stages, in loop order. `FrameToGrasp` is the end-to-end time from the frame's
/// capture stamp to the planned, checked grasp. A typed index: no name is looked up per
/// frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, strum::IntoStaticStr, strum::EnumString)]
#[serde(rename_all = "snake_case")]
#[strum(serialize_all = "snake_case")]
pub enum Stage {
    Wait,
    Validate,
    Heightmap,
    Preprocess,
    Infer,
    Postprocess,
    Select,
    Pose,
    FrameToGrasp,
}

impl Stage {
    /// Every stage, in loop order (the order of per-cycle stage arrays).
    pub const ALL: [Stage; 9] = [
        Stage::Wait,
        Stage::Validate,
        Stage::Heightmap,
        Stage::Preprocess,
        Stage::Infer,
        Stage::Postprocess,
        Stage::Select,
        Stage::Pose,
        Stage::FrameToGrasp,
    ];

    /// snake_case name, as in reports.
    pub fn name(self) -> &'static str {
        self.into()
    }

    /// Position in [`Stage::ALL`] and in per-cycle stage arrays.
    pub fn index(self) -> usize {
        self as usize
    }
}

pub struct StageHistograms {
    hist: Vec<Histogram<u64>>,
    misses: Vec<u64>,
}

impl Default for StageHistograms {
    fn default() -> Self {
        Self::new()
    }
}

impl StageHistograms {
    pub fn new() -> Self {
        // 1 us .. 60 s: anything longer is clamped to the top bucket (and is a fault anyway).
        let hist = Stage::ALL
            .iter()
            .map(|_| Histogram::new_with_bounds(1, 60_000_000, 3).expect("static histogram bounds are valid"))
            .collect();
        Self { hist, misses: vec![0; Stage::ALL.len()] }
    }

    pub fn record(&mut self, stage: Stage, d: Duration) {
        let us = (d.as_micros() as u64).clamp(1, 60_000_000);
        self.hist[stage.index()].saturating_record(us);
    }

    pub fn record_miss(&mut self, stage: Stage) {
        self.misses[stage.index()] += 1;
    }

    pub fn summary(&self) -> Vec<StageSummary> {
        Stage::ALL
            .iter()
            .zip(&self.hist)
            .zip(&self.misses)
            .map(|((stage, h), misses)| {
                // The one implementation of latency statistics (values here are µs).
                let stats = hpsg_models::bench::StageStats::from_histogram(h, 1.0);
                StageSummary {
                    stage: *stage,
                    count: h.len(),
                    p50_ms: stats.median_us / 1e3,
                    p99_ms: stats.p99_us / 1e3,
                    p999_ms: if h.is_empty() { 0.0 } else { h.value_at_quantile(0.999) as f64 / 1e3 },
                    max_ms: stats.max_us / 1e3,
                    mean_ms: stats.mean_us / 1e3,
                    budget_misses: *misses,
                }
            })
            .collect()
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct StageSummary {
    pub stage: Stage,
    pub count: u64,
    #[serde(deserialize_with = "crate::nan_null::f64")]
    pub p50_ms: f64,
    #[serde(deserialize_with = "crate::nan_null::f64")]
    pub p99_ms: f64,
    /// 99.9th percentile: with `p50_ms`, the jitter (`p999_ms - p50_ms`). NaN in a report
    /// written before it was recorded.
    #[serde(default = "crate::nan_null::nan", deserialize_with = "crate::nan_null::f64")]
    pub p999_ms: f64,
    #[serde(deserialize_with = "crate::nan_null::f64")]
    pub max_ms: f64,
    #[serde(deserialize_with = "crate::nan_null::f64")]
    pub mean_ms: f64,
    pub budget_misses: u64,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_follow_the_recorded_values() {
        let mut h = StageHistograms::new();
        let infer = Stage::Infer;
        for ms in 1..=100u64 {
            h.record(infer, Duration::from_millis(ms));
        }
        h.record_miss(infer);
        let s = &h.summary()[infer.index()];
        assert_eq!(s.count, 100);
        assert!((s.p50_ms - 50.0).abs() < 0.1, "{s:?}");
        assert!((s.p99_ms - 99.0).abs() < 0.1, "{s:?}");
        assert!((s.max_ms - 100.0).abs() < 0.1, "{s:?}");
        assert_eq!(s.budget_misses, 1);
        assert_eq!(h.summary()[0].count, 0);
    }

    #[test]
    fn stage_names_are_the_report_names_in_loop_order() {
        let names: Vec<_> = Stage::ALL.iter().map(|s| s.name()).collect();
        assert_eq!(
            names,
            ["wait", "validate", "heightmap", "preprocess", "infer", "postprocess", "select", "pose", "frame_to_grasp"]
        );
        for (i, s) in Stage::ALL.iter().enumerate() {
            assert_eq!(s.index(), i);
            assert_eq!(s.name().parse::<Stage>().unwrap(), *s);
            assert_eq!(serde_json::to_value(s).unwrap(), s.name());
        }
    }
}
