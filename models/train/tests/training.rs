//! End-to-end training on the synthetic scene: the loss decreases, resume is exact, and
//! the run directory holds what the docs promise.

mod common;

use common::metrics;
use hpsg_train::net::flat_params;
use hpsg_train::run::{StepMetrics, Trainer, load_net};

#[test]
fn short_run_logs_finite_losses_and_writes_its_files() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = common::tiny_config(48, 5);
    cfg.checkpoint_every = 1000;
    let mut t = Trainer::create(cfg, dir.path()).unwrap();
    let s = t.run(None).unwrap();
    assert_eq!(s.steps_done, 48);
    let m = metrics(dir.path());
    let losses: Vec<f32> = m.iter().filter_map(|m| m.loss).collect();
    assert!(losses.len() >= 40 && losses.iter().all(|l| l.is_finite()));
    // The actor acted with the published versions, at most `policy_lag` steps behind.
    let lag = t.config().policy_lag;
    assert!(m.iter().all(|m| m.step == 0 || (m.policy_version < m.step && m.step - m.policy_version <= lag)));
    assert!(m.iter().any(|m| m.policy_version > 0));
    // The final checkpoint exists (the run's last step always checkpoints).
    assert!(dir.path().join("checkpoints/step-00000048/online.bpk").exists());
    assert!(dir.path().join("checkpoints/step-00000048/acting.onnx").exists());
    assert!(std::fs::read(dir.path().join("curves.png")).unwrap().starts_with(b"\x89PNG"));
}

#[test]
fn learning_steps_fit_a_fixed_minibatch() {
    use hpsg_calib::heightmap::Heightmap;
    use hpsg_train::dqn::{Agent, DqnConfig, Geometry};
    use hpsg_train::env::{EpisodeRules, GraspEnv, SyntheticBlocks};
    use hpsg_train::replay::{ReplayBuffer, Transition};
    let cfg = common::tiny_config(1, 1);
    // The target net stays fixed: the TD targets are constants the online net can fit.
    let dqn = DqnConfig { target_update: 1000, ..cfg.dqn.clone() };
    let mut agent = Agent::new(cfg.net.clone(), dqn, Geometry::CELL, 2).unwrap();
    let mut env = SyntheticBlocks::new(224, 6, EpisodeRules::default()).unwrap();
    env.reset(4).unwrap();
    let mut replay = ReplayBuffer::in_memory(8);
    let mut hm = Heightmap::new(224);
    for k in 0..4 {
        env.observe(&mut hm).unwrap();
        let action = hpsg_models::select::GraspAction { rotation: k, row: 40 + 30 * k, col: 100 };
        replay
            .push(Transition {
                state: hm.clone(),
                action,
                reward: [1.0, 0.0, 1.0, 0.0][k],
                next_state: hm.clone(),
                done: true,
            })
            .unwrap();
    }
    let idx = [0, 1, 2, 3];
    let first = agent.learn(&replay, &idx, 1e-3).unwrap().0.loss;
    let mut last = first;
    for _ in 0..40 {
        last = agent.learn(&replay, &idx, 1e-3).unwrap().0.loss;
    }
    assert!(last < 0.5 * first, "40 steps on one minibatch: loss {first} -> {last}");
}

#[test]
fn a_stop_request_checkpoints_the_current_step_and_resume_finishes_the_run() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = common::tiny_config(10, 3);
    let mut t = Trainer::create(cfg, dir.path()).unwrap();
    assert_eq!(t.run(Some(5)).unwrap().steps_done, 5);
    // A stop requested between steps 5 and 6 (as the SIGINT handler does): the run stops
    // at once and leaves a checkpoint at step 5, although 5 is no checkpoint step.
    let flag = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(true));
    t.stop = Some(flag);
    let s = t.run(None).unwrap();
    assert_eq!((s.steps_done, s.session_steps), (5, 0));
    assert!(s.last_checkpoint.unwrap().ends_with("step-00000005"));
    drop(t);
    let mut resumed = Trainer::resume(dir.path()).unwrap();
    assert_eq!(resumed.state().step, 5, "nothing is redone");
    assert_eq!(resumed.run(None).unwrap().steps_done, 10);
    assert_eq!(metrics(dir.path()).len(), 10);
}

