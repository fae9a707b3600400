//! One run report from the reports of shards: runs of the same model, cell and scene over
//! disjoint sets of seeds (`hpsg report merge`, used by the Ray driver in `tools/ray/`).
//!
//! The merged `report.json` has the single run's format, and its metrics come from the same
//! [`summarize`] over the pooled records, so they are computed from the counts, never
//! averaged from the shards' rates. What is pooled and how:
//!
//! * **Episodes and attempts** are kept, in the order of the shards' first seeds, renumbered
//!   so that episode indices run on (`episode` of an attempt follows its episode). Each keeps
//!   its seed. A seed in two shards is refused: that shard would count twice.
//! * **Frames and safety counts** are summed; **wall time** is the sum of the shards'; the
//!   **devices** line lists each shard's distinct devices.
//! * **Stage latencies** cannot be pooled from summaries: counts, misses and the mean are
//!   exact (count-weighted), `max` is the largest, and p50/p99/p99.9 are the **largest
//!   shard's** (an upper bound); [`MergeInfo::stage_percentiles`] says so in the report.
//! * Each shard's folder may hold a `shard.json` written by the executor ([`ShardLog`]: how
//!   many tries it took, on which node, why earlier tries failed); the merged report lists
//!   it per shard, so a retry is visible, and never counted (only the final try's report is
//!   merged).

use super::*;
use serde::Deserialize;
use std::collections::HashMap;

/// Name of the executor's per-shard log beside its `report.json`.
pub const SHARD_LOG_FILE: &str = "shard.json";

/// A `report.json` read back (the fields [`super::json`] writes, owned), or the report a
/// [`merge`] makes.
#[derive(Debug, Deserialize)]
pub struct StoredReport {
    pub format: String,
    pub version: u32,
    pub title: String,
    pub model: String,
    pub cell: String,
    #[serde(default)]
    pub scene: String,
    pub devices: String,
    pub started_utc: String,
    #[serde(deserialize_with = "crate::nan_null::f64")]
    pub wall_s: f64,
    pub frames: StoredFrames,
    pub safety: StoredSafety,
    pub stages: Vec<StageSummary>,
    pub episodes: Vec<EpisodeRecord>,
    pub attempts: Vec<AttemptRecord>,
    #[serde(default)]
    pub merge: Option<MergeInfo>,
}

#[derive(Debug, Deserialize)]
pub struct StoredFrames {
    pub accepted: u64,
    pub rejected: BTreeMap<String, u64>,
}

#[derive(Debug, Deserialize)]
pub struct StoredSafety {
    pub envelope_refusals: u64,
    pub commands_checked: usize,
}

/// What an executor records about one shard (`shard.json`); every field optional.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct ShardLog {
    /// Tries it took (1 when it never failed).
    #[serde(default = "one")]
    pub tries: u32,
    /// Where the final try ran.
    #[serde(default)]
    pub node: Option<String>,
    /// Why each earlier try failed, in order.
    #[serde(default)]
    pub failures: Vec<String>,
}

fn one() -> u32 {
    1
}

/// One shard as the merged report lists it.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ShardInfo {
    /// The shard's folder, as given.
    pub report: String,
    /// Its episodes' seeds, in order.
    pub seeds: Vec<u64>,
    pub attempts: usize,
    pub wall_s: f64,
    #[serde(flatten)]
    pub log: ShardLog,
}

/// The `merge` section of a merged report.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct MergeInfo {
    pub shards: Vec<ShardInfo>,
    /// How p50/p99/p99.9 of the stages were combined.
    pub stage_percentiles: String,
}

impl MergeInfo {
    /// Shard tries beyond the first, over all shards.
    pub fn retries(&self) -> u32 {
        self.shards.iter().map(|s| s.log.tries.saturating_sub(1)).sum()
    }
}

