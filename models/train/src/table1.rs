//! The paper's Table I in the twin: six rewards, one budget, 300 held-out episodes each,
//! through the controller.
//!
//! ```text
//! runs/table1/
//!   plan.json                      the budget and settings (resume refuses a different plan)
//!   <row>/train/                   the fine-tuning run (crate::run), resumable
//!   <row>/model.onnx               its export after the last step
//!   <row>/eval/eval.json eval.md   `hpsg sim` over the held-out seeds, merged from
//!   <row>/eval/chunks/seeds-A-B/   chunks of 25 episodes (crate::eval_chunks)
//!   table1.md table1.html table1.json   ours beside the paper's, with 95 % intervals
//!   curves.png                     Fig. 4 style: success, collision, reward per row vs step
//! ```
//!
//! **One budget.** Every row starts from the same pre-trained policy checkpoint and runs
//! the same number of fine-tuning steps with the paper's stage-3 recipe (lr 1e-5, ε 0.1 →
//! 0.01, γ 0.5, the regulariser with β = 0.01 towards the starting policy); only the
//! reward differs. So "Binary" is the starting policy fine-tuned on the binary reward for
//! as long as WSR is fine-tuned on WSR, and the human-engineered rows are what their reward
//! makes of the same policy in the same budget. The paper trained its baselines by its own
//! recipe, which it does not give in full; the plan written into the table says what ours is.
//!
//! A row is finished when its `eval/eval.json` exists for the plan's episodes and seeds; a
//! re-run skips finished rows, resumes an interrupted training from its latest checkpoint,
//! and re-exports and re-evaluates a trained row whose evaluation is missing (in chunks of
//! [`EVAL_CHUNK`] episodes, `crate::eval_chunks`: an interrupted evaluation goes on from
//! its first unfinished chunk, and a chunk of another model's hash is run again).

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use serde::{Deserialize, Serialize};

use crate::curves::{Panel, SERIES, smooth, write_panels_png};
use crate::digest::file_sha256;
use crate::error::TrainError;
use crate::eval::{ControllerEval, EpisodeSet, write_eval};
use crate::eval_chunks::{Executor, eval_in_chunks};
use crate::rates::{
    HTML_METRIC_HEADER, HTML_STYLE, MD_METRIC_ALIGN, MD_METRIC_HEADER, PaperRates, RateIntervals, html_metric_cells,
    md_metric_cells,
};

/// Episodes per `hpsg sim` call of a row's evaluation (`crate::eval_chunks`): an
/// interrupted evaluation loses at most this many.
pub const EVAL_CHUNK: u64 = 25;
use crate::reward::RewardKind;
use crate::run::{
    FinetuneRecipe, RunConfig, StepMetrics, Trainer, export_checkpoint, latest_checkpoint, load_checkpoint_for_export,
    read_metrics,
};
use crate::table_dir::{claim_plan, try_lock_part, write_table_files};

/// The paper's Table I: (grasp success %, completion %, collision %; 300 simulated
/// episodes each). The one copy of these numbers (evaluation reports read them too).
pub fn paper_row(kind: RewardKind) -> PaperRates {
    match kind {
        RewardKind::Binary => (84.90, 99.00, 11.94),
        RewardKind::BinaryCollision => (56.79, 52.33, 9.21),
        RewardKind::BinaryPush => (78.68, 97.67, 17.06),
        RewardKind::Distance => (72.07, 96.33, 23.32),
        RewardKind::RmOnly => (89.30, 95.33, 4.59),
        RewardKind::Wsr => (93.77, 99.67, 6.04),
    }
}

