//! Training mode ([`AttemptExecution::Training`]) against the full primitive: the same grasps
//! from the same snapshot, far less simulated time, the same verdict where the outcome is
//! clear. (The agreement over many grasps is measured by the `fast_primitive_agreement`
//! example.)

use hpsg_hal::devices::GraspPhase;
use hpsg_sim::prelude::*;
use hpsg_sim::{BlockShape, ObjectSpec};

const IDENTITY: [f64; 4] = [1.0, 0.0, 0.0, 0.0];

fn calibration() -> hpsg_calib::Calibration {
    hpsg_calib::Calibration::from_file(concat!(env!("CARGO_MANIFEST_DIR"), "/../calib/cells/sim.toml")).unwrap()
}

fn env(execution: AttemptExecution) -> SimEnv {
    SimEnv::new(EnvConfig { execution, ..EnvConfig::default() }).unwrap()
}

fn cube() -> ObjectSpec {
    ObjectSpec::block(0, BlockShape::Cube, [0.04; 3])
}

fn at_home(env: &SimEnv) -> bool {
    let q = env.cell().arm().state().unwrap().joints;
    (0..6).all(|j| (q[j] - hpsg_sim::HOME_JOINTS[j]).abs() < 0.01)
}

/// Run `grasps` on the scene set up by `scene` in both modes, each from a snapshot taken
/// right after the set-up; returns (full, training) per grasp.
fn both_ways(
    scene: impl Fn(&mut SimEnv),
    grasps: &[Option<GraspCommand>],
    full: &mut SimEnv,
    training: &mut SimEnv,
) -> Vec<(SimAttempt, SimAttempt)> {
    let cal = calibration();
    scene(full);
    scene(training);
    let (snap_full, snap_training) = (full.snapshot(), training.snapshot());
    grasps
        .iter()
        .map(|g| {
            full.restore(&snap_full).unwrap();
            training.restore(&snap_training).unwrap();
            let g = g.or_else(|| full.oracle_grasp()).expect("an object to grasp");
            let a = full.execute_pose(&g, &cal).unwrap();
            let b = training.execute_pose(&g, &cal).unwrap();
            assert!(at_home(full) && at_home(training), "both end at home");
            (a, b)
        })
        .collect()
}

