//! The actor of the training loop: environment and acting, on its own thread of control,
//! one policy lag behind the learner (Ape-X style, one actor).
//!
//! ```text
//!  actor (calling thread)                        learner (crate::learner, spawned)
//!  observe → act with policy v=V(t) → step ──Step(t)──►  replay.push, learn step t
//!        ▲                                               publishes v = t+1 if due
//!        └──────────────── PolicySnapshot v ◄────────────┘
//! ```
//!
//! # Determinism with two threads
//!
//! Which weights act at env step `t` is a function of `t` alone ([`PolicySchedule`]): the
//! learner publishes the online net after learning step `v - 1` for every "published"
//! version `v` (multiples of the policy lag, and every evaluation step), and the actor acts
//! at step `t` with the newest published version `V(t) <= t - 1`. The learner's step `k`
//! learns on exactly the transitions `0..=k` (it waits for transition `k`). Neither
//! depends on timing, so a seeded run gives the same transitions, losses and weights
//! however the two threads are scheduled, and resume is exact. The cost is a policy lag
//! of `1..=lag` learning steps behind a strictly sequential loop (which acts at step `t`
//! with version `t`); the actor of step `t` runs while the learner does step `t - 1`.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use crossbeam_channel::{Receiver, Sender};
use hpsg_calib::heightmap::Heightmap;
use hpsg_models::select::{ExplorationRule, Explorer, Selection, SelectionMode};
use serde::{Deserialize, Serialize};

use crate::dqn::LearnTimes;
use crate::engine::{OrtQ, PolicySnapshot};
use crate::env::GraspEnv;
use crate::error::TrainError;
use crate::learner::ToLearner;
use crate::replay::Transition;
use crate::reward::Reward;
use crate::run::{EnvParts, EvalMetrics, RunConfig, RunState, StepMetrics, mix};

/// Which policy versions are published and which one acts at each step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct PolicySchedule {
    /// Largest lag, in learning steps, of the acting policy behind the learner (>= 1).
    pub lag: u64,
    /// Env steps between evaluations (0: none); each evaluation step is published too,
    /// so evaluations run the exact weights of their step.
    pub eval_every: u64,
}

impl PolicySchedule {
    /// Whether the learner publishes version `v` (the weights after learning step `v - 1`).
    pub fn publishes(&self, v: u64) -> bool {
        v == 0 || v.is_multiple_of(self.lag.max(1)) || (self.eval_every > 0 && v.is_multiple_of(self.eval_every))
    }

    /// The version that acts at env step `t`: the newest published one `<= t - 1`.
    pub fn acting_version(&self, t: u64) -> u64 {
        if t == 0 {
            return 0;
        }
        let last = t - 1;
        let lag = self.lag.max(1);
        let by_lag = last - last % lag;
        let by_eval = if self.eval_every > 0 { last - last % self.eval_every } else { 0 };
        by_lag.max(by_eval)
    }
}

/// The acting policy: the online net of one version in ONNX Runtime, and the paper's
/// exploration rule.
#[derive(Debug)]
pub struct Policy {
    q: OrtQ,
    rule: ExplorationRule,
}

impl Policy {
    /// The policy of `snapshot`.
    pub fn new(snapshot: &PolicySnapshot, rule: ExplorationRule) -> Result<Self, TrainError> {
        Ok(Self { q: OrtQ::new(snapshot)?, rule })
    }

    /// The version acting.
    pub fn version(&self) -> u64 {
        self.q.version()
    }

    /// ε-greedy action with the paper's exploration rule. `coin_seed` seeds the coin flip
    /// (derived from the run seed and the step, so a resumed run flips the same coins).
    /// `None` only if every cell is masked.
    pub fn act(&mut self, hm: &Heightmap, epsilon: f64, coin_seed: u64) -> Result<Option<Selection>, TrainError> {
        let rule = self.rule;
        let q = self.q.q_maps(hm)?;
        Ok(Explorer::new(coin_seed, rule).select(q.view(), epsilon))
    }
}

/// The actor's end of the snapshot stream: versions arrive in increasing order and are
/// kept until no step needs them.
#[derive(Debug)]
pub struct PolicyFeed {
    rx: Receiver<PolicySnapshot>,
    pending: VecDeque<PolicySnapshot>,
}

impl PolicyFeed {
    /// A feed over `rx`, starting with the snapshots already known (e.g. from a checkpoint).
    pub fn new(rx: Receiver<PolicySnapshot>, known: impl IntoIterator<Item = PolicySnapshot>) -> Self {
        Self { rx, pending: known.into_iter().collect() }
    }

