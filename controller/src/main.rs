//! `hpsg` — the HPSG cell's command-line entry point.
//!
//! One binary for integrators, test engineers and performance engineers. Subcommands:
//! * `hpsg camera replay --dir DIR` — act as a camera: publish PNG RGB-D pairs over iceoryx2;
//! * `hpsg camera synth --out DIR` — write a synthetic RGB-D sequence (table + blocks) to replay;
//! * `hpsg frames watch` — subscribe, validate, print per-frame latency and drops, summarise.
//!
//! Library crates return typed errors; this binary adds context with `anyhow` and prints
//! one clear line per failure. Logs go to stderr through `tracing` (`RUST_LOG` to filter);
//! machine-readable results go to stdout.

#[cfg(test)]
mod alloc_count;
#[cfg(test)]
mod bad_input_tests;
mod cell;
mod cli;
mod config;
mod journal;
mod motion;
mod nan_null;
mod perception;
mod realtime;
mod report;
mod run;
mod telemetry;

use clap::Parser;

fn main() -> std::process::ExitCode {
    // `hpsg … | head` should end quietly like any Unix tool, not panic on a closed pipe.
    // SAFETY: restoring the default disposition of SIGPIPE before any thread exists.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    let args = cli::Cli::parse();
    cli::init_tracing(args.verbose);
    match cli::run(args) {
        Ok(code) => code,
        Err(err) => {
            // `{:#}` prints the whole context chain on one line: "what failed: why".
            eprintln!("error: {err:#}");
            std::process::ExitCode::from(2)
        }
    }
}
