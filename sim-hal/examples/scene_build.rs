//! The scene build time of Table II's domains: the object set's load with an empty
//! decomposition cache and with a warm one, and the environment's build and reset (drop
//! and settle) per episode. The measurements of `docs/objects/build-time.md`.
//!
//! ```sh
//! cargo run -p hpsg-sim --example scene_build -- [--resets 10] [blocks30 dexnet daily]
//! ```
//!
//! Per domain: the objects loaded and skipped; the wall seconds of the cold load (read,
//! repair, fit, decomposition into a fresh cache folder) and of the cached load, with the
//! summed decomposition seconds of the cold one; `SimEnv::new` (the set's load from the
//! default cache, the MJCF generation and MuJoCo's compile); and the median and the
//! slowest of `--resets` resets (load the episode's objects into the scene, drop each,
//! settle), seeds 1000 on. Run it on an idle machine: it measures wall time.

use std::time::Instant;

use hpsg_sim::convex::{DecompositionCache, DecompositionParams};
use hpsg_sim::mesh_object::FitRule;
use hpsg_sim::object_set::ObjectSet;
use hpsg_sim::prelude::*;

fn main() -> anyhow::Result<()> {
    let mut resets = 10usize;
    let mut names = Vec::new();
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--resets" => resets = args.next().ok_or_else(|| anyhow::anyhow!("--resets needs a value"))?.parse()?,
            _ => names.push(a),
        }
    }
    if names.is_empty() {
        names = ["blocks30", "dexnet", "daily"].map(String::from).to_vec();
    }
    println!(
        "| domain | objects (skipped) | cold load s | of which decomposition s | cached load s | SimEnv::new s | reset median s | reset max s |"
    );
    println!("|---|---:|---:|---:|---:|---:|---:|---:|");
    for name in names {
        let scenario: Scenario = name.parse()?;
        // Block scenes have no mesh set to load: their columns read "–".
        let (mut objects, mut cold, mut decompose, mut cached) = (String::from("–"), None, None, None);
        if let Scenario::Domain { domain, split } = &scenario {
            let rule = domain.split_rule();
            let select = |stem: &str| rule.split_of(stem) == *split;
            let dir = domain.dir()?;
            let scratch = tempfile::tempdir()?;
            let cache = DecompositionCache::new(scratch.path());
            let (params, fit) = (DecompositionParams::default(), FitRule::default());
            let t = Instant::now();
            let set = ObjectSet::load_selected(&dir, &select, &cache, &params, &fit)?;
            cold = Some(t.elapsed().as_secs_f64());
            decompose = Some(set.objects.iter().map(|o| o.decompose_s).sum::<f64>());
            objects = format!("{} ({})", set.objects.len(), set.skipped.len());
            let t = Instant::now();
            let again = ObjectSet::load_selected(&dir, &select, &cache, &params, &fit)?;
            cached = Some(t.elapsed().as_secs_f64());
            anyhow::ensure!(again.objects.iter().all(|o| o.cached), "the second load missed the cache");
        }
        let t = Instant::now();
        let mut env = SimEnv::new(EnvConfig { scenario: scenario.clone(), ..EnvConfig::default() })?;
        let build = t.elapsed().as_secs_f64();
        let mut times: Vec<f64> = (0..resets as u64)
            .map(|k| {
                let t = Instant::now();
                env.reset(1000 + k).map(|()| t.elapsed().as_secs_f64())
            })
            .collect::<Result<_, _>>()?;
        times.sort_by(f64::total_cmp);
        let median = times.get(times.len() / 2).copied().unwrap_or(f64::NAN);
        let max = times.last().copied().unwrap_or(f64::NAN);
        let s = |v: Option<f64>| v.map_or_else(|| "–".to_owned(), |v| format!("{v:.2}"));
        println!(
            "| {scenario} | {objects} | {} | {} | {} | {build:.2} | {median:.2} | {max:.2} |",
            s(cold),
            s(decompose),
            s(cached)
        );
    }
    Ok(())
}
