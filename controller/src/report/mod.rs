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

mod charts;
mod html;
mod json;
mod merge;
mod metrics;
#[cfg(test)]
mod tests;

use self::charts::*;
use self::html::*;
use self::json::*;
#[cfg(test)]
pub use self::merge::{MergeError, SHARD_LOG_FILE};
pub use self::merge::{MergeInfo, Shard, merge};
use self::metrics::*;
pub use self::metrics::{RunSummary, summarize, summary_line};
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

/// Everything the report shows. The slices are the run's records as the supervisor
/// produced them; `stages` is [`crate::telemetry::StageHistograms::summary`].
#[derive(Debug, Clone)]
pub struct RunReport<'a> {
    pub title: String,
    /// Model file or id (provenance).
    pub model: String,
    /// Cell file or description.
    pub cell: String,
    /// The twin's object scenario (`blocks10`, `daily`, `objects:DIR`, ...); empty on a
    /// real cell, whose scene is whatever is on its table.
    pub scene: String,
    /// The devices the run drove, and whether they know the ground truth (a real cell
    /// says it has none: its ground-truth metrics are n/a, never estimated).
    pub devices: String,
    pub started_utc: String,
    pub wall_s: f64,
    pub episodes: &'a [EpisodeRecord],
    pub attempts: &'a [AttemptRecord],
    pub stages: &'a [StageSummary],
    pub frames_accepted: u64,
    /// Rejected frames per kind, e.g. `{"stale": 2, "corrupt": 0}`.
    pub frames_rejected: BTreeMap<String, u64>,
    /// Commands the envelope check refused at the last line before the arm (should be 0).
    pub envelope_refusals: u64,
    pub commands_checked: usize,
    /// Set on a report merged from shards ([`merge`]): the shards, their tries.
    pub merge: Option<&'a MergeInfo>,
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
