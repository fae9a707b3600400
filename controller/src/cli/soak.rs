//! `hpsg bench soak`: the simulated cell run for a long time, watched from outside.
//!
//! It starts `hpsg sim` (controller and twin, two processes) as a child and, every
//! `--sample-ms`, reads from `/proc` each process's resident memory and open file
//! descriptors, and counts iceoryx2's shared-memory segments (`/dev/shm/iox2_*`). When the
//! run ends it takes the per-attempt stage times from the run's journal and the budget
//! misses from its report, judges them against stated bounds, and writes `soak.json`,
//! `soak.md` and `soak.png` (memory, descriptors, segments and frame-to-grasp latency over
//! time). Exit status 1 when a judged criterion fails.
//!
//! The bounds (after a warm-up, by default the first 10 % of the run and at least 30 s):
//! resident memory of each process grows by at most `--max-rss-slope-kib-per-min`
//! (least-squares slope; judged only with at least `--min-judged-s` after the warm-up),
//! file descriptors and segments do not grow at all, at most `--max-budget-miss-rate` of
//! the timed stages miss their budget, and no segment is left once the run has exited.
//! Segments are counted host-wide: run the soak alone for that figure to be about this
//! cell only.

use crate::cli::soak_chart;
use crate::journal::JOURNAL_FILE;
use crate::telemetry::Stage;
use anyhow::{Context, bail};
use clap::Args;
use hpsg_hal::procfs;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode, Stdio};
use std::time::{Duration, Instant};

#[derive(Debug, Args)]
pub struct SoakArgs {
    /// Episodes of the simulated cell.
    #[arg(long, default_value_t = 50)]
    pub episodes: u32,
    /// Attempts per episode at most.
    #[arg(long, default_value_t = 10)]
    pub max_attempts: u32,
    /// Seed of the first episode.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Object scenario (default: the cell's).
    #[arg(long)]
    pub scenario: Option<String>,
    /// Report directory (default: runs/soak-<unix time>).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Warm-up excluded from the growth criteria (default: 10 % of the run, at least 30 s).
    #[arg(long)]
    pub warm_up_s: Option<f64>,
    /// Sampling period of memory, descriptors and segments.
    #[arg(long, default_value_t = 500)]
    pub sample_ms: u64,
    /// Largest acceptable growth of each process's resident memory after the warm-up.
    #[arg(long, default_value_t = 256.0)]
    pub max_rss_slope_kib_per_min: f64,
    /// Judge the memory slope only when the run after the warm-up is at least this long.
    #[arg(long, default_value_t = 120.0)]
    pub min_judged_s: f64,
    /// Largest acceptable fraction of timed stages over their budget.
    #[arg(long, default_value_t = 0.01)]
    pub max_budget_miss_rate: f64,
}

/// One reading of both processes.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Sample {
    pub t_s: f64,
    pub controller_rss_kib: Option<u64>,
    pub controller_fds: Option<u64>,
    pub twin_rss_kib: Option<u64>,
    pub twin_fds: Option<u64>,
    pub shm_segments: u64,
}

/// One attempt's frame-to-grasp time, in the order they ran.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct AttemptLatency {
    pub attempt: usize,
    pub frame_to_grasp_ms: f64,
}

/// One pass/fail criterion.
#[derive(Debug, Clone, Serialize)]
pub struct Criterion {
    pub name: String,
    pub measured: f64,
    pub bound: f64,
    /// `None`: not judged (and why is in `note`).
    pub pass: Option<bool>,
    pub note: String,
}

#[derive(Debug, Serialize)]
struct SoakReport<'a> {
    command: String,
    wall_s: f64,
    warm_up_s: f64,
    episodes: u32,
    attempts: usize,
    sim_exit: Option<i32>,
    criteria: &'a [Criterion],
    pass: bool,
    samples: &'a [Sample],
    latencies: &'a [AttemptLatency],
}

fn shm_segments() -> u64 {
    std::fs::read_dir("/dev/shm")
        .map(|d| d.flatten().filter(|e| e.file_name().to_string_lossy().starts_with("iox2_")).count() as u64)
        .unwrap_or(0)
}

