//! A long controller evaluation in resumable chunks: `episodes` episodes from `first_seed`
//! run as consecutive `hpsg sim` calls of `chunk` episodes each (chunk `k` covers seeds
//! `first_seed + k·chunk ..`), each written to `chunks/seeds-A-B/` as it finishes, then
//! merged. A call that finds a chunk's `eval.json` reuses it, so an evaluation interrupted
//! (a session's end, Ctrl-C, a crash) loses at most the chunk in progress. Episodes are
//! seeded, so the chunks give exactly the episodes of one long run.
//!
//! **Where the chunks run** is the [`Executor`]'s choice: here, one `hpsg sim` after
//! another, or on a Ray cluster, where one `hpsg-ray eval` call runs every chunk not yet
//! done as a shard of the chunk's size (`tools/ray`: the shards are named like the chunks,
//! `seeds-A-B`), in parallel, retried on failure; each shard's report then becomes its
//! chunk's record here, exactly as a local chunk's would. A chunk already done is reused
//! whichever executor ran it.
//!
//! **Merging** works on counts, never on averaged rates: successes, collisions and
//! completed or cleared episodes are recovered from each chunk's rates and its attempts or
//! episodes (exact: every rate is a count over an integer), summed, and divided again; the
//! per-episode means are weighted by episodes; faults and the other counters are summed.

use std::path::{Path, PathBuf};

use crate::digest::file_sha256;
use crate::error::TrainError;
use crate::eval::{
    ControllerEval, EpisodeSet, controller_options, eval_with_controller, read_controller_report, write_eval,
};

/// Where the controller runs of an evaluation happen.
#[derive(Debug, Clone, PartialEq)]
pub enum Executor {
    /// `hpsg` here, one chunk after another.
    Local { hpsg: PathBuf },
    /// The chunks not yet done as shards of one `hpsg-ray eval` call (`driver`) on the
    /// cluster at `address`; `hpsg` is the controller's path on every node.
    Ray { hpsg: PathBuf, driver: PathBuf, address: String, cpus_per_shard: f64 },
}

impl Executor {
    /// The controller binary.
    pub fn hpsg(&self) -> &Path {
        match self {
            Executor::Local { hpsg } | Executor::Ray { hpsg, .. } => hpsg,
        }
    }
}

/// The name of a chunk's folder (and of its shard on a Ray cluster).
fn chunk_name(first: u64, n: u64) -> String {
    format!("seeds-{first}-{}", first + n - 1)
}

/// The folder of a chunk.
fn chunk_dir(out: &Path, first: u64, n: u64) -> PathBuf {
    out.join("chunks").join(chunk_name(first, n))
}

/// The chunks of an evaluation in order: (first seed, episodes) of each.
fn chunks(episodes: u64, first_seed: u64, chunk: u64) -> impl Iterator<Item = (u64, u64)> {
    (0..episodes).step_by(chunk.max(1) as usize).map(move |done| (first_seed + done, chunk.min(episodes - done)))
}

/// Runs (or reuses) every chunk of `set` and returns the merged evaluation.
pub fn eval_in_chunks(
    executor: &Executor,
    model: &Path,
    set: &EpisodeSet,
    chunk: u64,
    out: &Path,
) -> Result<ControllerEval, TrainError> {
    if chunk == 0 || set.episodes == 0 {
        return Err(TrainError::Config("an evaluation needs >= 1 episode and chunks of >= 1".into()));
    }
    let model_hash = file_sha256(model)?;
    let todo: Vec<(u64, u64)> = chunks(set.episodes, set.first_seed, chunk)
        .filter(|&(seed, n)| reusable(&chunk_dir(out, seed, n), &model_hash, &set.part(seed, n)).is_none())
        .collect();
    let done = set.episodes.div_ceil(chunk) - todo.len() as u64;
    if done > 0 {
        tracing::info!(chunks = done, "evaluation chunks reused");
    }
    match executor {
        Executor::Local { hpsg } => {
            for &(seed, n) in &todo {
                let dir = chunk_dir(out, seed, n);
                let _ = std::fs::remove_dir_all(&dir);
                let e = eval_with_controller(hpsg, model, &set.part(seed, n), &dir)?;
                write_chunk(&dir, &model_hash, &e)?;
            }
        }
        ray @ Executor::Ray { .. } if !todo.is_empty() => {
            ray_chunks(ray, model, &model_hash, set, chunk, &todo, out)?;
        }
        Executor::Ray { .. } => {}
    }
    let mut parts = Vec::new();
    for (seed, n) in chunks(set.episodes, set.first_seed, chunk) {
        let dir = chunk_dir(out, seed, n);
        parts.push(
            reusable(&dir, &model_hash, &set.part(seed, n))
                .ok_or_else(|| TrainError::Env(format!("chunk {} has no record after its run", dir.display())))?,
        );
    }
    let mut merged = merge(&parts)?;
    merged.model = model.display().to_string();
    merged.report = out.join("chunks");
    merged.command =
        format!("{} chunks of <= {chunk} episodes: {}", parts.len(), parts.first().map_or("", |p| p.command.as_str()));
    Ok(merged)
}

