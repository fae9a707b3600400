//! `hpsg-train`: pre-train a Q network and export it to ONNX.
//!
//! ```text
//! hpsg-train pretrain --reward binary --steps 20000 --out runs/x [--seed 1] [--width 8]
//! hpsg-train pretrain --out runs/x --resume          # continue an interrupted run
//! hpsg-train export runs/x/checkpoints/step-00020000 --out model.onnx
//! hpsg-train best runs/x --export model.onnx            # best checkpoint by eval success
//! hpsg-train eval --model model.onnx --scenario blocks10 --episodes 100 --out runs/x/eval
//! hpsg-train reward --pairs runs/prefs/pairs --init runs/x/checkpoints/step-00019000 --out runs/rm
//! hpsg-train finetune --reward wsr --rm runs/rm/reward-model.onnx --init CK --steps 2000 --out runs/wsr
//! hpsg-train table1 --init CK --rm runs/rm/reward-model.onnx --out runs/table1
//! hpsg-train table2 --out runs/table2 [--table1 docs/table1]   # Table II: 3 domains x 3 rows
//! ```

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};

mod executor_cli;
mod prefs_cli;
mod stage3_cli;
mod table2_cli;
use hpsg_sim::env::AttemptExecution;
use hpsg_train::reward::RewardKind;
use hpsg_train::run::{EnvSpec, RunConfig, Trainer};

