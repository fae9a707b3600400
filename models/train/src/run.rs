//! A training run a user can trust: a run directory, a metrics log, checkpoints, and
//! resume that continues exactly where an uninterrupted run would be.
//!
//! ```text
//! runs/x/
//!   config.json                 the full RunConfig (seed included); resume refuses a mismatch
//!   metrics.jsonl               one JSON object per env step (loss, reward, success, eps, lr, ...)
//!   eval.jsonl                  every `eval_every` steps: greedy episodes, the paper's 3 metrics
//!   curves.png, curves.svg      loss / success / reward+eps moving averages, redrawn at checkpoints
//!                               (the SVG with axes, labels and the evaluations)
//!   checkpoints/
//!     latest                    name of the newest complete checkpoint
//!     step-00000100/
//!       online.bpk target.bpk   burnpack records of the two networks
//!       optim.bpk               Adam state
//!       replay.bin              the replay buffer (see crate::replay)
//!       state.json              counters, the episode in progress, its seed and actions
//! ```
//!
//! # Why resume is exact
//!
//! Everything random is derived from the run seed and a counter, never from a stream that
//! lives only in memory: the exploration coin of step `t` comes from `mix(seed, t)`, the
//! minibatch of step `t` from `mix(seed, t, 1)`, the episode `k` scene from
//! `mix(seed, k)`; the lr and ε schedules are closed forms. What cannot be derived (the
//! weights, Adam's moments, the replay buffer) is in the checkpoint, and the episode in
//! progress is rebuilt by resetting the environment with its seed and replaying its
//! actions (environments are deterministic, see [`crate::env`]). A checkpoint directory
//! is written under a temporary name and renamed when complete, so a crash mid-write
//! leaves the previous one as `latest`.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use burn::module::Module;
use burn::optim::AdamConfig;
use burn::store::ModuleRecord;
use burn::tensor::Bytes;
use hpsg_calib::heightmap::Heightmap;
use hpsg_models::contract::Provenance;
use hpsg_models::select::{GraspAction, SelectionMode};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::dqn::{Agent, DqnConfig, Geometry};
use crate::env::{EpisodeRules, GraspEnv, SyntheticBlocks};
use crate::error::TrainError;
use crate::net::{QNet, QNetConfig};
use crate::replay::{ReplayBuffer, Transition};
use crate::reward::{Reward, reward_by_name};
use crate::schedule::{CosineWarmRestarts, EpsilonSchedule};

/// Which environment to train in.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum EnvSpec {
    /// [`SyntheticBlocks`] with this many blocks per episode.
    Synthetic {
        /// Blocks per episode.
        blocks: usize,
    },
    /// The MuJoCo cell ([`crate::sim_env::SimGraspEnv`]).
    Sim {
        /// Scenario name (`blocks10`, `blocks30`, `blocksN`).
        scenario: String,
        /// Calibration file of the sim cell (camera, workspace, envelope).
        calibration: PathBuf,
    },
}

/// Everything that determines a run. Written to `config.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunConfig {
    /// Free-text run id (goes into exported models).
    pub run_id: String,
    /// The seed everything random derives from.
    pub seed: u64,
    /// Env steps to run in total.
    pub steps: u64,
    /// Reward name (see [`crate::reward::REWARD_NAMES`]).
    pub reward: String,
    /// Network shape.
    pub net: QNetConfig,
    /// Learner hyper-parameters.
    pub dqn: DqnConfig,
    /// Input geometry.
    pub geometry: Geometry,
    /// Learning-rate schedule.
    pub lr: CosineWarmRestarts,
    /// Exploration schedule.
    pub epsilon: EpsilonSchedule,
    /// Replay buffer capacity, transitions.
    pub replay_capacity: usize,
    /// Transitions in the buffer before learning starts.
    pub learn_start: usize,
    /// Env steps between checkpoints.
    pub checkpoint_every: u64,
    /// Episode rules.
    pub rules: EpisodeRules,
    /// The environment.
    pub env: EnvSpec,
    /// Env steps between greedy evaluations (0: never). Evaluations run on their own
    /// environment instance and change nothing in the training state.
    #[serde(default)]
    pub eval_every: u64,
    /// Episodes per evaluation (fixed seeds, the same every time).
    #[serde(default)]
    pub eval_episodes: u64,
}