/// A finished chunk's record: the evaluation (and its Markdown) and the hash of the model,
/// so a retrained model is evaluated again.
fn write_chunk(dir: &Path, model_hash: &str, e: &ControllerEval) -> Result<(), TrainError> {
    write_eval(e, dir)?;
    let record = ChunkRecord { model_sha256: model_hash.to_owned(), eval: e.clone() };
    std::fs::write(dir.join("eval.json"), serde_json::to_vec_pretty(&record).unwrap_or_default())
        .map_err(|err| TrainError::io(dir.join("eval.json"), err))
}

/// The chunks `todo` as shards of one `hpsg-ray eval` into `out/ray`; every shard that
/// finished becomes its chunk's record (with its report under the chunk's `controller/`),
/// also when others failed on every try (then this returns the driver's error, and the
/// next call runs only those).
fn ray_chunks(
    ray: &Executor,
    model: &Path,
    model_hash: &str,
    set: &EpisodeSet,
    chunk: u64,
    todo: &[(u64, u64)],
    out: &Path,
) -> Result<(), TrainError> {
    let Executor::Ray { hpsg, driver, address, cpus_per_shard } = ray else {
        return Err(TrainError::Config("a Ray evaluation without a Ray executor".into()));
    };
    let ray_out = out.join("ray");
    let mut cmd = std::process::Command::new(driver);
    cmd.args(["eval", "--address", address]).arg("--hpsg").arg(hpsg).arg("--model").arg(model);
    cmd.args(["--cpus-per-shard", &cpus_per_shard.to_string()]);
    cmd.args(["--scenario", set.scenario, "--episodes", &set.episodes.to_string()]);
    cmd.args(["--seed", &set.first_seed.to_string(), "--shard-size", &chunk.to_string()]);
    for &(seed, n) in todo {
        cmd.args(["--only", &chunk_name(seed, n)]);
    }
    cmd.arg("--out").arg(&ray_out).arg("--").args(controller_options(set.max_attempts));
    let shown = format!("{cmd:?}").replace('"', "");
    tracing::info!(command = %shown, chunks = todo.len(), "evaluating on the Ray cluster");
    let status = cmd.status().map_err(|e| TrainError::Env(format!("starting {}: {e}", driver.display())))?;
    for &(seed, n) in todo {
        let shard = ray_out.join("shards").join(chunk_name(seed, n));
        let (report, log) = (shard.join("report.json"), shard.join("shard.json"));
        if !(report.is_file() && log.is_file()) {
            continue;
        }
        let wall_s = std::fs::read(&log)
            .ok()
            .and_then(|b| serde_json::from_slice::<ShardLog>(&b).ok())
            .map_or(f64::NAN, |l| l.wall_s);
        let dir = chunk_dir(out, seed, n);
        let _ = std::fs::remove_dir_all(&dir);
        let controller = dir.join("controller");
        std::fs::create_dir_all(&controller).map_err(|e| TrainError::io(&controller, e))?;
        std::fs::copy(&report, controller.join("report.json")).map_err(|e| TrainError::io(&report, e))?;
        std::fs::copy(&log, controller.join("shard.json")).map_err(|e| TrainError::io(&log, e))?;
        let command = format!("{shown} (shard {})", chunk_name(seed, n));
        let e = read_controller_report(&controller.join("report.json"), model, &set.part(seed, n), wall_s, command)?;
        write_chunk(&dir, model_hash, &e)?;
    }
    if !status.success() {
        return Err(TrainError::Env(format!(
            "hpsg-ray eval failed ({status}); its log is above, finished shards were kept (run again to go on)"
        )));
    }
    Ok(())
}