#[derive(Parser, Debug)]
#[command(name = "hpsg-train", version, about = "HPSG stage 1: DQN pre-training and ONNX export")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Pre-train with DQN (paper section III-B) into a run directory.
    Pretrain {
        /// Reward (rm-only and wsr belong to `finetune`).
        #[arg(long, value_enum, default_value_t = RewardKind::Binary)]
        reward: RewardKind,
        /// Env steps in total.
        #[arg(long, default_value_t = 20_000)]
        steps: u64,
        /// Run directory (created).
        #[arg(long)]
        out: PathBuf,
        /// Seed of everything random.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        #[command(flatten)]
        net: NetArgs,
        /// Peak learning rate of the cosine warm-restart schedule (the paper: 5e-5, for a
        /// pre-trained DenseNet; a small net trained from scratch wants more).
        #[arg(long, default_value_t = 5e-5)]
        lr: f64,
        /// Exploration ε decays 0.5 -> 0.1 over this fraction of the steps.
        #[arg(long, default_value_t = 0.5)]
        epsilon_decay_fraction: f64,
        /// Transitions per learning step.
        #[arg(long, default_value_t = 4)]
        batch: usize,
        /// Replay buffer capacity, transitions (0.8 MB each in memory and in the ring file).
        #[arg(long, default_value_t = 1000)]
        replay_capacity: usize,
        /// Env steps between checkpoints.
        #[arg(long, default_value_t = 500)]
        checkpoint_every: u64,
        #[command(flatten)]
        env: EnvArgs,
        /// Env steps between greedy evaluations (0: never); results in eval.jsonl.
        #[arg(long, default_value_t = 0)]
        eval_every: u64,
        /// Episodes per evaluation.
        #[arg(long, default_value_t = 10)]
        eval_episodes: u64,
        /// Stop after this many steps of this session (resume later with --resume).
        #[arg(long)]
        stop_after: Option<u64>,
        /// Continue the run in --out from its latest checkpoint.
        #[arg(long)]
        resume: bool,
        /// Run id written into exports (default: the directory name).
        #[arg(long)]
        run_id: Option<String>,
    },
    /// Measure one env step and one learning step by part (median, p99) on the real
    /// training loop, in a scratch run; or summarise an existing run's metrics.
    Bench {
        /// Env steps to run (the first `--warmup` are not measured).
        #[arg(long, default_value_t = 120)]
        steps: u64,
        /// Steps skipped before measuring (learning starts, sessions warm up).
        #[arg(long, default_value_t = 20)]
        warmup: usize,
        #[command(flatten)]
        net: NetArgs,
        #[command(flatten)]
        env: EnvArgs,
        /// Transitions per learning step.
        #[arg(long, default_value_t = 4)]
        batch: usize,
        /// Summarise this run directory's metrics.jsonl instead of running.
        #[arg(long)]
        summarize: Option<PathBuf>,
        /// Name of the result (files LABEL.json and LABEL.md in --out).
        #[arg(long, default_value = "train-bench")]
        label: String,
        /// Output directory of the report.
        #[arg(long, default_value = "docs/bench")]
        out: PathBuf,
    },
    /// Export a checkpoint to an ONNX file meeting the model contract.
    Export {
        /// Checkpoint directory (runs/x/checkpoints/step-...).
        checkpoint: PathBuf,
        /// Output .onnx file.
        #[arg(long)]
        out: PathBuf,
    },
    /// The run's best checkpoint by in-training grasp success (eval.jsonl); optionally export it.
    Best {
        /// Run directory.
        run: PathBuf,
        /// Export the best checkpoint to this .onnx file.
        #[arg(long)]
        export: Option<PathBuf>,
    },
    /// Redraw a run's curves.png and curves.svg from its logs.
    Curves {
        /// Run directory.
        run: PathBuf,
    },
    /// Evaluate an exported model through the controller (`hpsg sim`, ε = 0): the paper's
    /// three metrics as eval.json + eval.md.
    Eval {
        /// The .onnx policy.
        #[arg(long)]
        model: PathBuf,
        #[arg(long, default_value = "blocks10")]
        scenario: String,
        #[arg(long, default_value_t = 100)]
        episodes: u64,
        /// Scene seed of the first episode (episode k uses seed + k).
        #[arg(long, default_value_t = 1000)]
        seed: u64,
        /// The cell's attempt limit per episode, if not the cell file's.
        #[arg(long)]
        max_attempts: Option<u32>,
        /// Run the episodes in resumable chunks of this many (`chunks/seeds-A-B/`; with
        /// --executor ray, in parallel shards). Default: one run, its report in
        /// `controller/` (locally), or one chunk (on Ray).
        #[arg(long)]
        chunk: Option<u64>,
        /// Output directory (eval.json, eval.md, and the controller's reports).
        #[arg(long)]
        out: PathBuf,
        #[command(flatten)]
        executor: executor_cli::ExecutorArgs,
    },
    /// Collect preference states: the policy's argmax and 3 exploratory candidates per
    /// state, each executed from the same snapshot with the full-arm primitive, with
    /// ground truth and pictures, into a SQLite database (resumable).
    Collect(prefs_cli::CollectArgs),
    /// Label every state not yet labelled by the oracle with the paper's six guidelines,
    /// applied to the recorded ground truth.
    LabelOracle {
        #[arg(long)]
        db: PathBuf,
        /// Swap adjacent places with this probability (simulated disagreement).
        #[arg(long)]
        noise: Option<f64>,
        /// Seed of the noise.
        #[arg(long, default_value_t = 1)]
        noise_seed: u64,
        /// Labeler name (default: `oracle`, or `oracle-p<noise>` with noise).
        #[arg(long)]
        labeler: Option<String>,
    },
    /// The preference dataset's export.
    #[command(subcommand)]
    Prefs(prefs_cli::PrefsCommand),
    /// Train the reward model on exported preference pairs (Bradley–Terry, the paper's
    /// schedule), starting from a policy checkpoint; exports `reward-model.onnx`.
    Reward(stage3_cli::RewardArgs),
    /// Fine-tune a policy checkpoint with a reward (the paper's stage 3: WSR or RM-only with
    /// a reward model, or any other reward as a baseline), regularised towards it.
    Finetune(stage3_cli::FinetuneArgs),
    /// The paper's Table I: fine-tune and evaluate all six rewards with one budget (each
    /// row a resumable run directory), and write the table and curves.
    Table1(stage3_cli::Table1Args),
    /// The paper's Table II: the Binary, RM-only and WSR policies on 30 blocks and the
    /// held-out dexnet and daily objects, 300 episodes per cell (resumable, in chunks).
    Table2(table2_cli::Table2Args),
}

/// Network shape.
#[derive(clap::Args, Debug, Clone)]
struct NetArgs {
    /// Base width of the network (later stages double it).
    #[arg(long, default_value_t = 8)]
    width: usize,
    /// Trunk depth (3x3 convolutions at full width).
    #[arg(long, default_value_t = 2)]
    depth: usize,
    /// Largest lag of the acting policy behind the learner, in learning steps.
    #[arg(long, default_value_t = 4)]
    policy_lag: u64,
    /// Batch norm after each convolution, learning on full images (the first shipped
    /// policy's net; ~10x slower learning steps than the default crops).
    #[arg(long)]
    batch_norm: bool,
}

