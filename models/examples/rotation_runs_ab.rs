//! Batched against pipelined rotation runs (`RuntimeConfig::rotation_runs`), alternating
//! cycle by cycle in one process on the same synthetic scenes, so that both see the same
//! machine: the fair A/B of the two front ends (separate runs of `hpsg bench compare` move
//! ONNX Runtime's p99 by more than the difference).
//!
//! ```text
//! cargo run --release -p hpsg-models --example rotation_runs_ab -- MODEL [--cycles N] [--threads N]
//! ```
//!
//! Prints p50 / p99 / max (ms, HDR histograms) of the pipeline's stages per mode: `pre`
//! (batched: the whole pre-processing; pipelined: the part the frame waits for), `ort`
//! (one run, or the four runs together), `post` (the argmax) and their sum.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use hpsg_models::prelude::*;
use hpsg_models::runtime::RotationRuns;
use hpsg_models::synthetic::blocks_heightmap;

const WARMUP: usize = 20;
const MODES: [RotationRuns; 2] = [RotationRuns::Batched, RotationRuns::Pipelined];

fn main() -> ExitCode {
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

fn run() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let (mut model, mut cycles, mut threads) = (None, 1000usize, 1usize);
    while let Some(a) = args.next() {
        let mut value = || args.next().ok_or_else(|| format!("{a} needs a value"));
        match a.as_str() {
            "--cycles" => cycles = value()?.parse()?,
            "--threads" => threads = value()?.parse()?,
            _ if !a.starts_with('-') => model = Some(PathBuf::from(&a)),
            _ => return Err(format!("unexpected argument {a:?}").into()),
        }
    }
    let model = model.ok_or("usage: rotation_runs_ab MODEL [--cycles N] [--threads N]")?;
    let mut pipelines = Vec::new();
    for rotation_runs in MODES {
        let cfg = RuntimeConfig { intra_threads: threads, rotation_runs, ..RuntimeConfig::default() };
        pipelines.push(Pipeline::load(&model, ModelKind::Policy, &cfg)?);
    }
    let scenes: Vec<_> = (0..8).map(|s| blocks_heightmap(224, 10 + s as usize, s)).collect();
    // [mode][stage: pre, ort, post, total]
    let mut samples: Vec<[Vec<Duration>; 4]> = MODES.iter().map(|_| Default::default()).collect();
    for cycle in 0..WARMUP + cycles {
        // Alternate which mode goes first, so neither always runs on caches the other warmed.
        for step in 0..MODES.len() {
            let k = if cycle % 2 == 0 { step } else { MODES.len() - 1 - step };
            let (t, best) = pipelines[k].infer_best_timed(&scenes[cycle % scenes.len()])?;
            std::hint::black_box(best);
            if cycle >= WARMUP {
                for (stage, d) in samples[k].iter_mut().zip([t.pre, t.ort, t.post, t.total()]) {
                    stage.push(d);
                }
            }
        }
    }
    println!("{cycles} cycles per mode, alternating, {threads} ONNX Runtime thread(s), model {}\n", model.display());
    println!("| mode | stage | p50 ms | p99 ms | max ms |\n|---|---|---:|---:|---:|");
    for (mode, stages) in MODES.iter().zip(&samples) {
        for (name, d) in ["pre", "ort", "post", "total"].iter().zip(stages) {
            let s = StageStats::from_samples(d);
            println!("| {mode} | {name} | {:.2} | {:.2} | {:.2} |", s.median_us / 1e3, s.p99_us / 1e3, s.max_us / 1e3);
        }
    }
    Ok(())
}