/// The part of a shard's `shard.json` a chunk keeps.
#[derive(serde::Deserialize)]
struct ShardLog {
    wall_s: f64,
}

/// The evaluation of the chunks already done, from the first one on as long as they are
/// consecutive (`None` when the first is not done): the part of an evaluation in progress
/// that a table can show as partial.
pub fn finished_prefix(
    model: &Path,
    set: &EpisodeSet,
    chunk: u64,
    out: &Path,
) -> Result<Option<ControllerEval>, TrainError> {
    let model_hash = file_sha256(model)?;
    let mut parts = Vec::new();
    if chunk == 0 {
        return Ok(None);
    }
    for (seed, n) in chunks(set.episodes, set.first_seed, chunk) {
        match reusable(&chunk_dir(out, seed, n), &model_hash, &set.part(seed, n)) {
            Some(e) => parts.push(e),
            None => break,
        }
    }
    if parts.is_empty() {
        return Ok(None);
    }
    let mut merged = merge(&parts)?;
    merged.model = model.display().to_string();
    merged.report = out.join("chunks");
    Ok(Some(merged))
}

/// The chunk in `dir` if it is the evaluation of this model (by hash) over exactly the
/// episodes of `part` (scenario, attempt limit, seeds).
fn reusable(dir: &Path, model_hash: &str, part: &EpisodeSet) -> Option<ControllerEval> {
    std::fs::read(dir.join("eval.json"))
        .ok()
        .and_then(|b| serde_json::from_slice::<ChunkRecord>(&b).ok())
        .filter(|r| {
            r.model_sha256 == model_hash
                && r.eval.episodes == part.episodes
                && r.eval.first_seed == part.first_seed
                && r.eval.scenario == part.scenario
                && r.eval.max_attempts == part.max_attempts
        })
        .map(|r| r.eval)
}

/// A chunk's `eval.json`: the evaluation and the hash of the model it evaluated.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
struct ChunkRecord {
    model_sha256: String,
    #[serde(flatten)]
    eval: ControllerEval,
}

