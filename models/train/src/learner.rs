//! The learner of the training loop, on its own thread: the replay buffer, one learning
//! step per env step, the metrics log, policy snapshots for the actor, checkpoints.
//!
//! It consumes the actor's messages in order ([`ToLearner`]): a step's experience, an
//! evaluation's result, or a request to checkpoint after a given step. Learning step `k`
//! runs once transition `k` is in the buffer, samples its minibatch from
//! `mix(seed, k, 1)`, and, if [`PolicySchedule::publishes`] version `k + 1`, sends the
//! online net's weights to the actor. See [`crate::actor`] for why this is deterministic.

use std::collections::VecDeque;
use std::io::Write;
use std::path::{Path, PathBuf};

use crossbeam_channel::{Receiver, Sender};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::actor::PolicySchedule;
use crate::dqn::Agent;
use crate::engine::PolicySnapshot;
use crate::error::TrainError;
use crate::replay::{ReplayBuffer, Transition};
use crate::run::{EvalMetrics, RunConfig, RunState, StepMetrics, append_line, mix, write_checkpoint, write_run_curves};

/// What the actor tells the learner, in step order.
#[derive(Debug)]
pub enum ToLearner {
    /// One env step: the transition and what the metrics log records about it.
    Step(Box<(Transition, StepMetrics)>),
    /// A finished evaluation (appended to eval.jsonl in order).
    Eval(EvalMetrics),
    /// Checkpoint once every step before `state.step` is learned.
    Checkpoint(RunState),
}

/// The learner's part of a run.
pub struct Learner<'a> {
    /// The run's configuration.
    pub cfg: &'a RunConfig,
    /// The run directory.
    pub dir: &'a Path,
    /// Online and target nets, optimiser.
    pub agent: &'a mut Agent,
    /// Experience replay.
    pub replay: &'a mut ReplayBuffer,
    /// Which versions to publish.
    pub schedule: PolicySchedule,
    /// Published snapshots the actor may still act with (for checkpoints).
    pub history: VecDeque<PolicySnapshot>,
    /// Progress display.
    pub bar: indicatif::ProgressBar,
}

/// What the learner hands back when the actor is done.
#[derive(Debug, Default)]
pub struct LearnerEnd {
    /// Newest checkpoint written.
    pub last_checkpoint: Option<PathBuf>,
    /// The newest published snapshots (a next session of the same trainer starts from them).
    pub history: VecDeque<PolicySnapshot>,
}

impl Learner<'_> {
    /// Runs until the actor closes its channel.
    pub fn run(mut self, rx: Receiver<ToLearner>, policies: Sender<PolicySnapshot>) -> Result<LearnerEnd, TrainError> {
        let metrics_path = self.dir.join("metrics.jsonl");
        let mut metrics = std::fs::OpenOptions::new()
            .append(true)
            .open(&metrics_path)
            .map_err(|e| TrainError::io(&metrics_path, e))?;
        let mut end = LearnerEnd::default();
        let start = std::time::Instant::now();
        let (mut successes, mut seen, mut recent_loss) = (0u64, 0u64, None::<f32>);
        for msg in rx {
            match msg {
                ToLearner::Step(boxed) => {
                    let (transition, mut line) = *boxed;
                    let k = line.step;
                    self.replay.push(transition)?;
                    line.lr = self.cfg.lr.lr(self.agent.learn_steps());
                    if self.replay.len() >= self.cfg.learn_start {
                        let mut rng = ChaCha8Rng::seed_from_u64(mix(self.cfg.seed, k, 1));
                        let idx = self.replay.sample_indices(self.cfg.dqn.batch_size, &mut rng);
                        let (stats, times) = self.agent.learn(self.replay, &idx, line.lr)?;
                        line.loss = Some(stats.loss);
                        line.kl = stats.kl;
                        line.learn = times;
                        line.learn_s = times.target_s + times.forward_backward_s + times.optimiser_s;
                        recent_loss = Some(stats.loss);
                    }
                    if self.schedule.publishes(k + 1) {
                        let snapshot = self.agent.snapshot(k + 1)?;
                        self.history.push_back(snapshot.clone());
                        while self.history.len() > 3 {
                            self.history.pop_front();
                        }
                        // The actor may be finished and gone: then nobody needs it.
                        let _ = policies.send(snapshot);
                    }
                    line.done_at_s = start.elapsed().as_secs_f64();
                    let mut text = serde_json::to_string(&line).unwrap_or_default();
                    text.push('\n');
                    metrics.write_all(text.as_bytes()).map_err(|e| TrainError::io(&metrics_path, e))?;
                    successes += u64::from(line.success);
                    seen += 1;
                    self.bar.set_position(k + 1);
                    self.bar.set_message(format!(
                        "loss {} success {:.0}%",
                        recent_loss.map_or("-".to_owned(), |l| format!("{l:.4}")),
                        100.0 * successes as f64 / seen.max(1) as f64
                    ));
                }
                ToLearner::Eval(e) => append_line(&self.dir.join("eval.jsonl"), &e)?,
                ToLearner::Checkpoint(mut state) => {
                    metrics.flush().map_err(|e| TrainError::io(&metrics_path, e))?;
                    state.learn_steps = self.agent.learn_steps();
                    let v = self.schedule.acting_version(state.step);
                    let acting = self.history.iter().find(|s| s.version == v).ok_or_else(|| {
                        TrainError::Config(format!("checkpoint at step {}: acting policy v{v} not kept", state.step))
                    })?;
                    end.last_checkpoint = Some(write_checkpoint(self.dir, self.agent, self.replay, &state, acting)?);
                    write_run_curves(self.dir)?;
                }
            }
        }
        self.bar.finish_and_clear();
        end.history = self.history;
        Ok(end)
    }
}