    /// Waits for version `v` and returns it; it stays in the feed.
    pub fn get(&mut self, v: u64) -> Result<PolicySnapshot, TrainError> {
        loop {
            if let Some(s) = self.pending.iter().find(|s| s.version == v) {
                return Ok(s.clone());
            }
            if self.pending.back().is_some_and(|s| s.version > v) {
                return Err(TrainError::Config(format!(
                    "policy version {v} was never published (the learner is at {})",
                    self.pending.back().map_or(0, |s| s.version)
                )));
            }
            let s = self.rx.recv().map_err(|_| TrainError::LearnerGone)?;
            self.pending.push_back(s);
        }
    }

    /// Forgets the versions older than `v` (acting versions never go back).
    pub fn release_before(&mut self, v: u64) {
        while self.pending.front().is_some_and(|s| s.version < v) {
            self.pending.pop_front();
        }
    }
}

/// The actor's part of a run: the environment, the episode in progress and the policy.
pub struct Actor<'a> {
    /// The run's configuration.
    pub cfg: &'a RunConfig,
    /// The training environment (episode in progress).
    pub env: &'a mut dyn GraspEnv,
    /// Makes a fresh environment for evaluations.
    pub make_env: &'a dyn Fn() -> Result<Box<dyn GraspEnv>, TrainError>,
    /// The reward.
    pub reward: &'a mut dyn Reward,
    /// Counters and the episode in progress.
    pub state: &'a mut RunState,
    /// Which version acts at each step.
    pub schedule: PolicySchedule,
    /// Snapshots from the learner.
    pub feed: PolicyFeed,
    /// Stop request (SIGINT/SIGTERM): checkpoint and end after the current step.
    pub stop: Option<&'a AtomicBool>,
}

impl Actor<'_> {
    /// Runs env steps until `end` (or a stop request), sending each to the learner.
    pub fn run(mut self, end: u64, tx: &Sender<ToLearner>) -> Result<(), TrainError> {
        let send = |m: ToLearner| tx.send(m).map_err(|_| TrainError::LearnerGone);
        let rule = self.cfg.dqn.exploration_rule();
        let size = self.cfg.geometry.heightmap_size;
        let (mut hm, mut next) = (Heightmap::new(size), Heightmap::new(size));
        let mut policy: Option<Policy> = None;
        // Whether `hm` already holds the observation of the state this step acts in (the
        // previous step's next-state render, when the episode went on): one render a step.
        let mut observed = false;
        let mut checkpointed = None;
        while self.state.step < end {
            if self.stop.is_some_and(|f| f.load(Ordering::Relaxed)) {
                if checkpointed != Some(self.state.step) {
                    send(ToLearner::Checkpoint(self.state.clone()))?;
                }
                tracing::warn!(step = self.state.step, "stop requested: checkpoint written, resume with --resume");
                break;
            }
            let step = self.state.step;
            let t0 = Instant::now();
            let mut parts = EnvParts::default();
            if !observed {
                self.env.observe(&mut hm)?;
                parts.add_observation(self.env.timings());
            }
            let t1 = Instant::now();
            let v = self.schedule.acting_version(step);
            let acting = match &mut policy {
                Some(p) if p.version() == v => p,
                slot => {
                    let p = slot.insert(Policy::new(&self.feed.get(v)?, rule)?);
                    self.feed.release_before(v);
                    p
                }
            };
            let t2 = Instant::now();
            let epsilon = self.cfg.epsilon.epsilon(step);
            let Some(sel) = acting.act(&hm, epsilon, mix(self.cfg.seed, step, 0))? else {
                return Err(TrainError::Env(format!("step {step}: every cell of the heightmap is masked")));
            };
            let t3 = Instant::now();
            parts.act_s = (t3 - t2).as_secs_f64();
            let result = self.env.step(&sel.action.action)?;
            parts.add_execution(self.env.timings());
            if result.done {
                next.clone_from(&hm);
            } else {
                self.env.observe(&mut next)?;
                parts.add_observation(self.env.timings());
            }
            let scored = self.reward.reward(&result.outcome, &hm, &sel.action.action)?;
            let reward = scored.reward;
            let line = StepMetrics {
                step,
                episode: self.state.episode,
                loss: None,
                reward,
                success: result.outcome.success,
                collision: result.outcome.collision,
                epsilon,
                lr: 0.0,
                explored: sel.mode != SelectionMode::Greedy,
                env_s: (t1 - t0).as_secs_f64() + t2.elapsed().as_secs_f64(),
                learn_s: 0.0,
                policy_version: v,
                wait_s: (t2 - t1).as_secs_f64(),
                parts,
                learn: LearnTimes::default(),
                done_at_s: 0.0,
                rm_score: scored.model_score,
                kl: None,
            };
            let transition = Transition {
                state: hm.clone(),
                action: sel.action.action,
                reward,
                next_state: next.clone(),
                done: result.done,
            };
            send(ToLearner::Step(Box::new((transition, line))))?;
            let a = sel.action.action;
            self.state.episode_actions.push((a.rotation, a.row, a.col));
            if result.done {
                self.state.episode += 1;
                self.state.episode_actions.clear();
                self.env.reset(mix(self.cfg.seed, self.state.episode, 2))?;
                observed = false;
            } else {
                std::mem::swap(&mut hm, &mut next);
                observed = true;
            }
            self.state.step += 1;
            if self.cfg.eval_every > 0 && self.state.step.is_multiple_of(self.cfg.eval_every) {
                let snapshot = self.feed.get(self.state.step)?;
                let e = evaluate(self.cfg, self.make_env, &mut Policy::new(&snapshot, rule)?, self.state.step)?;
                send(ToLearner::Eval(e))?;
            }
            if self.state.step.is_multiple_of(self.cfg.checkpoint_every) || self.state.step == self.cfg.steps {
                send(ToLearner::Checkpoint(self.state.clone()))?;
                checkpointed = Some(self.state.step);
            }
        }
        Ok(())
    }
}