impl RunConfig {
    /// The paper's pre-training settings for `steps` steps with `reward`, in the cell's
    /// geometry, on the synthetic blocks scene (until the sim adapter lands).
    pub fn paper(run_id: &str, reward: &str, steps: u64, seed: u64) -> Self {
        Self {
            run_id: run_id.to_owned(),
            seed,
            steps,
            reward: reward.to_owned(),
            net: QNetConfig::default(),
            dqn: DqnConfig::default(),
            geometry: Geometry::CELL,
            lr: CosineWarmRestarts::PAPER,
            // The paper decays 0.5 -> 0.1; over the first half of the run here.
            epsilon: EpsilonSchedule { start: 0.5, end: 0.1, steps: steps / 2 },
            replay_capacity: 1000,
            learn_start: 4,
            checkpoint_every: 500,
            rules: EpisodeRules::default(),
            env: EnvSpec::Synthetic { blocks: 10 },
            eval_every: 0,
            eval_episodes: 10,
        }
    }

    fn validate(&self) -> Result<(), TrainError> {
        self.net.validate()?;
        reward_by_name(&self.reward)?;
        if self.checkpoint_every == 0 || self.replay_capacity == 0 {
            return Err(TrainError::Config("checkpoint_every and replay_capacity must be >= 1".into()));
        }
        if self.run_id.trim().is_empty() {
            return Err(TrainError::Config("run id must not be empty".into()));
        }
        Ok(())
    }
}

/// One line of `metrics.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepMetrics {
    /// Env step (0-based).
    pub step: u64,
    /// Episode index.
    pub episode: u64,
    /// Huber loss of this step's learning update (`None` before learning starts).
    pub loss: Option<f32>,
    /// Reward of the executed grasp.
    pub reward: f32,
    /// Grasp succeeded.
    pub success: bool,
    /// Grasp collided.
    pub collision: bool,
    /// Exploration rate in force.
    pub epsilon: f64,
    /// Learning rate of this step's update.
    pub lr: f64,
    /// The action was exploratory.
    pub explored: bool,
    /// Wall time of the env step (observe + act + execute), seconds.
    pub env_s: f64,
    /// Wall time of the learning update, seconds.
    pub learn_s: f64,
}

/// One line of `eval.jsonl`: greedy (ε = 0) episodes with the current online net, the
/// paper's three metrics.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalMetrics {
    /// Env steps of training done when evaluating.
    pub step: u64,
    /// Episodes run.
    pub episodes: u64,
    /// Grasp attempts in total.
    pub attempts: u64,
    /// Successful grasps / attempts.
    pub grasp_success_rate: f64,
    /// Episodes that cleared the scene / episodes.
    pub completion_rate: f64,
    /// Attempts that collided / attempts.
    pub collision_rate: f64,
}

/// Counters and the episode in progress, saved with each checkpoint.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunState {
    /// Env steps completed.
    pub step: u64,
    /// Learning updates completed.
    pub learn_steps: u64,
    /// Index of the episode in progress.
    pub episode: u64,
    /// Actions executed so far in the episode in progress, `(rotation, row, col)`.
    pub episode_actions: Vec<(usize, usize, usize)>,
}

/// Summary of a finished (or stopped) session.
#[derive(Debug, Clone, Serialize)]
pub struct RunSummary {
    /// Steps completed in total.
    pub steps_done: u64,
    /// Steps executed by this session.
    pub session_steps: u64,
    /// Wall time of this session, seconds.
    pub wall_s: f64,
    /// Newest checkpoint.
    pub last_checkpoint: Option<PathBuf>,
}

/// Name of the checkpoint directory of `step` (zero-padded, so lexical order is step order).
pub fn checkpoint_name(step: u64) -> String {
    format!("step-{step:08}")
}

