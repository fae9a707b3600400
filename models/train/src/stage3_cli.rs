//! `hpsg-train reward`, `finetune` and `table1`: the reward model and the fine-tuning stage
//! (the binary's side: arguments, progress, printing).

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use hpsg_train::kl::KlEstimate;
use hpsg_train::reward::RewardKind;
use hpsg_train::reward_model::RmConfig;
use hpsg_train::rm_run::{RmRunConfig, run_reward_model};
use hpsg_train::run::{FinetuneRecipe, RunConfig, Trainer, load_checkpoint_for_export};
use hpsg_train::schedule::CosineWarmRestarts;
use hpsg_train::table1::Table1Plan;

/// Arguments of `hpsg-train reward`.
#[derive(clap::Args, Debug)]
pub struct RewardArgs {
    /// The folder of `hpsg-train prefs export`.
    #[arg(long)]
    pairs: PathBuf,
    /// The pre-trained policy checkpoint the model starts from (runs/x/checkpoints/step-...).
    #[arg(long)]
    init: PathBuf,
    /// Run directory.
    #[arg(long)]
    out: PathBuf,
    /// Train on this labeler's pairs only (default: every labeler's).
    #[arg(long)]
    labeler: Option<String>,
    #[arg(long, default_value_t = 3)]
    epochs: u32,
    /// Pairs per batch (at least; batches hold whole states).
    #[arg(long, default_value_t = 96)]
    batch: usize,
    #[arg(long, default_value_t = 1e-4)]
    lr: f64,
    /// Warm-restart period of the learning rate, steps.
    #[arg(long, default_value_t = 500)]
    restart_every: u64,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Continue the run in --out after its last finished epoch.
    #[arg(long)]
    resume: bool,
}

/// The fine-tuning settings `finetune` and `table1` share.
#[derive(clap::Args, Debug, Clone, Copy)]
struct RecipeArgs {
    #[arg(long, default_value_t = FinetuneRecipe::default().seed)]
    seed: u64,
    #[arg(long, default_value_t = FinetuneRecipe::default().checkpoint_every)]
    checkpoint_every: u64,
    /// The regulariser: the exact KL over the executed yaw, or Eq. 4's sampled log ratio.
    #[arg(long, value_enum, default_value_t = FinetuneRecipe::default().kl)]
    kl: KlEstimate,
}

impl From<RecipeArgs> for FinetuneRecipe {
    fn from(a: RecipeArgs) -> Self {
        Self { seed: a.seed, checkpoint_every: a.checkpoint_every, kl: a.kl }
    }
}

/// Arguments of `hpsg-train finetune`.
#[derive(clap::Args, Debug)]
pub struct FinetuneArgs {
    #[arg(long, value_enum)]
    reward: RewardKind,
    /// The reward model (`rm-only` and `wsr`).
    #[arg(long)]
    rm: Option<PathBuf>,
    /// The policy checkpoint to fine-tune (also the regulariser's reference).
    #[arg(long)]
    init: Option<PathBuf>,
    #[arg(long, default_value_t = 2000)]
    steps: u64,
    /// Run directory.
    #[arg(long)]
    out: PathBuf,
    #[command(flatten)]
    recipe: RecipeArgs,
    /// Env steps between greedy evaluations (0: never).
    #[arg(long, default_value_t = 0)]
    eval_every: u64,
    #[arg(long, default_value_t = 8)]
    eval_episodes: u64,
    /// Stop after this many steps of this session (resume later with --resume).
    #[arg(long)]
    stop_after: Option<u64>,
    /// Continue the run in --out from its latest checkpoint.
    #[arg(long)]
    resume: bool,
}

/// Arguments of `hpsg-train table1`.
#[derive(clap::Args, Debug)]
pub struct Table1Args {
    /// The pre-trained policy checkpoint every row starts from.
    #[arg(long)]
    init: PathBuf,
    /// The reward model of the RM-only and WSR rows.
    #[arg(long)]
    rm: PathBuf,
    #[arg(long)]
    out: PathBuf,
    /// Fine-tuning steps per row (the one budget).
    #[arg(long, default_value_t = 2000)]
    steps: u64,
    #[command(flatten)]
    recipe: RecipeArgs,
    /// Evaluation episodes per row.
    #[arg(long, default_value_t = 300)]
    episodes: u64,
    /// Scene seed of the first evaluation episode.
    #[arg(long, default_value_t = 1000)]
    eval_seed: u64,
    #[arg(long, default_value = "blocks10")]
    scenario: String,
    /// Train and evaluate only these rows now (repeatable; default: all six in the paper's
    /// order). The table shows every finished row of the same plan.
    #[arg(long = "row", value_enum)]
    rows: Vec<RewardKind>,
    #[command(flatten)]
    executor: crate::executor_cli::ExecutorArgs,
}

