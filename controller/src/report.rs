//! The run report of `hpsg sim` / `hpsg run`: `report.json` (machine-readable, versioned)
//! and `report.html` (self-contained: inline CSS and SVG, no scripts, no external assets;
//! the per-attempt pictures already in the run directory are linked relative to it).
//!
//! # What is counted (the paper's metrics, section IV-B; DESIGN.md §6)
//!
//! * An **attempt** is every [`AttemptRecord`] except those whose fault is
//!   [`CellFault::NoAction`]: "every action masked" means no grasp was chosen (the
//!   supervisor already drops those records and ends the episode as `nothing_graspable`;
//!   any that reach the report are ignored here too). Everything else counts, in
//!   particular:
//!   - [`CellFault::Unplannable`] (IK failure, envelope violation): an attempt **with no
//!     motion** — a failed grasp, no collision, the scene unchanged;
//!   - the record of a fault that stopped the run before motion (frame timeout, camera
//!     gone, model runtime) is likewise a failed attempt with no motion, as in the
//!     supervisor's [`EpisodeRecord::attempts`].
//!
//!   "No motion" means the record has no `command`: no grasp was sent to the arm.
//! * **Grasp success rate** = successful grasps / attempts.
//! * **Completion rate** (the paper's) = episodes in which **every object was grasped
//!   successfully** / episodes: successful grasps >= objects at the start. An object pushed
//!   out of the workspace is not a completion.
//! * **Cleared rate** (reported beside it; the looser figure earlier reports called
//!   completion) = episodes whose workspace ended empty, however the objects left it
//!   (episode end `cleared`, or the ground truth after its last attempt says none is left).
//! * **Collision rate** = attempts with a collision during the descent / attempts.
//!
//! All three come from the **ground truth** ([`AttemptRecord::truth`], the MuJoCo twin):
//! they are computed only when the outcome of every attempt is known — it has a truth
//! record, or it had no motion — and a truth source was present at all (some attempt has
//! truth, or some episode knows its object count). Otherwise (a real cell, or the twin
//! failed to answer) they are `null` in JSON and "n/a" in text. The **device-view**
//! success rate (the gripper's object flag, [`AttemptRecord::device_success`]) is always
//! reported; on the twin the report also counts where the two verdicts disagree.
//!
//! Rates are pooled over the run (as the paper's Table I: all successes over all
//! attempts). Per-episode means of the success and collision ratios (episodes with at
//! least one attempt) are given beside them. All rates are fractions in \[0, 1\]; a rate
//! with a zero denominator is `None` (`null`), never NaN.

use crate::cell::{AttemptRecord, CellFault, EpisodeEnd, EpisodeRecord};
use crate::telemetry::{Stage, StageSummary};
use anyhow::Context as _;
use serde::Serialize;
use std::collections::BTreeMap;
use std::fmt::{self, Write as _};
use std::path::{Path, PathBuf};

/// `format` field of `report.json`.
pub const REPORT_FORMAT: &str = "hpsg-run-report";
/// `version` field of `report.json`; bumped on any incompatible change.
pub const REPORT_VERSION: u32 = 1;
/// File names inside the run directory.
pub const JSON_FILE: &str = "report.json";
pub const HTML_FILE: &str = "report.html";

/// The run's metrics and counts (see the module docs for the definitions).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunSummary {
    pub episodes: usize,
    /// Attempts (records other than `no_action`).
    pub attempts: usize,
    /// Attempts that never moved the arm (no command: unplannable, or a stop before motion).
    pub attempts_without_motion: usize,
    /// The three metrics below come from the simulator's ground truth.
    pub ground_truth: bool,
    /// Successful grasps (ground truth).
    pub successes: Option<usize>,
    /// Attempts with a collision during the descent (ground truth).
    pub collisions: Option<usize>,
    /// Episodes in which every object was grasped successfully (ground truth; the paper's
    /// completion).
    pub completed_episodes: Option<usize>,
    /// Episodes whose workspace ended empty, pushed-out objects included (ground truth).
    pub cleared_episodes: Option<usize>,
    pub grasp_success_rate: Option<f64>,
    pub completion_rate: Option<f64>,
    pub cleared_rate: Option<f64>,
    pub collision_rate: Option<f64>,
    /// Mean over episodes (with at least one attempt) of each episode's success ratio.
    pub grasp_success_rate_episode_mean: Option<f64>,
    /// Mean over episodes (with at least one attempt) of each episode's collision ratio.
    pub collision_rate_episode_mean: Option<f64>,
    /// Successes by the devices' own verdict (the object flag at the drop-off).
    pub device_successes: usize,
    pub device_success_rate: Option<f64>,
    /// Attempts where the device verdict differs from the ground truth (`None` without it).
    pub device_truth_disagreements: Option<usize>,
    pub mean_attempts_per_episode: Option<f64>,
    /// Attempts executed with a fallback candidate because the selected action could not
    /// be planned (the controller tries up to 3 more; training counts such an action as a
    /// failed attempt instead).
    pub fallback_attempts: usize,
    /// Candidates refused by the planner over the run.
    pub refused_candidates: usize,
    /// Closes that timed out on the gripper (fingers stalled without an object flag).
    pub gripper_close_timeouts: usize,
    /// Faults recorded on attempts, by kind (snake_case).
    pub faults: BTreeMap<&'static str, usize>,
    /// Faults that stopped an episode (and the run), by kind.
    pub stop_faults: BTreeMap<&'static str, usize>,
    /// Why episodes ended, by kind (snake_case).
    pub episode_ends: BTreeMap<&'static str, usize>,
}

/// Everything the report shows. The slices are the run's records as the supervisor
/// produced them; `stages` is [`crate::telemetry::StageHistograms::summary`].
#[derive(Debug, Clone)]
pub struct RunReport<'a> {
    pub title: String,
    /// Model file or id (provenance).
    pub model: String,
    /// Cell file or description.
    pub cell: String,
    pub started_utc: String,
    pub wall_s: f64,
    pub episodes: &'a [EpisodeRecord],
    pub attempts: &'a [AttemptRecord],
    pub stages: &'a [StageSummary],
    pub frames_accepted: u64,
    /// Rejected frames per kind, e.g. `{"stale": 2, "corrupt": 0}`.
    pub frames_rejected: serde_json::Value,
    /// Commands the envelope check refused at the last line before the arm (should be 0).
    pub envelope_refusals: u64,
    pub commands_checked: usize,
}

/// Whether a record counts as a grasp attempt (everything but `no_action`).
fn is_attempt(a: &AttemptRecord) -> bool {
    a.fault != Some(CellFault::NoAction)
}

/// No grasp was sent to the arm.
fn without_motion(a: &AttemptRecord) -> bool {
    a.command.is_none()
}

/// `(success, collision)` by the ground truth; an attempt without motion is known to be
/// a failure without collision. `None`: unknown.
fn true_outcome(a: &AttemptRecord) -> Option<(bool, bool)> {
    match &a.truth {
        Some(t) => Some((t.success, t.collision)),
        None if without_motion(a) => Some((false, false)),
        None => None,
    }
}

fn ratio(num: usize, den: usize) -> Option<f64> {
    (den > 0).then(|| num as f64 / den as f64)
}

fn mean(values: &[f64]) -> Option<f64> {
    (!values.is_empty()).then(|| values.iter().sum::<f64>() / values.len() as f64)
}

/// Per-episode tallies from the attempt records.
#[derive(Default)]
struct EpisodeTally {
    attempts: usize,
    successes: usize,
    collisions: usize,
    /// `(attempt number, objects remaining by the truth)` of the latest attempt.
    last: Option<(u32, Option<usize>)>,
}

