//! Audit of the twin's 2F-85 object flag against the simulator's ground truth, headless,
//! without the controller: a fixed, seeded set of grasps (the scripted oracle's grasps on
//! `blocks10` scenes plus perturbed ones — off-centre, rotated, higher, on a block's edge —,
//! policy-like grasps near random objects, and grasps on two touching blocks) is run through `SimEnv::execute_grasp`, and it counts
//!
//! * close timeouts (`gripper did not finish ... during close`), slow closes (the stop
//!   took long to detect), other faults;
//! * attempts whose device verdict (`GraspReport::device_success`: `gOBJ = 2` at the
//!   drop-off, no fault) differs from the ground truth (`GraspAttemptRecord::success`).
//!
//! Every timeout and disagreement is replayed from a snapshot with an observer that prints
//! what each side saw at each phase (flag, finger position, finger contacts and their
//! forces, object heights).
//!
//! `cargo run -p hpsg-sim --example gripper_audit -- [seeds=10] [rounds=3] [pairs=24] [policy=4] [--quiet]`
//!
//! The same arguments give the same grasp set; the last line is a summary.

use hpsg_hal::devices::{GraspObserver, GraspPhase, run_grasp_primitive};
use hpsg_sim::cell::FingerTruth;
use hpsg_sim::prelude::*;
use hpsg_sim::{BlockShape, EnvSnapshot, ObjectSpec};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::f64::consts::PI;
use std::time::Instant;

/// The sim cell's calibration: every audited grasp is planned and guarded as on the cell.
fn calibration() -> &'static hpsg_calib::Calibration {
    static CAL: std::sync::OnceLock<hpsg_calib::Calibration> = std::sync::OnceLock::new();
    CAL.get_or_init(|| {
        hpsg_calib::Calibration::from_file(concat!(env!("CARGO_MANIFEST_DIR"), "/../calib/cells/sim.toml"))
            .expect("calib/cells/sim.toml")
    })
}

/// Perturbations of the oracle's grasp per scene state (index 0: the oracle grasp itself).
const PERTURBATIONS: usize = 8;

/// The `k`-th perturbation of `base` (closing axis `a`, finger-width axis `b`).
fn perturb(base: &GraspCommand, k: usize, rng: &mut ChaCha8Rng) -> GraspCommand {
    let (s, c) = base.yaw.sin_cos();
    let (a, b) = ([c, s], [-s, c]);
    let (da_m, db_m, dyaw_rad, dz_m) = match k {
        0 => (0.0, 0.0, 0.0, 0.0),
        1 => (0.015, 0.0, 0.0, 0.0),
        2 => (0.0, 0.02, 0.0, 0.0),
        3 => (0.0, 0.0, PI / 6.0, 0.0),
        4 => (0.0, 0.0, PI / 4.0, 0.0),
        5 => (0.0, 0.0, PI / 2.0, 0.0),
        6 => (0.0, 0.0, 0.0, 0.015),
        _ => (
            rng.gen_range(-0.025..0.025),
            rng.gen_range(-0.03..0.03),
            rng.gen_range(-PI / 2.0..PI / 2.0),
            rng.gen_range(-0.004..0.02),
        ),
    };
    GraspCommand {
        x: base.x + da_m * a[0] + db_m * b[0],
        y: base.y + da_m * a[1] + db_m * b[1],
        z: (base.z + dz_m).max(0.008),
        yaw: base.yaw + dyaw_rad,
    }
}

/// A grasp as the policy makes them: near a random object in the scene, one of the eight
/// rotation bins, z 3 cm below the (estimated) top surface but not below 15 mm.
fn policy_like(env: &SimEnv, rng: &mut ChaCha8Rng) -> Option<GraspCommand> {
    let live: Vec<_> = env.cell().objects().into_iter().filter(|o| o.in_scene).collect();
    if live.is_empty() {
        return None;
    }
    let o = &live[rng.gen_range(0..live.len())];
    let top_m = 2.0 * o.position[2];
    Some(GraspCommand {
        x: o.position[0] + rng.gen_range(-0.03..0.03),
        y: o.position[1] + rng.gen_range(-0.03..0.03),
        z: (top_m - 0.03).max(0.015),
        yaw: rng.gen_range(0..8) as f64 * PI / 8.0,
    })
}

