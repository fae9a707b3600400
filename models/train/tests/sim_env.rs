//! The MuJoCo cell behind the training trait: real rendering, the frame contract, the
//! calibration's heightmap, the grasp planner and the grasp primitive on the simulated arm.

use std::path::{Path, PathBuf};

use hpsg_calib::config::Calibration;
use hpsg_calib::grasp::yaw_to_rotation;
use hpsg_calib::heightmap::Heightmap;
use hpsg_models::select::GraspAction;
use hpsg_sim::env::AttemptExecution;
use hpsg_train::env::{EpisodeRules, GraspEnv};
use hpsg_train::sim_env::SimGraspEnv;

fn calibration_path() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../calib/cells/sim.toml")
}

/// The heightmap action over the object the twin's scripted oracle would pick.
fn oracle_action(env: &mut SimGraspEnv, cal: &Calibration) -> GraspAction {
    let g = env.sim().oracle_grasp().expect("objects on the table");
    let (row, col) = cal.workspace().cell_of(g.x, g.y).expect("oracle grasp inside the workspace");
    GraspAction { rotation: yaw_to_rotation(g.yaw), row, col }
}

#[test]
fn oracle_actions_succeed_refused_actions_change_nothing_and_replays_are_identical() {
    let cal = Calibration::from_file(calibration_path()).unwrap();
    let rules = EpisodeRules { max_attempts: 30, stuck_after: 3 };
    let mut env = SimGraspEnv::new("blocks4", &calibration_path(), rules, AttemptExecution::Full).unwrap();
    assert_eq!(env.heightmap_size(), 224);
    env.reset(5).unwrap();
    let mut hm = Heightmap::new(224);
    assert!(env.step(&GraspAction { rotation: 0, row: 0, col: 0 }).is_err(), "step needs an observation");

    let mut outcomes = Vec::new();
    let mut actions = Vec::new();
    for _ in 0..2 {
        env.observe(&mut hm).unwrap();
        let tall = hm.height.iter().filter(|&&h| h > 0.01).count();
        assert!(tall > 100, "blocks are in the heightmap ({tall} cells above 1 cm)");
        let a = oracle_action(&mut env, &cal);
        let r = env.step(&a).unwrap();
        assert!(r.outcome.distance_m.unwrap() < 0.02, "the oracle aims at an object centre: {r:?}");
        actions.push(a);
        outcomes.push(r);
    }
    assert!(outcomes.iter().any(|r| r.outcome.success), "the oracle grasps something: {outcomes:?}");
    assert_eq!(env.counters.executed, 2);

    // An action the planner refuses (there is no rotation bin 9) is not executed.
    env.observe(&mut hm).unwrap();
    let refused = GraspAction { rotation: 9, row: 10, col: 10 };
    let r = env.step(&refused).unwrap();
    assert!(!r.outcome.success && !r.outcome.scene_changed && !r.outcome.collision, "{r:?}");
    assert_eq!(env.counters.refused, 1);
    assert_eq!(env.counters.executed, 2, "a refused grasp is not executed");
    actions.push(refused);
    outcomes.push(r);

    // Determinism: a second instance replaying the same seed and actions sees the same
    // outcomes (resume depends on it).
    let mut again = SimGraspEnv::new("blocks4", &calibration_path(), rules, AttemptExecution::Full).unwrap();
    again.reset(5).unwrap();
    for (a, expected) in actions.iter().zip(&outcomes) {
        again.observe(&mut hm).unwrap();
        assert_eq!(again.step(a).unwrap(), *expected);
    }
    assert!(SimGraspEnv::new("blocks99", &calibration_path(), rules, AttemptExecution::Full).is_err());
    assert!(SimGraspEnv::new("blocks4", Path::new("/nonexistent.toml"), rules, AttemptExecution::Full).is_err());
}

/// Resume in the MuJoCo cell: a checkpoint in the middle of an episode is continued by
/// replaying the episode's grasps (each on a fresh observation), and the run goes on as
/// the uninterrupted one did.
#[test]
fn a_run_in_the_mujoco_cell_resumes_mid_episode_like_an_uninterrupted_run() {
    use hpsg_train::run::{EnvSpec, RunConfig, StepMetrics, Trainer};
    let mut cfg = RunConfig::paper("sim-resume", hpsg_train::reward::RewardKind::Binary, 4, 5);
    cfg.net.base_width = 2;
    cfg.env = EnvSpec::Sim {
        scenario: "blocks4".into(),
        calibration: calibration_path(),
        execution: AttemptExecution::Training,
    };
    cfg.checkpoint_every = 2;
    cfg.replay_capacity = 8;
    cfg.dqn.batch_size = 2;
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    Trainer::create(cfg.clone(), a.path()).unwrap().run(None).unwrap();
    Trainer::create(cfg, b.path()).unwrap().run(Some(3)).unwrap();
    let mut resumed = Trainer::resume(b.path()).unwrap();
    assert_eq!(resumed.state().step, 2);
    assert_eq!(resumed.state().episode_actions.len(), 2, "the checkpoint is mid-episode");
    resumed.run(None).unwrap();
    let metrics = |d: &Path| -> Vec<_> {
        std::fs::read_to_string(d.join("metrics.jsonl"))
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str::<StepMetrics>(l).unwrap())
            .map(|m| (m.step, m.episode, m.loss, m.reward, m.success, m.collision, m.explored))
            .collect()
    };
    assert_eq!(metrics(a.path()), metrics(b.path()));
}