/// Why shards cannot be merged.
#[derive(Debug, thiserror::Error)]
pub enum MergeError {
    #[error("reading {path}: {source}")]
    Read { path: PathBuf, source: std::io::Error },
    #[error("{path} is not a run report: {source}")]
    Parse { path: PathBuf, source: serde_json::Error },
    #[error("{path}: format {format:?} version {version}, this hpsg reads {REPORT_FORMAT:?} version {REPORT_VERSION}")]
    Format { path: PathBuf, format: String, version: u32 },
    #[error("{path} is itself a merged report: merge its shards instead")]
    AlreadyMerged { path: PathBuf },
    #[error("{path} ran {field} {theirs:?}, the first shard {ours:?}: shards must be one evaluation")]
    Mismatch { path: PathBuf, field: &'static str, ours: String, theirs: String },
    #[error("seed {seed} is in {first} and in {second}: a shard would count twice")]
    DuplicateSeed { seed: u64, first: PathBuf, second: PathBuf },
    #[error("{path}: attempt of episode {episode}, which the report does not list")]
    OrphanAttempt { path: PathBuf, episode: u32 },
    #[error("nothing to merge")]
    Empty,
}

/// A shard's report and its executor log, read from its folder.
#[derive(Debug)]
pub struct Shard {
    pub dir: PathBuf,
    pub report: StoredReport,
    pub log: ShardLog,
}

impl Shard {
    /// Read `dir/report.json` (and `dir/shard.json` when present).
    pub fn read(dir: &Path) -> Result<Self, MergeError> {
        let path = dir.join(JSON_FILE);
        let text = std::fs::read_to_string(&path).map_err(|source| MergeError::Read { path: path.clone(), source })?;
        let report: StoredReport =
            serde_json::from_str(&text).map_err(|source| MergeError::Parse { path: path.clone(), source })?;
        if report.format != REPORT_FORMAT || report.version != REPORT_VERSION {
            return Err(MergeError::Format { path, format: report.format, version: report.version });
        }
        if report.merge.is_some() {
            return Err(MergeError::AlreadyMerged { path });
        }
        let log_path = dir.join(SHARD_LOG_FILE);
        let log = match std::fs::read_to_string(&log_path) {
            Ok(text) => serde_json::from_str(&text).map_err(|source| MergeError::Parse { path: log_path, source })?,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => ShardLog { tries: 1, ..ShardLog::default() },
            Err(source) => return Err(MergeError::Read { path: log_path, source }),
        };
        Ok(Self { dir: dir.to_path_buf(), report, log })
    }

    fn first_seed(&self) -> u64 {
        self.report.episodes.iter().map(|e| e.seed).min().unwrap_or(u64::MAX)
    }
}

impl StoredReport {
    /// This report as [`write_report`] takes it (a merged one's pictures are linked relative
    /// to the folder it was merged for).
    pub fn run_report(&self) -> RunReport<'_> {
        RunReport {
            title: self.title.clone(),
            model: self.model.clone(),
            cell: self.cell.clone(),
            scene: self.scene.clone(),
            devices: self.devices.clone(),
            started_utc: self.started_utc.clone(),
            wall_s: self.wall_s,
            episodes: &self.episodes,
            attempts: &self.attempts,
            stages: &self.stages,
            frames_accepted: self.frames.accepted,
            frames_rejected: self.frames.rejected.clone(),
            envelope_refusals: self.safety.envelope_refusals,
            commands_checked: self.safety.commands_checked,
            merge: self.merge.as_ref(),
        }
    }
}

/// Merge `shards` (any order) into one report written to `out`: pictures are re-linked
/// relative to `out`.
pub fn merge(mut shards: Vec<Shard>, out: &Path) -> Result<StoredReport, MergeError> {
    shards.sort_by_key(Shard::first_seed);
    let first = shards.first().ok_or(MergeError::Empty)?;
    let mut merged = StoredReport {
        format: REPORT_FORMAT.into(),
        version: REPORT_VERSION,
        title: first.report.title.clone(),
        model: first.report.model.clone(),
        cell: first.report.cell.clone(),
        scene: first.report.scene.clone(),
        devices: String::new(),
        started_utc: String::new(),
        wall_s: 0.0,
        frames: StoredFrames { accepted: 0, rejected: BTreeMap::new() },
        safety: StoredSafety { envelope_refusals: 0, commands_checked: 0 },
        stages: Vec::new(),
        episodes: Vec::new(),
        attempts: Vec::new(),
        merge: None,
    };
    let mut info = MergeInfo {
        shards: Vec::new(),
        stage_percentiles: "p50, p99 and p99.9 are the largest shard's (an upper bound); count, mean, max and \
                            budget misses are exact"
            .into(),
    };
    let mut seen: HashMap<u64, PathBuf> = HashMap::new();
    let mut stage_parts: Vec<&StageSummary> = Vec::new();
    let mut devices: Vec<&String> = Vec::new();
    for shard in &shards {
        let r = &shard.report;
        let path = shard.dir.join(JSON_FILE);
        for (field, ours, theirs) in
            [("model", &merged.model, &r.model), ("cell", &merged.cell, &r.cell), ("scene", &merged.scene, &r.scene)]
        {
            if ours != theirs {
                return Err(MergeError::Mismatch { path, field, ours: ours.clone(), theirs: theirs.clone() });
            }
        }
        for e in &r.episodes {
            if let Some(prev) = seen.insert(e.seed, shard.dir.clone()) {
                return Err(MergeError::DuplicateSeed { seed: e.seed, first: prev, second: shard.dir.clone() });
            }
        }
        let offset = merged.episodes.len() as u32;
        let renumber: HashMap<u32, u32> =
            r.episodes.iter().enumerate().map(|(i, e)| (e.episode, offset + i as u32)).collect();
        merged.episodes.extend(r.episodes.iter().map(|e| EpisodeRecord { episode: renumber[&e.episode], ..e.clone() }));
        for a in &r.attempts {
            let episode = *renumber
                .get(&a.episode)
                .ok_or(MergeError::OrphanAttempt { path: path.clone(), episode: a.episode })?;
            let picture = a.picture.as_ref().map(|p| relink(&shard.dir.join(p), out));
            merged.attempts.push(AttemptRecord { episode, picture, ..a.clone() });
        }
        // Each shard drove its own devices (its own twin, port, node): all are listed.
        if !devices.contains(&&r.devices) {
            devices.push(&r.devices);
        }
        merged.wall_s += r.wall_s;
        if !r.started_utc.is_empty() && (merged.started_utc.is_empty() || r.started_utc < merged.started_utc) {
            merged.started_utc = r.started_utc.clone();
        }
        merged.frames.accepted += r.frames.accepted;
        for (kind, n) in &r.frames.rejected {
            *merged.frames.rejected.entry(kind.clone()).or_default() += n;
        }
        merged.safety.envelope_refusals += r.safety.envelope_refusals;
        merged.safety.commands_checked += r.safety.commands_checked;
        stage_parts.extend(&r.stages);
        info.shards.push(ShardInfo {
            report: shard.dir.display().to_string(),
            seeds: r.episodes.iter().map(|e| e.seed).collect(),
            attempts: r.attempts.len(),
            wall_s: r.wall_s,
            log: shard.log.clone(),
        });
    }
    merged.stages = pool_stages(&stage_parts);
    merged.devices = devices.iter().map(|d| d.as_str()).collect::<Vec<_>>().join(" | ");
    merged.merge = Some(info);
    Ok(merged)
}

