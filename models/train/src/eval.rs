//! Evaluation of exported policies through the **real controller**, and best-checkpoint
//! selection.
//!
//! `hpsg-train eval --model m.onnx --episodes N` does not re-implement the cell: it runs
//! `hpsg sim` (the deploy binary) with the model, greedy (the sim cell's ε = 0), so the
//! numbers are what the cell does with that file — two processes, iceoryx2 frames, ONNX
//! Runtime, the grasp planner, the envelope check, MuJoCo ground truth. The paper's three
//! metrics are read from the controller's `report.json` and written as `eval.json` and
//! `eval.md` (a Markdown table next to the paper's rows).
//!
//! Best checkpoint: the paper keeps the model with the best grasp success; here that is
//! the checkpoint whose in-training greedy evaluation (`eval.jsonl`, same fixed seeds each
//! time) has the highest grasp success, ties broken by completion then by the later step.

use std::path::{Path, PathBuf};
use std::process::Command;

use serde::{Deserialize, Serialize};

use crate::error::TrainError;
use crate::run::EvalMetrics;

/// What one controller evaluation measured.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ControllerEval {
    pub model: String,
    pub scenario: String,
    /// The episode's attempt limit when the evaluation set one (`hpsg sim --max-attempts`);
    /// `None`: the cell file's (the paper's 30).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_attempts: Option<u32>,
    pub first_seed: u64,
    pub episodes: u64,
    pub attempts: u64,
    pub grasp_success_rate: f64,
    /// The paper's completion: episodes in which every object was grasped successfully.
    pub completion_rate: f64,
    pub collision_rate: f64,
    /// Episodes whose workspace ended empty, pushed-out objects included (the looser
    /// figure earlier evaluations called completion).
    #[serde(default)]
    pub cleared_rate: Option<f64>,
    /// Attempts whose device verdict (object flag) disagreed with the ground truth.
    #[serde(default)]
    pub device_truth_disagreements: Option<u64>,
    /// Gripper closes that timed out.
    #[serde(default)]
    pub gripper_close_timeouts: Option<u64>,
    /// Attempts the controller ran with a fallback candidate (the selected action could not
    /// be planned; training would have counted it as a failed attempt).
    #[serde(default)]
    pub fallback_attempts: Option<u64>,
    /// The paper averages per episode: the mean of each episode's success ratio.
    pub grasp_success_rate_episode_mean: Option<f64>,
    /// Mean of each episode's collision ratio.
    pub collision_rate_episode_mean: Option<f64>,
    /// Faults recorded on attempts, by kind.
    pub faults: std::collections::BTreeMap<String, u64>,
    pub wall_s: f64,
    /// The command that produced it.
    pub command: String,
    /// Where the controller's full report is.
    pub report: PathBuf,
}

/// Which episodes an evaluation runs: `episodes` scenes of `scenario` from seed
/// `first_seed` on, each with `max_attempts` attempts at most (`None`: the cell file's).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EpisodeSet<'a> {
    pub scenario: &'a str,
    pub max_attempts: Option<u32>,
    pub first_seed: u64,
    pub episodes: u64,
}

impl<'a> EpisodeSet<'a> {
    /// `episodes` episodes of `scenario` from `first_seed`, with the cell's attempt limit.
    pub fn new(scenario: &'a str, first_seed: u64, episodes: u64) -> Self {
        Self { scenario, max_attempts: None, first_seed, episodes }
    }

    /// The `episodes` of this set from seed `first_seed` (a chunk of it).
    pub fn part(&self, first_seed: u64, episodes: u64) -> Self {
        Self { first_seed, episodes, ..*self }
    }
}

/// The part of a controller run's `report.json` an evaluation reads (the controller's
/// report has more; unknown fields are ignored here, a missing or mistyped one is an error
/// naming the file). Rates are absent when nothing judged the attempts.
#[derive(Debug, serde::Deserialize)]
struct ReportFile {
    summary: ReportSummary,
}

