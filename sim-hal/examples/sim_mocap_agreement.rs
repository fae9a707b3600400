//! Measures how well the mocap drive reproduces the full-arm drive: the same scenes (blocks10
//! drops, re-created identically in both), the same grasp commands (the scripted oracle plus
//! random grasps near objects), executed from a snapshot in both modes. Prints agreement of
//! success, collision and scene change, and the speed of each mode.
//!
//! `cargo run --release -p hpsg-sim --example sim_mocap_agreement -- [scenes=20] [grasps_per_scene=4]`

use hpsg_sim::prelude::*;
use hpsg_sim::scene::DriveMode;
use rand::SeedableRng;

#[path = "common/grasps.rs"]
mod grasps;

fn env(drive: DriveMode) -> Result<SimEnv, SimError> {
    let mut config = EnvConfig::default();
    config.cell.scene.drive = drive;
    SimEnv::new(config)
}

fn main() -> Result<(), SimError> {
    let cal = hpsg_calib::Calibration::from_file(concat!(env!("CARGO_MANIFEST_DIR"), "/../calib/cells/sim.toml"))
        .expect("calib/cells/sim.toml");
    let args: Vec<usize> = std::env::args().skip(1).filter_map(|a| a.parse().ok()).collect();
    let scenes = args.first().copied().unwrap_or(20);
    let per_scene = args.get(1).copied().unwrap_or(4);
    let mut source = env(DriveMode::Arm)?;
    let mut arm = env(DriveMode::Arm)?;
    let mut mocap = env(DriveMode::Mocap)?;
    // Noise floor: the arm drive against itself with the grasp moved by 0.5 mm. Marginal
    // grasps are chaotic, so no second model can agree more often than this.
    let mut twin = env(DriveMode::Arm)?;
    let mut same_self = 0;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(99);
    let (mut n, mut same_success, mut same_collision, mut same_change, mut same_all) = (0, 0, 0, 0, 0);
    let (mut succ_arm, mut succ_mocap, mut coll_arm, mut coll_mocap) = (0, 0, 0, 0);
    let (mut wall_arm, mut wall_mocap, mut sim_arm, mut sim_mocap) = (0.0, 0.0, 0.0, 0.0);
    for seed in 0..scenes as u64 {
        source.reset(seed)?;
        let (specs, poses) = source.scene_for_reset();
        arm.reset_with(specs.clone(), &poses)?;
        mocap.reset_with(specs.clone(), &poses)?;
        twin.reset_with(specs, &poses)?;
        let (snap_arm, snap_mocap, snap_twin) = (arm.snapshot(), mocap.snapshot(), twin.snapshot());
        for k in 0..per_scene {
            let Some(cmd) = grasps::scene_grasp(&arm, &poses, k, &mut rng)? else { continue };
            arm.restore(&snap_arm)?;
            mocap.restore(&snap_mocap)?;
            let a = arm.execute_pose(&cmd, &cal)?;
            let b = mocap.execute_pose(&cmd, &cal)?;
            twin.restore(&snap_twin)?;
            let c = twin.execute_pose(&GraspCommand { x: cmd.x + 0.0005, ..cmd }, &cal)?;
            same_self += (a.record.success == c.record.success
                && a.record.collision == c.record.collision
                && a.record.scene_changed == c.record.scene_changed) as u32;
            n += 1;
            let (ra, rb) = (&a.record, &b.record);
            same_success += (ra.success == rb.success) as u32;
            same_collision += (ra.collision == rb.collision) as u32;
            same_change += (ra.scene_changed == rb.scene_changed) as u32;
            same_all += (ra.success == rb.success
                && ra.collision == rb.collision
                && ra.scene_changed == rb.scene_changed) as u32;
            succ_arm += ra.success as u32;
            succ_mocap += rb.success as u32;
            coll_arm += ra.collision as u32;
            coll_mocap += rb.collision as u32;
            wall_arm += a.wall_time_s;
            wall_mocap += b.wall_time_s;
            sim_arm += a.sim_time_s;
            sim_mocap += b.sim_time_s;
            if ra.success != rb.success || ra.collision != rb.collision {
                println!(
                    "differ: seed {seed} cmd ({:.3}, {:.3}, {:.3}, {:.0} deg): arm s{} c{} | mocap s{} c{}",
                    cmd.x,
                    cmd.y,
                    cmd.z,
                    cmd.yaw.to_degrees(),
                    ra.success as u8,
                    ra.collision as u8,
                    rb.success as u8,
                    rb.collision as u8
                );
            }
        }
    }
    let pct = |v: u32| 100.0 * v as f64 / n as f64;
    println!(
        "{n} grasps: agreement success {:.1} %, collision {:.1} %, scene change {:.1} %, all three {:.1} %",
        pct(same_success),
        pct(same_collision),
        pct(same_change),
        pct(same_all)
    );
    println!("noise floor (arm vs arm with the grasp moved 0.5 mm): all three agree {:.1} %", pct(same_self));
    println!(
        "success rate arm {:.1} % mocap {:.1} %; collision rate arm {:.1} % mocap {:.1} %",
        pct(succ_arm),
        pct(succ_mocap),
        pct(coll_arm),
        pct(coll_mocap)
    );
    println!(
        "per attempt: arm {:.3} s wall / {:.2} s sim ({:.1} attempts/s), mocap {:.3} s wall / {:.2} s sim ({:.1} attempts/s)",
        wall_arm / n as f64,
        sim_arm / n as f64,
        n as f64 / wall_arm,
        wall_mocap / n as f64,
        sim_mocap / n as f64,
        n as f64 / wall_mocap
    );
    Ok(())
}