/// A hand-made scene: objects, their poses (position, quaternion w x y z), grasps to try.
type Scene = (Vec<ObjectSpec>, Vec<([f64; 3], [f64; 4])>, Vec<GraspCommand>);

/// Scene `i` of the two-touching-blocks set and its three grasps: across both blocks at
/// the seam, along the seam, and on one block next to the seam.
fn touching_pair(i: u64) -> Scene {
    let mut rng = ChaCha8Rng::seed_from_u64(1_000 + i);
    let brick = rng.gen_bool(0.5);
    let size = |rng: &mut ChaCha8Rng| {
        if brick { [rng.gen_range(0.025..0.04), 0.06, 0.03] } else { [rng.gen_range(0.03..0.04); 3] }
    };
    let (d0, d1) = (size(&mut rng), size(&mut rng));
    let shape = if brick { BlockShape::Brick } else { BlockShape::Cube };
    let yaw = rng.gen_range(-PI / 2.0..PI / 2.0);
    let (x, y) = (rng.gen_range(0.4..0.6), rng.gen_range(-0.15..0.15));
    let (s, c) = yaw.sin_cos();
    let quat = [(yaw / 2.0).cos(), 0.0, 0.0, (yaw / 2.0).sin()];
    // Block 0's +x face touches block 1's -x face at (x, y).
    let p0 = [x - c * d0[0] / 2.0, y - s * d0[0] / 2.0, d0[2] / 2.0];
    let p1 = [x + c * d1[0] / 2.0, y + s * d1[0] / 2.0, d1[2] / 2.0];
    let z = (d0[2].min(d1[2]) / 2.0).max(0.012);
    let grasps = vec![
        GraspCommand { x, y, z, yaw },
        GraspCommand { x, y, z, yaw: yaw + PI / 2.0 },
        GraspCommand { x: x - c * 0.01, y: y - s * 0.01, z, yaw: yaw + rng.gen_range(-0.3..0.3) },
    ];
    let objects = vec![ObjectSpec::block(0, shape, d0), ObjectSpec::block(1, shape, d1)];
    (objects, vec![(p0, quat), (p1, quat)], grasps)
}

/// One snapshot of both sides at a phase boundary.
struct Probe {
    phase: GraspPhase,
    time_s: f64,
    status: Option<hpsg_hal::devices::GripperStatus>,
    fingers: FingerTruth,
    objects_z_m: Vec<(String, f64)>,
}

struct Recorder {
    cell: SimCell,
    probes: Vec<Probe>,
}

impl Recorder {
    fn probe(&mut self, phase: GraspPhase) {
        let mut g = self.cell.gripper();
        let objects_z_m =
            self.cell.objects().into_iter().filter(|o| o.in_scene).map(|o| (o.name, o.position[2])).collect();
        self.probes.push(Probe {
            phase,
            time_s: self.cell.time_s(),
            status: g.status().ok(),
            fingers: g.finger_truth(),
            objects_z_m,
        });
    }
}

impl GraspObserver for Recorder {
    fn phase_started(&mut self, phase: GraspPhase) {
        self.probe(phase);
    }
    fn finished(&mut self) {
        // "Return" again marks the end.
        self.probe(GraspPhase::Return);
    }
}

