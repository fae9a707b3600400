//! `report.json`: the versioned machine-readable document.

use super::*;

/// The JSON document (`report.json`).
#[derive(Serialize)]
pub(super) struct JsonReport<'r> {
    format: &'static str,
    version: u32,
    generator: &'static str,
    title: &'r str,
    model: &'r str,
    cell: &'r str,
    #[serde(skip_serializing_if = "str::is_empty")]
    scene: &'r str,
    devices: &'r str,
    started_utc: &'r str,
    wall_s: f64,
    summary: &'r RunSummary,
    frames: JsonFrames<'r>,
    safety: JsonSafety,
    stages: &'r [StageSummary],
    episodes: &'r [EpisodeRecord],
    attempts: &'r [AttemptRecord],
    #[serde(skip_serializing_if = "Option::is_none")]
    merge: Option<&'r MergeInfo>,
}

#[derive(Serialize)]
pub(super) struct JsonFrames<'r> {
    accepted: u64,
    rejected: &'r BTreeMap<String, u64>,
}

#[derive(Serialize)]
pub(super) struct JsonSafety {
    envelope_refusals: u64,
    commands_checked: usize,
}

pub(super) const GENERATOR: &str = concat!("hpsg ", env!("CARGO_PKG_VERSION"));

pub(super) fn json_document(report: &RunReport, summary: &RunSummary) -> serde_json::Result<Vec<u8>> {
    let doc = JsonReport {
        format: REPORT_FORMAT,
        version: REPORT_VERSION,
        generator: GENERATOR,
        title: &report.title,
        model: &report.model,
        cell: &report.cell,
        scene: &report.scene,
        devices: &report.devices,
        started_utc: &report.started_utc,
        wall_s: report.wall_s,
        summary,
        frames: JsonFrames { accepted: report.frames_accepted, rejected: &report.frames_rejected },
        safety: JsonSafety { envelope_refusals: report.envelope_refusals, commands_checked: report.commands_checked },
        stages: report.stages,
        episodes: report.episodes,
        attempts: report.attempts,
        merge: report.merge,
    };
    let mut bytes = serde_json::to_vec_pretty(&doc)?;
    bytes.push(b'\n');
    Ok(bytes)
}
