//! Measures how well the training primitive ([`AttemptExecution::Training`]) reproduces the
//! full primitive's ground truth: a fixed set of grasps (seeded blocks10 scenes, re-created
//! identically in every environment; per scene the scripted oracle grasp plus random grasps
//! near objects), each executed from the same snapshot in Full mode, in Training mode, and in
//! Training mode on the mocap drive. The noise floor is Full mode against itself with the
//! grasp moved by 0.5 mm: marginal grasps are chaotic, so no shortcut can agree more often.
//!
//! Prints per-verdict agreement with Full mode (success, collision, scene change, all three),
//! the success and collision rates, and simulated and wall time per attempt (median, mean) of
//! each mode; writes the same as JSON to `out.json` if given.
//!
//! `cargo run --release -p hpsg-sim --example fast_primitive_agreement -- [grasps=200] [out.json]`

use hpsg_hal::devices::GraspPhase;
use hpsg_sim::prelude::*;
use hpsg_sim::scene::DriveMode;
use rand::SeedableRng;

#[path = "common/grasps.rs"]
mod grasps;
use serde_json::json;

fn env(execution: AttemptExecution, drive: DriveMode) -> Result<SimEnv, SimError> {
    let mut config = EnvConfig { execution, ..EnvConfig::default() };
    config.cell.scene.drive = drive;
    SimEnv::new(config)
}

/// The verdicts the learner uses.
fn verdicts(a: &SimAttempt) -> (bool, bool, bool) {
    (a.record.success, a.record.collision, a.record.scene_changed == Some(true))
}

/// One way of executing the grasps, compared with Full mode.
struct Mode {
    name: &'static str,
    env: SimEnv,
    snapshot: Option<hpsg_sim::EnvSnapshot>,
    /// Grasp moved by this much in x (the noise floor).
    dx: f64,
    same: [u32; 4],
    /// Same objects carried, lost and remaining.
    same_objects: u32,
    successes: u32,
    collisions: u32,
    changes: u32,
    sim_s: Vec<f64>,
    wall_s: Vec<f64>,
    /// Sum of the primitive's phase durations (device clock), per phase.
    phases: [f64; 9],
}

impl Mode {
    fn new(name: &'static str, env: SimEnv, dx: f64) -> Self {
        Self {
            name,
            env,
            snapshot: None,
            dx,
            same: [0; 4],
            same_objects: 0,
            successes: 0,
            collisions: 0,
            changes: 0,
            sim_s: Vec::new(),
            wall_s: Vec::new(),
            phases: [0.0; 9],
        }
    }

    /// The grasp as this mode executes it (moved by `dx`), or `None` where it is unplannable.
    fn plan(&self, cmd: &GraspCommand, cal: &hpsg_calib::Calibration) -> Option<GraspPlan> {
        let primitive = self.env.config().primitive;
        let cmd = GraspCommand { x: cmd.x + self.dx, ..*cmd };
        hpsg_calib::grasp::plan_pose(cal, &cmd, &primitive.home, &primitive).ok()
    }

    fn run(&mut self, plan: &GraspPlan, cal: &hpsg_calib::Calibration) -> Result<SimAttempt, SimError> {
        if let Some(s) = &self.snapshot {
            self.env.restore(s)?;
        }
        let a = self.env.execute_grasp(plan, &hpsg_calib::guard::MotionGuard::for_calibration(cal))?;
        let (s, c, ch) = verdicts(&a);
        self.successes += s as u32;
        self.collisions += c as u32;
        self.changes += ch as u32;
        self.sim_s.push(a.sim_time_s);
        self.wall_s.push(a.wall_time_s);
        for (sum, d) in self.phases.iter_mut().zip(a.record.report.durations.0) {
            *sum += d;
        }
        Ok(a)
    }

    fn compare(&mut self, full: &SimAttempt, other: &SimAttempt) {
        let (a, b) = (verdicts(full), verdicts(other));
        self.same[0] += (a.0 == b.0) as u32;
        self.same[1] += (a.1 == b.1) as u32;
        self.same[2] += (a.2 == b.2) as u32;
        self.same[3] += (a == b) as u32;
        self.same_objects += (full.carried == other.carried
            && full.lost == other.lost
            && full.objects_remaining == other.objects_remaining) as u32;
    }
}

