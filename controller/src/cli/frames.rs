//! `hpsg frames watch`: the controller side of the frame transport, for bring-up;
//! `hpsg frames record`: frames of the twin's camera kept on disk (see `cli::recorded`).

use anyhow::Context;
use clap::{Args, Subcommand};
use hpsg_hal::frame::{FrameErrorKind, FrameLimits, FrameValidator, monotonic_now_ns};
use hpsg_hal::transport::{FrameSubscriber, SubscriberOptions, WaitOutcome};
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

#[derive(Debug, Subcommand)]
pub enum FramesCmd {
    /// Subscribe, validate, print per-frame latency and drops; exit with a JSON summary.
    Watch(WatchArgs),
    /// Record one frame per scene from the MuJoCo twin of a cell file into a folder
    /// (frames.json + NAME.color.png / NAME.depth.png), for `hpsg bench compare --frames`
    /// and `hpsg model quantize`.
    Record(RecordArgs),
}

#[derive(Debug, Args)]
pub struct RecordArgs {
    /// Cell file whose `[device]` twin (scenario, camera) records.
    #[arg(long)]
    pub cell: Option<std::path::PathBuf>,
    /// Scene seed of the first frame.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Scenes, one frame each (seeds `seed..seed + scenes`).
    #[arg(long, default_value_t = 8)]
    pub scenes: u64,
    /// Output folder.
    #[arg(long)]
    pub out: std::path::PathBuf,
}

#[derive(Debug, Args)]
pub struct WatchArgs {
    /// iceoryx2 service name.
    #[arg(long, default_value = super::DEFAULT_SERVICE)]
    pub service: String,
    /// Stop after this many accepted frames.
    #[arg(long)]
    pub count: Option<u64>,
    /// Stop after this many seconds.
    #[arg(long)]
    pub duration: Option<f64>,
    /// Give up when no frame arrives for this long (camera gone); exit code 3.
    #[arg(long, default_value_t = 2000)]
    pub timeout_ms: u64,
    /// Reject frames older than this at receive time.
    #[arg(long, default_value_t = 200.0)]
    pub max_age_ms: f64,
    /// Simulate a slow consumer: sleep this long after each frame.
    #[arg(long, default_value_t = 0)]
    pub work_ms: u64,
    /// No per-frame lines, only the summary.
    #[arg(long, short)]
    pub quiet: bool,
}

pub fn run(cmd: FramesCmd) -> anyhow::Result<ExitCode> {
    match cmd {
        FramesCmd::Watch(args) => watch(args),
        FramesCmd::Record(a) => {
            let cell = crate::config::CellConfig::load(&a.cell.unwrap_or_else(crate::cli::sim::default_cell))?;
            let manifest = crate::cli::recorded::record_frames(&cell, a.seed, a.scenes, &a.out)?;
            println!("recorded {} frames into {} ({})", manifest.frames.len(), a.out.display(), manifest.source);
            Ok(ExitCode::SUCCESS)
        }
    }
}

fn watch(args: WatchArgs) -> anyhow::Result<ExitCode> {
    let mut subscriber = FrameSubscriber::open(&args.service, &SubscriberOptions::default())
        .with_context(|| format!("subscribing to frame service '{}'", args.service))?;
    let mut validator = FrameValidator::new(FrameLimits { max_age_ms: args.max_age_ms, ..FrameLimits::default() });
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&stop)).context("installing signal handler")?;
    }
    let timeout = Duration::from_millis(args.timeout_ms);
    let start = Instant::now();
    let mut latencies_us: Vec<f64> = Vec::new();
    let mut checksum_verified = 0u64;
    let mut timed_out = false;
    let mut publishers_at_timeout = None;
    loop {
        if stop.load(Ordering::Relaxed)
            || args.count.is_some_and(|n| validator.stats().accepted >= n)
            || args.duration.is_some_and(|d| start.elapsed().as_secs_f64() >= d)
        {
            break;
        }
        match subscriber.wait_for_frame(timeout).context("waiting for a frame")? {
            WaitOutcome::Frame(sample) => {
                if sample.new_publisher {
                    tracing::warn!("frames now come from a new publisher (camera restarted): sequence reset");
                    validator.reset_sequence();
                }
                let now = monotonic_now_ns();
                match validator.validate(&sample, now) {
                    Ok(view) => {
                        let latency_us = now.saturating_sub(view.header.capture_time_ns) as f64 / 1e3;
                        latencies_us.push(latency_us);
                        if view.header.flags & hpsg_hal::frame::FLAG_HAS_CHECKSUM != 0 {
                            checksum_verified += 1;
                        }
                        if !args.quiet {
                            println!(
                                "seq={} size={}x{} latency_us={:.1} missed_total={}",
                                view.header.sequence,
                                view.header.width,
                                view.header.height,
                                latency_us,
                                validator.stats().missed
                            );
                        }
                    }
                    Err(e) => tracing::warn!(kind = %e.kind(), "frame rejected: {e}"),
                }
                drop(sample);
                if args.work_ms > 0 {
                    std::thread::sleep(Duration::from_millis(args.work_ms));
                }
            }
            WaitOutcome::Timeout => {
                let publishers = subscriber.publisher_count();
                tracing::error!(
                    timeout_ms = args.timeout_ms,
                    publishers,
                    "no frame within the timeout: camera process gone or stalled"
                );
                timed_out = true;
                publishers_at_timeout = Some(publishers);
                break;
            }
            WaitOutcome::Interrupted => break,
        }
    }
    let stats = validator.stats();
    latencies_us.sort_by(f64::total_cmp);
    let pct = |p: f64| -> f64 {
        if latencies_us.is_empty() {
            return f64::NAN;
        }
        latencies_us[((latencies_us.len() - 1) as f64 * p).round() as usize]
    };
    let rejected: serde_json::Map<_, _> =
        FrameErrorKind::ALL.iter().map(|k| (k.name().to_string(), stats.rejected_of(*k).into())).collect();
    let summary = serde_json::json!({
        "accepted": stats.accepted,
        "rejected": rejected,
        "rejected_total": stats.rejected_total(),
        "missed": stats.missed,
        "skipped_stale_in_queue": subscriber.skipped(),
        "checksum_verified": checksum_verified,
        "latency_us": { "p50": pct(0.5), "p99": pct(0.99), "max": latencies_us.last().copied().unwrap_or(f64::NAN) },
        "timed_out": timed_out,
        "publishers_at_timeout": publishers_at_timeout,
        "publisher_deaths_seen": subscriber.publisher_deaths_seen(),
        "seconds": start.elapsed().as_secs_f64(),
    });
    println!("{summary}");
    Ok(if timed_out { ExitCode::from(3) } else { ExitCode::SUCCESS })
}
