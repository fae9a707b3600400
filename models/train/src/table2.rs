//! The paper's Table II in the twin: the Binary, RM-only and WSR policies, trained on
//! blocks10, evaluated without any further training on three unseen domains (30 blocks,
//! 10 held-out procedural objects, 10 held-out YCB objects), 300 episodes per cell,
//! through the controller.
//!
//! ```text
//! runs/table2/
//!   plan.json                          the models (by hash), episodes and seeds
//!   <domain>/<row>/eval/chunks/...     `hpsg sim` in chunks of 25 episodes (crate::eval_chunks)
//!   <domain>/<row>/eval/eval.json      the merged evaluation of a finished cell
//!   table2.md table2.html table2.json  ours beside the paper's, with 95 % intervals
//! ```
//!
//! A cell is the evaluation of one row's model on one domain; a re-run reuses every chunk
//! of the same model (by hash), scenario and seeds, so an interrupted table goes on from
//! its first unfinished chunk and a finished cell costs nothing. The table shows finished
//! cells, and cells in progress with the episodes they have so far, marked as partial.
//! Cells run domain by domain, so whole domains finish first; `--domain` and `--row`
//! choose cells, and two calls on other cells can run side by side (a cell in progress in
//! another process is skipped).

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use serde::{Deserialize, Serialize};

use crate::digest::file_sha256;
use crate::error::TrainError;
use crate::eval::{ControllerEval, EpisodeSet, write_eval};
use crate::eval_chunks::{Executor, eval_in_chunks, finished_prefix};
use crate::rates::{
    HTML_METRIC_HEADER, HTML_STYLE, MD_METRIC_ALIGN, MD_METRIC_HEADER, PaperRates, RateIntervals, html_metric_cells,
    md_metric_cells,
};
use crate::reward::RewardKind;
use crate::table_dir::{claim_plan, try_lock_part, write_table_files};
use crate::table1::EVAL_CHUNK;

/// The domains of Table II, in the paper's order (`hpsg sim --scenario` names).
pub const DOMAINS: [&str; 3] = ["blocks30", "dexnet", "daily"];
/// Attempts an episode may take per object in the scene: the paper's 30 for blocks10's 10
/// objects, kept per object so that 30 blocks can be cleared at all (the paper reports a
/// 76 % completion on 30 blocks, impossible within 30 attempts at its 65 % success).
pub const ATTEMPTS_PER_OBJECT: u32 = 3;

/// The attempt limit of a domain's episodes.
pub fn max_attempts(domain: &str) -> u32 {
    ATTEMPTS_PER_OBJECT * if domain == "blocks30" { 30 } else { 10 }
}

/// The rows of Table II, in the paper's order.
pub const ROWS: [RewardKind; 3] = [RewardKind::Binary, RewardKind::RmOnly, RewardKind::Wsr];

/// The paper's Table II: (grasp success %, completion %, collision %) of `row` on
/// `domain`, or `None` for a cell the paper does not have.
pub fn paper_cell(domain: &str, row: RewardKind) -> Option<PaperRates> {
    Some(match (domain, row) {
        ("blocks30", RewardKind::Binary) => (64.96, 76.33, 31.34),
        ("blocks30", RewardKind::RmOnly) => (69.45, 59.67, 14.14),
        ("blocks30", RewardKind::Wsr) => (77.41, 85.00, 19.73),
        ("dexnet", RewardKind::Binary) => (79.16, 99.33, 16.19),
        ("dexnet", RewardKind::RmOnly) => (65.93, 82.67, 5.82),
        ("dexnet", RewardKind::Wsr) => (82.00, 99.33, 9.89),
        ("daily", RewardKind::Binary) => (50.55, 92.67, 24.80),
        ("daily", RewardKind::RmOnly) => (35.86, 13.67, 8.50),
        ("daily", RewardKind::Wsr) => (50.16, 74.67, 13.94),
        _ => return None,
    })
}

/// One row's policy, identified by content.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Table2Model {
    pub reward: RewardKind,
    /// Where this call read it (another checkout has another path).
    pub path: PathBuf,
    pub sha256: String,
}