/// splitmix64 of a seed and counters: independent, reproducible streams per purpose.
pub fn mix(seed: u64, a: u64, b: u64) -> u64 {
    let mut z = seed ^ a.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ b.wrapping_mul(0xD1B5_4A32_D192_ED03);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

fn read(path: &Path) -> Result<Vec<u8>, TrainError> {
    std::fs::read(path).map_err(|e| TrainError::io(path, e))
}

fn write(path: &Path, bytes: &[u8]) -> Result<(), TrainError> {
    std::fs::write(path, bytes).map_err(|e| TrainError::io(path, e))
}

fn json<T: Serialize>(v: &T) -> Vec<u8> {
    // Serialising our own plain structs cannot fail.
    serde_json::to_vec_pretty(v).unwrap_or_default()
}

fn parse<T: for<'de> Deserialize<'de>>(path: &Path) -> Result<T, TrainError> {
    serde_json::from_slice(&read(path)?).map_err(|e| TrainError::Parse { path: path.to_owned(), reason: e.to_string() })
}

fn record_err(e: impl std::fmt::Debug) -> TrainError {
    TrainError::Record(format!("{e:?}"))
}

/// Saves a network's record as burnpack bytes.
pub fn save_net(net: &QNet, path: &Path) -> Result<(), TrainError> {
    // Through `valid()`: batch norm's running statistics are updated lazily and only a
    // synchronising copy sees the latest values (`into_record` on the training module
    // would save stale ones and break exact resume).
    let bytes = net.valid().into_record().into_bytes().map_err(record_err)?;
    write(path, &bytes)
}

/// Loads a network of shape `cfg` from a burnpack file onto `device`.
pub fn load_net(cfg: &QNetConfig, path: &Path, device: &burn::tensor::Device) -> Result<QNet, TrainError> {
    let record = ModuleRecord::from_bytes(Bytes::from_bytes_vec(read(path)?)).map_err(record_err)?;
    cfg.init(0, device)?.try_load_record(record).map_err(record_err)
}

/// A run in progress: configuration, directory, agent, environment, buffer and counters.
pub struct Trainer {
    cfg: RunConfig,
    dir: PathBuf,
    agent: Agent,
    env: Box<dyn GraspEnv>,
    reward: Box<dyn Reward>,
    replay: ReplayBuffer,
    state: RunState,
    /// Print a progress bar (off in tests).
    pub progress: bool,
    /// Set (e.g. by a SIGINT/SIGTERM handler) to stop after the current step with a
    /// checkpoint, so an interrupted run resumes without redoing anything.
    pub stop: Option<std::sync::Arc<std::sync::atomic::AtomicBool>>,
}

impl std::fmt::Debug for Trainer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Trainer").field("dir", &self.dir).field("state", &self.state).finish_non_exhaustive()
    }
}

fn make_env(cfg: &RunConfig) -> Result<Box<dyn GraspEnv>, TrainError> {
    match cfg.env {
        EnvSpec::Synthetic { blocks } => {
            Ok(Box::new(SyntheticBlocks::new(cfg.geometry.heightmap_size, blocks, cfg.rules)?))
        }
        EnvSpec::Sim { ref scenario, ref calibration } => {
            let env = crate::sim_env::SimGraspEnv::new(scenario, calibration, cfg.rules)?;
            if env.heightmap_size() != cfg.geometry.heightmap_size {
                return Err(TrainError::Config(format!(
                    "the calibration's heightmap is {} cells, the run's geometry {}",
                    env.heightmap_size(),
                    cfg.geometry.heightmap_size
                )));
            }
            Ok(Box::new(env))
        }
    }
}

impl Trainer {
    /// Starts a new run in `dir` (created; must not already hold a run).
    pub fn create(cfg: RunConfig, dir: &Path) -> Result<Self, TrainError> {
        cfg.validate()?;
        if dir.join("config.json").exists() {
            return Err(TrainError::Config(format!(
                "{} already holds a run; resume it or choose another directory",
                dir.display()
            )));
        }
        std::fs::create_dir_all(dir.join("checkpoints")).map_err(|e| TrainError::io(dir, e))?;
        write(&dir.join("config.json"), &json(&cfg))?;
        write(&dir.join("metrics.jsonl"), b"")?;
        let agent = Agent::new(cfg.net.clone(), cfg.dqn.clone(), cfg.geometry, cfg.seed)?;
        let mut env = make_env(&cfg)?;
        env.reset(mix(cfg.seed, 0, 2))?;
        let replay = ReplayBuffer::new(cfg.replay_capacity);
        let state = RunState { step: 0, learn_steps: 0, episode: 0, episode_actions: Vec::new() };
        Self::assemble(cfg, dir, agent, env, replay, state)
    }