/// Least-squares slope of `(t_s, value)` in value per minute.
fn slope_per_min(points: &[(f64, f64)]) -> Option<f64> {
    let n = points.len() as f64;
    if points.len() < 3 {
        return None;
    }
    let (mt, mv) = points.iter().fold((0.0, 0.0), |(a, b), (t, v)| (a + t / n, b + v / n));
    let (num, den) =
        points.iter().fold((0.0, 0.0), |(num, den), (t, v)| (num + (t - mt) * (v - mv), den + (t - mt).powi(2)));
    (den > 0.0).then(|| num / den * 60.0)
}

fn median(v: &mut [f64]) -> Option<f64> {
    v.sort_by(f64::total_cmp);
    (!v.is_empty()).then(|| v[v.len() / 2])
}

fn read_latencies(dir: &Path) -> anyhow::Result<Vec<AttemptLatency>> {
    let path = dir.join(JOURNAL_FILE);
    let text = std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let mut out = Vec::new();
    for line in text.lines() {
        let v: serde_json::Value =
            serde_json::from_str(line).with_context(|| format!("a line of {}", path.display()))?;
        if let Some(ms) = v["attempt"]["stage_ms"].get(Stage::FrameToGrasp.index()).and_then(|x| x.as_f64()) {
            out.push(AttemptLatency { attempt: out.len(), frame_to_grasp_ms: ms });
        }
    }
    Ok(out)
}

/// `(misses, timed)` over every stage of the run's report.
fn budget_misses(dir: &Path) -> anyhow::Result<(u64, u64)> {
    let path = dir.join("report.json");
    let text = std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let r: serde_json::Value = serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    let stages = r["stages"].as_array().context("report.json has no stages")?;
    Ok(stages
        .iter()
        .fold((0, 0), |(m, n), s| (m + s["budget_misses"].as_u64().unwrap_or(0), n + s["count"].as_u64().unwrap_or(0))))
}

fn growth_criterion(name: &str, samples: &[Sample], warm_up_s: f64, get: impl Fn(&Sample) -> Option<u64>) -> Criterion {
    let after: Vec<u64> = samples.iter().filter(|s| s.t_s >= warm_up_s).filter_map(&get).collect();
    let measured = match (after.first(), after.iter().max()) {
        (Some(&first), Some(&max)) => max as f64 - first as f64,
        _ => f64::NAN,
    };
    Criterion {
        name: format!("{name} growth after warm-up"),
        measured,
        bound: 0.0,
        pass: (!measured.is_nan()).then_some(measured <= 0.0),
        note: if measured.is_nan() { "no samples after the warm-up".into() } else { String::new() },
    }
}