/// What a Table II run evaluates (`plan.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Table2Plan {
    /// The three rows' models, in [`ROWS`] order.
    pub models: Vec<Table2Model>,
    /// Episodes per cell.
    pub episodes: u64,
    /// Scene seed of the first episode of every cell.
    pub first_seed: u64,
}

impl Table2Plan {
    /// The plan of the models at `paths` (in [`ROWS`] order), hashed here.
    pub fn new(paths: [PathBuf; 3], episodes: u64, first_seed: u64) -> Result<Self, TrainError> {
        let mut models = Vec::with_capacity(3);
        for (reward, path) in ROWS.into_iter().zip(paths) {
            let sha256 = file_sha256(&path)?;
            models.push(Table2Model { reward, path, sha256 });
        }
        Ok(Self { models, episodes, first_seed })
    }

    /// The episodes of a cell on `domain`.
    pub fn episode_set<'a>(&self, domain: &'a str) -> EpisodeSet<'a> {
        EpisodeSet {
            scenario: domain,
            max_attempts: Some(max_attempts(domain)),
            first_seed: self.first_seed,
            episodes: self.episodes,
        }
    }

    /// Whether `other` evaluates the same models (by content) over the same episodes.
    pub fn same_cells(&self, other: &Self) -> bool {
        let key = |p: &Self| {
            (p.models.iter().map(|m| (m.reward, m.sha256.clone())).collect::<Vec<_>>(), p.episodes, p.first_seed)
        };
        key(self) == key(other)
    }
}

/// One cell of the table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Table2Cell {
    pub domain: String,
    pub reward: RewardKind,
    /// The controller's evaluation (of the episodes done so far when partial).
    pub eval: ControllerEval,
    /// 95 % Wilson intervals, percent.
    #[serde(flatten)]
    pub intervals: RateIntervals,
    /// Fewer episodes than the plan's so far.
    pub partial: bool,
    pub paper: PaperRates,
}

/// `table2.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Table2 {
    pub plan: Table2Plan,
    /// Cells with at least one finished chunk, in the paper's order.
    pub cells: Vec<Table2Cell>,
    /// Cells with no finished chunk: (domain, row).
    pub missing: Vec<(String, RewardKind)>,
}

/// The folder of a cell.
pub fn cell_dir(out: &Path, domain: &str, reward: RewardKind) -> PathBuf {
    out.join(domain).join(reward.name())
}

/// Evaluates (or reuses) the chosen cells of the plan in `out` through `executor`,
/// then writes the table of every cell done so far; `stop` ends the run after the chunk in
/// progress (the next call goes on from there).
pub fn run_table2(
    plan: &Table2Plan,
    domains: &[&str],
    rows: &[RewardKind],
    out: &Path,
    executor: &Executor,
    stop: Option<Arc<AtomicBool>>,
) -> Result<Table2, TrainError> {
    claim_plan(out, plan, Table2Plan::same_cells, "a Table II run of other models or episodes")?;
    let stopped = || stop.as_ref().is_some_and(|s| s.load(Ordering::Relaxed));
    'cells: for &domain in DOMAINS.iter().filter(|d| domains.contains(d)) {
        for model in plan.models.iter().filter(|m| rows.contains(&m.reward)) {
            if stopped() {
                break 'cells;
            }
            let dir = cell_dir(out, domain, model.reward);
            let Some(_lock) = try_lock_part(&dir)? else {
                tracing::warn!(domain, row = model.reward.name(), "cell in progress in another process; skipped");
                continue;
            };
            let eval = dir.join("eval");
            match eval_in_chunks(executor, &model.path, &plan.episode_set(domain), EVAL_CHUNK, &eval) {
                Ok(e) => write_eval(&e, &eval)?,
                Err(_) if stopped() => {
                    tracing::warn!(domain, row = model.reward.name(), "evaluation interrupted; run again to go on");
                    break 'cells;
                }
                Err(e) => return Err(e),
            }
        }
    }
    let table = collect(plan, out)?;
    write_table(&table, out)?;
    Ok(table)
}