pub fn run_reward(a: RewardArgs) -> Result<()> {
    let run_id = a.out.file_name().map_or_else(|| "rm".to_owned(), |n| n.to_string_lossy().into_owned());
    let cfg = RmRunConfig {
        rm: RmConfig {
            epochs: a.epochs,
            batch_pairs: a.batch,
            lr: CosineWarmRestarts { base_lr: a.lr, min_lr: 0.0, t0: a.restart_every.max(1), t_mult: 1 },
            seed: a.seed,
            ..RmConfig::default()
        },
        pairs: a.pairs.canonicalize().with_context(|| format!("pairs folder {}", a.pairs.display()))?,
        init: a.init.canonicalize().with_context(|| format!("checkpoint {}", a.init.display()))?,
        labeler: a.labeler,
        run_id,
    };
    let run = run_reward_model(&cfg, &a.out, a.resume, true)?;
    let last = run.report.epochs.last();
    println!(
        "wrote {} ({} steps): validation pairwise accuracy {:.1} % (burn, last epoch) / {:.1} % (ONNX Runtime, exported) \
         over {} pairs; chance 50 %. Report: {}",
        run.model.display(),
        last.map_or(0, |e| e.steps),
        100.0 * last.map_or(f64::NAN, |e| e.val.accuracy),
        100.0 * run.ort_val.accuracy,
        run.ort_val.pairs,
        a.out.join("report.md").display()
    );
    for ag in &run.report.label_agreement {
        println!(
            "  labels' own agreement: {} agrees with the trained-on labeler on {:.1} % of {} pairs",
            ag.labeler,
            100.0 * ag.agreement,
            ag.pairs
        );
    }
    Ok(())
}

pub fn run_finetune(a: FinetuneArgs) -> Result<()> {
    let mut trainer = if a.resume {
        Trainer::resume(&a.out).with_context(|| format!("resuming {}", a.out.display()))?
    } else {
        let Some(init) = a.init else { bail!("--init CHECKPOINT is needed to start a fine-tuning run") };
        let init = init.canonicalize().with_context(|| format!("checkpoint {}", init.display()))?;
        let (base, _, _) = load_checkpoint_for_export(&init).with_context(|| format!("reading {}", init.display()))?;
        let rm = a.rm.map(|p| p.canonicalize().with_context(|| format!("reward model {}", p.display()))).transpose()?;
        let id = a.out.file_name().map_or_else(|| "finetune".to_owned(), |n| n.to_string_lossy().into_owned());
        let mut cfg = RunConfig::paper_finetune(&base, &id, a.reward, a.steps, init, rm, a.recipe.into());
        cfg.eval_every = a.eval_every;
        cfg.eval_episodes = a.eval_episodes;
        Trainer::create(cfg, &a.out).with_context(|| format!("creating run {}", a.out.display()))?
    };
    crate::run_trainer(&mut trainer, a.stop_after)
}

pub fn run_table1(a: Table1Args) -> Result<()> {
    let executor = a.executor.executor()?;
    let init = a.init.canonicalize().with_context(|| format!("checkpoint {}", a.init.display()))?;
    let reward_model = a.rm.canonicalize().with_context(|| format!("reward model {}", a.rm.display()))?;
    let (init_sha256, reward_model_sha256) = Table1Plan::input_hashes(&init, &reward_model)?;
    let plan = Table1Plan {
        init,
        init_sha256,
        reward_model,
        reward_model_sha256,
        steps: a.steps,
        recipe: a.recipe.into(),
        episodes: a.episodes,
        first_seed: a.eval_seed,
        scenario: a.scenario,
    };
    let rows = if a.rows.is_empty() { RewardKind::ALL.to_vec() } else { a.rows };
    println!("{}", serde_json::to_string_pretty(&plan)?);
    let table = hpsg_train::table1::run_table1(&plan, &rows, &a.out, &executor, Some(crate::stop_flag()?))?;
    print!("{}", std::fs::read_to_string(a.out.join("table1.md")).unwrap_or_default());
    if !table.missing.is_empty() {
        println!("{} row(s) not finished; run the same command again to continue.", table.missing.len());
    }
    Ok(())
}