pub fn soak(args: SoakArgs) -> anyhow::Result<ExitCode> {
    let out = args.out.clone().unwrap_or_else(|| {
        let t = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_secs()).unwrap_or(0);
        PathBuf::from(format!("runs/soak-{t}"))
    });
    let sim_dir = out.join("sim");
    std::fs::create_dir_all(&sim_dir).with_context(|| format!("creating {}", sim_dir.display()))?;
    let exe = std::env::current_exe().context("locating this binary")?;
    let mut sim_args: Vec<String> = vec![
        "sim".into(),
        "--episodes".into(),
        args.episodes.to_string(),
        "--max-attempts".into(),
        args.max_attempts.to_string(),
        "--seed".into(),
        args.seed.to_string(),
        "--no-pictures".into(),
        "--stop-scope".into(),
        "episode".into(),
        "--out".into(),
        sim_dir.display().to_string(),
    ];
    if let Some(s) = &args.scenario {
        sim_args.extend(["--scenario".into(), s.clone()]);
    }
    let command = format!("hpsg {}", sim_args.join(" "));
    let log = |name: &str| std::fs::File::create(out.join(name)).with_context(|| format!("creating {name}"));
    let shm_before = shm_segments();
    let mut child = Command::new(&exe)
        .args(&sim_args)
        .stdout(Stdio::from(log("sim.log")?))
        .stderr(Stdio::from(log("sim.stderr.log")?))
        .spawn()
        .context("starting hpsg sim")?;
    let controller = child.id();
    eprintln!("soak: {command} (pid {controller}); sampling every {} ms into {}", args.sample_ms, out.display());
    let start = Instant::now();
    let mut samples = Vec::new();
    let mut twin = None;
    let status = loop {
        if let Some(status) = child.try_wait().context("waiting for hpsg sim")? {
            break status;
        }
        twin =
            twin.or_else(|| procfs::children(controller).into_iter().find(|c| c.is_named("hpsg-twin")).map(|c| c.pid));
        samples.push(Sample {
            t_s: start.elapsed().as_secs_f64(),
            controller_rss_kib: procfs::rss_kib(controller),
            controller_fds: procfs::open_fds(controller),
            twin_rss_kib: twin.and_then(procfs::rss_kib),
            twin_fds: twin.and_then(procfs::open_fds),
            shm_segments: shm_segments(),
        });
        if samples.len() % 120 == 0 {
            eprintln!("soak: {:.0} s, {} samples", start.elapsed().as_secs_f64(), samples.len());
        }
        std::thread::sleep(Duration::from_millis(args.sample_ms));
    };
    let wall_s = start.elapsed().as_secs_f64();
    if !status.success() {
        bail!("hpsg sim exited with {status}; see {}", out.join("sim.stderr.log").display());
    }
    let warm_up_s = args.warm_up_s.unwrap_or((wall_s * 0.1).max(30.0));
    // Let the twin's exit finish before counting what the run left behind.
    std::thread::sleep(Duration::from_millis(500));
    let shm_after = shm_segments();
    let latencies = read_latencies(&sim_dir)?;
    let (misses, timed) = budget_misses(&sim_dir)?;

    let mut criteria = Vec::new();
    for (who, get) in [
        ("controller", (|s: &Sample| s.controller_rss_kib) as fn(&Sample) -> Option<u64>),
        ("twin", |s: &Sample| s.twin_rss_kib),
    ] {
        let points: Vec<(f64, f64)> =
            samples.iter().filter(|s| s.t_s >= warm_up_s).filter_map(|s| get(s).map(|v| (s.t_s, v as f64))).collect();
        let judged_s = points.last().map_or(0.0, |l| l.0) - points.first().map_or(0.0, |f| f.0);
        let slope = slope_per_min(&points).unwrap_or(f64::NAN);
        let judged = judged_s >= args.min_judged_s && !slope.is_nan();
        criteria.push(Criterion {
            name: format!("{who} resident memory slope after warm-up (KiB/min)"),
            measured: slope,
            bound: args.max_rss_slope_kib_per_min,
            pass: judged.then_some(slope <= args.max_rss_slope_kib_per_min),
            note: if judged {
                format!("over {judged_s:.0} s")
            } else {
                format!("not judged: {judged_s:.0} s after the warm-up, {} s needed", args.min_judged_s)
            },
        });
    }
    criteria.push(growth_criterion("controller file descriptors", &samples, warm_up_s, |s| s.controller_fds));
    criteria.push(growth_criterion("twin file descriptors", &samples, warm_up_s, |s| s.twin_fds));
    criteria.push(growth_criterion("iceoryx2 shared-memory segments (host-wide)", &samples, warm_up_s, |s| {
        Some(s.shm_segments)
    }));
    let left = shm_after as f64 - shm_before as f64;
    criteria.push(Criterion {
        name: "iceoryx2 shared-memory segments left after the run (host-wide)".into(),
        measured: left,
        bound: 0.0,
        pass: Some(left <= 0.0),
        note: format!("{shm_before} before the start, {shm_after} after the exit"),
    });
    let rate = if timed == 0 { 0.0 } else { misses as f64 / timed as f64 };
    criteria.push(Criterion {
        name: "stages over budget (fraction)".into(),
        measured: rate,
        bound: args.max_budget_miss_rate,
        pass: Some(rate <= args.max_budget_miss_rate),
        note: format!("{misses} of {timed} timed stages"),
    });
    let quarter = latencies.len() / 4;
    let mut first: Vec<f64> = latencies[..quarter].iter().map(|l| l.frame_to_grasp_ms).collect();
    let mut last: Vec<f64> = latencies[latencies.len() - quarter..].iter().map(|l| l.frame_to_grasp_ms).collect();
    let drift = match (median(&mut first), median(&mut last)) {
        (Some(a), Some(b)) => b - a,
        _ => f64::NAN,
    };
    criteria.push(Criterion {
        name: "frame-to-grasp median drift, last quarter minus first (ms)".into(),
        measured: drift,
        bound: f64::NAN,
        pass: None,
        note: "reported, not judged".into(),
    });
    let pass = criteria.iter().all(|c| c.pass != Some(false));
    let report = SoakReport {
        command: command.clone(),
        wall_s,
        warm_up_s,
        episodes: args.episodes,
        attempts: latencies.len(),
        sim_exit: status.code(),
        criteria: &criteria,
        pass,
        samples: &samples,
        latencies: &latencies,
    };
    std::fs::write(out.join("soak.json"), serde_json::to_string_pretty(&report)?).context("writing soak.json")?;
    std::fs::write(out.join("soak.md"), markdown(&report)).context("writing soak.md")?;
    soak_chart::write_chart(&out.join("soak.png"), &samples, &latencies, warm_up_s)?;
    print!("{}", markdown(&report));
    Ok(if pass { ExitCode::SUCCESS } else { ExitCode::from(1) })
}