#[derive(Debug, serde::Deserialize)]
struct ReportSummary {
    episodes: u64,
    attempts: u64,
    grasp_success_rate: Option<f64>,
    completion_rate: Option<f64>,
    collision_rate: Option<f64>,
    grasp_success_rate_episode_mean: Option<f64>,
    collision_rate_episode_mean: Option<f64>,
    cleared_rate: Option<f64>,
    device_truth_disagreements: Option<u64>,
    gripper_close_timeouts: Option<u64>,
    fallback_attempts: Option<u64>,
    #[serde(default)]
    faults: std::collections::BTreeMap<String, u64>,
}

/// The `hpsg` binary next to this one (both are built into the same `target/` folder).
pub fn default_hpsg_binary() -> Option<PathBuf> {
    let exe = std::env::current_exe().ok()?;
    let candidate = exe.with_file_name("hpsg");
    candidate.is_file().then_some(candidate)
}

/// The `hpsg sim` options of an evaluation besides its model, scenario and seeds (the same
/// here and on a Ray node).
pub(crate) fn controller_options(max_attempts: Option<u32>) -> Vec<String> {
    let mut args = Vec::new();
    if let Some(n) = max_attempts {
        args.extend(["--max-attempts".to_string(), n.to_string()]);
    }
    // A cluttered scene that stops the arm twice ends its episode (recorded as a fault),
    // not the evaluation of hundreds.
    args.extend(["--stop-scope".to_string(), "episode".to_string()]);
    args
}

/// Runs `hpsg sim` with `model` over the episodes of `set`; the controller's report goes
/// to `out/controller/`.
pub fn eval_with_controller(
    hpsg: &Path,
    model: &Path,
    set: &EpisodeSet,
    out: &Path,
) -> Result<ControllerEval, TrainError> {
    let EpisodeSet { scenario, max_attempts, first_seed, episodes } = *set;
    if !model.is_file() {
        return Err(TrainError::Config(format!("model {} does not exist", model.display())));
    }
    let report_dir = out.join("controller");
    std::fs::create_dir_all(&report_dir).map_err(|e| TrainError::io(&report_dir, e))?;
    let mut cmd = Command::new(hpsg);
    cmd.arg("sim")
        .args(["--episodes", &episodes.to_string(), "--seed", &first_seed.to_string(), "--scenario", scenario])
        .arg("--model")
        .arg(model);
    cmd.args(controller_options(max_attempts));
    // Each episode's front view, not a Q-map overlay per attempt: those are ~300 MB per 25
    // blocks30 episodes, and a whole Table II (~30 GB) filled a workstation's disk. (On Ray
    // the driver decides about pictures: none are drawn unless it is asked to bring them.)
    cmd.args(["--pictures", "episodes"]);
    cmd.arg("--out").arg(&report_dir);
    let shown = format!("{cmd:?}").replace('"', "");
    tracing::info!(command = %shown, "evaluating through the controller");
    let started = std::time::Instant::now();
    let status = cmd.status().map_err(|e| TrainError::Env(format!("starting {}: {e}", hpsg.display())))?;
    if !status.success() {
        return Err(TrainError::Env(format!(
            "the controller run failed ({status}); its log is above and its report in {}",
            report_dir.display()
        )));
    }
    read_controller_report(&report_dir.join("report.json"), model, set, started.elapsed().as_secs_f64(), shown)
}

/// The evaluation a controller run's `report.json` holds (the run of `model` over `set`,
/// wherever it ran: here, or as a shard on a Ray node), with the run's wall time and
/// command line.
pub fn read_controller_report(
    report_path: &Path,
    model: &Path,
    set: &EpisodeSet,
    wall_s: f64,
    command: String,
) -> Result<ControllerEval, TrainError> {
    let EpisodeSet { scenario, max_attempts, first_seed, .. } = *set;
    let text = std::fs::read_to_string(report_path).map_err(|e| TrainError::io(report_path, e))?;
    let report: ReportFile = serde_json::from_str(&text)
        .map_err(|e| TrainError::Parse { path: report_path.to_owned(), reason: e.to_string() })?;
    let s = report.summary;
    let rate = |k: &str, v: Option<f64>| {
        v.ok_or_else(|| TrainError::Parse {
            path: report_path.to_owned(),
            reason: format!("summary.{k} missing (was the run judged by ground truth?)"),
        })
    };
    Ok(ControllerEval {
        model: model.display().to_string(),
        scenario: scenario.to_owned(),
        max_attempts,
        first_seed,
        episodes: s.episodes,
        attempts: s.attempts,
        grasp_success_rate: rate("grasp_success_rate", s.grasp_success_rate)?,
        completion_rate: rate("completion_rate", s.completion_rate)?,
        collision_rate: rate("collision_rate", s.collision_rate)?,
        grasp_success_rate_episode_mean: s.grasp_success_rate_episode_mean,
        collision_rate_episode_mean: s.collision_rate_episode_mean,
        cleared_rate: s.cleared_rate,
        device_truth_disagreements: s.device_truth_disagreements,
        gripper_close_timeouts: s.gripper_close_timeouts,
        fallback_attempts: s.fallback_attempts,
        faults: s.faults,
        wall_s,
        command,
        report: report_path.to_owned(),
    })
}