/// The metrics and counts of a run (see the module docs for what counts).
pub fn summarize(episodes: &[EpisodeRecord], attempts: &[AttemptRecord]) -> RunSummary {
    let counted: Vec<&AttemptRecord> = attempts.iter().filter(|a| is_attempt(a)).collect();
    let outcomes: Vec<Option<(bool, bool)>> = counted.iter().map(|a| true_outcome(a)).collect();
    let truth_source =
        counted.iter().any(|a| a.truth.is_some()) || episodes.iter().any(|e| e.objects_at_start.is_some());
    let ground_truth = truth_source && outcomes.iter().all(Option::is_some);

    let mut per_episode: BTreeMap<u32, EpisodeTally> = BTreeMap::new();
    let mut faults = BTreeMap::new();
    for (a, outcome) in counted.iter().zip(&outcomes) {
        let tally = per_episode.entry(a.episode).or_default();
        tally.attempts += 1;
        if let Some((success, collision)) = *outcome {
            tally.successes += usize::from(success);
            tally.collisions += usize::from(collision);
        }
        if tally.last.is_none_or(|(n, _)| a.attempt >= n) {
            tally.last = Some((a.attempt, a.truth.as_ref().map(|t| t.objects_remaining)));
        }
        if let Some(f) = a.fault {
            *faults.entry(f.name()).or_insert(0) += 1;
        }
    }
    let mut stop_faults = BTreeMap::new();
    let mut episode_ends = BTreeMap::new();
    for e in episodes {
        *episode_ends.entry(e.end.name()).or_insert(0) += 1;
        if let Some(f) = e.stop_fault {
            *stop_faults.entry(f.name()).or_insert(0) += 1;
        }
    }

    let n = counted.len();
    let device_successes = counted.iter().filter(|a| a.device_success).count();
    let (successes, collisions, completed, cleared, disagreements) = if ground_truth {
        let successes = outcomes.iter().flatten().filter(|(s, _)| *s).count();
        let collisions = outcomes.iter().flatten().filter(|(_, c)| *c).count();
        let completed = episodes
            .iter()
            .filter(|e| {
                let grasped = per_episode.get(&e.episode).map_or(0, |t| t.successes);
                e.objects_at_start.is_some_and(|n| n > 0 && grasped >= n)
            })
            .count();
        let cleared = episodes
            .iter()
            .filter(|e| {
                e.end == EpisodeEnd::Cleared
                    || per_episode.get(&e.episode).and_then(|t| t.last).is_some_and(|(_, left)| left == Some(0))
            })
            .count();
        let disagreements =
            counted.iter().zip(&outcomes).filter(|(a, o)| o.is_some_and(|(s, _)| s != a.device_success));
        (Some(successes), Some(collisions), Some(completed), Some(cleared), Some(disagreements.count()))
    } else {
        (None, None, None, None, None)
    };
    // Per-episode ratios, over the listed episodes that have attempts.
    let episode_ratios = |pick: fn(&EpisodeTally) -> usize| -> Option<f64> {
        let ratios: Vec<f64> = episodes
            .iter()
            .filter_map(|e| per_episode.get(&e.episode))
            .filter_map(|t| ratio(pick(t), t.attempts))
            .collect();
        mean(&ratios)
    };
    let (success_mean, collision_mean) =
        if ground_truth { (episode_ratios(|t| t.successes), episode_ratios(|t| t.collisions)) } else { (None, None) };

    RunSummary {
        episodes: episodes.len(),
        attempts: n,
        attempts_without_motion: counted.iter().filter(|a| without_motion(a)).count(),
        ground_truth,
        successes,
        collisions,
        completed_episodes: completed,
        cleared_episodes: cleared,
        grasp_success_rate: successes.and_then(|s| ratio(s, n)),
        completion_rate: completed.and_then(|c| ratio(c, episodes.len())),
        cleared_rate: cleared.and_then(|c| ratio(c, episodes.len())),
        collision_rate: collisions.and_then(|c| ratio(c, n)),
        grasp_success_rate_episode_mean: success_mean,
        collision_rate_episode_mean: collision_mean,
        device_successes,
        device_success_rate: ratio(device_successes, n),
        device_truth_disagreements: disagreements,
        mean_attempts_per_episode: ratio(n, episodes.len()),
        fallback_attempts: counted.iter().filter(|a| a.refused_candidates > 0 && a.command.is_some()).count(),
        refused_candidates: counted.iter().map(|a| a.refused_candidates as usize).sum(),
        gripper_close_timeouts: counted
            .iter()
            .filter(|a| {
                a.fault == Some(CellFault::DeviceTimeout)
                    && a.fault_device == Some(hpsg_hal::devices::Device::Gripper)
                    && a.fault_phase == Some(hpsg_hal::devices::GraspPhase::Close)
            })
            .count(),
        faults,
        stop_faults,
        episode_ends,
    }
}

/// A rate as a percentage with two decimals (as in the paper's tables), or "n/a".
fn pct(rate: Option<f64>) -> String {
    match rate {
        Some(r) if r.is_finite() => format!("{:.2} %", r * 100.0),
        _ => "n/a".to_string(),
    }
}

/// "40.00 % (2/5)" or "n/a".
fn pct_of(rate: Option<f64>, num: Option<usize>, den: usize) -> String {
    match (rate, num) {
        (Some(_), Some(k)) => format!("{} ({k}/{den})", pct(rate)),
        _ => "n/a".to_string(),
    }
}

fn counts_text(counts: &BTreeMap<&'static str, usize>) -> String {
    let parts: Vec<String> = counts.iter().map(|(k, v)| format!("{k} {v}")).collect();
    parts.join(", ")
}

/// One human line for the terminal, e.g.
/// `5 episodes, 42 attempts (8.4/episode): grasp success 88.10 % (37/42), completion
/// 100.00 % (5/5), collision 4.76 % (2/42) [ground truth; cleared 100.00 % (5/5)]; device
/// view 85.71 % (36/42)`.
pub fn summary_line(s: &RunSummary) -> String {
    let per_episode = match s.mean_attempts_per_episode {
        Some(m) if m.is_finite() => format!(" ({m:.1}/episode)"),
        _ => String::new(),
    };
    let mut line = format!("{} episodes, {} attempts{per_episode}: ", s.episodes, s.attempts);
    let device = pct_of(s.device_success_rate, Some(s.device_successes), s.attempts);
    if s.ground_truth {
        line += &format!(
            "grasp success {}, completion {}, collision {} [ground truth; cleared {}]; device view {device}",
            pct_of(s.grasp_success_rate, s.successes, s.attempts),
            pct_of(s.completion_rate, s.completed_episodes, s.episodes),
            pct_of(s.collision_rate, s.collisions, s.attempts),
            pct_of(s.cleared_rate, s.cleared_episodes, s.episodes),
        );
        if let Some(d) = s.device_truth_disagreements.filter(|d| *d > 0) {
            line += &format!(" ({d} disagree with the truth)");
        }
    } else {
        line += &format!("grasp success {device} [device view; no ground truth], completion n/a, collision n/a");
    }
    if !s.faults.is_empty() {
        line += &format!("; faults: {}", counts_text(&s.faults));
    }
    if !s.stop_faults.is_empty() {
        line += &format!("; stopped by: {}", counts_text(&s.stop_faults));
    }
    line
}

/// The JSON document (`report.json`).
#[derive(Serialize)]
struct JsonReport<'r> {
    format: &'static str,
    version: u32,
    generator: &'static str,
    title: &'r str,
    model: &'r str,
    cell: &'r str,
    started_utc: &'r str,
    wall_s: f64,
    summary: &'r RunSummary,
    frames: JsonFrames<'r>,
    safety: JsonSafety,
    stages: &'r [StageSummary],
    episodes: &'r [EpisodeRecord],
    attempts: &'r [AttemptRecord],
}

#[derive(Serialize)]
struct JsonFrames<'r> {
    accepted: u64,
    rejected: &'r serde_json::Value,
}

#[derive(Serialize)]
struct JsonSafety {
    envelope_refusals: u64,
    commands_checked: usize,
}

const GENERATOR: &str = concat!("hpsg ", env!("CARGO_PKG_VERSION"));

fn json_document(report: &RunReport, summary: &RunSummary) -> serde_json::Result<Vec<u8>> {
    let doc = JsonReport {
        format: REPORT_FORMAT,
        version: REPORT_VERSION,
        generator: GENERATOR,
        title: &report.title,
        model: &report.model,
        cell: &report.cell,
        started_utc: &report.started_utc,
        wall_s: report.wall_s,
        summary,
        frames: JsonFrames { accepted: report.frames_accepted, rejected: &report.frames_rejected },
        safety: JsonSafety { envelope_refusals: report.envelope_refusals, commands_checked: report.commands_checked },
        stages: report.stages,
        episodes: report.episodes,
        attempts: report.attempts,
    };
    let mut bytes = serde_json::to_vec_pretty(&doc)?;
    bytes.push(b'\n');
    Ok(bytes)
}

/// Write `report.json` and `report.html` into `dir` (created if needed). Pictures named
/// by the attempts are linked relative to `dir`; a missing one is shown as missing.
/// Each file is written to a temporary name and renamed, so a reader never sees half a
/// report. Returns the two paths.
pub fn write_report(dir: &Path, report: &RunReport) -> anyhow::Result<(PathBuf, PathBuf)> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating the report directory {}", dir.display()))?;
    let summary = summarize(report.episodes, report.attempts);
    let json = json_document(report, &summary).context("serialising the run report")?;
    let json_path = dir.join(JSON_FILE);
    write_file(&json_path, &json)?;
    let html = render_html(report, &summary, &|picture| dir.join(picture).is_file())
        .map_err(|_| anyhow::anyhow!("formatting the HTML report failed"))?;
    let html_path = dir.join(HTML_FILE);
    write_file(&html_path, html.as_bytes())?;
    Ok((json_path, html_path))
}

