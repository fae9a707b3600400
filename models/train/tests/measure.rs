//! Timings for the report (ignored by default; run with
//! `cargo test -p hpsg-train --test measure -- --ignored --nocapture`).

use std::time::Instant;

use hpsg_calib::heightmap::Heightmap;
use hpsg_train::dqn::{Agent, DqnConfig, Geometry};
use hpsg_train::env::{EpisodeRules, GraspEnv, SyntheticBlocks};
use hpsg_train::net::QNetConfig;
use hpsg_train::replay::{ReplayBuffer, Transition};

#[test]
#[ignore = "timing, not a check"]
fn train_step_and_env_step_times() {
    let width: usize = std::env::var("HPSG_WIDTH").ok().and_then(|w| w.parse().ok()).unwrap_or(8);
    let batch: usize = std::env::var("HPSG_BATCH").ok().and_then(|w| w.parse().ok()).unwrap_or(8);
    let net = QNetConfig { base_width: width, ..QNetConfig::default() };
    let mut agent =
        Agent::new(net.clone(), DqnConfig { batch_size: batch, ..DqnConfig::default() }, Geometry::CELL, 1).unwrap();
    let mut env = SyntheticBlocks::new(224, 10, EpisodeRules::default()).unwrap();
    env.reset(1).unwrap();
    let mut hm = Heightmap::new(224);
    let mut replay = ReplayBuffer::new(64);
    let mut act_s = Vec::new();
    for i in 0..batch.max(4) {
        env.observe(&mut hm).unwrap();
        let t = Instant::now();
        let sel = agent.act(&hm, 0.5, i as u64).unwrap().unwrap();
        act_s.push(t.elapsed().as_secs_f64());
        let r = env.step(&sel.action.action).unwrap();
        let mut next = Heightmap::new(224);
        env.observe(&mut next).unwrap();
        replay.push(Transition {
            state: hm.clone(),
            action: sel.action.action,
            reward: 0.0,
            next_state: next,
            done: r.done,
        });
        if r.done {
            env.reset(i as u64 + 10).unwrap();
        }
    }
    let idx: Vec<usize> = (0..batch).map(|i| i % replay.len()).collect();
    let mut learn_s = Vec::new();
    for _ in 0..3 {
        let t = Instant::now();
        agent.learn(&replay, &idx, 5e-5).unwrap();
        learn_s.push(t.elapsed().as_secs_f64());
    }
    let med = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let params: usize = hpsg_train::net::flat_params(agent.online()).len();
    eprintln!(
        "width {width} ({params} params), batch {batch}: act (8 rotations, 320^2) median {:.3} s; learn step median {:.3} s",
        med(&mut act_s),
        med(&mut learn_s)
    );
}