fn print_probes(probes: &[Probe]) {
    for p in probes {
        let (flag, pos) = p.status.map(|s| (format!("{:?}", s.object), s.position)).unwrap_or(("?".into(), 0.0));
        let contacts: Vec<String> =
            p.fingers.contacts.iter().map(|c| format!("{:?}-{} {:.1} N", c.side, c.with, c.normal_force_n)).collect();
        let z: Vec<String> = p.objects_z_m.iter().map(|(n, z)| format!("{n} {z:.3}")).collect();
        println!(
            "    {:<8} t {:>7.3} flag {:<15} pos {:.3} q {:.3} qd {:>+7.3} right {:.3} set {:.3}/{:.3} contacts [{}] z [{}]",
            p.phase.name(),
            p.time_s,
            flag,
            pos,
            p.fingers.finger_rad,
            p.fingers.finger_rad_s,
            p.fingers.right_finger_rad,
            p.fingers.setpoint_rad,
            p.fingers.target_rad,
            contacts.join(", "),
            z.join(", ")
        );
    }
}

/// A close slower than this (s) struggled to detect the stop (a free close takes ~0.6 s).
const SLOW_CLOSE_S: f64 = 1.5;

#[derive(Default)]
struct Counts {
    attempts: u32,
    slow_closes: u32,
    longest_close_s: f64,
    truth_success: u32,
    device_success: u32,
    close_timeouts: u32,
    other_faults: u32,
    device_yes_truth_no: u32,
    device_no_truth_yes: u32,
    /// Grasps the planner refused (not executed, not counted as attempts).
    unplannable: u32,
}

/// Run `cmd` from `snap`; count it and explain anomalies.
fn audit_one(
    env: &mut SimEnv,
    snap: &EnvSnapshot,
    cmd: &GraspCommand,
    label: &str,
    counts: &mut Counts,
    quiet: bool,
) -> Result<(), SimError> {
    env.restore(snap)?;
    let cal = calibration();
    let guard = hpsg_calib::guard::MotionGuard::for_calibration(cal);
    let primitive = env.config().primitive;
    let plan = match hpsg_calib::grasp::plan_pose(cal, cmd, &primitive.home, &primitive) {
        Ok(plan) => plan,
        Err(e) => {
            counts.unplannable += 1;
            if !quiet {
                println!("  {label}: refused by the planner: {e}");
            }
            return Ok(());
        }
    };
    let a = env.execute_grasp(&plan, &guard)?;
    let r = &a.record;
    counts.attempts += 1;
    counts.truth_success += r.success as u32;
    counts.device_success += r.report.device_success() as u32;
    let fault = r.report.fault.as_ref();
    let close_timeout = fault.is_some_and(|f| f.phase == GraspPhase::Close && f.message.contains("did not finish"));
    counts.close_timeouts += close_timeout as u32;
    let close_s = r.report.durations.get(GraspPhase::Close);
    counts.slow_closes += (close_s > SLOW_CLOSE_S) as u32;
    counts.longest_close_s = counts.longest_close_s.max(close_s);
    counts.other_faults += (fault.is_some() && !close_timeout) as u32;
    let disagree = r.report.device_success() != r.success;
    if r.report.device_success() && !r.success {
        counts.device_yes_truth_no += 1;
    }
    if !r.report.device_success() && r.success {
        counts.device_no_truth_yes += 1;
    }
    let slow = close_s > SLOW_CLOSE_S;
    if std::env::args().any(|a| a == "--all") {
        println!(
            "ATTEMPT {label} truth {} device {} close {close_s:.2} s flags {}{}{}",
            r.success as u8,
            r.report.device_success() as u8,
            r.report.object_detected_after_close as u8,
            r.report.object_detected_after_lift as u8,
            r.report.object_held_at_dropoff as u8
        );
    }
    if !(disagree || fault.is_some() || slow) {
        return Ok(());
    }
    let what = if close_timeout {
        "CLOSE TIMEOUT".to_string()
    } else if disagree {
        format!("DISAGREE device {} truth {}", r.report.device_success() as u8, r.success as u8)
    } else if fault.is_some() {
        "FAULT".to_string()
    } else {
        format!("SLOW CLOSE {close_s:.2} s")
    };
    println!(
        "{what} {label} cmd ({:.3}, {:.3}, {:.3}, {:.1} deg) close/lift/dropoff flags {}{}{} carried {:?} fault {:?}",
        cmd.x,
        cmd.y,
        cmd.z,
        cmd.yaw.to_degrees(),
        r.report.object_detected_after_close as u8,
        r.report.object_detected_after_lift as u8,
        r.report.object_held_at_dropoff as u8,
        a.carried,
        fault.map(|f| (f.phase.name(), f.message.as_str()))
    );
    if quiet {
        return Ok(());
    }
    // Replay with probes (same state, same commands: the same physics), then run the
    // attempt once more through the environment so the scene goes on from a judged attempt.
    env.restore(snap)?;
    let cell = env.cell().clone();
    let mut rec = Recorder { cell: cell.clone(), probes: Vec::new() };
    let replay = run_grasp_primitive(&mut cell.arm(), &mut cell.gripper(), &plan, &primitive, &mut rec)
        .map_err(|e| SimError::InvalidConfig(format!("replay refused: {e}")))?;
    if replay != r.report {
        println!("    (replay differs: {:?})", replay.fault);
    }
    print_probes(&rec.probes);
    env.restore(snap)?;
    let again = env.execute_grasp(&plan, &guard)?;
    if again.record != a.record {
        println!("    (second run differs)");
    }
    Ok(())
}