    /// The trainer of `create` and `resume`, from its parts.
    fn assemble(
        cfg: RunConfig,
        dir: &Path,
        agent: Agent,
        env: Box<dyn GraspEnv>,
        replay: ReplayBuffer,
        state: RunState,
    ) -> Result<Self, TrainError> {
        Ok(Self {
            reward: reward_by_name(&cfg.reward)?,
            replay,
            state,
            dir: dir.to_owned(),
            cfg,
            agent,
            env,
            progress: false,
            stop: None,
        })
    }

    /// Re-opens the run in `dir` at its latest checkpoint (or from scratch if none).
    pub fn resume(dir: &Path) -> Result<Self, TrainError> {
        let cfg: RunConfig = parse(&dir.join("config.json"))?;
        cfg.validate()?;
        let latest = dir.join("checkpoints").join("latest");
        let Ok(name) = std::fs::read_to_string(&latest) else {
            // Interrupted before the first checkpoint: start over in place.
            std::fs::remove_file(dir.join("config.json")).map_err(|e| TrainError::io(dir, e))?;
            return Self::create(cfg, dir);
        };
        let ck = dir.join("checkpoints").join(name.trim());
        let state: RunState = parse(&ck.join("state.json"))?;
        let mut agent = Agent::new(cfg.net.clone(), cfg.dqn.clone(), cfg.geometry, cfg.seed)?;
        let online = load_net(&cfg.net, &ck.join("online.bpk"), agent.train_device())?;
        let target = load_net(&cfg.net, &ck.join("target.bpk"), agent.infer_device())?.valid();
        let optim = AdamConfig::new()
            .with_epsilon(cfg.dqn.adam_epsilon)
            .init()
            .from_bytes(Bytes::from_bytes_vec(read(&ck.join("optim.bpk"))?))
            .map_err(record_err)?;
        agent.restore(online, target, optim, state.learn_steps);
        let replay = ReplayBuffer::load(&ck.join("replay.bin"))?;
        let mut env = make_env(&cfg)?;
        env.reset(mix(cfg.seed, state.episode, 2))?;
        // Replay exactly as it happened: each action was chosen on an observation, and an
        // environment plans on its last one (the MuJoCo cell refuses a step without it).
        let mut seen = Heightmap::new(cfg.geometry.heightmap_size);
        for &(rotation, row, col) in &state.episode_actions {
            env.observe(&mut seen)?;
            env.step(&GraspAction { rotation, row, col })?;
        }
        truncate_metrics(&dir.join("metrics.jsonl"), state.step)?;
        truncate_evals(&dir.join("eval.jsonl"), state.step)?;
        Self::assemble(cfg, dir, agent, env, replay, state)
    }

    /// The run's configuration.
    pub fn config(&self) -> &RunConfig {
        &self.cfg
    }

    /// The agent.
    pub fn agent(&self) -> &Agent {
        &self.agent
    }

    /// Counters.
    pub fn state(&self) -> &RunState {
        &self.state
    }