fn write_file(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let tmp = path.with_file_name(format!(".{name}.tmp"));
    std::fs::write(&tmp, bytes).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("renaming {} to {}", tmp.display(), path.display()))
}

// ---------------------------------------------------------------------------------------
// HTML

/// Text escaped for HTML element content and quoted attribute values.
pub struct Esc<'a>(&'a str);

impl fmt::Display for Esc<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let mut rest = self.0;
        while let Some(i) = rest.find(['&', '<', '>', '"', '\'']) {
            f.write_str(&rest[..i])?;
            f.write_str(match rest.as_bytes()[i] {
                b'&' => "&amp;",
                b'<' => "&lt;",
                b'>' => "&gt;",
                b'"' => "&quot;",
                _ => "&#39;",
            })?;
            rest = &rest[i + 1..];
        }
        f.write_str(rest)
    }
}

/// `s` escaped for HTML text and (quoted) attribute values (`& < > " '`), as a value to
/// format (`write!(h, "<td>{}</td>", html_escape(msg))`) or `.to_string()`.
pub fn html_escape(s: &str) -> Esc<'_> {
    Esc(s)
}

/// A relative file path as a URL path: every byte outside `A-Z a-z 0-9 - . _ ~ /` is
/// percent-encoded (so `a b#1.png` stays a file name and `x:y.png` is not a URL scheme).
/// Backslashes become `/`.
fn url_path(path: &str) -> String {
    let mut out = String::with_capacity(path.len());
    for b in path.bytes() {
        match b {
            b'A'..=b'Z' | b'a'..=b'z' | b'0'..=b'9' | b'-' | b'.' | b'_' | b'~' | b'/' => out.push(b as char),
            b'\\' => out.push('/'),
            _ => {
                let _ = write!(out, "%{b:02X}");
            }
        }
    }
    out
}

/// A number of milliseconds for a label: three significant digits or so.
fn fmt_ms(v: f64) -> String {
    if !v.is_finite() {
        "–".to_string()
    } else if v.abs() < 1.0 {
        format!("{v:.3}")
    } else if v.abs() < 10.0 {
        format!("{v:.2}")
    } else if v.abs() < 100.0 {
        format!("{v:.1}")
    } else {
        format!("{v:.0}")
    }
}

fn fmt_f(v: f64, decimals: usize) -> String {
    if v.is_finite() { format!("{v:.decimals$}") } else { "–".to_string() }
}

fn yes_no(v: bool) -> &'static str {
    if v { "yes" } else { "no" }
}

