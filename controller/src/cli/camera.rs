//! `hpsg camera …`: the camera side of the frame transport.

use anyhow::{Context, bail};
use clap::{Args, Subcommand};
use hpsg_hal::frame::{FrameHeader, monotonic_now_ns};
use hpsg_hal::frame_png::{FramePair, list_pairs, write_color_png, write_depth_png};
use hpsg_hal::transport::{FramePublisher, PublisherOptions};
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

#[derive(Debug, Subcommand)]
pub enum CameraCmd {
    /// Publish RGB-D frames read from NAME.color.png (RGB8) + NAME.depth.png (16-bit) pairs.
    Replay(ReplayArgs),
    /// Write a synthetic RGB-D sequence (table + moving blocks, top-down camera) to replay.
    Synth(SynthArgs),
}

#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// Directory of NAME.color.png + NAME.depth.png pairs, replayed in name order.
    #[arg(long)]
    pub dir: PathBuf,
    /// Frames per second.
    #[arg(long, default_value_t = 30.0)]
    pub rate: f64,
    /// Start again from the first pair after the last.
    #[arg(long = "loop")]
    pub repeat: bool,
    /// Stop after this many frames (default: one pass, or forever with --loop).
    #[arg(long)]
    pub count: Option<u64>,
    /// Metres per depth unit of the PNGs.
    #[arg(long, default_value_t = 0.001)]
    pub depth_scale: f32,
    /// Camera id written into every header.
    #[arg(long, default_value_t = 0)]
    pub camera_id: u32,
    /// iceoryx2 service name.
    #[arg(long, default_value = super::DEFAULT_SERVICE)]
    pub service: String,
    /// Do not compute the payload CRC (saves ~0.1 ms per VGA frame).
    #[arg(long)]
    pub no_checksum: bool,
    /// Wait up to this many seconds for a subscriber before publishing the first frame.
    #[arg(long, default_value_t = 0.0)]
    pub wait_for_subscriber: f64,
}

#[derive(Debug, Args)]
pub struct SynthArgs {
    /// Output directory (created).
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long, default_value_t = 30)]
    pub frames: u32,
    #[arg(long, default_value_t = 640)]
    pub width: u32,
    #[arg(long, default_value_t = 480)]
    pub height: u32,
}

pub fn run(cmd: CameraCmd) -> anyhow::Result<ExitCode> {
    match cmd {
        CameraCmd::Replay(args) => replay(args),
        CameraCmd::Synth(args) => synth(args),
    }
}

/// Set by SIGINT/SIGTERM so the loops end cleanly and iceoryx2 resources are released.
fn stop_flag() -> anyhow::Result<Arc<AtomicBool>> {
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&stop)).context("installing signal handler")?;
    }
    Ok(stop)
}

fn replay(args: ReplayArgs) -> anyhow::Result<ExitCode> {
    if !(args.rate.is_finite() && args.rate > 0.0) {
        bail!("--rate must be a positive number of frames per second, got {}", args.rate);
    }
    // Load everything first: a replay must not stall on disk I/O between frames.
    let names = list_pairs(&args.dir).with_context(|| format!("reading replay directory {}", args.dir.display()))?;
    let pairs = names
        .iter()
        .map(|n| FramePair::load(&args.dir, n))
        .collect::<Result<Vec<_>, _>>()
        .context("loading replay frames")?;
    tracing::info!(frames = pairs.len(), dir = %args.dir.display(), rate = args.rate, "replay loaded");

    let mut publisher = FramePublisher::create(&args.service, &PublisherOptions::default())
        .with_context(|| format!("creating frame publisher on service '{}'", args.service))?;
    let stop = stop_flag()?;
    if args.wait_for_subscriber > 0.0 {
        let deadline = Instant::now() + Duration::from_secs_f64(args.wait_for_subscriber);
        while publisher.subscriber_count() == 0 && Instant::now() < deadline && !stop.load(Ordering::Relaxed) {
            std::thread::sleep(Duration::from_millis(10));
        }
    }
    let total = args.count.unwrap_or(if args.repeat { u64::MAX } else { pairs.len() as u64 });
    let period = Duration::from_secs_f64(1.0 / args.rate);
    let start = Instant::now();
    let mut published = 0u64;
    while published < total && !stop.load(Ordering::Relaxed) {
        // Absolute deadlines: the rate does not drift with publish time.
        let due = start + period.mul_f64(published as f64);
        if let Some(wait) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
        let pair = &pairs[(published % pairs.len() as u64) as usize];
        let seq = publisher
            .publish_with(|frame| {
                let mut header = FrameHeader::new(0, monotonic_now_ns(), pair.width, pair.height, args.depth_scale);
                header.camera_id = args.camera_id;
                pair.write_into(frame, header);
                if !args.no_checksum {
                    frame.seal_checksum();
                }
            })
            .context("publishing frame")?;
        published += 1;
        tracing::debug!(seq, name = %pair.name, "published");
    }
    let secs = start.elapsed().as_secs_f64();
    println!(
        "{}",
        serde_json::json!({ "published": published, "seconds": secs, "rate_hz": published as f64 / secs.max(1e-9) })
    );
    Ok(ExitCode::SUCCESS)
}

fn synth(args: SynthArgs) -> anyhow::Result<ExitCode> {
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let (w, h) = (args.width, args.height);
    for i in 0..args.frames {
        let (color, depth) = synthetic_scene(w, h, i);
        let name = format!("{i:06}");
        write_color_png(&args.out.join(format!("{name}.color.png")), w, h, &color)?;
        write_depth_png(&args.out.join(format!("{name}.depth.png")), w, h, &depth)?;
    }
    tracing::info!(frames = args.frames, out = %args.out.display(), "synthetic sequence written");
    Ok(ExitCode::SUCCESS)
}

/// A top-down view of a grey table 1 m away with three coloured blocks drifting across,
/// a dark border without depth (as a real sensor's edge), depth in millimetres.
pub fn synthetic_scene(w: u32, h: u32, t: u32) -> (Vec<u8>, Vec<u16>) {
    let (w, h) = (w as usize, h as usize);
    let mut color = vec![0u8; w * h * 3];
    let mut depth = vec![0u16; w * h];
    let blocks: [(f32, f32, f32, [u8; 3], u16); 3] = [
        (0.30, 0.40, 0.08, [200, 40, 40], 40),
        (0.60, 0.55, 0.06, [40, 160, 60], 40),
        (0.45, 0.70, 0.07, [40, 70, 200], 60),
    ];
    let border = (w.min(h) / 40).max(1);
    for r in 0..h {
        for c in 0..w {
            let i = r * w + c;
            if r < border || c < border || r >= h - border || c >= w - border {
                continue; // no depth, black
            }
            let (u, v) = (c as f32 / w as f32, r as f32 / h as f32);
            let mut px = ([120u8, 120, 115], 1000u16);
            for (k, &(bu, bv, half, rgb, height_mm)) in blocks.iter().enumerate() {
                let bu = (bu + 0.004 * t as f32 * (k as f32 + 1.0)) % 1.0;
                if (u - bu).abs() < half && (v - bv).abs() < half * w as f32 / h as f32 {
                    px = (rgb, 1000 - height_mm);
                }
            }
            color[i * 3..i * 3 + 3].copy_from_slice(&px.0);
            depth[i] = px.1;
        }
    }
    (color, depth)
}