    /// Runs until `cfg.steps` steps are done, or `stop_after` steps of this session
    /// (a simulated interruption, for tests and time-boxed sessions).
    pub fn run(&mut self, stop_after: Option<u64>) -> Result<RunSummary, TrainError> {
        let start = Instant::now();
        let first = self.state.step;
        let end = stop_after.map_or(self.cfg.steps, |n| (first + n).min(self.cfg.steps));
        let bar = if self.progress {
            let pb = indicatif::ProgressBar::new(self.cfg.steps);
            pb.set_style(
                indicatif::ProgressStyle::with_template(
                    "{elapsed_precise} [{bar:40}] {pos}/{len} steps ({per_sec}, eta {eta}) {msg}",
                )
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
            );
            pb.set_position(first);
            pb
        } else {
            indicatif::ProgressBar::hidden()
        };
        let metrics_path = self.dir.join("metrics.jsonl");
        let mut metrics = std::fs::OpenOptions::new()
            .append(true)
            .open(&metrics_path)
            .map_err(|e| TrainError::io(&metrics_path, e))?;
        let size = self.cfg.geometry.heightmap_size;
        let (mut hm, mut next) = (Heightmap::new(size), Heightmap::new(size));
        let mut last_checkpoint = None;
        let (mut successes, mut recent_loss) = (0u64, None);
        while self.state.step < end {
            if self.stop.as_ref().is_some_and(|f| f.load(std::sync::atomic::Ordering::Relaxed)) {
                // The step may already have its checkpoint (a checkpoint step, or a resume
                // that is stopped at once); otherwise write one now.
                let here = self.dir.join("checkpoints").join(checkpoint_name(self.state.step));
                if here.is_dir() {
                    last_checkpoint = Some(here);
                } else {
                    metrics.flush().map_err(|e| TrainError::io(&metrics_path, e))?;
                    last_checkpoint = Some(self.checkpoint()?);
                    self.write_curves()?;
                }
                tracing::warn!(step = self.state.step, "stop requested: checkpoint written, resume with --resume");
                break;
            }
            let step = self.state.step;
            let t0 = Instant::now();
            self.env.observe(&mut hm)?;
            let epsilon = self.cfg.epsilon.epsilon(step);
            let Some(sel) = self.agent.act(&hm, epsilon, mix(self.cfg.seed, step, 0))? else {
                return Err(TrainError::Env(format!("step {step}: every cell of the heightmap is masked")));
            };
            let result = self.env.step(&sel.action.action)?;
            let reward = self.reward.reward(&result.outcome);
            if result.done {
                next.clone_from(&hm);
            } else {
                self.env.observe(&mut next)?;
            }
            let env_s = t0.elapsed().as_secs_f64();
            self.replay.push(Transition {
                state: hm.clone(),
                action: sel.action.action,
                reward,
                next_state: next.clone(),
                done: result.done,
            });
            self.state.episode_actions.push((sel.action.action.rotation, sel.action.action.row, sel.action.action.col));

            let t1 = Instant::now();
            let lr = self.cfg.lr.lr(self.agent.learn_steps());
            let mut loss = None;
            if self.replay.len() >= self.cfg.learn_start {
                let mut rng = ChaCha8Rng::seed_from_u64(mix(self.cfg.seed, step, 1));
                let idx = self.replay.sample_indices(self.cfg.dqn.batch_size, &mut rng);
                let stats = self.agent.learn(&self.replay, &idx, lr)?;
                loss = Some(stats.loss);
                recent_loss = Some(stats.loss);
            }
            self.state.learn_steps = self.agent.learn_steps();
            let line = StepMetrics {
                step,
                episode: self.state.episode,
                loss,
                reward,
                success: result.outcome.success,
                collision: result.outcome.collision,
                epsilon,
                lr,
                explored: sel.mode != SelectionMode::Greedy,
                env_s,
                learn_s: t1.elapsed().as_secs_f64(),
            };
            let mut text = serde_json::to_string(&line).unwrap_or_default();
            text.push('\n');
            metrics.write_all(text.as_bytes()).map_err(|e| TrainError::io(&metrics_path, e))?;
            successes += u64::from(result.outcome.success);

            if result.done {
                self.state.episode += 1;
                self.state.episode_actions.clear();
                self.env.reset(mix(self.cfg.seed, self.state.episode, 2))?;
            }
            self.state.step += 1;
            if self.cfg.eval_every > 0 && self.state.step.is_multiple_of(self.cfg.eval_every) {
                let e = self.evaluate()?;
                append_line(&self.dir.join("eval.jsonl"), &e)?;
            }
            if self.state.step.is_multiple_of(self.cfg.checkpoint_every) || self.state.step == self.cfg.steps {
                metrics.flush().map_err(|e| TrainError::io(&metrics_path, e))?;
                last_checkpoint = Some(self.checkpoint()?);
                self.write_curves()?;
            }
            bar.set_position(self.state.step);
            let done_here = self.state.step - first;
            bar.set_message(format!(
                "loss {} success {:.0}%",
                recent_loss.map_or("-".to_owned(), |l: f32| format!("{l:.4}")),
                100.0 * successes as f64 / done_here.max(1) as f64
            ));
        }
        bar.finish_and_clear();
        Ok(RunSummary {
            steps_done: self.state.step,
            session_steps: self.state.step - first,
            wall_s: start.elapsed().as_secs_f64(),
            last_checkpoint,
        })
    }