/// Runs `cfg.eval_episodes` greedy episodes (seeds independent of training) with `policy`
/// in a fresh environment and returns the paper's metrics. An episode counts as complete
/// when the environment reports it done before its attempt limit with nothing left.
pub fn evaluate(
    cfg: &RunConfig,
    make_env: &dyn Fn() -> Result<Box<dyn GraspEnv>, TrainError>,
    policy: &mut Policy,
    step: u64,
) -> Result<EvalMetrics, TrainError> {
    let mut env = make_env()?;
    let mut hm = Heightmap::new(cfg.geometry.heightmap_size);
    let (mut attempts, mut successes, mut collisions, mut completed) = (0u64, 0u64, 0u64, 0u64);
    for k in 0..cfg.eval_episodes {
        env.reset(mix(cfg.seed, k, 3))?;
        let mut episode_attempts = 0u32;
        loop {
            env.observe(&mut hm)?;
            let Some(sel) = policy.act(&hm, 0.0, 0)? else { break };
            let r = env.step(&sel.action.action)?;
            episode_attempts += 1;
            attempts += 1;
            successes += u64::from(r.outcome.success);
            collisions += u64::from(r.outcome.collision);
            if r.done {
                completed += u64::from(env.is_cleared());
                break;
            }
            if episode_attempts >= cfg.rules.max_attempts {
                break;
            }
        }
    }
    let rate = |n: u64, d: u64| if d == 0 { 0.0 } else { n as f64 / d as f64 };
    Ok(EvalMetrics {
        step,
        episodes: cfg.eval_episodes,
        attempts,
        grasp_success_rate: rate(successes, attempts),
        completion_rate: rate(completed, cfg.eval_episodes),
        collision_rate: rate(collisions, attempts),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn acting_version_is_published_and_lags_by_one_to_lag_steps() {
        for (lag, eval_every) in [(1, 0), (4, 0), (4, 6), (3, 10)] {
            let s = PolicySchedule { lag, eval_every };
            assert_eq!(s.acting_version(0), 0);
            for t in 1..200 {
                let v = s.acting_version(t);
                assert!(s.publishes(v), "lag {lag}: version {v} of step {t} is published");
                assert!(v < t && t - v <= lag, "lag {lag}: step {t} acts with {v}");
                // The newest such: nothing published in between.
                assert!(((v + 1)..t).all(|u| !s.publishes(u)), "lag {lag}, step {t}");
            }
            if eval_every > 0 {
                assert!(s.publishes(eval_every) && s.acting_version(eval_every + 1) == eval_every);
            }
        }
    }

    #[test]
    fn feed_returns_exact_versions_in_order() {
        let (tx, rx) = crossbeam_channel::unbounded();
        let snap = |v| PolicySnapshot { version: v, onnx: std::sync::Arc::from(vec![v as u8]) };
        let mut feed = PolicyFeed::new(rx, [snap(0)]);
        assert_eq!(feed.get(0).unwrap().version, 0);
        for v in [4, 8] {
            tx.send(snap(v)).unwrap();
        }
        assert_eq!(feed.get(8).unwrap().version, 8);
        assert_eq!(feed.get(4).unwrap().onnx[0], 4, "an evaluation's newer version does not drop the acting one");
        feed.release_before(8);
        assert!(feed.get(4).is_err() && feed.get(6).is_err(), "released or never published versions are errors");
        drop(tx);
        assert!(matches!(feed.get(12), Err(TrainError::LearnerGone)));
    }
}
