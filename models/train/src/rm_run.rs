//! `hpsg-train reward`: a reward-model run directory around [`crate::reward_model`].
//!
//! ```text
//! runs/rm/
//!   config.json            settings, pairs folder, initial checkpoint, labeler; resume refuses a mismatch
//!   checkpoints/epoch-N/   net, Adam state, the report so far (latest: the newest finished epoch)
//!   report.json report.md  per-epoch loss and pairwise accuracy (train, validation), the
//!                          labels' own agreement, the ONNX Runtime check of the export
//!   curves.png             batch loss and accuracy per step, validation accuracy per epoch
//!   reward-model.onnx      the centred model, contract kind `reward`
//!   reward-maps/*.png      2σ(logit) maps of validation states, the ranked candidates drawn
//! ```

use std::path::{Path, PathBuf};
use std::time::Instant;

use hpsg_models::overlay::write_overlay_png;
use hpsg_models::qmaps::QMaps;
use hpsg_prefs::LabelerName;
use serde::{Deserialize, Serialize};

use crate::curves::{EPSILON, LOSS, Panel, SUCCESS, smooth, write_panels_png};
use crate::error::TrainError;
use crate::pairs::{PrefData, PrefSplit, label_agreement, load_export};
use crate::reward_model::{
    PairScore, RewardModelTrainer, RmConfig, RmEpoch, RmReport, accuracy, bt_loss, read_epoch_checkpoint,
    reward_provenance, write_epoch_checkpoint,
};
use crate::rm_reward::{RewardModel, score_of_logit};
use crate::run::load_checkpoint_for_export;

/// File name of the exported model in the run directory.
pub const RM_FILE: &str = "reward-model.onnx";

/// What determines a reward-model run (`config.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RmRunConfig {
    /// Hyper-parameters.
    pub rm: RmConfig,
    /// The export folder.
    pub pairs: PathBuf,
    /// The policy checkpoint the model starts from.
    pub init: PathBuf,
    /// Only this labeler's pairs (`None`: everyone's).
    pub labeler: Option<String>,
    /// Run id written into the export.
    pub run_id: String,
}

/// The outcome of [`run_reward_model`].
#[derive(Debug, Clone)]
pub struct RmRun {
    /// The final report.
    pub report: RmReport,
    /// The exported model.
    pub model: PathBuf,
    /// Validation accuracy of the exported model in ONNX Runtime (its logit maps, read
    /// at the candidates), beside the burn figure of the last epoch.
    pub ort_val: PairScore,
}