/// The table of every cell with a finished chunk.
pub fn collect(plan: &Table2Plan, out: &Path) -> Result<Table2, TrainError> {
    let (mut cells, mut missing) = (Vec::new(), Vec::new());
    for domain in DOMAINS {
        for model in &plan.models {
            let eval_dir = cell_dir(out, domain, model.reward).join("eval");
            let done = finished_prefix(&model.path, &plan.episode_set(domain), EVAL_CHUNK, &eval_dir)?;
            match (done, paper_cell(domain, model.reward)) {
                (Some(eval), Some(paper)) => cells.push(Table2Cell {
                    domain: domain.to_owned(),
                    reward: model.reward,
                    intervals: RateIntervals::of(&eval),
                    partial: eval.episodes < plan.episodes,
                    eval,
                    paper,
                }),
                _ => missing.push((domain.to_owned(), model.reward)),
            }
        }
    }
    Ok(Table2 { plan: plan.clone(), cells, missing })
}

fn plan_text(plan: &Table2Plan) -> String {
    let models: Vec<String> = plan
        .models
        .iter()
        .map(|m| {
            format!("{} `{}` (sha256 {})", m.reward.paper_name(), m.path.display(), &m.sha256[..12.min(m.sha256.len())])
        })
        .collect();
    format!(
        "The blocks10 policies ({}), without any further training, over {} episodes per domain (seeds {}..{}) through \
         `hpsg sim`, greedy, judged by the simulator's ground truth, {ATTEMPTS_PER_OBJECT} attempts per object at \
         most (90 on blocks30, 30 on the others). dexnet and daily draw 10 objects per scene from the held-out side \
         of each set's split (sim-hal/src/domains.rs). Intervals: 95 % Wilson, over attempts (success, collision) or \
         episodes (completion).",
        models.join(", "),
        plan.episodes,
        plan.first_seed,
        plan.first_seed + plan.episodes.saturating_sub(1)
    )
}

