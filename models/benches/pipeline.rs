//! Criterion benches of the inference path with the reference model (stride 8, width 8)
//! on a synthetic 10-block heightmap, at 1 and 2 ONNX Runtime intra-op threads.
//!
//! ```text
//! cargo bench -p hpsg-models --bench pipeline
//! ```
//!
//! Per stage (`pre`, `ort`, `post`, `argmax`), end to end (`infer+argmax`), and the
//! greedy path's fused post-processing + argmax (`post-best`). Stage
//! times come from `Pipeline::infer_timed` through `iter_custom`, so every sample runs
//! the whole path exactly as the controller does and only the stage's share is counted.

use std::hint::black_box;
use std::path::Path;
use std::time::{Duration, Instant};

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use hpsg_models::prelude::*;
use hpsg_models::reference::reference_model_bytes;
use hpsg_models::synthetic::blocks_heightmap;

fn pipeline(threads: usize) -> Pipeline {
    let bytes = reference_model_bytes(0, &ReferenceNetConfig::default()).expect("reference model");
    let cfg = RuntimeConfig { intra_threads: threads, ..RuntimeConfig::default() };
    Pipeline::from_bytes(&bytes, Path::new("<reference>"), ModelKind::Policy, &cfg).expect("load")
}

fn stages(c: &mut Criterion) {
    let hm = blocks_heightmap(224, 10, 0);
    let mut group = c.benchmark_group("pipeline");
    group.sample_size(20).warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(4));
    for threads in [1usize, 2] {
        let mut p = pipeline(threads);
        type Pick = fn(&StageTimes, Duration) -> Duration;
        let picks: [(&str, Pick); 5] = [
            ("pre", |t, _| t.pre),
            ("ort", |t, _| t.ort),
            ("post", |t, _| t.post),
            ("argmax", |_, a| a),
            ("infer+argmax", |t, a| t.total() + a),
        ];
        for (name, pick) in picks {
            group.bench_function(BenchmarkId::new(name, format!("threads={threads}")), |b| {
                b.iter_custom(|iters| {
                    let mut total = Duration::ZERO;
                    for _ in 0..iters {
                        let t = p.infer_timed(&hm).expect("infer");
                        let t0 = Instant::now();
                        black_box(argmax(p.qmaps().expect("maps").view()));
                        total += pick(&t, t0.elapsed());
                    }
                    total
                })
            });
        }
        // The cell's greedy path: the argmax out of the post-processing pass, no maps.
        group.bench_function(BenchmarkId::new("post-best", format!("threads={threads}")), |b| {
            b.iter_custom(|iters| (0..iters).map(|_| p.infer_best_timed(&hm).expect("infer").0.post).sum())
        });
    }
    group.finish();
}

criterion_group!(benches, stages);
criterion_main!(benches);