    /// Writes a checkpoint of the current state; returns its directory.
    pub fn checkpoint(&self) -> Result<PathBuf, TrainError> {
        let root = self.dir.join("checkpoints");
        let name = checkpoint_name(self.state.step);
        let tmp = root.join(format!("{name}.tmp"));
        let _ = std::fs::remove_dir_all(&tmp);
        std::fs::create_dir_all(&tmp).map_err(|e| TrainError::io(&tmp, e))?;
        save_net(self.agent.online(), &tmp.join("online.bpk"))?;
        save_net(self.agent.target(), &tmp.join("target.bpk"))?;
        let optim = self.agent.optimizer().into_bytes().map_err(record_err)?;
        write(&tmp.join("optim.bpk"), &optim)?;
        self.replay.save(&tmp.join("replay.bin"))?;
        write(&tmp.join("state.json"), &json(&self.state))?;
        let dst = root.join(&name);
        let _ = std::fs::remove_dir_all(&dst);
        std::fs::rename(&tmp, &dst).map_err(|e| TrainError::io(&dst, e))?;
        write(&root.join("latest"), name.as_bytes())?;
        prune_replays(&root, KEEP_REPLAYS)?;
        Ok(dst)
    }

    /// Runs `eval_episodes` greedy episodes (seeds independent of training) and returns
    /// the paper's metrics. An episode counts as complete when the environment reports it
    /// done before its attempt limit with nothing left to grasp.
    pub fn evaluate(&mut self) -> Result<EvalMetrics, TrainError> {
        let mut env = make_env(&self.cfg)?;
        let mut hm = Heightmap::new(self.cfg.geometry.heightmap_size);
        let (mut attempts, mut successes, mut collisions, mut completed) = (0u64, 0u64, 0u64, 0u64);
        for k in 0..self.cfg.eval_episodes {
            env.reset(mix(self.cfg.seed, k, 3))?;
            let mut episode_attempts = 0u32;
            loop {
                env.observe(&mut hm)?;
                let Some(sel) = self.agent.act(&hm, 0.0, 0)? else { break };
                let r = env.step(&sel.action.action)?;
                episode_attempts += 1;
                attempts += 1;
                successes += u64::from(r.outcome.success);
                collisions += u64::from(r.outcome.collision);
                if r.done {
                    completed += u64::from(env.is_cleared());
                    break;
                }
                if episode_attempts >= self.cfg.rules.max_attempts {
                    break;
                }
            }
        }
        let rate = |n: u64, d: u64| if d == 0 { 0.0 } else { n as f64 / d as f64 };
        Ok(EvalMetrics {
            step: self.state.step,
            episodes: self.cfg.eval_episodes,
            attempts,
            grasp_success_rate: rate(successes, attempts),
            completion_rate: rate(completed, self.cfg.eval_episodes),
            collision_rate: rate(collisions, attempts),
        })
    }

    /// Redraws `curves.png` and `curves.svg` from the run's logs.
    pub fn write_curves(&self) -> Result<(), TrainError> {
        write_run_curves(&self.dir)
    }

    /// The provenance an export of the current weights carries.
    pub fn provenance(&self) -> Result<Provenance, TrainError> {
        Ok(Provenance {
            run_id: self.cfg.run_id.clone(),
            reward_type: self.reward.reward_type(),
            step: self.state.step,
            dataset_hash: "none".to_owned(),
        })
    }
}

/// Checkpoints that keep their replay buffer (the newest ones). Only resume needs the
/// buffer, and it is by far the largest file (~0.8 MB per transition at 224x224: a
/// 1000-transition buffer is 800 MB); older checkpoints keep weights, optimiser and
/// state, so they can still be exported and evaluated.
pub const KEEP_REPLAYS: usize = 2;