/// The training environment.
#[derive(clap::Args, Debug, Clone)]
struct EnvArgs {
    /// Environment: `sim` (the MuJoCo cell) or `synthetic` (fast toy blocks, tests).
    #[arg(long, default_value = "sim")]
    env: String,
    /// Scenario of the sim environment.
    #[arg(long, default_value = "blocks10")]
    scenario: String,
    /// Calibration of the sim cell.
    #[arg(long, default_value = "calib/cells/sim.toml")]
    calibration: PathBuf,
    /// Blocks per episode of the synthetic scene.
    #[arg(long, default_value_t = 10)]
    blocks: usize,
    /// How the twin runs each grasp: `training` (the arm put at the pre-grasp, descent,
    /// close and lift simulated, the carry shortened; same ground truth, measured by
    /// sim-hal's fast_primitive_agreement example) or `full` (the whole primitive, as
    /// the controller runs it).
    #[arg(long, value_enum, default_value_t = Primitive::Training)]
    primitive: Primitive,
}

/// `--primitive`.
#[derive(clap::ValueEnum, Debug, Clone, Copy)]
enum Primitive {
    Full,
    Training,
}

impl EnvArgs {
    fn spec(&self) -> Result<EnvSpec> {
        Ok(match self.env.as_str() {
            "sim" => EnvSpec::Sim {
                execution: match self.primitive {
                    Primitive::Full => AttemptExecution::Full,
                    Primitive::Training => AttemptExecution::Training,
                },
                scenario: self.scenario.clone(),
                // Absolute, so `--resume` works from any directory.
                calibration: self
                    .calibration
                    .canonicalize()
                    .with_context(|| format!("calibration {}", self.calibration.display()))?,
            },
            "synthetic" => EnvSpec::Synthetic { blocks: self.blocks },
            other => bail!("unknown --env '{other}' (sim or synthetic)"),
        })
    }
}

impl NetArgs {
    fn apply(&self, cfg: &mut RunConfig) {
        cfg.net.base_width = self.width;
        cfg.net.trunk_depth = self.depth;
        cfg.net.batch_norm = self.batch_norm;
        cfg.dqn.learn_crop = !self.batch_norm;
        cfg.policy_lag = self.policy_lag;
    }
}

fn export_checkpoint(checkpoint: &std::path::Path, out: &std::path::Path) -> Result<()> {
    let (cfg, state) = hpsg_train::run::export_checkpoint(checkpoint, out)
        .with_context(|| format!("exporting {} to {}", checkpoint.display(), out.display()))?;
    println!("wrote {} (step {}, run {})", out.display(), state.step, cfg.run_id);
    Ok(())
}