/// Merges consecutive chunks (see the module docs).
pub fn merge(parts: &[ControllerEval]) -> Result<ControllerEval, TrainError> {
    let first = parts.first().ok_or_else(|| TrainError::Config("nothing to merge".into()))?;
    let count = |rate: f64, n: u64| (rate * n as f64).round() as u64;
    let (mut attempts, mut episodes, mut success, mut collision, mut complete) = (0u64, 0u64, 0u64, 0u64, 0u64);
    let (mut cleared, mut cleared_n) = (0u64, 0u64);
    let (mut success_mean, mut collision_mean, mut mean_n) = (0.0f64, 0.0f64, 0u64);
    let mut faults = std::collections::BTreeMap::new();
    let add = |acc: &mut Option<u64>, v: Option<u64>| {
        if let Some(v) = v {
            *acc = Some(acc.unwrap_or(0) + v);
        }
    };
    let (mut disagreements, mut timeouts, mut fallbacks) = (None, None, None);
    let mut wall_s = 0.0;
    let mut expected_seed = first.first_seed;
    for p in parts {
        if p.first_seed != expected_seed || p.scenario != first.scenario || p.max_attempts != first.max_attempts {
            return Err(TrainError::Config(format!(
                "chunks are not consecutive: one starts at seed {} on {} (attempt limit {:?}), expected {expected_seed} \
                 on {} ({:?})",
                p.first_seed, p.scenario, p.max_attempts, first.scenario, first.max_attempts
            )));
        }
        expected_seed += p.episodes;
        attempts += p.attempts;
        episodes += p.episodes;
        success += count(p.grasp_success_rate, p.attempts);
        collision += count(p.collision_rate, p.attempts);
        complete += count(p.completion_rate, p.episodes);
        if let Some(c) = p.cleared_rate {
            cleared += count(c, p.episodes);
            cleared_n += p.episodes;
        }
        if let (Some(s), Some(c)) = (p.grasp_success_rate_episode_mean, p.collision_rate_episode_mean) {
            success_mean += s * p.episodes as f64;
            collision_mean += c * p.episodes as f64;
            mean_n += p.episodes;
        }
        for (k, v) in &p.faults {
            *faults.entry(k.clone()).or_insert(0) += v;
        }
        add(&mut disagreements, p.device_truth_disagreements);
        add(&mut timeouts, p.gripper_close_timeouts);
        add(&mut fallbacks, p.fallback_attempts);
        wall_s += p.wall_s;
    }
    let rate = |k: u64, n: u64| if n == 0 { 0.0 } else { k as f64 / n as f64 };
    Ok(ControllerEval {
        model: first.model.clone(),
        scenario: first.scenario.clone(),
        max_attempts: first.max_attempts,
        first_seed: first.first_seed,
        episodes,
        attempts,
        grasp_success_rate: rate(success, attempts),
        completion_rate: rate(complete, episodes),
        collision_rate: rate(collision, attempts),
        cleared_rate: (cleared_n == episodes).then(|| rate(cleared, episodes)),
        device_truth_disagreements: disagreements,
        gripper_close_timeouts: timeouts,
        fallback_attempts: fallbacks,
        grasp_success_rate_episode_mean: (mean_n == episodes).then(|| success_mean / episodes.max(1) as f64),
        collision_rate_episode_mean: (mean_n == episodes).then(|| collision_mean / episodes.max(1) as f64),
        faults,
        wall_s,
        command: first.command.clone(),
        report: first.report.clone(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn part(first_seed: u64, episodes: u64, attempts: u64, success: u64, complete: u64) -> ControllerEval {
        ControllerEval {
            model: "m".into(),
            scenario: "blocks10".into(),
            max_attempts: None,
            first_seed,
            episodes,
            attempts,
            grasp_success_rate: success as f64 / attempts as f64,
            completion_rate: complete as f64 / episodes as f64,
            collision_rate: 1.0 / attempts as f64,
            cleared_rate: Some(1.0),
            device_truth_disagreements: Some(1),
            gripper_close_timeouts: Some(0),
            fallback_attempts: None,
            grasp_success_rate_episode_mean: Some(0.5),
            collision_rate_episode_mean: Some(0.1),
            faults: [("x".to_string(), 2)].into(),
            wall_s: 10.0,
            command: "c".into(),
            report: "r".into(),
        }
    }

    #[test]
    fn chunks_cover_the_seeds_in_order_with_a_short_last_one() {
        assert_eq!(chunks(60, 1000, 25).collect::<Vec<_>>(), [(1000, 25), (1025, 25), (1050, 10)]);
        assert_eq!(chunks(50, 7, 25).collect::<Vec<_>>(), [(7, 25), (32, 25)]);
        assert_eq!(chunks(0, 7, 25).count(), 0);
    }

    #[test]
    fn merging_sums_counts_and_refuses_gaps() {
        let m = merge(&[part(1000, 3, 33, 30, 2), part(1003, 2, 21, 19, 1)]).unwrap();
        assert_eq!((m.episodes, m.attempts, m.first_seed), (5, 54, 1000));
        assert!((m.grasp_success_rate - 49.0 / 54.0).abs() < 1e-12, "a rate of counts, not a mean of rates");
        assert!((m.completion_rate - 3.0 / 5.0).abs() < 1e-12);
        assert!((m.collision_rate - 2.0 / 54.0).abs() < 1e-12);
        assert_eq!(m.faults["x"], 4);
        assert_eq!(m.device_truth_disagreements, Some(2));
        assert_eq!(m.fallback_attempts, None);
        assert!(merge(&[part(1000, 3, 33, 30, 2), part(1004, 2, 21, 19, 1)]).is_err(), "a gap in the seeds");
        assert!(merge(&[]).is_err());
    }
}