const CSS: &str = "\
body{font-family:system-ui,-apple-system,'Segoe UI',Roboto,sans-serif;margin:2em auto;max-width:1200px;\
padding:0 1em;color:#222;line-height:1.4}
h1{margin-bottom:.2em}h2{margin-top:1.8em;border-bottom:1px solid #ddd;padding-bottom:.2em}
.meta{color:#555;margin-top:0}.note{color:#666;font-size:.9em}
table{border-collapse:collapse;margin:.6em 0;font-size:.9em}
th,td{border:1px solid #ddd;padding:.25em .55em;text-align:right;vertical-align:top}
th{background:#f3f4f6;text-align:center}td.l,th.l{text-align:left}
tbody tr:nth-child(even){background:#fafafa}
table.metrics td,table.metrics th{font-size:1.05em;padding:.4em .9em}
.ok{color:#1a7f37}.bad{color:#c62828;font-weight:600}.muted{color:#888}
td.disagree{background:#fff3cd}
.fault{font-family:ui-monospace,monospace;color:#c62828}
small.msg{color:#555;display:block;max-width:28em;text-align:left;white-space:pre-wrap}
img.thumb{width:96px;height:auto;border:1px solid #ccc;display:block}
svg{display:block;margin:.6em 0;max-width:100%;height:auto}
svg text{font-family:system-ui,sans-serif;font-size:12px;fill:#333}
.legend span{display:inline-block;width:.9em;height:.9em;margin:0 .3em 0 1em;vertical-align:middle}
footer{margin-top:3em;color:#888;font-size:.85em}
";

/// Bar colours: p50, p99, max.
const BAR_COLOURS: [&str; 3] = ["#4e79a7", "#f28e2b", "#e15759"];

fn render_html(
    report: &RunReport,
    s: &RunSummary,
    picture_exists: &dyn Fn(&str) -> bool,
) -> Result<String, fmt::Error> {
    let mut h = String::with_capacity(16 * 1024 + report.attempts.len() * 600);
    let title = html_escape(&report.title);
    writeln!(h, "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">")?;
    writeln!(h, "<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">")?;
    writeln!(h, "<title>{title}</title>\n<style>\n{CSS}</style>\n</head>\n<body>")?;
    writeln!(h, "<header>\n<h1>{title}</h1>")?;
    // Header facts; empty ones are left out.
    let mut meta = Vec::new();
    for (label, value) in [("model", &report.model), ("cell", &report.cell), ("started", &report.started_utc)] {
        if !value.is_empty() {
            meta.push(format!("{label} <b>{}</b>", html_escape(value)));
        }
    }
    if report.wall_s.is_finite() {
        meta.push(format!("wall time {} s", fmt_f(report.wall_s, 1)));
    }
    writeln!(h, "<p class=\"meta\">{}</p>\n</header>", meta.join(" · "))?;
    metrics_section(&mut h, s)?;
    safety_section(&mut h, report)?;
    latency_section(&mut h, report)?;
    episodes_section(&mut h, report.episodes)?;
    attempts_section(&mut h, report.attempts, picture_exists)?;
    writeln!(
        h,
        "<footer>Written by {GENERATOR}. Machine-readable: <a href=\"{JSON_FILE}\">{JSON_FILE}</a> \
         (format {REPORT_FORMAT} v{REPORT_VERSION}).</footer>\n</body>\n</html>"
    )?;
    Ok(h)
}

fn metrics_section(h: &mut String, s: &RunSummary) -> fmt::Result {
    writeln!(h, "<section id=\"metrics\">\n<h2>Metrics</h2>\n<table class=\"metrics\">")?;
    writeln!(
        h,
        "<thead><tr><th class=\"l\">outcome from</th><th>grasp success rate</th><th>completion rate</th>\
         <th>collision rate</th><th>episodes</th><th>attempts</th></tr></thead>\n<tbody>"
    )?;
    if s.ground_truth {
        writeln!(
            h,
            "<tr><td class=\"l\">ground truth (simulator)</td><td><b>{}</b></td><td><b>{}</b></td><td><b>{}</b></td>\
             <td>{}</td><td>{}</td></tr>",
            html_escape(&pct_of(s.grasp_success_rate, s.successes, s.attempts)),
            html_escape(&pct_of(s.completion_rate, s.completed_episodes, s.episodes)),
            html_escape(&pct_of(s.collision_rate, s.collisions, s.attempts)),
            s.episodes,
            s.attempts
        )?;
    } else {
        writeln!(
            h,
            "<tr><td class=\"l\">ground truth</td><td class=\"muted\">n/a</td><td class=\"muted\">n/a</td>\
             <td class=\"muted\">n/a</td><td>{}</td><td>{}</td></tr>",
            s.episodes, s.attempts
        )?;
    }
    writeln!(
        h,
        "<tr><td class=\"l\">device view (object flag)</td><td>{}</td><td class=\"muted\">n/a</td>\
         <td class=\"muted\">n/a</td><td>{}</td><td>{}</td></tr>\n</tbody>\n</table>",
        html_escape(&pct_of(s.device_success_rate, Some(s.device_successes), s.attempts)),
        s.episodes,
        s.attempts
    )?;
    writeln!(h, "<table>\n<tbody>")?;
    let row = |h: &mut String, k: &str, v: &str| {
        writeln!(h, "<tr><th class=\"l\">{}</th><td class=\"l\">{}</td></tr>", html_escape(k), html_escape(v))
    };
    let mean = s.mean_attempts_per_episode.map_or("n/a".to_string(), |m| fmt_f(m, 2));
    row(h, "mean attempts per episode", &mean)?;
    row(h, "attempts without motion", &s.attempts_without_motion.to_string())?;
    if s.ground_truth {
        row(h, "grasp success rate, mean of episodes", &pct(s.grasp_success_rate_episode_mean))?;
        row(h, "collision rate, mean of episodes", &pct(s.collision_rate_episode_mean))?;
        let d = s.device_truth_disagreements.map_or("n/a".to_string(), |d| d.to_string());
        row(h, "device verdict ≠ ground truth", &d)?;
        row(
            h,
            "cleared rate (workspace empty, pushed-out objects included)",
            &pct_of(s.cleared_rate, s.cleared_episodes, s.episodes),
        )?;
    }
    row(h, "gripper closes that timed out", &s.gripper_close_timeouts.to_string())?;
    row(
        h,
        "attempts run with a fallback candidate (selected action unplannable)",
        &format!("{} ({} candidates refused)", s.fallback_attempts, s.refused_candidates),
    )?;
    let or_none = |m: &BTreeMap<&'static str, usize>| if m.is_empty() { "none".to_string() } else { counts_text(m) };
    row(h, "episode ends", &or_none(&s.episode_ends))?;
    row(h, "faults on attempts", &or_none(&s.faults))?;
    row(h, "faults that stopped the run", &or_none(&s.stop_faults))?;
    writeln!(h, "</tbody>\n</table>")?;
    writeln!(
        h,
        "<p class=\"note\">Grasp success rate = successful grasps / attempts; completion rate = episodes in which \
         every object was grasped successfully / episodes (the paper's definition; the cleared rate also counts \
         objects pushed out of the workspace); collision rate = attempts with a collision during the descent / \
         attempts (pooled over the run). Every record except <code>no_action</code> is an attempt; \
         <code>unplannable</code> ones are failed attempts with no motion. The three metrics come from the \
         simulator's ground truth and are n/a without it; the device view uses the gripper's object flag.</p>\n\
         </section>"
    )
}

fn safety_section(h: &mut String, r: &RunReport) -> fmt::Result {
    writeln!(h, "<section id=\"safety\">\n<h2>Safety and frames</h2>")?;
    let class = if r.envelope_refusals == 0 { "ok" } else { "bad" };
    writeln!(
        h,
        "<p>Envelope refusals: <span class=\"{class}\">{}</span> of {} commands checked (should be 0: the \
         planner must never produce a pose outside the envelope).</p>",
        r.envelope_refusals, r.commands_checked
    )?;
    writeln!(h, "<p>Frames accepted: {}.", r.frames_accepted)?;
    match &r.frames_rejected {
        serde_json::Value::Object(kinds) => {
            let total: u64 = kinds.values().filter_map(serde_json::Value::as_u64).sum();
            writeln!(h, " Rejected: {total}.</p>")?;
            if !kinds.is_empty() {
                writeln!(
                    h,
                    "<table>\n<thead><tr><th class=\"l\">rejected, by kind</th><th>frames</th></tr></thead>\n<tbody>"
                )?;
                for (kind, v) in kinds {
                    let count = v.as_u64().map_or_else(|| v.to_string(), |c| c.to_string());
                    let class = if v.as_u64().unwrap_or(0) > 0 { " class=\"bad\"" } else { "" };
                    writeln!(
                        h,
                        "<tr><td class=\"l\">{}</td><td{class}>{}</td></tr>",
                        html_escape(kind),
                        html_escape(&count)
                    )?;
                }
                writeln!(h, "</tbody>\n</table>")?;
            }
        }
        serde_json::Value::Null => writeln!(h, " Rejected: n/a.</p>")?,
        other => writeln!(h, " Rejected: {}.</p>", html_escape(&other.to_string()))?,
    }
    writeln!(h, "</section>")
}

fn latency_section(h: &mut String, r: &RunReport) -> fmt::Result {
    writeln!(h, "<section id=\"latency\">\n<h2>Latency</h2>")?;
    if r.stages.is_empty() {
        writeln!(h, "<p class=\"note\">No stage latencies recorded.</p>")?;
    } else {
        writeln!(
            h,
            "<table>\n<thead><tr><th class=\"l\">stage</th><th>samples</th><th>p50 ms</th><th>p99 ms</th>\
             <th>max ms</th><th>mean ms</th><th>budget misses</th></tr></thead>\n<tbody>"
        )?;
        for st in r.stages {
            let class = if st.budget_misses > 0 { " class=\"bad\"" } else { "" };
            writeln!(
                h,
                "<tr><td class=\"l\">{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td{class}>{}</td></tr>",
                html_escape(st.stage),
                st.count,
                fmt_ms(st.p50_ms),
                fmt_ms(st.p99_ms),
                fmt_ms(st.max_ms),
                fmt_ms(st.mean_ms),
                st.budget_misses
            )?;
        }
        writeln!(h, "</tbody>\n</table>")?;
        stage_bar_chart(h, r.stages)?;
    }
    frame_to_grasp_plot(h, r.attempts, r.stages)?;
    writeln!(h, "</section>")
}

/// An axis: linear from 0, or logarithmic over whole decades.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Scale {
    Linear { hi: f64, step: f64 },
    Log { lo_exp: i32, hi_exp: i32 },
}

/// 1, 2 or 5 times a power of ten, at least `x`.
fn nice_step(x: f64) -> f64 {
    if !(x.is_finite() && x > 0.0) {
        return 1.0;
    }
    let e = 10f64.powf(x.log10().floor());
    let f = x / e;
    let n = if f <= 1.0 {
        1.0
    } else if f <= 2.0 {
        2.0
    } else if f <= 5.0 {
        5.0
    } else {
        10.0
    };
    n * e
}

impl Scale {
    /// Linear from 0 to about `max` in ~5 steps.
    fn linear(max: f64) -> Self {
        let max = if max.is_finite() && max > 0.0 { max } else { 1.0 };
        let step = nice_step(max / 5.0);
        Scale::Linear { hi: (max / step).ceil().max(1.0) * step, step }
    }

    /// Logarithmic when positive values span more than `50x`, else linear.
    fn for_range(min_pos: f64, max: f64) -> Self {
        if min_pos > 0.0 && max.is_finite() && max / min_pos > 50.0 {
            let lo_exp = min_pos.log10().floor() as i32;
            let hi_exp = (max.log10().ceil() as i32).max(lo_exp + 1);
            Scale::Log { lo_exp, hi_exp }
        } else {
            Scale::linear(max)
        }
    }

    /// Position of `v` in [0, 1].
    fn frac(self, v: f64) -> f64 {
        if !v.is_finite() {
            return 0.0;
        }
        let f = match self {
            Scale::Linear { hi, .. } => v / hi,
            Scale::Log { lo_exp, hi_exp } => {
                if v <= 0.0 {
                    0.0
                } else {
                    (v.log10() - f64::from(lo_exp)) / f64::from(hi_exp - lo_exp)
                }
            }
        };
        f.clamp(0.0, 1.0)
    }

    /// Tick values and their labels.
    fn ticks(self) -> Vec<(f64, String)> {
        match self {
            Scale::Linear { hi, step } => {
                let n = ((hi / step).round() as usize).min(20);
                (0..=n)
                    .map(|k| {
                        let v = k as f64 * step;
                        let decimals = if step >= 1.0 { 0 } else { (-step.log10().floor()) as usize };
                        (v, format!("{v:.decimals$}"))
                    })
                    .collect()
            }
            Scale::Log { lo_exp, hi_exp } => (lo_exp..=hi_exp)
                .map(|e| {
                    let v = 10f64.powi(e);
                    let decimals = if e < 0 { (-e) as usize } else { 0 };
                    (v, format!("{v:.decimals$}"))
                })
                .collect(),
        }
    }

    fn is_log(self) -> bool {
        matches!(self, Scale::Log { .. })
    }
}

/// Horizontal grouped bars: p50, p99 and max per stage (ms).
fn stage_bar_chart(h: &mut String, stages: &[StageSummary]) -> fmt::Result {
    let values =
        || stages.iter().filter(|s| s.count > 0).flat_map(|s| [s.p50_ms, s.p99_ms, s.max_ms]).filter(|v| v.is_finite());
    let max = values().fold(0.0f64, f64::max);
    let min_pos = values().filter(|v| *v > 0.0).fold(f64::INFINITY, f64::min);
    if max <= 0.0 {
        return writeln!(h, "<p class=\"note\">No stage has latency samples yet.</p>");
    }
    let scale = Scale::for_range(min_pos, max);
    let (label_w, plot_w, value_w) = (130.0, 560.0, 70.0);
    let (bar_h, group_gap, top, bottom) = (9.0, 10.0, 10.0, 34.0);
    let group_h = 3.0 * bar_h + group_gap;
    let width = label_w + plot_w + value_w;
    let height = top + group_h * stages.len() as f64 + bottom;
    let axis = if scale.is_log() { "log scale" } else { "linear scale" };
    writeln!(
        h,
        "<p class=\"legend\">Stage latency, ms ({axis}):<span style=\"background:{}\"></span>p50\
         <span style=\"background:{}\"></span>p99<span style=\"background:{}\"></span>max</p>",
        BAR_COLOURS[0], BAR_COLOURS[1], BAR_COLOURS[2]
    )?;
    writeln!(
        h,
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{width}\" height=\"{height}\" viewBox=\"0 0 {width} {height}\" \
         role=\"img\" aria-label=\"p50, p99 and max latency per stage in milliseconds\">\n\
         <title>Stage latency (ms): p50, p99, max</title>"
    )?;
    let plot_bottom = height - bottom;
    for (v, label) in scale.ticks() {
        let x = label_w + scale.frac(v) * plot_w;
        writeln!(
            h,
            "<line x1=\"{x:.1}\" y1=\"{top}\" x2=\"{x:.1}\" y2=\"{plot_bottom}\" stroke=\"#e5e5e5\"/>\
             <text x=\"{x:.1}\" y=\"{:.1}\" text-anchor=\"middle\">{}</text>",
            plot_bottom + 16.0,
            html_escape(&label)
        )?;
    }
    writeln!(
        h,
        "<text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\">ms</text>",
        label_w + plot_w / 2.0,
        plot_bottom + 30.0
    )?;
    for (i, st) in stages.iter().enumerate() {
        let y0 = top + i as f64 * group_h;
        writeln!(
            h,
            "<text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"end\">{}</text>",
            label_w - 8.0,
            y0 + 1.5 * bar_h + 4.0,
            html_escape(st.stage)
        )?;
        if st.count == 0 {
            writeln!(
                h,
                "<text x=\"{:.1}\" y=\"{:.1}\" fill=\"#888\">no samples</text>",
                label_w + 4.0,
                y0 + 1.5 * bar_h + 4.0
            )?;
            continue;
        }
        for (k, (name, v)) in [("p50", st.p50_ms), ("p99", st.p99_ms), ("max", st.max_ms)].into_iter().enumerate() {
            let y = y0 + k as f64 * bar_h;
            let mut w = scale.frac(v) * plot_w;
            if v.is_finite() && v > 0.0 {
                w = w.max(1.0);
            }
            writeln!(
                h,
                "<rect x=\"{label_w}\" y=\"{y:.1}\" width=\"{w:.1}\" height=\"{:.1}\" fill=\"{}\">\
                 <title>{} {name}: {} ms</title></rect>\
                 <text x=\"{:.1}\" y=\"{:.1}\" font-size=\"10\">{}</text>",
                bar_h - 1.0,
                BAR_COLOURS[k],
                html_escape(st.stage),
                fmt_ms(v),
                label_w + w + 4.0,
                y + bar_h - 1.5,
                fmt_ms(v)
            )?;
        }
    }
    writeln!(h, "<line x1=\"{label_w}\" y1=\"{top}\" x2=\"{label_w}\" y2=\"{plot_bottom}\" stroke=\"#555\"/>\n</svg>")
}

/// Line plot of each attempt's `frame_to_grasp` time over the run (attempts that were
/// perceived and planned), with the run's p50 and p99 as dashed lines.
fn frame_to_grasp_plot(h: &mut String, attempts: &[AttemptRecord], stages: &[StageSummary]) -> fmt::Result {
    let idx = Stage::FrameToGrasp.index();
    let points: Vec<(&AttemptRecord, f64)> = attempts
        .iter()
        .filter(|a| is_attempt(a))
        .filter_map(|a| a.stage_ms.as_ref().and_then(|ms| ms.get(idx)).map(|v| (a, *v)))
        .filter(|(_, v)| v.is_finite() && *v >= 0.0)
        .collect();
    writeln!(h, "<h3>Frame to grasp, per attempt</h3>")?;
    if points.is_empty() {
        return writeln!(h, "<p class=\"note\">No attempt was planned: nothing to plot.</p>");
    }
    let summary = stages.iter().find(|s| s.stage == "frame_to_grasp" && s.count > 0);
    let refs: Vec<(&str, f64)> = summary
        .map(|s| vec![("p50", s.p50_ms), ("p99", s.p99_ms)])
        .unwrap_or_default()
        .into_iter()
        .filter(|(_, v)| v.is_finite() && *v > 0.0)
        .collect();
    let max = points.iter().map(|(_, v)| *v).chain(refs.iter().map(|(_, v)| *v)).fold(0.0f64, f64::max);
    let scale = Scale::linear(max);
    let (left, right, top, bottom) = (60.0, 50.0, 12.0, 42.0);
    let (width, height) = (760.0, 280.0);
    let (pw, ph) = (width - left - right, height - top - bottom);
    let n = points.len();
    let x_of = |i: usize| if n == 1 { left + pw / 2.0 } else { left + pw * i as f64 / (n - 1) as f64 };
    let y_of = |v: f64| top + ph * (1.0 - scale.frac(v));
    writeln!(
        h,
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{width}\" height=\"{height}\" viewBox=\"0 0 {width} {height}\" \
         role=\"img\" aria-label=\"frame-to-grasp latency per attempt in milliseconds\">\n\
         <title>Frame to grasp (ms) per planned attempt</title>"
    )?;
    for (v, label) in scale.ticks() {
        let y = y_of(v);
        writeln!(
            h,
            "<line x1=\"{left}\" y1=\"{y:.1}\" x2=\"{:.1}\" y2=\"{y:.1}\" stroke=\"#e5e5e5\"/>\
             <text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"end\">{}</text>",
            left + pw,
            left - 6.0,
            y + 4.0,
            html_escape(&label)
        )?;
    }
    // x ticks: about 8, at whole attempt indices (1-based, in run order).
    let x_step = nice_step(n as f64 / 8.0).max(1.0) as usize;
    for i in (0..n).filter(|i| (i + 1) % x_step == 0 || *i == 0) {
        writeln!(h, "<text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\">{}</text>", x_of(i), top + ph + 16.0, i + 1)?;
    }
    writeln!(
        h,
        "<text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\">planned attempt (run order)</text>\
         <text x=\"14\" y=\"{:.1}\" text-anchor=\"middle\" transform=\"rotate(-90 14 {:.1})\">ms</text>",
        left + pw / 2.0,
        height - 6.0,
        top + ph / 2.0,
        top + ph / 2.0
    )?;
    for (name, v) in &refs {
        let y = y_of(*v);
        writeln!(
            h,
            "<line x1=\"{left}\" y1=\"{y:.1}\" x2=\"{:.1}\" y2=\"{y:.1}\" stroke=\"#999\" stroke-dasharray=\"4 3\"/>\
             <text x=\"{:.1}\" y=\"{:.1}\" font-size=\"10\">{name} {}</text>",
            left + pw,
            left + pw + 4.0,
            y + 3.0,
            fmt_ms(*v)
        )?;
    }
    write!(h, "<polyline fill=\"none\" stroke=\"{}\" stroke-width=\"1.5\" points=\"", BAR_COLOURS[0])?;
    for (i, (_, v)) in points.iter().enumerate() {
        write!(h, "{:.1},{:.1} ", x_of(i), y_of(*v))?;
    }
    writeln!(h, "\"/>")?;
    // Dots with a tooltip each, while there are few enough to be useful.
    if n <= 1000 {
        for (i, (a, v)) in points.iter().enumerate() {
            writeln!(
                h,
                "<circle cx=\"{:.1}\" cy=\"{:.1}\" r=\"2.5\" fill=\"{}\"><title>episode {} attempt {}: {} ms</title></circle>",
                x_of(i),
                y_of(*v),
                BAR_COLOURS[0],
                a.episode,
                a.attempt,
                fmt_ms(*v)
            )?;
        }
    }
    writeln!(
        h,
        "<line x1=\"{left}\" y1=\"{top}\" x2=\"{left}\" y2=\"{:.1}\" stroke=\"#555\"/>\
         <line x1=\"{left}\" y1=\"{:.1}\" x2=\"{:.1}\" y2=\"{:.1}\" stroke=\"#555\"/>\n</svg>",
        top + ph,
        top + ph,
        left + pw,
        top + ph
    )
}

fn episodes_section(h: &mut String, episodes: &[EpisodeRecord]) -> fmt::Result {
    writeln!(h, "<section id=\"episodes\">\n<h2>Episodes</h2>")?;
    if episodes.is_empty() {
        return writeln!(h, "<p class=\"note\">No episodes.</p>\n</section>");
    }
    writeln!(
        h,
        "<table>\n<thead><tr><th>episode</th><th>seed</th><th>objects at start</th><th class=\"l\">end</th>\
         <th>attempts</th><th>successes</th><th>collisions</th><th class=\"l\">stop fault</th></tr></thead>\n<tbody>"
    )?;
    for e in episodes {
        let end_class = match e.end {
            EpisodeEnd::Cleared => " ok",
            EpisodeEnd::Stopped => " bad",
            EpisodeEnd::Interrupted => " bad",
            _ => "",
        };
        let objects = e.objects_at_start.map_or("–".to_string(), |n| n.to_string());
        let stop = e.stop_fault.map_or(String::new(), |f| format!("<span class=\"fault\">{}</span>", f.name()));
        writeln!(
            h,
            "<tr><td>{}</td><td>{}</td><td>{objects}</td><td class=\"l{end_class}\">{}</td><td>{}</td><td>{}</td>\
             <td>{}</td><td class=\"l\">{stop}</td></tr>",
            e.episode,
            e.seed,
            e.end.name(),
            e.attempts,
            e.successes,
            e.collisions
        )?;
    }
    writeln!(
        h,
        "</tbody>\n</table>\n<p class=\"note\">Successes and collisions per episode as the supervisor counted \
         them (ground truth where known, else the device view).</p>\n</section>"
    )
}

fn attempts_section(h: &mut String, attempts: &[AttemptRecord], picture_exists: &dyn Fn(&str) -> bool) -> fmt::Result {
    writeln!(h, "<section id=\"attempts\">\n<h2>Attempts</h2>")?;
    if attempts.is_empty() {
        return writeln!(h, "<p class=\"note\">No attempts.</p>\n</section>");
    }
    writeln!(
        h,
        "<table>\n<thead><tr><th>ep</th><th>att</th><th>rot</th><th>row</th><th>col</th><th>Q</th>\
         <th class=\"l\">selection</th><th>x m</th><th>y m</th><th>z m</th><th>yaw °</th><th>device success</th>\
         <th>truth success</th><th>truth collision</th><th>objects left</th><th class=\"l\">fault</th>\
         <th>wall s</th><th>picture</th></tr></thead>\n<tbody>"
    )?;
    for a in attempts {
        let counted = is_attempt(a);
        let row_class = if counted { "" } else { " class=\"muted\"" };
        write!(h, "<tr{row_class}><td>{}</td><td>{}</td>", a.episode, a.attempt)?;
        match a.action {
            Some([rot, row, col, q]) => write!(
                h,
                "<td>{}</td><td>{}</td><td>{}</td><td>{}</td>",
                fmt_f(rot, 0),
                fmt_f(row, 0),
                fmt_f(col, 0),
                fmt_f(q, 3)
            )?,
            None => write!(h, "<td colspan=\"4\" class=\"muted\">–</td>")?,
        }
        write!(h, "<td class=\"l\">{}</td>", html_escape(a.selection.unwrap_or("")))?;
        match &a.command {
            Some(c) => write!(
                h,
                "<td>{}</td><td>{}</td><td>{}</td><td>{}</td>",
                fmt_f(c.x, 3),
                fmt_f(c.y, 3),
                fmt_f(c.z, 3),
                fmt_f(c.yaw.to_degrees(), 1)
            )?,
            None => write!(h, "<td colspan=\"4\" class=\"muted\">no motion</td>")?,
        }
        let disagree = a.truth.as_ref().is_some_and(|t| t.success != a.device_success);
        let dev_class = match (disagree, a.device_success) {
            (true, _) => "disagree",
            (false, true) => "ok",
            (false, false) => "",
        };
        write!(h, "<td class=\"{dev_class}\">{}</td>", yes_no(a.device_success))?;
        match &a.truth {
            Some(t) => write!(
                h,
                "<td class=\"{}\">{}</td><td class=\"{}\">{}</td><td>{}</td>",
                if t.success { "ok" } else { "" },
                yes_no(t.success),
                if t.collision { "bad" } else { "" },
                yes_no(t.collision),
                t.objects_remaining
            )?,
            None => write!(h, "<td class=\"muted\">–</td><td class=\"muted\">–</td><td class=\"muted\">–</td>")?,
        }
        write!(h, "<td class=\"l\">")?;
        if let Some(f) = a.fault {
            write!(h, "<span class=\"fault\">{}</span>", f.name())?;
            if !counted {
                write!(h, " (not an attempt)")?;
            }
        }
        if let Some(msg) = a.fault_message.as_deref().filter(|m| !m.is_empty()) {
            write!(h, "<small class=\"msg\">{}</small>", html_escape(msg))?;
        }
        write!(h, "</td><td>{}</td><td>", fmt_f(a.wall_s, 2))?;
        if let Some(p) = a.picture.as_deref().filter(|p| !p.is_empty()) {
            if picture_exists(p) {
                let url = url_path(p);
                write!(
                    h,
                    "<a href=\"{}\"><img class=\"thumb\" src=\"{}\" alt=\"episode {} attempt {}\" loading=\"lazy\"></a>",
                    html_escape(&url),
                    html_escape(&url),
                    a.episode,
                    a.attempt
                )?;
            } else {
                write!(h, "<span class=\"muted\" title=\"{}\">missing</span>", html_escape(p))?;
            }
        }
        writeln!(h, "</td></tr>")?;
    }
    writeln!(
        h,
        "</tbody>\n</table>\n<p class=\"note\">Action: rotation bin (22.5° steps), heightmap row and column, and Q. \
         Command: TCP target in the base frame (m) and gripper yaw. Highlighted: the device verdict differs from \
         the ground truth.</p>\n</section>"
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cell::AttemptTruth;
    use crate::telemetry::Stage;
    use hpsg_hal::devices::GraspCommand;

    fn attempt(episode: u32, attempt: u32) -> AttemptRecord {
        AttemptRecord {
            episode,
            attempt,
            frame_sequence: Some(u64::from(episode * 100 + attempt)),
            action: Some([2.0, 100.0, 120.0, 0.8]),
            selection: Some("greedy"),
            command: Some(GraspCommand { x: 0.5, y: -0.1, z: 0.02, yaw: std::f64::consts::FRAC_PI_4 }),
            plan: None,
            refused_candidates: 0,
            stage_ms: Some([1.0, 0.1, 2.0, 1.5, 9.0, 2.5, 0.3, 0.05, 17.0 + f64::from(attempt)]),
            report: None,
            device_success: false,
            truth: None,
            fault: None,
            fault_message: None,
            fault_device: None,
            fault_phase: None,
            wall_s: 4.2,
            picture: None,
        }
    }

    fn truth(success: bool, collision: bool, remaining: usize) -> Option<AttemptTruth> {
        Some(AttemptTruth { success, collision, scene_changed: success, objects_remaining: remaining, objects_lost: 0 })
    }

    fn unplannable(episode: u32, attempt: u32) -> AttemptRecord {
        AttemptRecord {
            action: None,
            selection: None,
            command: None,
            stage_ms: None,
            fault: Some(CellFault::Unplannable),
            fault_message: Some("IK failed".into()),
            ..self::attempt(episode, attempt)
        }
    }

    fn episode(episode: u32, end: EpisodeEnd, attempts: u32) -> EpisodeRecord {
        EpisodeRecord {
            episode,
            seed: u64::from(episode) * 7,
            objects_at_start: Some(2),
            end,
            attempts,
            successes: 0,
            collisions: 0,
            objects_lost: 0,
            stop_fault: None,
        }
    }

    /// Two episodes on the twin. Episode 1 clears its 2 objects in 3 attempts; episode 2
    /// hits the attempt limit (2 attempts: one unplannable, one failure). A `no_action`
    /// record is left in to check it is not counted.
    fn sim_run() -> (Vec<EpisodeRecord>, Vec<AttemptRecord>) {
        let a = vec![
            // truth success, device agrees
            AttemptRecord { device_success: true, truth: truth(true, false, 1), ..attempt(1, 1) },
            // truth failure with a collision, the device believes it succeeded (false positive)
            AttemptRecord { device_success: true, truth: truth(false, true, 1), ..attempt(1, 2) },
            // truth success, clears the table
            AttemptRecord { device_success: true, truth: truth(true, false, 0), ..attempt(1, 3) },
            unplannable(2, 1),
            AttemptRecord { truth: truth(false, false, 2), ..attempt(2, 2) },
            AttemptRecord { fault: Some(CellFault::NoAction), command: None, ..attempt(2, 3) },
        ];
        let episodes = vec![episode(1, EpisodeEnd::Cleared, 3), episode(2, EpisodeEnd::AttemptLimit, 2)];
        (episodes, a)
    }

    fn close(a: Option<f64>, b: f64) -> bool {
        a.is_some_and(|a| (a - b).abs() < 1e-12)
    }

    #[test]
    fn metrics_from_ground_truth_and_device_view() {
        let (episodes, attempts) = sim_run();
        let s = summarize(&episodes, &attempts);
        assert!(s.ground_truth, "{s:?}");
        assert_eq!((s.episodes, s.attempts, s.attempts_without_motion), (2, 5, 1));
        assert_eq!((s.successes, s.collisions, s.completed_episodes), (Some(2), Some(1), Some(1)));
        assert!(close(s.grasp_success_rate, 2.0 / 5.0), "{s:?}");
        assert!(close(s.collision_rate, 1.0 / 5.0), "{s:?}");
        assert!(close(s.completion_rate, 0.5), "{s:?}");
        assert_eq!(s.device_successes, 3);
        assert!(close(s.device_success_rate, 3.0 / 5.0), "{s:?}");
        assert_eq!(s.device_truth_disagreements, Some(1));
        assert!(close(s.mean_attempts_per_episode, 2.5), "{s:?}");
        // per episode: 2/3 and 0/2 successes, 1/3 and 0/2 collisions
        assert!(close(s.grasp_success_rate_episode_mean, (2.0 / 3.0) / 2.0), "{s:?}");
        assert!(close(s.collision_rate_episode_mean, (1.0 / 3.0) / 2.0), "{s:?}");
        assert_eq!(s.faults, BTreeMap::from([("unplannable", 1)]), "no_action is not an attempt");
        assert_eq!(s.episode_ends, BTreeMap::from([("attempt_limit", 1), ("cleared", 1)]));
        assert!(s.stop_faults.is_empty());
    }

    #[test]
    fn a_pushed_out_object_clears_the_table_but_is_no_completion() {
        let (episodes, mut attempts) = sim_run();
        // Episode 1's second attempt pushed the other object off the table and the third
        // grasped nothing: the workspace is empty after 1 successful grasp of 2 objects.
        attempts[1].truth = truth(false, true, 0);
        attempts[2].truth = truth(false, false, 0);
        attempts[2].device_success = false;
        let s = summarize(&episodes, &attempts);
        assert_eq!(s.cleared_episodes, Some(1), "{s:?}");
        assert_eq!(s.completed_episodes, Some(0), "{s:?}");
        assert!(close(s.cleared_rate, 0.5) && close(s.completion_rate, 0.0), "{s:?}");
        assert!(summary_line(&s).contains("completion 0.00 % (0/2)"), "{}", summary_line(&s));
    }

    #[test]
    fn fallbacks_and_close_timeouts_are_counted() {
        let (episodes, mut attempts) = sim_run();
        attempts[0].refused_candidates = 2;
        attempts[3].refused_candidates = 4; // unplannable: no motion, not a fallback
        attempts[4].fault = Some(CellFault::DeviceTimeout);
        attempts[4].fault_device = Some(hpsg_hal::devices::Device::Gripper);
        attempts[4].fault_phase = Some(hpsg_hal::devices::GraspPhase::Close);
        let s = summarize(&episodes, &attempts);
        assert_eq!((s.fallback_attempts, s.refused_candidates, s.gripper_close_timeouts), (1, 6, 1));
    }

    #[test]
    fn completion_follows_the_truth_even_when_the_run_stopped_after_clearing() {
        let (mut episodes, attempts) = sim_run();
        episodes[0].end = EpisodeEnd::Stopped;
        episodes[0].stop_fault = Some(CellFault::ProtectiveStop);
        let s = summarize(&episodes, &attempts);
        assert_eq!(s.completed_episodes, Some(1));
        assert_eq!(s.stop_faults, BTreeMap::from([("protective_stop", 1)]));
    }

    #[test]
    fn one_attempt_without_truth_after_motion_makes_the_metrics_unknown() {
        let (episodes, mut attempts) = sim_run();
        attempts[1].truth = None; // the twin did not answer for a grasp that moved the arm
        let s = summarize(&episodes, &attempts);
        assert!(!s.ground_truth);
        assert_eq!((s.grasp_success_rate, s.completion_rate, s.collision_rate), (None, None, None));
        assert_eq!(
            (s.successes, s.collisions, s.completed_episodes, s.device_truth_disagreements),
            (None, None, None, None)
        );
        assert!(close(s.device_success_rate, 3.0 / 5.0), "{s:?}");
        let line = summary_line(&s);
        assert!(line.contains("60.00 % (3/5) [device view; no ground truth]"), "{line}");
        assert!(line.contains("completion n/a"), "{line}");
    }

    #[test]
    fn a_real_cell_has_no_ground_truth_even_when_nothing_moved() {
        let episodes = vec![EpisodeRecord { objects_at_start: None, ..episode(1, EpisodeEnd::Stuck, 2) }];
        let attempts = vec![unplannable(1, 1), unplannable(1, 2)];
        let s = summarize(&episodes, &attempts);
        assert!(!s.ground_truth);
        assert_eq!(s.grasp_success_rate, None);
        assert!(close(s.device_success_rate, 0.0));
        assert_eq!(s.attempts_without_motion, 2);
    }

    #[test]
    fn zero_episodes_and_attempts_give_no_rates() {
        let s = summarize(&[], &[]);
        assert_eq!((s.episodes, s.attempts, s.device_successes), (0, 0, 0));
        assert_eq!(s.grasp_success_rate, None);
        assert_eq!(s.completion_rate, None);
        assert_eq!(s.collision_rate, None);
        assert_eq!(s.device_success_rate, None);
        assert_eq!(s.mean_attempts_per_episode, None);
        assert_eq!(s.grasp_success_rate_episode_mean, None);
        let line = summary_line(&s);
        assert!(line.starts_with("0 episodes, 0 attempts: "), "{line}");
        assert!(line.contains("n/a"), "{line}");
        assert!(!line.contains("NaN"), "{line}");
    }

    #[test]
    fn episodes_without_attempts_complete_nothing() {
        let episodes = vec![episode(1, EpisodeEnd::NothingGraspable, 0)];
        let attempts = vec![AttemptRecord { fault: Some(CellFault::NoAction), command: None, ..attempt(1, 1) }];
        let s = summarize(&episodes, &attempts);
        assert!(s.ground_truth, "the twin reported the scene: {s:?}");
        assert_eq!(s.attempts, 0);
        assert!(close(s.completion_rate, 0.0));
        assert_eq!(s.grasp_success_rate, None);
        assert!(close(s.mean_attempts_per_episode, 0.0));
        assert_eq!(s.grasp_success_rate_episode_mean, None);
    }

    #[test]
    fn summary_line_reads_well() {
        let (episodes, attempts) = sim_run();
        let line = summary_line(&summarize(&episodes, &attempts));
        assert_eq!(
            line,
            "2 episodes, 5 attempts (2.5/episode): grasp success 40.00 % (2/5), completion 50.00 % (1/2), \
             collision 20.00 % (1/5) [ground truth; cleared 50.00 % (1/2)]; device view 60.00 % (3/5) (1 disagree with the truth); \
             faults: unplannable 1"
        );
    }

    #[test]
    fn names_match_the_records_json() {
        use CellFault::*;
        for f in [
            FrameTimeout,
            CameraGone,
            ModelRuntime,
            NoAction,
            Unplannable,
            GripperFault,
            ProtectiveStop,
            DeviceLink,
            MotionTimeout,
        ] {
            assert_eq!(serde_json::to_value(f).unwrap(), f.name(), "{f:?}");
        }
        use EpisodeEnd::*;
        for e in [Cleared, AttemptLimit, Stuck, NothingGraspable, Stopped] {
            assert_eq!(serde_json::to_value(e).unwrap(), e.name(), "{e:?}");
        }
    }

    #[test]
    fn escaping() {
        assert_eq!(
            html_escape("<script>alert('x') & \"y\"</script>").to_string(),
            "&lt;script&gt;alert(&#39;x&#39;) &amp; &quot;y&quot;&lt;/script&gt;"
        );
        assert_eq!(html_escape("plain ü text").to_string(), "plain ü text");
        assert_eq!(html_escape("").to_string(), "");
        assert_eq!(url_path("attempts/e01 a#2.png"), "attempts/e01%20a%232.png");
        assert_eq!(url_path("javascript:x\"y"), "javascript%3Ax%22y");
        assert_eq!(url_path("ü.png"), "%C3%BC.png");
    }

    #[test]
    fn scales_and_ticks() {
        assert_eq!(nice_step(0.0), 1.0);
        assert_eq!(nice_step(f64::NAN), 1.0);
        assert!((nice_step(3.1) - 5.0).abs() < 1e-12);
        assert!((nice_step(0.013) - 0.02).abs() < 1e-12);
        let lin = Scale::for_range(2.0, 37.0);
        assert_eq!(lin, Scale::Linear { hi: 40.0, step: 10.0 });
        assert_eq!(lin.ticks().last().map(|t| t.1.as_str()), Some("40"));
        let log = Scale::for_range(0.004, 250.0);
        assert_eq!(log, Scale::Log { lo_exp: -3, hi_exp: 3 });
        assert_eq!(log.ticks().first().map(|t| t.1.as_str()), Some("0.001"));
        assert!((log.frac(1.0) - 0.5).abs() < 1e-12);
        assert_eq!(log.frac(0.0), 0.0);
        assert_eq!(log.frac(f64::NAN), 0.0);
        assert_eq!(lin.frac(1e9), 1.0);
    }

    fn stages() -> Vec<StageSummary> {
        Stage::ALL
            .iter()
            .enumerate()
            .map(|(i, stage)| (i, stage.name()))
            .map(|(i, name)| StageSummary {
                stage: name,
                count: if name == "wait" { 0 } else { 100 },
                p50_ms: 0.01 * (i + 1) as f64 * 10f64.powi(i as i32 % 4),
                p99_ms: 0.02 * (i + 1) as f64 * 10f64.powi(i as i32 % 4),
                max_ms: if name == "pose" { f64::NAN } else { 0.05 * (i + 1) as f64 * 10f64.powi(i as i32 % 4) },
                mean_ms: 0.012,
                budget_misses: u64::from(name == "infer"),
            })
            .collect()
    }

    fn report<'a>(e: &'a [EpisodeRecord], a: &'a [AttemptRecord], s: &'a [StageSummary]) -> RunReport<'a> {
        RunReport {
            title: "hpsg sim <test> & co".into(),
            model: "reference.onnx".into(),
            cell: "cells/sim.toml".into(),
            started_utc: "2025-01-01T00:00:00Z".into(),
            wall_s: 12.5,
            episodes: e,
            attempts: a,
            stages: s,
            frames_accepted: 40,
            frames_rejected: serde_json::json!({"stale": 2, "corrupt": 0}),
            envelope_refusals: 0,
            commands_checked: 4,
        }
    }

    #[test]
    fn json_report_holds_the_metrics_and_the_records() {
        let (episodes, attempts) = sim_run();
        let stages = stages();
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("run");
        let (json_path, html_path) = write_report(&dir, &report(&episodes, &attempts, &stages)).unwrap();
        assert_eq!(json_path, dir.join(JSON_FILE));
        assert!(html_path.is_file());
        let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&json_path).unwrap()).unwrap();
        assert_eq!(v["format"], REPORT_FORMAT);
        assert_eq!(v["version"], REPORT_VERSION);
        let s = &v["summary"];
        assert_eq!(s["ground_truth"], true);
        assert!((s["grasp_success_rate"].as_f64().unwrap() - 0.4).abs() < 1e-12);
        assert!((s["completion_rate"].as_f64().unwrap() - 0.5).abs() < 1e-12);
        assert!((s["collision_rate"].as_f64().unwrap() - 0.2).abs() < 1e-12);
        assert!((s["device_success_rate"].as_f64().unwrap() - 0.6).abs() < 1e-12);
        assert_eq!(s["faults"]["unplannable"], 1);
        assert_eq!(v["attempts"].as_array().unwrap().len(), attempts.len());
        assert_eq!(v["episodes"].as_array().unwrap().len(), 2);
        assert_eq!(v["stages"].as_array().unwrap().len(), Stage::ALL.len());
        assert_eq!(v["stages"][7]["max_ms"], serde_json::Value::Null, "NaN is written as null");
        assert_eq!(v["frames"]["rejected"]["stale"], 2);
        assert_eq!(v["safety"]["envelope_refusals"], 0);
        // no temporary files left behind
        let names: Vec<_> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(names.len(), 2, "{names:?}");
    }

    #[test]
    fn json_rates_are_null_without_attempts() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("run");
        let (json_path, html_path) = write_report(&dir, &report(&[], &[], &[])).unwrap();
        let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&json_path).unwrap()).unwrap();
        for key in ["grasp_success_rate", "completion_rate", "collision_rate", "device_success_rate"] {
            assert_eq!(v["summary"][key], serde_json::Value::Null, "{key}");
        }
        let html = std::fs::read_to_string(&html_path).unwrap();
        assert!(html.contains("No attempts.") && html.contains("No episodes."), "{html}");
        assert!(!html.contains("NaN"));
    }

    fn count(haystack: &str, needle: &str) -> usize {
        haystack.matches(needle).count()
    }

    #[test]
    fn html_report_is_well_formed_and_escaped() {
        let (episodes, mut attempts) = sim_run();
        attempts[1].fault = Some(CellFault::GripperFault);
        attempts[1].fault_message = Some("<script>alert(1)</script> during close".into());
        attempts[0].picture = Some("attempts/e1 a1.png".into());
        attempts[2].picture = Some("attempts/e1_a3.png".into());
        let stages = stages();
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("run");
        std::fs::create_dir_all(dir.join("attempts")).unwrap();
        std::fs::write(dir.join("attempts/e1 a1.png"), b"\x89PNG").unwrap();
        let (_, html_path) = write_report(&dir, &report(&episodes, &attempts, &stages)).unwrap();
        let html = std::fs::read_to_string(&html_path).unwrap();

        assert!(html.starts_with("<!DOCTYPE html>"));
        assert!(html.trim_end().ends_with("</html>"));
        assert!(!html.contains("<script"), "no script element, not even the injected one");
        assert!(html.contains("&lt;script&gt;alert(1)&lt;/script&gt; during close"));
        assert!(html.contains("<title>hpsg sim &lt;test&gt; &amp; co</title>"));
        for tag in ["table", "thead", "tbody", "tr", "svg", "section", "title", "a", "small", "span"] {
            assert_eq!(
                count(&html, &format!("<{tag}>")) + count(&html, &format!("<{tag} ")),
                count(&html, &format!("</{tag}>")),
                "<{tag}>"
            );
        }
        assert_eq!(count(&html, "<svg "), 2, "stage bars and frame-to-grasp plot");
        assert!(html.contains("log scale"), "stage values span decades");
        for name in Stage::ALL.map(Stage::name) {
            assert!(html.contains(&format!(">{name}</text>")), "{name} labels the bar chart");
        }
        assert!(html.contains("<polyline"));
        assert_eq!(count(&html, "<circle "), 4, "the planned attempts (not the unplannable one)");
        assert!(html.contains("40.00 % (2/5)") && html.contains("50.00 % (1/2)") && html.contains("20.00 % (1/5)"));
        assert!(html.contains("<img class=\"thumb\" src=\"attempts/e1%20a1.png\""));
        assert!(html.contains(">missing</span>"), "e1_a3.png does not exist");
        assert!(html.contains("(not an attempt)"), "the no_action record is shown but marked");
        assert!(html.contains("class=\"disagree\""));
        assert!(html.contains("no samples"), "wait has no samples");
        assert!(!html.contains("NaN") && !html.contains(">inf<"));
    }

    #[test]
    fn html_handles_odd_inputs() {
        let attempts = vec![AttemptRecord { stage_ms: Some([f64::NAN; 9]), wall_s: f64::INFINITY, ..attempt(1, 1) }];
        let episodes = vec![episode(1, EpisodeEnd::Stopped, 1)];
        let mut r = report(&episodes, &attempts, &[]);
        r.frames_rejected = serde_json::json!(3);
        r.envelope_refusals = 1;
        r.title = String::new();
        let s = summarize(r.episodes, r.attempts);
        let html = render_html(&r, &s, &|_| false).unwrap();
        assert!(html.contains("No stage latencies recorded."));
        r.started_utc.clear();
        r.wall_s = f64::NAN;
        let html = render_html(&r, &s, &|_| false).unwrap();
        assert!(html.contains("cell <b>cells/sim.toml</b></p>"), "wall time is not finite, started is empty");
        assert!(html.contains("nothing to plot"));
        assert!(html.contains("Rejected: 3."));
        assert!(html.contains("<span class=\"bad\">1</span> of 4 commands checked"));
        r.frames_rejected = serde_json::Value::Null;
        let html = render_html(&r, &s, &|_| false).unwrap();
        assert!(html.contains("Rejected: n/a."));
    }
}
