//! `hpsg model bench FILE`: per-stage latency of the inference path.
//!
//! Runs the pipeline `runs` times on one heightmap (after `warmup` unrecorded runs) and
//! reports, per stage — pre-processing, ONNX Runtime, post-processing, argmax — and end
//! to end, the median and the 99th percentile plus min, mean and max, in microseconds —
//! read off an HDR histogram ([`StageStats::from_histogram`]), the one implementation of
//! latency statistics the controller's stage telemetry uses too. Build in release mode (`--release`) for meaningful numbers; the result
//! depends on the machine, the thread count and what else runs on it, so benches report
//! numbers and never assert on them.

use std::time::{Duration, Instant};

use hpsg_calib::heightmap::Heightmap;
use serde::Serialize;

use crate::error::ModelError;
use crate::pipeline::Pipeline;
use crate::select::argmax;

/// Summary of one stage's samples, microseconds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct StageStats {
    /// Median.
    pub median_us: f64,
    /// 99th percentile.
    pub p99_us: f64,
    /// Mean.
    pub mean_us: f64,
    /// Fastest.
    pub min_us: f64,
    /// Slowest.
    pub max_us: f64,
}

impl StageStats {
    const ZERO: StageStats = StageStats { median_us: 0.0, p99_us: 0.0, mean_us: 0.0, min_us: 0.0, max_us: 0.0 };

    /// Statistics of a histogram of values in `unit_us` microseconds (3 significant
    /// digits, as HDR histograms keep them). All zero for an empty histogram.
    pub fn from_histogram(h: &hdrhistogram::Histogram<u64>, unit_us: f64) -> Self {
        if h.is_empty() {
            return Self::ZERO;
        }
        Self {
            median_us: h.value_at_quantile(0.5) as f64 * unit_us,
            p99_us: h.value_at_quantile(0.99) as f64 * unit_us,
            mean_us: h.mean() * unit_us,
            min_us: h.min() as f64 * unit_us,
            max_us: h.max() as f64 * unit_us,
        }
    }

    /// Statistics of `samples` through a nanosecond HDR histogram (1 ns .. 1 h).
    pub fn from_samples(samples: &[Duration]) -> Self {
        // Constant, valid bounds: creation cannot fail, and would only give zeros if it did.
        let Ok(mut h) = hdrhistogram::Histogram::<u64>::new_with_bounds(1, 3_600_000_000_000, 3) else {
            return Self::ZERO;
        };
        for d in samples {
            h.saturating_record((d.as_nanos() as u64).max(1));
        }
        Self::from_histogram(&h, 1e-3)
    }
}

/// What [`bench()`] measured.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BenchReport {
    /// The model.
    pub model: String,
    /// ONNX Runtime intra-op threads.
    pub intra_threads: usize,
    /// Recorded runs.
    pub runs: usize,
    /// Heightmap → input batch.
    pub pre: StageStats,
    /// ONNX Runtime run of the 8-rotation batch.
    pub ort: StageStats,
    /// Output → masked Q maps.
    pub post: StageStats,
    /// Argmax over the 8 x 224 x 224 maps.
    pub argmax: StageStats,
    /// Sum of the four stages per run.
    pub end_to_end: StageStats,
}

/// Benchmarks `pipeline` on `hm` (see the module docs).
pub fn bench(pipeline: &mut Pipeline, hm: &Heightmap, runs: usize, warmup: usize) -> Result<BenchReport, ModelError> {
    if runs == 0 {
        return Err(ModelError::Config("bench needs at least 1 run".to_owned()));
    }
    for _ in 0..warmup {
        std::hint::black_box(argmax(pipeline.infer(hm)?.view()));
    }
    let mut samples: [Vec<Duration>; 5] = std::array::from_fn(|_| Vec::with_capacity(runs));
    for _ in 0..runs {
        let t = pipeline.infer_timed(hm)?;
        let t0 = Instant::now();
        std::hint::black_box(argmax(pipeline.qmaps()?.view()));
        let arg = t0.elapsed();
        for (s, d) in samples.iter_mut().zip([t.pre, t.ort, t.post, arg, t.total() + arg]) {
            s.push(d);
        }
    }
    let [pre, ort, post, arg, total] = samples.each_ref().map(|s| StageStats::from_samples(s));
    Ok(BenchReport {
        model: pipeline.label().display().to_string(),
        intra_threads: pipeline.config().intra_threads,
        runs,
        pre,
        ort,
        post,
        argmax: arg,
        end_to_end: total,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles() {
        let v: Vec<Duration> = (1..=100).rev().map(Duration::from_micros).collect();
        let s = StageStats::from_samples(&v);
        // HDR histograms keep 3 significant digits: exact at these values but for the
        // bucket width (<= 0.1 %).
        let near = |a: f64, b: f64| (a - b).abs() <= b * 1e-3;
        assert!(near(s.min_us, 1.0) && near(s.max_us, 100.0), "{s:?}");
        assert!(near(s.p99_us, 99.0) && near(s.median_us, 50.0), "{s:?}");
        assert!(near(s.mean_us, 50.5), "{s:?}");
        assert_eq!(StageStats::from_samples(&[]).median_us, 0.0);
    }
}
