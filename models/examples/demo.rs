//! The whole path on a synthetic scene, as the `hpsg model` sub-commands will wire it:
//! write the reference model, inspect it, run it on a blocks heightmap, pick a grasp and
//! 4 preference candidates, write the overlay PNG, and bench it.
//!
//! ```text
//! cargo run --release -p hpsg-models --example demo -- [OUT_DIR] [--threads N] [--runs N] [--seed N]
//! ```

use std::path::PathBuf;
use std::process::ExitCode;

use hpsg_models::prelude::*;
use hpsg_models::synthetic::blocks_heightmap;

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
    let (mut out, mut threads, mut runs, mut seed) = (PathBuf::from("target/hpsg-demo"), 1usize, 50usize, 0u64);
    while let Some(a) = args.next() {
        let mut value = || args.next().ok_or_else(|| format!("{a} needs a value"));
        match a.as_str() {
            "--threads" => threads = value()?.parse()?,
            "--runs" => runs = value()?.parse()?,
            "--seed" => seed = value()?.parse()?,
            _ if !a.starts_with('-') => out = PathBuf::from(&a),
            _ => return Err(format!("unexpected argument {a:?}").into()),
        }
    }
    std::fs::create_dir_all(&out)?;
    let model = out.join("reference.onnx");
    write_reference_model(&model, seed, &ReferenceNetConfig::default())?;
    println!("{}", serde_json::to_string_pretty(&inspect(&model)?)?);

    let cfg = RuntimeConfig { intra_threads: threads, ..RuntimeConfig::default() };
    let mut pipeline = Pipeline::load(&model, ModelKind::Policy, &cfg)?;
    let hm = blocks_heightmap(224, 10, seed);
    let q = pipeline.infer(&hm)?;
    let mut explorer = Explorer::new(seed, ExplorationRule::PAPER);
    let selection = explorer.select(q.view(), 0.0).ok_or("every cell is masked")?;
    let mut cands = Vec::with_capacity(4);
    explorer.candidates(q.view(), 4, &mut cands);
    println!("selection: {}", serde_json::to_string(&selection)?);
    println!("candidates: {}", serde_json::to_string(&cands)?);
    let png = out.join("overlay.png");
    let others: Vec<_> = cands.iter().skip(1).map(|c| c.action).collect();
    write_overlay_png(&png, &hm, q, Some(&selection.action.action), &others)?;
    println!("overlay: {}", png.display());
    let report = bench(&mut pipeline, &hm, runs, 5)?;
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}