/// Trains (or resumes) the reward model of `cfg` in `out`; `progress` shows a bar.
pub fn run_reward_model(cfg: &RmRunConfig, out: &Path, resume: bool, progress: bool) -> Result<RmRun, TrainError> {
    let config_path = out.join("config.json");
    if config_path.exists() {
        if !resume {
            return Err(TrainError::Config(format!(
                "{} already holds a reward-model run; pass --resume or choose another directory",
                out.display()
            )));
        }
        let text = std::fs::read(&config_path).map_err(|e| TrainError::io(&config_path, e))?;
        let old: RmRunConfig = serde_json::from_slice(&text)
            .map_err(|e| TrainError::Parse { path: config_path.clone(), reason: e.to_string() })?;
        if old != *cfg {
            return Err(TrainError::Config(format!(
                "{} was started with other settings ({old:?}); resume with the same ones",
                out.display()
            )));
        }
    }
    std::fs::create_dir_all(out).map_err(|e| TrainError::io(out, e))?;
    std::fs::write(&config_path, serde_json::to_vec_pretty(cfg).unwrap_or_default())
        .map_err(|e| TrainError::io(&config_path, e))?;

    let (run_cfg, _, init_net) = load_checkpoint_for_export(&cfg.init)?;
    let labeler = cfg
        .labeler
        .clone()
        .map(LabelerName::try_from)
        .transpose()
        .map_err(|e| TrainError::Config(format!("labeler name: {e}")))?;
    let data = load_export(&cfg.pairs, labeler.as_ref())?;
    if data.manifest.heightmap_size != run_cfg.geometry.heightmap_size {
        return Err(TrainError::Config(format!(
            "the pairs are of {0}x{0} heightmaps, the initial policy's run of {1}x{1}",
            data.manifest.heightmap_size, run_cfg.geometry.heightmap_size
        )));
    }
    let mut trainer = RewardModelTrainer::new(init_net, run_cfg.net.clone(), run_cfg.geometry, cfg.rm.clone())?;
    let mut report = match read_epoch_checkpoint(out, &run_cfg.net)? {
        Some((net, optim, report)) => {
            let optim = trainer.optimizer_from_bytes(optim)?;
            let steps = report.epochs.last().map_or(0, |e| e.steps);
            trainer.restore(net, optim, steps);
            tracing::info!(epochs = report.epochs.len(), steps, "resuming the reward model");
            report
        }
        None => RmReport {
            config: cfg.rm.clone(),
            net: run_cfg.net.clone(),
            init: cfg.init.clone(),
            pairs_dir: cfg.pairs.clone(),
            dataset_sha256: data.manifest.sha256.clone(),
            labeler: cfg.labeler.clone().unwrap_or_else(|| "all".into()),
            train_groups: data.train.groups.len() as u64,
            train_pairs: data.train.pairs() as u64,
            val_groups: data.val.groups.len() as u64,
            val_pairs: data.val.pairs() as u64,
            val_before: Some(trainer.evaluate(&data.val)?),
            epochs: Vec::new(),
            steps: Vec::new(),
            label_agreement: label_agreement(&data),
            centre_shift: None,
            wall_s: 0.0,
        },
    };
    if data.train.groups.is_empty() {
        return Err(TrainError::Config(format!("{} has no training pairs for this labeler", cfg.pairs.display())));
    }
    let steps_per_epoch = estimate_steps(&data.train, cfg.rm.batch_pairs);
    let bar = if progress {
        let pb = indicatif::ProgressBar::new(steps_per_epoch * u64::from(cfg.rm.epochs));
        pb.set_style(
            indicatif::ProgressStyle::with_template("{elapsed_precise} [{bar:40}] {pos}/{len} steps (eta {eta}) {msg}")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        pb.set_position(trainer.steps());
        pb
    } else {
        indicatif::ProgressBar::hidden()
    };
    for epoch in (report.epochs.len() as u32 + 1)..=cfg.rm.epochs {
        let started = Instant::now();
        let (train, steps) = trainer.epoch(&data.train, epoch, |s| {
            bar.inc(1);
            bar.set_message(format!("epoch {epoch} loss {:.3} acc {:.2}", s.loss, s.accuracy));
        })?;
        let val = trainer.evaluate(&data.val)?;
        let wall_s = started.elapsed().as_secs_f64();
        report.wall_s += wall_s;
        report.steps.extend(steps);
        report.epochs.push(RmEpoch { epoch, steps: trainer.steps(), train, val, wall_s });
        tracing::info!(
            epoch,
            train_loss = train.loss,
            train_accuracy = train.accuracy,
            val_loss = val.loss,
            val_accuracy = val.accuracy,
            "reward model epoch done"
        );
        write_epoch_checkpoint(out, &trainer, &report, epoch)?;
        write_rm_curves(&report, &out.join("curves.png"))?;
    }
    bar.finish_and_clear();

    let (net, shift) = trainer.centred(&data.train)?;
    report.centre_shift = Some(shift);
    let bytes = trainer.export_bytes(&net, reward_provenance(&cfg.run_id, trainer.steps(), &data.manifest.sha256))?;
    let model = out.join(RM_FILE);
    std::fs::write(&model, &bytes).map_err(|e| TrainError::io(&model, e))?;
    let ort_val = ort_check(&model, &data.val, &out.join("reward-maps"))?;
    write_report(out, &report, &ort_val, &data)?;
    write_rm_curves(&report, &out.join("curves.png"))?;
    Ok(RmRun { report, model, ort_val })
}

/// Steps of one epoch (batches close once they hold `batch_pairs` pairs).
fn estimate_steps(split: &PrefSplit, batch_pairs: usize) -> u64 {
    let (mut steps, mut n) = (0u64, 0usize);
    for g in &split.groups {
        n += g.pairs.len();
        if n >= batch_pairs {
            steps += 1;
            n = 0;
        }
    }
    steps + u64::from(n > 0)
}

/// Scores the validation pairs with the exported model in ONNX Runtime and draws the
/// reward maps of up to 4 validation states.
fn ort_check(model: &Path, val: &PrefSplit, maps_dir: &Path) -> Result<PairScore, TrainError> {
    let mut rm = RewardModel::load(model)?;
    std::fs::create_dir_all(maps_dir).map_err(|e| TrainError::io(maps_dir, e))?;
    let (mut margins, mut loss) = (Vec::new(), 0.0f64);
    let mut drawn = 0;
    for g in &val.groups {
        let maps = rm.logit_maps(&g.heightmap)?;
        let logit = |a: &hpsg_models::select::GraspAction| maps.get(a.rotation, a.row, a.col).unwrap_or(f32::NAN);
        for &(w, l) in &g.pairs {
            let d = logit(&g.actions[w]) - logit(&g.actions[l]);
            loss += bt_loss(f64::from(d));
            margins.push(d);
        }
        if drawn < 4 && !g.flipped {
            let mut scores = QMaps::new(maps.size());
            for (dst, &src) in scores.as_mut_slice().iter_mut().zip(maps.as_slice()) {
                *dst = if src.is_finite() { score_of_logit(src) } else { src };
            }
            // The labelled winner of the group's first pair first, then the other candidates.
            let best = g.pairs.first().map(|&(w, _)| g.actions[w]);
            let others: Vec<_> = g.actions.iter().copied().filter(|a| Some(*a) != best).collect();
            let path = maps_dir.join(format!("state-{}.png", g.state.0));
            write_overlay_png(&path, &g.heightmap, &scores, best.as_ref(), &others)?;
            drawn += 1;
        }
    }
    let n = margins.len().max(1) as f64;
    Ok(PairScore { loss: loss / n, accuracy: accuracy(&margins), pairs: margins.len() as u64 })
}

/// The curves: batch loss and accuracy (20-step means), validation accuracy per epoch.
pub fn write_rm_curves(report: &RmReport, path: &Path) -> Result<(), TrainError> {
    let loss: Vec<_> = report.steps.iter().map(|s| (s.step, f64::from(s.loss))).collect();
    let acc: Vec<_> = report.steps.iter().map(|s| (s.step, f64::from(s.accuracy))).collect();
    let val: Vec<_> = report.epochs.iter().map(|e| (e.steps, e.val.accuracy)).collect();
    let lr: Vec<_> = report.steps.iter().map(|s| (s.step, s.lr / report.config.lr.base_lr)).collect();
    let loss = smooth(&loss, 20);
    let (lo, hi) = crate::curves::range(&loss);
    let panels = [
        Panel {
            title: "Bradley–Terry loss (20-step mean)".into(),
            range: (lo.min(0.0), hi),
            lines: vec![(loss, LOSS)],
            dots: vec![],
        },
        Panel {
            title:
                "pairwise accuracy: batches (line, 20-step mean), validation after each epoch (dots), lr / peak (grey)"
                    .into(),
            range: (0.0, 1.0),
            lines: vec![(lr, EPSILON), (smooth(&acc, 20), SUCCESS)],
            dots: val,
        },
    ];
    let max = report.steps.last().map_or(1, |s| s.step + 1);
    write_panels_png(&panels, max, "optimiser step", path)
}

fn write_report(out: &Path, report: &RmReport, ort_val: &PairScore, data: &PrefData) -> Result<(), TrainError> {
    #[derive(Serialize)]
    struct Full<'a> {
        #[serde(flatten)]
        report: &'a RmReport,
        ort_val: &'a PairScore,
    }
    let json = serde_json::to_vec_pretty(&Full { report, ort_val }).unwrap_or_default();
    std::fs::write(out.join("report.json"), json).map_err(|e| TrainError::io(out.join("report.json"), e))?;
    let mut md = format!(
        "# Reward model\n\nInitialised from `{}`; trained on `{}` (SHA-256 `{}`), labeler `{}`: {} training groups \
         ({} pairs, mirror images included), {} validation groups ({} pairs). {} epochs, batches of ≥ {} pairs, \
         lr {:e} with warm restarts every {} steps, {:.0} s.\n\n",
        report.init.display(),
        report.pairs_dir.display(),
        report.dataset_sha256,
        report.labeler,
        report.train_groups,
        report.train_pairs,
        report.val_groups,
        report.val_pairs,
        report.config.epochs,
        report.config.batch_pairs,
        report.config.lr.base_lr,
        report.config.lr.t0,
        report.wall_s
    );
    md.push_str("| | train loss | train accuracy | val loss | val accuracy |\n|---|---:|---:|---:|---:|\n");
    if let Some(b) = report.val_before {
        md.push_str(&format!(
            "| before training (the policy read as a reward) | | | {:.3} | {:.1} % |\n",
            b.loss,
            100.0 * b.accuracy
        ));
    }
    for e in &report.epochs {
        md.push_str(&format!(
            "| epoch {} (step {}) | {:.3} | {:.1} % | {:.3} | {:.1} % |\n",
            e.epoch,
            e.steps,
            e.train.loss,
            100.0 * e.train.accuracy,
            e.val.loss,
            100.0 * e.val.accuracy
        ));
    }
    md.push_str(&format!(
        "| exported model in ONNX Runtime | | | {:.3} | {:.1} % |\n\nChance is 50 %. ",
        ort_val.loss,
        100.0 * ort_val.accuracy
    ));
    if report.label_agreement.is_empty() {
        md.push_str(
            "The export holds no second labeler, so the labels' agreement with themselves is not measured here.\n",
        );
    } else {
        md.push_str("The labels' own agreement on the same validation states (other labelers against the trained-on one):\n\n| labeler | pairs both ordered | agreement |\n|---|---:|---:|\n");
        for a in &report.label_agreement {
            md.push_str(&format!("| {} | {} | {:.1} % |\n", a.labeler, a.pairs, 100.0 * a.agreement));
        }
    }
    md.push_str(&format!(
        "\nLogits centred by {:+.3} (mean training logit → 0); rewards read 2σ(logit). Curves: `curves.png`; \
         reward maps of validation states: `reward-maps/`. Export: `{}` ({} validation records in all).\n",
        report.centre_shift.unwrap_or(0.0),
        RM_FILE,
        data.val_records.len()
    ));
    std::fs::write(out.join("report.md"), md).map_err(|e| TrainError::io(out.join("report.md"), e))
}