/// Writes `table2.md`, `table2.html` and `table2.json`.
pub fn write_table(t: &Table2, out: &Path) -> Result<(), TrainError> {
    let mut md = format!("# Table II in the twin\n\n{}\n\n", plan_text(&t.plan));
    md.push_str(&format!("| domain | reward | episodes | {MD_METRIC_HEADER}\n|---|---|---:|{MD_METRIC_ALIGN}\n"));
    let mut html = format!(
        "<!doctype html><html><head><meta charset=\"utf-8\"><title>Table II</title><style>{HTML_STYLE}</style></head><body><h1>Table II in the twin</h1><p>{}</p><table><tr><th>domain</th><th>reward</th><th>episodes</th>{HTML_METRIC_HEADER}</tr>",
        plan_text(&t.plan).replace('`', "")
    );
    for c in &t.cells {
        let episodes = if c.partial {
            format!("{} of {} (partial)", c.eval.episodes, t.plan.episodes)
        } else {
            c.eval.episodes.to_string()
        };
        let name = c.reward.paper_name();
        md.push_str(&format!(
            "| {} | {name} | {episodes} |{}",
            c.domain,
            md_metric_cells(&c.eval, &c.intervals, c.paper)
        ));
        html.push_str(&format!(
            "<tr><td>{}</td><td>{name}</td><td>{episodes}</td>{}",
            c.domain,
            html_metric_cells(&c.eval, &c.intervals, c.paper)
        ));
    }
    html.push_str("</table>");
    if !t.missing.is_empty() {
        let names: Vec<String> = t.missing.iter().map(|(d, r)| format!("{d} {}", r.paper_name())).collect();
        let line = format!("Not started yet: {} (run the same command again to continue).", names.join(", "));
        md.push_str(&format!("\n{line}\n"));
        html.push_str(&format!("<p>{line}</p>"));
    }
    md.push_str("\nCompletion is the paper's: every object grasped successfully.\n");
    html.push_str("</body></html>\n");
    write_table_files(out, "table2", &md, &html, t)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_paper_has_every_cell_and_a_plan_is_its_models_by_content() {
        for d in DOMAINS {
            for r in ROWS {
                assert!(paper_cell(d, r).is_some(), "{d} {r:?}");
            }
        }
        assert_eq!(paper_cell("blocks10", RewardKind::Wsr), None);
        let dir = tempfile::tempdir().unwrap();
        let paths = ["a", "b", "c"].map(|n| {
            let p = dir.path().join(format!("{n}.onnx"));
            std::fs::write(&p, n).unwrap();
            p
        });
        let plan = Table2Plan::new(paths.clone(), 300, 1000).unwrap();
        let moved = Table2Plan {
            models: plan.models.iter().map(|m| Table2Model { path: "/elsewhere".into(), ..m.clone() }).collect(),
            ..plan.clone()
        };
        assert!(plan.same_cells(&moved));
        std::fs::write(&paths[2], "retrained").unwrap();
        assert!(!plan.same_cells(&Table2Plan::new(paths, 300, 1000).unwrap()));
        assert!(!plan.same_cells(&Table2Plan { episodes: 299, ..plan.clone() }));
    }

    #[test]
    fn a_table_shows_finished_and_partial_cells_and_names_the_missing() {
        let dir = tempfile::tempdir().unwrap();
        let paths = ["a", "b", "c"].map(|n| {
            let p = dir.path().join(format!("{n}.onnx"));
            std::fs::write(&p, n).unwrap();
            p
        });
        let plan = Table2Plan::new(paths, 50, 1000).unwrap();
        let out = dir.path().join("t2");
        // Two chunks of the dexnet Binary cell done, one of its daily WSR cell.
        let chunk = |domain: &str, reward: RewardKind, first: u64, successes: f64| {
            let d = cell_dir(&out, domain, reward).join("eval/chunks").join(format!("seeds-{first}-{}", first + 24));
            std::fs::create_dir_all(&d).unwrap();
            let sha = &plan.models.iter().find(|m| m.reward == reward).unwrap().sha256;
            let rec = serde_json::json!({
                "model_sha256": sha, "model": "m", "scenario": domain, "max_attempts": max_attempts(domain),
                "first_seed": first, "episodes": 25,
                "attempts": 100, "grasp_success_rate": successes / 100.0, "completion_rate": 0.4,
                "collision_rate": 0.1, "faults": {}, "wall_s": 1.0, "command": "c", "report": "r"
            });
            std::fs::write(d.join("eval.json"), serde_json::to_vec(&rec).unwrap()).unwrap();
        };
        chunk("dexnet", RewardKind::Binary, 1000, 80.0);
        chunk("dexnet", RewardKind::Binary, 1025, 90.0);
        chunk("daily", RewardKind::Wsr, 1000, 50.0);
        // A chunk of another scenario in the right folder is not this cell's.
        chunk("blocks30", RewardKind::RmOnly, 1000, 50.0);
        std::fs::rename(cell_dir(&out, "blocks30", RewardKind::RmOnly), cell_dir(&out, "dexnet", RewardKind::RmOnly))
            .unwrap();
        let t = collect(&plan, &out).unwrap();
        assert_eq!(t.cells.len(), 2, "{:?}", t.cells);
        let (full, part) = (&t.cells[0], &t.cells[1]);
        assert_eq!(
            (full.domain.as_str(), full.reward, full.partial, full.eval.episodes),
            ("dexnet", RewardKind::Binary, false, 50)
        );
        assert!((full.eval.grasp_success_rate - 0.85).abs() < 1e-12);
        assert_eq!((part.domain.as_str(), part.partial, part.eval.episodes), ("daily", true, 25));
        assert_eq!(t.missing.len(), 7);
        write_table(&t, &out).unwrap();
        let md = std::fs::read_to_string(out.join("table2.md")).unwrap();
        assert!(md.contains("| dexnet | Binary | 50 | 85.00 |"), "{md}");
        assert!(md.contains("| daily | WSR | 25 of 50 (partial) | 50.00 |"), "{md}");
        assert!(md.contains("79.16") && md.contains("Not started yet: blocks30 Binary"), "{md}");
    }
}
