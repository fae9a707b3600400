//! Soak run of the training environment with the ground-truth scripted policy: episodes of
//! `blocks10` back to back, one line per attempt, resident memory every 100 attempts.
//!
//! `cargo run --release -p hpsg-sim --example sim_soak -- [attempts=1000] [--quiet] [--render] [--mocap]`
//!
//! `--render` also observes a 640x480 RGB-D frame before every attempt (as training does).

use hpsg_sim::prelude::*;
use std::time::Instant;

fn rss_mib() -> f64 {
    // /proc/self/statm: size resident ... in pages.
    let pages = std::fs::read_to_string("/proc/self/statm")
        .ok()
        .and_then(|s| s.split_whitespace().nth(1).and_then(|v| v.parse::<f64>().ok()))
        .unwrap_or(0.0);
    pages * 4096.0 / (1024.0 * 1024.0)
}

fn main() -> Result<(), SimError> {
    let cal = hpsg_calib::Calibration::from_file(concat!(env!("CARGO_MANIFEST_DIR"), "/../calib/cells/sim.toml"))
        .expect("calib/cells/sim.toml");
    let args: Vec<String> = std::env::args().skip(1).collect();
    let attempts: u32 = args.iter().find_map(|a| a.parse().ok()).unwrap_or(1000);
    let quiet = args.iter().any(|a| a == "--quiet");
    let render = args.iter().any(|a| a == "--render");
    let mut config = EnvConfig::default();
    if args.iter().any(|a| a == "--mocap") {
        config.cell.scene.drive = hpsg_sim::DriveMode::Mocap;
    }
    let mut env = SimEnv::new(config)?;
    let mut frame = RgbdFrame::new_boxed();
    let (mut seed, mut done, mut successes, mut collisions, mut episodes, mut cleared) =
        (0u64, 0u32, 0u32, 0u32, 0u32, 0u32);
    let (mut sim_s, t0) = (0.0, Instant::now());
    env.reset(seed)?;
    println!("start: rss {:.1} MiB", rss_mib());
    while done < attempts {
        if env.episode().status.is_over() {
            episodes += 1;
            cleared += (env.episode().status == EpisodeStatus::Cleared) as u32;
            seed += 1;
            env.reset(seed)?;
        }
        if render {
            env.observe(&mut frame)?;
        }
        let Some(cmd) = env.oracle_grasp() else { continue };
        let a = env.execute_pose(&cmd, &cal)?;
        done += 1;
        successes += a.record.success as u32;
        collisions += a.record.collision as u32;
        sim_s += a.sim_time_s;
        if !quiet {
            println!(
                "ep {seed} #{:>2} ({:.3}, {:.3}, {:.3}, {:>6.1} deg) success {} collision {} changed {} left {} {:?} sim {:.2} s wall {:.3} s",
                a.record.attempt,
                cmd.x,
                cmd.y,
                cmd.z,
                cmd.yaw.to_degrees(),
                a.record.success as u8,
                a.record.collision as u8,
                a.record.scene_changed.unwrap_or(false) as u8,
                a.objects_remaining,
                a.episode,
                a.sim_time_s,
                a.wall_time_s
            );
        }
        if done % 100 == 0 {
            let wall = t0.elapsed().as_secs_f64();
            println!(
                "after {done} attempts: rss {:.1} MiB, {:.2} attempts/s, sim {:.2} s/attempt, success {:.1} %, collision {:.1} %, episodes {episodes} (cleared {cleared})",
                rss_mib(),
                done as f64 / wall,
                sim_s / done as f64,
                100.0 * successes as f64 / done as f64,
                100.0 * collisions as f64 / done as f64
            );
        }
    }
    Ok(())
}