/// `path` relative to `out` when it lies inside it, else as it is.
fn relink(path: &Path, out: &Path) -> String {
    path.strip_prefix(out).unwrap_or(path).display().to_string()
}

/// Stage summaries pooled in [`Stage::ALL`] order (see the module docs for what is exact).
fn pool_stages(parts: &[&StageSummary]) -> Vec<StageSummary> {
    Stage::ALL
        .iter()
        .filter_map(|&stage| {
            let of: Vec<&&StageSummary> = parts.iter().filter(|s| s.stage == stage).collect();
            if of.is_empty() {
                return None;
            }
            let count: u64 = of.iter().map(|s| s.count).sum();
            let counted: Vec<&StageSummary> = of.iter().map(|s| **s).filter(|s| s.count > 0).collect();
            // An unknown value (NaN: a report from before p99.9 was recorded) in any shard
            // leaves the pooled one unknown; `f64::max` alone would turn it into a 0.
            let largest = |f: fn(&StageSummary) -> f64| {
                counted
                    .iter()
                    .map(|s| f(s))
                    .fold(0.0, |a: f64, b| if a.is_nan() || b.is_nan() { f64::NAN } else { a.max(b) })
            };
            let mean_ms = match counted.as_slice() {
                [] => 0.0,
                // One shard's own mean, exactly (mean·count/count may differ in the last digit).
                [only] => only.mean_ms,
                many => many.iter().map(|s| s.mean_ms * s.count as f64).sum::<f64>() / count as f64,
            };
            Some(StageSummary {
                stage,
                count,
                p50_ms: largest(|s| s.p50_ms),
                p99_ms: largest(|s| s.p99_ms),
                p999_ms: largest(|s| s.p999_ms),
                max_ms: largest(|s| s.max_ms),
                mean_ms,
                budget_misses: of.iter().map(|s| s.budget_misses).sum(),
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn stage(count: u64, mean_ms: f64, p999_ms: f64) -> StageSummary {
        StageSummary {
            stage: Stage::Infer,
            count,
            p50_ms: 1.0,
            p99_ms: 2.0,
            p999_ms,
            max_ms: 3.0,
            mean_ms,
            budget_misses: 1,
        }
    }

    #[test]
    fn one_shard_keeps_its_own_mean_and_an_unknown_percentile_stays_unknown() {
        // 0.1 * 3 / 3 is 0.10000000000000002 in f64: a single shard must not move.
        let one = pool_stages(&[&stage(3, 0.1, 2.5)]);
        assert_eq!(one[0].mean_ms, 0.1);
        assert_eq!(one[0].p999_ms, 2.5);
        let two = pool_stages(&[&stage(1, 1.0, 2.5), &stage(3, 2.0, f64::NAN)]);
        assert_eq!((two[0].count, two[0].mean_ms, two[0].budget_misses), (4, 1.75, 2));
        assert!(two[0].p999_ms.is_nan(), "NaN is unknown, not 0: {}", two[0].p999_ms);
        assert_eq!(two[0].max_ms, 3.0);
        let empty = pool_stages(&[&stage(0, f64::NAN, f64::NAN)]);
        assert_eq!((empty[0].count, empty[0].mean_ms, empty[0].p99_ms), (0, 0.0, 0.0));
    }
}