/// What a Table I run does (`plan.json`). The inputs are identified by their content: the
/// paths say where this call read them (another checkout has other paths), the hashes are
/// what a resumed run must match.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Table1Plan {
    /// The pre-trained policy checkpoint every row starts from.
    pub init: PathBuf,
    /// SHA-256 of that checkpoint's online weights (`online.bpk`).
    pub init_sha256: String,
    /// The reward model of the RM-only and WSR rows.
    pub reward_model: PathBuf,
    /// SHA-256 of the reward model file.
    pub reward_model_sha256: String,
    /// Fine-tuning steps per row.
    pub steps: u64,
    /// Seed, checkpoint interval and regulariser, the same for every row.
    #[serde(flatten)]
    pub recipe: FinetuneRecipe,
    /// Evaluation episodes per row.
    pub episodes: u64,
    /// Scene seed of the first evaluation episode (held out: training episodes use seeds
    /// derived from the run seed by `mix`, never this range).
    pub first_seed: u64,
    /// Evaluation scenario.
    pub scenario: String,
}

impl Table1Plan {
    /// The content hashes of the checkpoint `init` (its online weights) and of the reward
    /// model file, for [`Table1Plan::init_sha256`] and [`Table1Plan::reward_model_sha256`].
    pub fn input_hashes(init: &Path, reward_model: &Path) -> Result<(String, String), TrainError> {
        Ok((file_sha256(&init.join("online.bpk"))?, file_sha256(reward_model)?))
    }

    /// Whether `other` is the same budget: every setting and every input's content equal
    /// (the paths may differ).
    pub fn same_budget(&self, other: &Self) -> bool {
        let located_nowhere = |p: &Self| Self { init: PathBuf::new(), reward_model: PathBuf::new(), ..p.clone() };
        located_nowhere(self) == located_nowhere(other)
    }
}

/// One row of the table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Table1Row {
    /// The reward.
    pub reward: RewardKind,
    /// The controller's evaluation.
    pub eval: ControllerEval,
    /// 95 % Wilson intervals of success, completion and collision, percent.
    #[serde(flatten)]
    pub intervals: RateIntervals,
    /// The paper's figures.
    pub paper: PaperRates,
}

/// `table1.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Table1 {
    /// The plan.
    pub plan: Table1Plan,
    /// Finished rows.
    pub rows: Vec<Table1Row>,
    /// Rows not finished yet.
    pub missing: Vec<RewardKind>,
}

/// The directory of a row.
pub fn row_dir(out: &Path, kind: RewardKind) -> PathBuf {
    out.join(kind.name())
}

/// Runs (or resumes) `rows` of the plan in `out` through `executor` (rows are a
/// choice of each call: the table always shows every finished row of the plan); `stop`
/// ends training early with a checkpoint (the next call resumes).
pub fn run_table1(
    plan: &Table1Plan,
    rows: &[RewardKind],
    out: &Path,
    executor: &Executor,
    stop: Option<Arc<AtomicBool>>,
) -> Result<Table1, TrainError> {
    claim_plan(out, plan, Table1Plan::same_budget, "a Table I run with another plan")?;
    let (base, _, _) = load_checkpoint_for_export(&plan.init)?;
    for &kind in rows {
        if stop.as_ref().is_some_and(|s| s.load(std::sync::atomic::Ordering::Relaxed)) {
            break;
        }
        if finished_eval(out, kind, plan).is_some() {
            tracing::info!(row = kind.name(), "row finished; reused");
            continue;
        }
        let dir = row_dir(out, kind);
        // One process per row: a second `table1` call (e.g. another row in parallel) skips
        // a row that is in progress instead of resuming the same run directory twice.
        let Some(_lock) = try_lock_part(&dir)? else {
            tracing::warn!(row = kind.name(), "row in progress in another process; skipped");
            continue;
        };
        let train = dir.join("train");
        let model = dir.join("model.onnx");
        match latest_checkpoint(&train) {
            // Trained: export from the last checkpoint (no replay ring needed, so a row
            // restored from its committed files is evaluated without training again).
            Some((ck, state)) if state.step >= plan.steps => {
                export_checkpoint(&ck, &model)?;
            }
            _ => {
                let mut trainer = if train.join("config.json").exists() {
                    Trainer::resume(&train)?
                } else {
                    let rm = kind.needs_reward_model().then(|| plan.reward_model.clone());
                    let cfg = RunConfig::paper_finetune(
                        &base,
                        &format!("table1-{}", kind.name()),
                        kind,
                        plan.steps,
                        plan.init.clone(),
                        rm,
                        plan.recipe,
                    );
                    Trainer::create(cfg, &train)?
                };
                trainer.progress = true;
                trainer.stop = stop.clone();
                let summary = trainer.run(None)?;
                if summary.steps_done < plan.steps {
                    tracing::warn!(
                        row = kind.name(),
                        steps = summary.steps_done,
                        "stopped before the budget; run again to resume"
                    );
                    break;
                }
                // The row's model is its last checkpoint's, however the row got there: a row
                // trained now and one restored from committed files export the same bytes
                // (the trainer's in-memory net can be a learning step past its last
                // checkpoint), so evaluation chunks keyed by the model's hash stay valid.
                let (ck, _) = latest_checkpoint(&train)
                    .ok_or_else(|| TrainError::Config(format!("{} finished without a checkpoint", train.display())))?;
                export_checkpoint(&ck, &model)?;
            }
        }
        let set = EpisodeSet::new(&plan.scenario, plan.first_seed, plan.episodes);
        let chunked = eval_in_chunks(executor, &model, &set, EVAL_CHUNK, &dir.join("eval"));
        let eval = match chunked {
            Ok(e) => e,
            // Ctrl-C reaches the controller too: it ends its attempt and writes its report;
            // the row is trained, and the next call goes on from the first unfinished chunk.
            Err(_) if stop.as_ref().is_some_and(|s| s.load(std::sync::atomic::Ordering::Relaxed)) => {
                tracing::warn!(row = kind.name(), "evaluation interrupted; run again to evaluate this row");
                break;
            }
            Err(e) => return Err(e),
        };
        write_eval(&eval, &dir.join("eval"))?;
    }
    let table = collect(plan, out);
    write_table(&table, out)?;
    write_fig4(plan, out)?;
    Ok(table)
}