fn main() -> Result<()> {
    let cli = Cli::parse();
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr).with_target(false).init();
    match cli.command {
        Command::Pretrain {
            reward,
            steps,
            out,
            seed,
            net,
            lr,
            epsilon_decay_fraction,
            batch,
            replay_capacity,
            checkpoint_every,
            env,
            eval_every,
            eval_episodes,
            stop_after,
            resume,
            run_id,
        } => {
            let mut trainer = if resume {
                Trainer::resume(&out).with_context(|| format!("resuming {}", out.display()))?
            } else {
                if reward.needs_reward_model() {
                    bail!("the `{reward}` reward fine-tunes a trained policy: use `hpsg-train finetune`");
                }
                let id = run_id.unwrap_or_else(|| {
                    out.file_name().map_or_else(|| "run".to_owned(), |n| n.to_string_lossy().into_owned())
                });
                let mut cfg = RunConfig::paper(&id, reward, steps, seed);
                net.apply(&mut cfg);
                cfg.dqn.batch_size = batch;
                cfg.replay_capacity = replay_capacity;
                if !(lr > 0.0 && lr < 1.0 && (0.0..=1.0).contains(&epsilon_decay_fraction)) {
                    bail!("--lr must be in (0, 1) and --epsilon-decay-fraction in [0, 1]");
                }
                cfg.lr.base_lr = lr;
                cfg.epsilon.steps = (steps as f64 * epsilon_decay_fraction).round() as u64;
                cfg.checkpoint_every = checkpoint_every;
                cfg.env = env.spec()?;
                cfg.eval_every = eval_every;
                cfg.eval_episodes = eval_episodes;
                Trainer::create(cfg, &out).with_context(|| format!("creating run {}", out.display()))?
            };
            run_trainer(&mut trainer, stop_after)?;
        }
        Command::Bench { steps, warmup, net, env, batch, summarize, label, out } => {
            let (dir, _scratch) = match summarize {
                Some(dir) => (dir, None),
                None => {
                    let scratch = tempfile::tempdir().context("scratch run directory")?;
                    let mut cfg = RunConfig::paper("bench", RewardKind::Binary, steps, 1);
                    net.apply(&mut cfg);
                    cfg.dqn.batch_size = batch;
                    cfg.env = env.spec()?;
                    // Checkpoints and evaluations are not steps; the final checkpoint
                    // comes after the last measured step.
                    cfg.checkpoint_every = steps.max(1);
                    cfg.learn_start = batch;
                    let dir = scratch.path().join("run");
                    let mut trainer = Trainer::create(cfg, &dir).context("creating the bench run")?;
                    trainer.progress = true;
                    trainer.run(None)?;
                    (dir, Some(scratch))
                }
            };
            let report = hpsg_train::bench::summarize(&dir, warmup, &label)?;
            std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
            let md = hpsg_train::bench::markdown(&report);
            std::fs::write(out.join(format!("{label}.md")), &md)?;
            std::fs::write(out.join(format!("{label}.json")), serde_json::to_vec_pretty(&report)?)?;
            print!("{md}");
        }
        Command::Export { checkpoint, out } => export_checkpoint(&checkpoint, &out)?,
        Command::Curves { run } => {
            hpsg_train::run::write_run_curves(&run)?;
            println!("wrote {0}/curves.png and {0}/curves.svg", run.display());
        }
        Command::Best { run, export } => {
            let Some((ck, e)) = hpsg_train::eval::best_checkpoint(&run)? else {
                bail!("{} has no evaluated checkpoint (train with --eval-every N)", run.display());
            };
            println!(
                "best: {} (grasp success {:.1} %, completion {:.1} %, collision {:.1} % over {} episodes)",
                ck.display(),
                100.0 * e.grasp_success_rate,
                100.0 * e.completion_rate,
                100.0 * e.collision_rate,
                e.episodes
            );
            if let Some(out) = export {
                export_checkpoint(&ck, &out)?;
            }
        }
        Command::Eval { model, scenario, episodes, seed, max_attempts, chunk, out, executor } => {
            let executor = executor.executor()?;
            let set = hpsg_train::eval::EpisodeSet {
                max_attempts,
                ..hpsg_train::eval::EpisodeSet::new(&scenario, seed, episodes)
            };
            let e = match (&executor, chunk) {
                (hpsg_train::eval_chunks::Executor::Local { hpsg }, None) => {
                    hpsg_train::eval::eval_with_controller(hpsg, &model, &set, &out)?
                }
                (_, chunk) => {
                    anyhow::ensure!(model.is_file(), "model {} does not exist", model.display());
                    let model = model.canonicalize().with_context(|| format!("model {}", model.display()))?;
                    hpsg_train::eval_chunks::eval_in_chunks(&executor, &model, &set, chunk.unwrap_or(episodes), &out)?
                }
            };
            hpsg_train::eval::write_eval(&e, &out)?;
            print!("{}", hpsg_train::eval::markdown(&e));
        }
        Command::Collect(args) => prefs_cli::run_collect(args)?,
        Command::LabelOracle { db, noise, noise_seed, labeler } => {
            prefs_cli::run_label_oracle(db, noise, noise_seed, labeler)?
        }
        Command::Prefs(command) => prefs_cli::run_prefs(command)?,
        Command::Reward(args) => stage3_cli::run_reward(args)?,
        Command::Finetune(args) => stage3_cli::run_finetune(args)?,
        Command::Table1(args) => stage3_cli::run_table1(args)?,
        Command::Table2(args) => table2_cli::run(args)?,
    }
    Ok(())
}

/// Ctrl-C / SIGTERM finish the step, checkpoint and stop; `--resume` continues.
pub(crate) fn stop_flag() -> Result<std::sync::Arc<std::sync::atomic::AtomicBool>> {
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, std::sync::Arc::clone(&stop)).context("installing signal handler")?;
    }
    Ok(stop)
}

/// Runs a trainer with a progress bar and the stop flag, and prints the summary.
pub(crate) fn run_trainer(trainer: &mut Trainer, stop_after: Option<u64>) -> Result<()> {
    trainer.progress = true;
    trainer.stop = Some(stop_flag()?);
    let s = trainer.run(stop_after)?;
    println!(
        "{} steps done ({} this session, {:.1} s, {:.2} steps/s); last checkpoint: {}",
        s.steps_done,
        s.session_steps,
        s.wall_s,
        s.session_steps as f64 / s.wall_s.max(1e-9),
        s.last_checkpoint.map_or_else(|| "none".to_owned(), |p| p.display().to_string())
    );
    Ok(())
}