/// The Markdown table of an evaluation, with the paper's rows for comparison.
pub fn markdown(e: &ControllerEval) -> String {
    let mut md = String::new();
    md.push_str(&format!(
        "# Evaluation of `{}`\n\n{} episodes of `{}` (seeds {}..{}), {} attempts, through the controller \
         (`hpsg sim`, ε = 0), judged by the simulator's ground truth. Wall time {:.0} s.\n\n",
        e.model,
        e.episodes,
        e.scenario,
        e.first_seed,
        e.first_seed + e.episodes.saturating_sub(1),
        e.attempts,
        e.wall_s
    ));
    md.push_str("| policy | grasp success % | completion % | collision % |\n|---|---:|---:|---:|\n");
    md.push_str(&format!(
        "| this model (all attempts) | {:.1} | {:.1} | {:.1} |\n",
        100.0 * e.grasp_success_rate,
        100.0 * e.completion_rate,
        100.0 * e.collision_rate
    ));
    if let (Some(s), Some(c)) = (e.grasp_success_rate_episode_mean, e.collision_rate_episode_mean) {
        md.push_str(&format!(
            "| this model (per-episode mean, as the paper) | {:.1} | {:.1} | {:.1} |\n",
            100.0 * s,
            100.0 * e.completion_rate,
            100.0 * c
        ));
    }
    for kind in crate::reward::RewardKind::ALL {
        let (success, completion, collision) = crate::table1::paper_row(kind);
        md.push_str(&format!("| {} (paper) | {success:.2} | {completion:.2} | {collision:.2} |\n", kind.paper_name()));
    }
    md.push_str(
        "\nCompletion is the paper's: episodes in which every object was grasped successfully \
         (an object pushed out of the workspace does not count).\n\n",
    );
    let opt_pct = |v: Option<f64>| v.map_or("n/a".to_string(), |r| format!("{:.1} %", 100.0 * r));
    let opt = |v: Option<u64>| v.map_or("n/a".to_string(), |n| n.to_string());
    md.push_str(&format!(
        "| also measured | |\n|---|---:|\n| cleared (workspace empty, pushed-out objects included) | {} |\n\
         | device verdict ≠ ground truth (attempts) | {} |\n| gripper closes that timed out | {} |\n\
         | attempts run with a fallback candidate | {} |\n",
        opt_pct(e.cleared_rate),
        opt(e.device_truth_disagreements),
        opt(e.gripper_close_timeouts),
        opt(e.fallback_attempts)
    ));
    md.push_str(&format!("\nCommand: `{}`\n\nFull controller report: `{}`\n", e.command, e.report.display()));
    md
}

/// Writes `eval.json` and `eval.md` into `out`.
pub fn write_eval(e: &ControllerEval, out: &Path) -> Result<(), TrainError> {
    std::fs::create_dir_all(out).map_err(|err| TrainError::io(out, err))?;
    let json = serde_json::to_vec_pretty(e).unwrap_or_default();
    std::fs::write(out.join("eval.json"), json).map_err(|err| TrainError::io(out.join("eval.json"), err))?;
    std::fs::write(out.join("eval.md"), markdown(e)).map_err(|err| TrainError::io(out.join("eval.md"), err))
}