/// The row's evaluation if it is finished for `plan`.
fn finished_eval(out: &Path, kind: RewardKind, plan: &Table1Plan) -> Option<ControllerEval> {
    let text = std::fs::read(row_dir(out, kind).join("eval").join("eval.json")).ok()?;
    let e: ControllerEval = serde_json::from_slice(&text).ok()?;
    (e.episodes == plan.episodes && e.first_seed == plan.first_seed && e.scenario == plan.scenario).then_some(e)
}

/// The table of the finished rows.
pub fn collect(plan: &Table1Plan, out: &Path) -> Table1 {
    let (mut rows, mut missing) = (Vec::new(), Vec::new());
    for kind in RewardKind::ALL {
        match finished_eval(out, kind, plan) {
            Some(eval) => {
                rows.push(Table1Row { reward: kind, intervals: RateIntervals::of(&eval), eval, paper: paper_row(kind) })
            }
            None => missing.push(kind),
        }
    }
    Table1 { plan: plan.clone(), rows, missing }
}

fn budget_text(plan: &Table1Plan) -> String {
    format!(
        "Every row: {} fine-tuning steps from `{}` (seed {}; lr 1e-5, ε 0.1 → 0.01, γ 0.5, β = 0.01 towards the \
         starting policy, regulariser {:?}; reward-model rewards 2σ(logit)), then {} episodes of `{}` (seeds {}..{}) through `hpsg sim`, greedy, judged by the \
         simulator's ground truth. Intervals: 95 % Wilson, over attempts (success, collision) or episodes (completion).",
        plan.steps,
        plan.init.display(),
        plan.recipe.seed,
        plan.recipe.kl,
        plan.episodes,
        plan.scenario,
        plan.first_seed,
        plan.first_seed + plan.episodes.saturating_sub(1)
    )
}