fn main() -> Result<(), SimError> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let numbers: Vec<u64> = args.iter().filter_map(|a| a.parse().ok()).collect();
    let seeds = numbers.first().copied().unwrap_or(10);
    let rounds = numbers.get(1).copied().unwrap_or(3);
    let pairs = numbers.get(2).copied().unwrap_or(24);
    let policy = numbers.get(3).copied().unwrap_or(4);
    let quiet = args.iter().any(|a| a == "--quiet");
    let t0 = Instant::now();
    let mut env = SimEnv::new(EnvConfig::default())?;
    let mut counts = Counts::default();
    for seed in 0..seeds {
        env.reset(seed)?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        for round in 0..rounds {
            if env.episode().status.is_over() {
                break;
            }
            let Some(base) = env.oracle_grasp() else { break };
            let snap = env.snapshot();
            let mut grasps: Vec<(String, GraspCommand)> = Vec::new();
            for p in 0..policy {
                if let Some(cmd) = policy_like(&env, &mut rng) {
                    grasps.push((format!("policy {p}"), cmd));
                }
            }
            for k in (1..PERTURBATIONS).chain([0]) {
                grasps.push((format!("k {k}"), perturb(&base, k, &mut rng)));
            }
            for (what, cmd) in &grasps {
                audit_one(&mut env, &snap, cmd, &format!("seed {seed} round {round} {what}"), &mut counts, quiet)?;
            }
            // The oracle grasp ran last: the scene goes on from its outcome.
        }
    }
    for i in 0..pairs {
        let (objects, poses, grasps) = touching_pair(i);
        env.reset_with(objects, &poses)?;
        let snap = env.snapshot();
        for (k, cmd) in grasps.iter().enumerate() {
            audit_one(&mut env, &snap, cmd, &format!("pair {i} k {k}"), &mut counts, quiet)?;
        }
    }
    let c = &counts;
    println!(
        "SUMMARY attempts {} slow_closes (> {SLOW_CLOSE_S} s) {} longest_close {:.2} s truth_success {} device_success {} close_timeouts {} other_faults {} disagreements {} (device 1 truth 0: {}, device 0 truth 1: {}) refused_by_planner {} wall {:.0} s",
        c.attempts,
        c.slow_closes,
        c.longest_close_s,
        c.truth_success,
        c.device_success,
        c.close_timeouts,
        c.other_faults,
        c.device_yes_truth_no + c.device_no_truth_yes,
        c.device_yes_truth_no,
        c.device_no_truth_yes,
        c.unplannable,
        t0.elapsed().as_secs_f64()
    );
    Ok(())
}