#[test]
fn full_is_the_default_and_training_is_chosen_by_config() {
    assert_eq!(EnvConfig::default().execution, AttemptExecution::Full);
    let config: EnvConfig = serde_json::from_str(r#"{"execution": "training"}"#).unwrap();
    assert_eq!(config.execution, AttemptExecution::Training);
    let config: EnvConfig = serde_json::from_str("{}").unwrap();
    assert_eq!(config.execution, AttemptExecution::Full);
}

#[test]
fn training_mode_gives_the_full_verdicts_in_less_than_half_the_simulated_time() {
    let mut full = env(AttemptExecution::Full);
    let mut training = env(AttemptExecution::Training);
    let mut pairs = Vec::new();

    // One isolated cube: the oracle grasp (a clear success), the table next to it (a clear
    // miss), a finger onto the cube's top (a clear collision).
    let isolated = |e: &mut SimEnv| e.reset_with(vec![cube()], &[([0.5, 0.05, 0.02], IDENTITY)]).unwrap();
    let cases = [None, GraspCommand::new(0.62, -0.1, 0.02, 0.0).ok(), GraspCommand::new(0.54, 0.05, 0.02, 0.0).ok()];
    let isolated_pairs = both_ways(isolated, &cases, &mut full, &mut training);
    let expected = [(true, false, true), (false, false, false), (false, true, true)];
    for ((a, b), (success, collision, changed)) in isolated_pairs.iter().zip(expected) {
        for (mode, x) in [("full", a), ("training", b)] {
            let r = &x.record;
            assert_eq!((r.success, r.collision), (success, collision), "{mode}: {x:#?}");
            if !collision {
                assert_eq!(r.scene_changed, Some(changed), "{mode}: {x:#?}");
            }
        }
        assert_eq!((&a.carried, &a.lost, a.objects_remaining), (&b.carried, &b.lost, b.objects_remaining));
        assert_eq!(a.episode, b.episode);
    }
    let (success_full, success_training) = &isolated_pairs[0];
    assert_eq!(success_full.carried, vec!["obj0".to_string()]);
    assert_eq!(success_training.objects_remaining, 0);
    assert_eq!(success_training.episode, EpisodeStatus::Cleared);
    // Full mode is the whole primitive: it approaches, carries and returns by its own motion.
    let d = &success_full.record.report.durations;
    for phase in [GraspPhase::Approach, GraspPhase::Carry, GraspPhase::Return] {
        assert!(d.get(phase) > 0.5, "full mode {phase}: {d:?}");
    }
    assert!(success_full.record.report.device_success());
    // Training mode skips the transit moves and the opening, carries half-way.
    let d = &success_training.record.report.durations;
    for phase in [GraspPhase::Approach, GraspPhase::Release, GraspPhase::Return] {
        assert!(d.get(phase) < 0.05, "training mode {phase}: {d:?}");
    }
    let carry = success_full.record.report.durations.get(GraspPhase::Carry);
    assert!(d.get(GraspPhase::Carry) > 0.3 && d.get(GraspPhase::Carry) < carry, "{d:?}");
    assert!(d.get(GraspPhase::Descend) < success_full.record.report.durations.get(GraspPhase::Descend));
    pairs.extend(isolated_pairs);

    // A cluttered blocks10 scene: the oracle grasp and a few grasps next to blocks (their
    // outcomes may be marginal, only the time is compared).
    let mut source = env(AttemptExecution::Full);
    source.reset(3).unwrap();
    let (specs, poses) = source.scene_for_reset();
    let clutter = |e: &mut SimEnv| e.reset_with(specs.clone(), &poses).unwrap();
    let near = |k: usize, dx: f64, yaw: f64| {
        let p = poses[k].0;
        GraspCommand::new(p[0] + dx, p[1], (p[2] - 0.005).max(0.012), yaw).ok()
    };
    let cases = [None, near(0, 0.0, 0.0), near(1, 0.02, 0.8), near(2, -0.01, 1.6)];
    pairs.extend(both_ways(clutter, &cases, &mut full, &mut training));

    let sim = |f: fn(&(SimAttempt, SimAttempt)) -> f64| pairs.iter().map(f).sum::<f64>();
    let (sim_full, sim_training) = (sim(|p| p.0.sim_time_s), sim(|p| p.1.sim_time_s));
    println!("{} grasps: training {sim_training:.2} s vs full {sim_full:.2} s simulated", pairs.len());
    assert!(
        sim_training < 0.5 * sim_full,
        "{} grasps: training {sim_training:.2} s vs full {sim_full:.2} s",
        pairs.len()
    );
    for (a, b) in &pairs {
        assert!(b.sim_time_s < 0.6 * a.sim_time_s, "per attempt: {} vs {}", b.sim_time_s, a.sim_time_s);
    }
}

#[test]
fn training_mode_works_on_the_mocap_drive() {
    let mut config = EnvConfig { execution: AttemptExecution::Training, ..EnvConfig::default() };
    config.cell.scene.drive = hpsg_sim::DriveMode::Mocap;
    let mut env = SimEnv::new(config).unwrap();
    let cal = calibration();
    for (x, success, collision) in [(0.5, true, false), (0.54, false, true), (0.62, false, false)] {
        env.reset_with(vec![cube()], &[([0.5, 0.0, 0.02], IDENTITY)]).unwrap();
        let a = env.execute_pose(&GraspCommand::new(x, 0.0, 0.02, 0.0).unwrap(), &cal).unwrap();
        assert_eq!((a.record.success, a.record.collision), (success, collision), "x = {x}: {a:#?}");
        assert!(at_home(&env));
    }
}
