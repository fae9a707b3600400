//! `hpsg model bench FILE`: per-stage latency of the inference path.
//!
//! Runs the pipeline `runs` times on one heightmap (after `warmup` unrecorded runs) and
//! reports, per stage — pre-processing, ONNX Runtime, post-processing, argmax — and end
//! to end, the median and the 99th percentile (nearest rank) plus min, mean and max, in
//! microseconds. Build in release mode (`--release`) for meaningful numbers; the result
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
    /// 99th percentile (nearest rank).
    pub p99_us: f64,
    /// Mean.
    pub mean_us: f64,
    /// Fastest.
    pub min_us: f64,
    /// Slowest.
    pub max_us: f64,
}

impl StageStats {
    /// Statistics of `samples` (sorted in place). All zero for no samples.
    pub fn from_samples(samples: &mut [Duration]) -> Self {
        if samples.is_empty() {
            return Self { median_us: 0.0, p99_us: 0.0, mean_us: 0.0, min_us: 0.0, max_us: 0.0 };
        }
        samples.sort_unstable();
        let us = |d: Duration| d.as_secs_f64() * 1e6;
        let n = samples.len();
        let rank = |p: f64| samples[((p * n as f64).ceil() as usize).clamp(1, n) - 1];
        let median = if n % 2 == 1 { us(samples[n / 2]) } else { 0.5 * (us(samples[n / 2 - 1]) + us(samples[n / 2])) };
        Self {
            median_us: median,
            p99_us: us(rank(0.99)),
            mean_us: samples.iter().map(|&d| us(d)).sum::<f64>() / n as f64,
            min_us: us(samples[0]),
            max_us: us(samples[n - 1]),
        }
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
        pipeline.infer(hm)?;
        std::hint::black_box(argmax(pipeline.qmaps().view()));
    }
    let mut samples: [Vec<Duration>; 5] = std::array::from_fn(|_| Vec::with_capacity(runs));
    for _ in 0..runs {
        let t = pipeline.infer_timed(hm)?;
        let t0 = Instant::now();
        std::hint::black_box(argmax(pipeline.qmaps().view()));
        let arg = t0.elapsed();
        for (s, d) in samples.iter_mut().zip([t.pre, t.ort, t.post, arg, t.total() + arg]) {
            s.push(d);
        }
    }
    let [pre, ort, post, arg, total] = samples.each_mut().map(|s| StageStats::from_samples(s));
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
        let mut v: Vec<Duration> = (1..=100).rev().map(Duration::from_micros).collect();
        let s = StageStats::from_samples(&mut v);
        assert_eq!(s.min_us, 1.0);
        assert_eq!(s.max_us, 100.0);
        assert_eq!(s.p99_us, 99.0);
        assert_eq!(s.median_us, 50.5);
        assert!((s.mean_us - 50.5).abs() < 1e-9);
        assert_eq!(StageStats::from_samples(&mut []).median_us, 0.0);
    }
}