fn markdown(r: &SoakReport) -> String {
    let mut s = format!(
        "# Soak of the simulated cell\n\n`{}`: {} episodes, {} attempts in {:.0} s (warm-up {:.0} s), {} samples. \
         Verdict: **{}**.\n\n| criterion | measured | bound | verdict | note |\n|---|---:|---:|---|---|\n",
        r.command,
        r.episodes,
        r.attempts,
        r.wall_s,
        r.warm_up_s,
        r.samples.len(),
        if r.pass { "pass" } else { "FAIL" }
    );
    for c in r.criteria {
        let verdict = match c.pass {
            Some(true) => "pass",
            Some(false) => "FAIL",
            None => "—",
        };
        let bound = if c.bound.is_nan() { "—".to_string() } else { format!("{}", c.bound) };
        s.push_str(&format!("| {} | {:.3} | {bound} | {verdict} | {} |\n", c.name, c.measured, c.note));
    }
    s.push_str("\nPicture: `soak.png`; every sample and attempt: `soak.json`; the run: `sim/`.\n");
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slope_is_per_minute_and_needs_three_points() {
        let pts: Vec<(f64, f64)> = (0..10).map(|i| (i as f64 * 6.0, 1000.0 + i as f64 * 10.0)).collect();
        assert!((slope_per_min(&pts).unwrap() - 100.0).abs() < 1e-9);
        assert!(slope_per_min(&pts[..2]).is_none());
        let flat: Vec<(f64, f64)> = (0..5).map(|i| (i as f64, 7.0)).collect();
        assert_eq!(slope_per_min(&flat), Some(0.0));
    }

    #[test]
    fn growth_is_measured_from_the_first_sample_after_warm_up() {
        let s = |t_s, fds| Sample {
            t_s,
            controller_rss_kib: None,
            controller_fds: Some(fds),
            twin_rss_kib: None,
            twin_fds: None,
            shm_segments: 0,
        };
        let samples = [s(0.0, 50), s(10.0, 30), s(20.0, 31), s(30.0, 30)];
        let c = growth_criterion("fds", &samples, 5.0, |x| x.controller_fds);
        assert_eq!((c.measured, c.pass), (1.0, Some(false)));
        let c = growth_criterion("fds", &samples[..2], 5.0, |x| x.controller_fds);
        assert_eq!((c.measured, c.pass), (0.0, Some(true)));
        assert_eq!(growth_criterion("fds", &samples, 99.0, |x| x.controller_fds).pass, None);
    }
}