fn median(v: &[f64]) -> f64 {
    let mut v = v.to_vec();
    v.sort_by(f64::total_cmp);
    match v.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => v[n / 2],
        n => 0.5 * (v[n / 2 - 1] + v[n / 2]),
    }
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let cal = hpsg_calib::Calibration::from_file(concat!(env!("CARGO_MANIFEST_DIR"), "/../calib/cells/sim.toml"))?;
    let args: Vec<String> = std::env::args().skip(1).collect();
    let grasps = args.iter().find_map(|a| a.parse::<usize>().ok()).unwrap_or(200);
    let out = args.iter().find(|a| a.parse::<usize>().is_err()).map(std::path::PathBuf::from);
    let per_scene = 4;

    let mut source = env(AttemptExecution::Full, DriveMode::Arm)?;
    let mut full = Mode::new("full", env(AttemptExecution::Full, DriveMode::Arm)?, 0.0);
    let mut others = vec![
        Mode::new("training", env(AttemptExecution::Training, DriveMode::Arm)?, 0.0),
        Mode::new("training_mocap", env(AttemptExecution::Training, DriveMode::Mocap)?, 0.0),
        Mode::new("noise_floor_full_0.5mm", env(AttemptExecution::Full, DriveMode::Arm)?, 0.0005),
    ];
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(99);
    let (mut n, mut seed) = (0usize, 0u64);
    let mut carry_losses = 0;
    let mut differences = Vec::new();
    while n < grasps {
        source.reset(seed)?;
        let (specs, poses) = source.scene_for_reset();
        for m in std::iter::once(&mut full).chain(others.iter_mut()) {
            m.env.reset_with(specs.clone(), &poses)?;
            m.snapshot = Some(m.env.snapshot());
        }
        for k in 0..per_scene {
            if n >= grasps {
                break;
            }
            let Some(cmd) = grasps::scene_grasp(&full.env, &poses, k, &mut rng)? else { continue };
            // Grasps the planner refuses (here or 0.5 mm away) are left out.
            let Some(plan) = full.plan(&cmd, &cal) else { continue };
            let Some(plans) = others.iter().map(|m| m.plan(&cmd, &cal)).collect::<Option<Vec<_>>>() else {
                continue;
            };
            let a = full.run(&plan, &cal)?;
            carry_losses += (a.record.report.object_detected_after_lift && !a.record.success) as u32;
            for (m, plan) in others.iter_mut().zip(&plans) {
                let b = m.run(plan, &cal)?;
                m.compare(&a, &b);
                if m.dx == 0.0 && (verdicts(&a) != verdicts(&b) || a.lost != b.lost || a.carried != b.carried) {
                    let side = |name: &str, x: &SimAttempt| {
                        format!(
                            "{name} s{} c{} ch{} lifted {} carried {:?} lost {:?}",
                            x.record.success as u8,
                            x.record.collision as u8,
                            verdicts(x).2 as u8,
                            x.record.report.object_detected_after_lift as u8,
                            x.carried,
                            x.lost,
                        )
                    };
                    let line = format!(
                        "{} differs: seed {seed} grasp {k} ({:.3}, {:.3}, {:.3}, {:.0} deg): {} | {}",
                        m.name,
                        cmd.x,
                        cmd.y,
                        cmd.z,
                        cmd.yaw.to_degrees(),
                        side("full", &a),
                        side(m.name, &b),
                    );
                    println!("{line}");
                    differences.push(line);
                }
            }
            n += 1;
        }
        seed += 1;
    }

    let pct = |v: u32| 100.0 * v as f64 / n as f64;
    println!(
        "{n} grasps on {seed} blocks10 scenes; full-mode grasps that lost the object after the lift: {carry_losses}"
    );
    let timing = |m: &Mode| {
        json!({
            "success_rate": pct(m.successes) / 100.0,
            "collision_rate": pct(m.collisions) / 100.0,
            "scene_change_rate": pct(m.changes) / 100.0,
            "sim_time_s": { "median": median(&m.sim_s), "mean": mean(&m.sim_s) },
            "wall_time_s": { "median": median(&m.wall_s), "mean": mean(&m.wall_s) },
            "mean_phase_s": GraspPhase::ALL
                .iter()
                .map(|&p| (p.name().to_string(), json!(m.phases[p as usize] / n as f64)))
                .collect::<serde_json::Map<_, _>>(),
        })
    };
    let line = |m: &Mode| {
        println!(
            "{:<24} success {:5.1} %  collision {:5.1} %  scene change {:5.1} %  sim {:.2}/{:.2} s  wall {:.1}/{:.1} ms \
             (median/mean per attempt)",
            m.name,
            pct(m.successes),
            pct(m.collisions),
            pct(m.changes),
            median(&m.sim_s),
            mean(&m.sim_s),
            1e3 * median(&m.wall_s),
            1e3 * mean(&m.wall_s),
        );
        let phases: Vec<String> =
            GraspPhase::ALL.iter().map(|&p| format!("{} {:.2}", p, m.phases[p as usize] / n as f64)).collect();
        println!("{:<24} mean phase s: {}", "", phases.join(", "));
    };
    line(&full);
    for m in &others {
        line(m);
    }
    let mut modes = serde_json::Map::new();
    modes.insert(full.name.into(), timing(&full));
    for m in &others {
        println!(
            "agreement with full, {:<24}: success {:5.1} %  collision {:5.1} %  scene change {:5.1} %  all three {:5.1} %  \
             (same objects carried/lost {:5.1} %)",
            m.name,
            pct(m.same[0]),
            pct(m.same[1]),
            pct(m.same[2]),
            pct(m.same[3]),
            pct(m.same_objects)
        );
        let mut t = timing(m);
        t["agreement_with_full"] = json!({
            "success": pct(m.same[0]) / 100.0,
            "collision": pct(m.same[1]) / 100.0,
            "scene_changed": pct(m.same[2]) / 100.0,
            "all_three": pct(m.same[3]) / 100.0,
            "same_objects_carried_lost_remaining": pct(m.same_objects) / 100.0,
        });
        modes.insert(m.name.into(), t);
    }
    let (full_wall, training_wall) = (mean(&full.wall_s), mean(&others[0].wall_s));
    println!(
        "speed-up of training over full: {:.1}x wall, {:.1}x sim (means)",
        full_wall / training_wall,
        mean(&full.sim_s) / mean(&others[0].sim_s)
    );
    if let Some(path) = out {
        let report = json!({
            "example": "fast_primitive_agreement",
            "scenario": "blocks10",
            "grasps": n,
            "scenes": seed,
            "grasps_per_scene": per_scene,
            "training_carry_fraction": hpsg_sim::env::TRAINING_CARRY_FRACTION,
            "training_descent_clearance_m": hpsg_sim::env::TRAINING_DESCENT_CLEARANCE_M,
            "full_grasps_lost_after_lift": carry_losses,
            "modes": modes,
            "differences": differences,
        });
        std::fs::write(&path, serde_json::to_string_pretty(&report)? + "\n")?;
        println!("wrote {}", path.display());
    }
    Ok(())
}