/// Writes `table1.md`, `table1.html` and `table1.json`.
pub fn write_table(t: &Table1, out: &Path) -> Result<(), TrainError> {
    let mut md = format!("# Table I in the twin\n\n{}\n\n", budget_text(&t.plan));
    md.push_str(&format!("| reward | {MD_METRIC_HEADER}\n|---|{MD_METRIC_ALIGN}\n"));
    let mut html = format!(
        "<!doctype html><html><head><meta charset=\"utf-8\"><title>Table I</title><style>{HTML_STYLE}</style></head><body><h1>Table I in the twin</h1><p>{}</p><table><tr><th>reward</th>{HTML_METRIC_HEADER}</tr>",
        budget_text(&t.plan).replace('`', "")
    );
    for r in &t.rows {
        md.push_str(&format!("| {} |{}", r.reward.paper_name(), md_metric_cells(&r.eval, &r.intervals, r.paper)));
        html.push_str(&format!(
            "<tr><td>{}</td>{}",
            r.reward.paper_name(),
            html_metric_cells(&r.eval, &r.intervals, r.paper)
        ));
    }
    if !t.missing.is_empty() {
        let names: Vec<&str> = t.missing.iter().map(|k| k.paper_name()).collect();
        let line = format!("Not finished yet: {} (run the same command again to continue).", names.join(", "));
        md.push_str(&format!("\n{line}\n"));
        html.push_str(&format!("</table><p>{line}</p>"));
    } else {
        html.push_str("</table>");
    }
    md.push_str("\nCompletion is the paper's: every object grasped successfully. Fig. 4-style curves: `curves.png`.\n");
    html.push_str("<p><img src=\"curves.png\" alt=\"success, collision and reward per row against the training step\"></p></body></html>\n");
    write_table_files(out, "table1", &md, &html, t)
}

/// Fig. 4 style: grasp success, collision and reward (200-step means) against the
/// fine-tuning step, one line per row with a training log.
pub fn write_fig4(plan: &Table1Plan, out: &Path) -> Result<(), TrainError> {
    let (mut success, mut collision, mut reward) = (Vec::new(), Vec::new(), Vec::new());
    let mut names = Vec::new();
    for (i, kind) in RewardKind::ALL.into_iter().enumerate() {
        let m = read_metrics(&row_dir(out, kind).join("train"));
        if m.is_empty() {
            continue;
        }
        let colour = SERIES[i % SERIES.len()];
        let series =
            |f: &dyn Fn(&StepMetrics) -> f64| smooth(&m.iter().map(|s| (s.step, f(s))).collect::<Vec<_>>(), 200);
        success.push((series(&|s| f64::from(u8::from(s.success))), colour));
        collision.push((series(&|s| f64::from(u8::from(s.collision))), colour));
        reward.push((series(&|s| f64::from(s.reward)), colour));
        names.push(kind.paper_name());
    }
    if names.is_empty() {
        return Ok(());
    }
    let legend = names.join(", ");
    let panels = [
        Panel {
            title: format!("grasp success, 200-step mean ({legend})"),
            range: (0.0, 1.0),
            lines: success,
            dots: vec![],
        },
        Panel { title: "collision, 200-step mean".into(), range: (0.0, 0.5), lines: collision, dots: vec![] },
        Panel {
            title: "reward, 200-step mean (reward-model rewards lie in 0..2)".into(),
            range: (-0.5, 2.0),
            lines: reward,
            dots: vec![],
        },
    ];
    write_panels_png(&panels, plan.steps, "fine-tuning step", &out.join("curves.png"))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plan() -> Table1Plan {
        Table1Plan {
            init: "/a/checkpoints/step-1".into(),
            init_sha256: "11".into(),
            reward_model: "/a/rm.onnx".into(),
            reward_model_sha256: "22".into(),
            steps: 1000,
            recipe: FinetuneRecipe::default(),
            episodes: 300,
            first_seed: 1000,
            scenario: "blocks10".into(),
        }
    }

    #[test]
    fn a_plan_is_the_same_budget_at_other_paths_but_not_with_other_inputs() {
        let moved = Table1Plan { init: "/b/step-1".into(), reward_model: "/b/rm.onnx".into(), ..plan() };
        assert!(plan().same_budget(&moved));
        assert!(!plan().same_budget(&Table1Plan { init_sha256: "33".into(), ..plan() }));
        assert!(!plan().same_budget(&Table1Plan { reward_model_sha256: "33".into(), ..plan() }));
        assert!(!plan().same_budget(&Table1Plan { steps: 999, ..plan() }));
    }
}