#[test]
fn resume_gives_the_same_checkpoint_as_an_uninterrupted_run() {
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let cfg = common::tiny_config(12, 9);
    Trainer::create(cfg.clone(), a.path()).unwrap().run(None).unwrap();

    // Interrupted after 6 steps: the checkpoint at 4 survives, steps 4 and 5 are redone.
    let mut first = Trainer::create(cfg.clone(), b.path()).unwrap();
    assert_eq!(first.run(Some(6)).unwrap().steps_done, 6);
    drop(first);
    let mut resumed = Trainer::resume(b.path()).unwrap();
    assert_eq!(resumed.state().step, 4);
    resumed.run(None).unwrap();

    let strip = |v: Vec<StepMetrics>| -> Vec<_> {
        v.into_iter().map(|m| (m.step, m.episode, m.loss, m.reward, m.success, m.epsilon, m.lr, m.explored)).collect()
    };
    let (ma, mb) = (strip(metrics(a.path())), strip(metrics(b.path())));
    for (x, y) in ma.iter().zip(&mb) {
        assert_eq!(x, y, "metrics diverge");
    }
    assert_eq!(ma.len(), mb.len());
    let evals = |d: &std::path::Path| std::fs::read_to_string(d.join("eval.jsonl")).unwrap();
    assert_eq!(evals(a.path()), evals(b.path()), "evaluations differ");
    assert_eq!(evals(a.path()).lines().count(), 2, "evaluations at steps 6 and 12");
    let ck = "checkpoints/step-00000012";
    // The acting policy's weights (a trace names its intermediate tensors on from the
    // process's previous traces, so the bytes of two traces differ in those names).
    let weights = |d: &std::path::Path| {
        let m = hpsg_models::onnx::decode(&std::fs::read(d.join(ck).join("acting.onnx")).unwrap()).unwrap();
        let mut w: Vec<(String, Vec<u8>)> = m
            .graph
            .unwrap()
            .initializer
            .into_iter()
            .map(|t| (t.name().to_owned(), t.raw_data.unwrap_or_default()))
            .collect();
        w.sort();
        w
    };
    assert!(weights(a.path()) == weights(b.path()), "acting policy weights differ");
    let state = |d: &std::path::Path| std::fs::read(d.join(ck).join("state.json")).unwrap();
    assert!(state(a.path()) == state(b.path()), "state.json differs");
    // The resumed run rewrote the ring slots of steps 4 and 5 with the same transitions.
    let ring = |d: &std::path::Path| std::fs::read(d.join(hpsg_train::run::REPLAY_RING)).unwrap();
    assert!(ring(a.path()) == ring(b.path()), "replay rings differ");
    let dev = burn::tensor::Device::flex();
    for f in ["online.bpk", "target.bpk"] {
        let na = load_net(&cfg.net, &a.path().join(ck).join(f), &dev).unwrap();
        let nb = load_net(&cfg.net, &b.path().join(ck).join(f), &dev).unwrap();
        assert!(flat_params(&na) == flat_params(&nb), "{f} weights differ");
    }
}

#[test]
fn every_reward_trains_and_bad_configs_are_refused() {
    use hpsg_train::reward::RewardKind;
    for reward in RewardKind::ALL.into_iter().filter(|k| !k.needs_reward_model()) {
        let dir = tempfile::tempdir().unwrap();
        let mut cfg = common::tiny_config(6, 1);
        cfg.reward = reward;
        Trainer::create(cfg, dir.path()).unwrap().run(None).unwrap();
    }
    // A reward-model reward without a model, and a regulariser without a fine-tuning start.
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = common::tiny_config(6, 1);
    cfg.reward = RewardKind::Wsr;
    let err = Trainer::create(cfg, dir.path()).unwrap_err().to_string();
    assert!(err.contains("needs a reward model"), "{err}");
    let mut cfg = common::tiny_config(6, 1);
    cfg.dqn.kl_beta = 0.01;
    assert!(Trainer::create(cfg, dir.path()).is_err());
    let cfg = common::tiny_config(2, 1);
    Trainer::create(cfg.clone(), dir.path()).unwrap();
    assert!(Trainer::create(cfg, dir.path()).is_err(), "refuses to overwrite a run");
    assert!(Trainer::resume(&dir.path().join("missing")).is_err());
}