/// Deletes `replay.bin` from all but the newest `keep` checkpoints in `root`.
fn prune_replays(root: &Path, keep: usize) -> Result<(), TrainError> {
    let mut steps: Vec<PathBuf> = std::fs::read_dir(root)
        .map_err(|e| TrainError::io(root, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.is_dir()
                && p.file_name()
                    .and_then(|n| n.to_str())
                    .is_some_and(|n| n.starts_with("step-") && !n.ends_with(".tmp"))
        })
        .collect();
    // Zero-padded step numbers: lexical order is step order.
    steps.sort();
    for dir in steps.iter().rev().skip(keep) {
        let replay = dir.join("replay.bin");
        if replay.exists() {
            std::fs::remove_file(&replay).map_err(|e| TrainError::io(&replay, e))?;
        }
    }
    Ok(())
}

/// Redraws `curves.png` and `curves.svg` in the run directory `dir` from `metrics.jsonl`
/// and `eval.jsonl` (moving averages over 50 steps); also `hpsg-train curves RUN`.
pub fn write_run_curves(dir: &Path) -> Result<(), TrainError> {
    let text =
        std::fs::read_to_string(dir.join("metrics.jsonl")).map_err(|e| TrainError::io(dir.join("metrics.jsonl"), e))?;
    let metrics: Vec<StepMetrics> = text.lines().filter_map(|l| serde_json::from_str(l).ok()).collect();
    crate::curves::write_curves(&metrics, 50, &dir.join("curves.png"))?;
    let evals: Vec<(u64, f64)> = std::fs::read_to_string(dir.join("eval.jsonl"))
        .unwrap_or_default()
        .lines()
        .filter_map(|l| serde_json::from_str::<EvalMetrics>(l).ok())
        .map(|e| (e.step, e.grasp_success_rate))
        .collect();
    crate::curves::write_curves_svg(&metrics, &evals, 50, &dir.join("curves.svg"))
}

fn append_line<T: Serialize>(path: &Path, v: &T) -> Result<(), TrainError> {
    let mut f =
        std::fs::OpenOptions::new().create(true).append(true).open(path).map_err(|e| TrainError::io(path, e))?;
    let mut text = serde_json::to_string(v).unwrap_or_default();
    text.push('\n');
    f.write_all(text.as_bytes()).map_err(|e| TrainError::io(path, e))
}

/// Drops metric lines of steps at or after `step` (written after the checkpoint a run
/// resumes from, they will be written again).
fn truncate_metrics(path: &Path, step: u64) -> Result<(), TrainError> {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let mut kept = String::new();
    for line in text.lines() {
        match serde_json::from_str::<StepMetrics>(line) {
            Ok(m) if m.step < step => {
                kept.push_str(line);
                kept.push('\n');
            }
            _ => {}
        }
    }
    write(path, kept.as_bytes())
}

/// Drops evaluations made after `step` (they will be made again).
fn truncate_evals(path: &Path, step: u64) -> Result<(), TrainError> {
    let Ok(text) = std::fs::read_to_string(path) else { return Ok(()) };
    let kept: String = text
        .lines()
        .filter(|l| serde_json::from_str::<EvalMetrics>(l).is_ok_and(|e| e.step <= step))
        .map(|l| format!("{l}\n"))
        .collect();
    write(path, kept.as_bytes())
}

/// What `export` needs from a checkpoint directory: the run config and state next to it.
pub fn load_checkpoint_for_export(ck: &Path) -> Result<(RunConfig, RunState, QNet), TrainError> {
    if !ck.join("state.json").is_file() || !ck.join("online.bpk").is_file() {
        return Err(TrainError::Config(format!(
            "{} is not a checkpoint directory (expected state.json and online.bpk, e.g. runs/x/checkpoints/step-00000500)",
            ck.display()
        )));
    }
    let run_dir = ck
        .parent()
        .and_then(Path::parent)
        .ok_or_else(|| TrainError::Config(format!("{} is not a checkpoint directory of a run", ck.display())))?;
    let cfg: RunConfig = parse(&run_dir.join("config.json"))?;
    let state: RunState = parse(&ck.join("state.json"))?;
    let net = load_net(&cfg.net, &ck.join("online.bpk"), &burn::tensor::Device::flex())?;
    Ok((cfg, state, net))
}
