//! Writes the reference model (untrained, seeded) to an ONNX file.
//!
//! ```text
//! cargo run -p hpsg-models --example write_reference_model -- OUT.onnx [--seed N] [--stride 4|8] [--width W] [--kind policy|reward]
//! ```

use std::path::PathBuf;
use std::process::ExitCode;

use hpsg_models::contract::ModelKind;
use hpsg_models::reference::{ReferenceNetConfig, write_reference_model};

fn main() -> ExitCode {
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

fn run() -> Result<(), String> {
    let mut args = std::env::args().skip(1);
    let mut out: Option<PathBuf> = None;
    let mut seed = 0u64;
    let mut cfg = ReferenceNetConfig::default();
    while let Some(a) = args.next() {
        let mut value = |name: &str| args.next().ok_or_else(|| format!("{name} needs a value"));
        match a.as_str() {
            "--seed" => seed = value("--seed")?.parse().map_err(|e| format!("--seed: {e}"))?,
            "--stride" => cfg.output_stride = value("--stride")?.parse().map_err(|e| format!("--stride: {e}"))?,
            "--width" => cfg.base_width = value("--width")?.parse().map_err(|e| format!("--width: {e}"))?,
            "--kind" => {
                cfg.kind = match value("--kind")?.as_str() {
                    "policy" => ModelKind::Policy,
                    "reward" => ModelKind::Reward,
                    other => return Err(format!("--kind: expected policy or reward, got {other}")),
                }
            }
            "-h" | "--help" => {
                println!(
                    "usage: write_reference_model OUT.onnx [--seed N] [--stride 4|8] [--width W] [--kind policy|reward]"
                );
                return Ok(());
            }
            _ if out.is_none() && !a.starts_with('-') => out = Some(PathBuf::from(a)),
            _ => return Err(format!("unexpected argument {a:?} (see --help)")),
        }
    }
    let out = out.ok_or("missing output path (see --help)")?;
    write_reference_model(&out, seed, &cfg).map_err(|e| e.to_string())?;
    println!(
        "wrote {} (seed {seed}, stride {}, width {}, {:.2} GMAC per 8-rotation batch)",
        out.display(),
        cfg.output_stride,
        cfg.base_width,
        cfg.macs_per_batch() as f64 / 1e9
    );
    Ok(())
}