/// The checkpoint with the best in-training evaluation (see the module docs), among those
/// that still exist in `run/checkpoints`. `None` when the run has no evaluated checkpoint.
pub fn best_checkpoint(run: &Path) -> Result<Option<(PathBuf, EvalMetrics)>, TrainError> {
    let path = run.join("eval.jsonl");
    let Ok(text) = std::fs::read_to_string(&path) else { return Ok(None) };
    let mut best: Option<(PathBuf, EvalMetrics)> = None;
    for line in text.lines().filter(|l| !l.trim().is_empty()) {
        let e: EvalMetrics = serde_json::from_str(line)
            .map_err(|err| TrainError::Parse { path: path.clone(), reason: err.to_string() })?;
        let ck = run.join("checkpoints").join(crate::run::checkpoint_name(e.step));
        if !ck.join("online.bpk").is_file() {
            continue;
        }
        let better = best.as_ref().is_none_or(|(_, b)| {
            (e.grasp_success_rate, e.completion_rate, e.step) >= (b.grasp_success_rate, b.completion_rate, b.step)
        });
        if better {
            best = Some((ck, e));
        }
    }
    Ok(best)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn eval(step: u64, success: f64, completion: f64) -> String {
        serde_json::to_string(&EvalMetrics {
            step,
            episodes: 5,
            attempts: 50,
            grasp_success_rate: success,
            completion_rate: completion,
            collision_rate: 0.1,
        })
        .unwrap()
    }

    #[test]
    fn best_checkpoint_is_the_best_success_that_still_exists() {
        let dir = tempfile::tempdir().unwrap();
        let run = dir.path();
        assert!(best_checkpoint(run).unwrap().is_none());
        for step in [500, 1000, 1500] {
            let ck = run.join("checkpoints").join(format!("step-{step:08}"));
            std::fs::create_dir_all(&ck).unwrap();
            std::fs::write(ck.join("online.bpk"), b"w").unwrap();
        }
        // 2000 has the best score but its checkpoint is gone; 1000 and 1500 tie on
        // success, 1000 completes more.
        let lines = [eval(500, 0.2, 0.0), eval(1000, 0.5, 0.4), eval(1500, 0.5, 0.2), eval(2000, 0.9, 1.0)];
        std::fs::write(run.join("eval.jsonl"), lines.join("\n")).unwrap();
        let (ck, e) = best_checkpoint(run).unwrap().unwrap();
        assert_eq!(e.step, 1000);
        assert!(ck.ends_with("step-00001000"));
        std::fs::write(run.join("eval.jsonl"), "not json\n").unwrap();
        assert!(best_checkpoint(run).is_err());
    }

    #[test]
    fn markdown_table_has_the_three_metrics_and_the_paper_rows() {
        let e = ControllerEval {
            model: "m.onnx".into(),
            scenario: "blocks10".into(),
            max_attempts: None,
            first_seed: 1000,
            episodes: 100,
            attempts: 1500,
            grasp_success_rate: 0.5,
            completion_rate: 0.25,
            collision_rate: 0.125,
            grasp_success_rate_episode_mean: Some(0.4),
            collision_rate_episode_mean: Some(0.1),
            cleared_rate: Some(0.5),
            device_truth_disagreements: Some(3),
            gripper_close_timeouts: Some(0),
            fallback_attempts: None,
            faults: Default::default(),
            wall_s: 12.0,
            command: "hpsg sim".into(),
            report: "r/report.json".into(),
        };
        let md = markdown(&e);
        assert!(md.contains("| this model (all attempts) | 50.0 | 25.0 | 12.5 |"), "{md}");
        assert!(md.contains("| this model (per-episode mean, as the paper) | 40.0 | 25.0 | 10.0 |"), "{md}");
        assert!(md.contains("| Binary (paper) | 84.90 | 99.00 | 11.94 |"), "{md}");
        assert!(md.contains("seeds 1000..1099"), "{md}");
        assert!(md.contains("| cleared (workspace empty, pushed-out objects included) | 50.0 % |"), "{md}");
        assert!(md.contains("| device verdict ≠ ground truth (attempts) | 3 |"), "{md}");
        assert!(md.contains("| attempts run with a fallback candidate | n/a |"), "{md}");
    }
}
