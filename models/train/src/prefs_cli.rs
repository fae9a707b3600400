//! `hpsg-train collect`, `label-oracle` and `prefs export|merge|sample`: the preference dataset's
//! commands (the binary's side: arguments, progress, printing).

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Subcommand;
use hpsg_prefs::export::{ExportOptions, export};
use hpsg_prefs::merge::merge_into;
use hpsg_prefs::oracle::{OracleConfig, OracleNoise};
use hpsg_prefs::oracle_pass::label_unlabelled;
use hpsg_prefs::sample::{spread, write_sample};
use hpsg_prefs::{LabelerName, PrefStore};
use hpsg_train::collect::{CollectConfig, CollectTarget, collect};
use hpsg_train::env::EpisodeRules;

/// Arguments of `hpsg-train collect`.
#[derive(clap::Args, Debug)]
#[command(group(clap::ArgGroup::new("target").required(true).args(["states", "episodes"])))]
pub struct CollectArgs {
    /// The pre-trained policy (.onnx) that proposes the candidates.
    #[arg(long)]
    model: PathBuf,
    #[arg(long, default_value = "blocks10")]
    scenario: String,
    /// States in the collection when done (a resumed run adds the missing ones).
    #[arg(long)]
    states: Option<u64>,
    /// Or: every state of this many episodes, from --first-episode on, each played to its
    /// end (one shard of a collection; merge the shards with `prefs merge`).
    #[arg(long)]
    episodes: Option<u32>,
    /// The first episode of --episodes.
    #[arg(long, default_value_t = 0, requires = "episodes")]
    first_episode: u32,
    /// The preference database (created if missing; pictures go beside it).
    #[arg(long)]
    db: PathBuf,
    /// Seed of the episodes' scenes.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Calibration of the sim cell.
    #[arg(long, default_value = "calib/cells/sim.toml")]
    calibration: PathBuf,
}

/// `hpsg-train prefs ...`.
#[derive(Subcommand, Debug)]
pub enum PrefsCommand {
    /// Export the pairs the reward model trains on: C(4,2) pairs per ranking, their
    /// mirror images, a state-level 9:1 split, and a manifest with counts and a hash.
    Export {
        #[arg(long)]
        db: PathBuf,
        /// Output folder (must not hold an export yet).
        #[arg(long)]
        out: PathBuf,
        /// Seed of the train/validation split.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Only these labelers' labels (repeatable; default: everyone's).
        #[arg(long = "labeler")]
        labelers: Vec<String>,
    },
    /// Merge databases (e.g. the shards of a collection) into one, by state key
    /// (collection spec, episode, step): new states get new ids, states already there
    /// must be the same and are left alone, a conflict stops that source's merge with
    /// nothing of it committed. Labels and pictures come along.
    Merge {
        /// The database to merge into (created if missing).
        #[arg(long)]
        into: PathBuf,
        /// The databases to merge, in order.
        #[arg(required = true)]
        from: Vec<PathBuf>,
    },
    /// Copy some states (spread evenly over the database), with their labels and pictures,
    /// into a new small database: for tests and for sharing an example.
    Sample {
        #[arg(long)]
        db: PathBuf,
        /// The new database (must not exist; its pictures go beside it).
        #[arg(long)]
        out: PathBuf,
        /// How many states to keep.
        #[arg(long)]
        states: usize,
    },
}

pub fn run_collect(a: CollectArgs) -> Result<()> {
    let cfg = CollectConfig {
        model: a.model,
        scenario: a.scenario,
        calibration: a.calibration,
        target: match (a.states, a.episodes) {
            (_, Some(count)) => CollectTarget::Episodes { first: a.first_episode, count },
            (Some(n), None) => CollectTarget::States(n),
            (None, None) => anyhow::bail!("--states or --episodes"),
        },
        db: a.db,
        seed: a.seed,
        rules: EpisodeRules::default(),
    };
    let (total, unit) = match cfg.target {
        CollectTarget::States(n) => (n, "states"),
        CollectTarget::Episodes { count, .. } => (u64::from(count), "episodes"),
    };
    let bar = indicatif::ProgressBar::new(total);
    bar.set_style(
        indicatif::ProgressStyle::with_template(&format!(
            "{{bar:40}} {{pos}}/{{len}} {unit}  {{elapsed_precise}} (eta {{eta}})"
        ))
        .context("progress bar template")?,
    );
    let summary = collect(&cfg, &mut |done, target| {
        bar.set_length(target);
        bar.set_position(done);
    })?;
    bar.finish();
    let new = summary.states_after - summary.states_before;
    println!(
        "collection {} in {}: {} states ({} new, {} replayed to resume) over {} episodes in {:.0} s ({:.2} s per new state)",
        summary.collection.0,
        cfg.db.display(),
        summary.states_after,
        new,
        summary.fast_forwarded,
        summary.episodes,
        summary.wall_s,
        summary.wall_s / new.max(1) as f64,
    );
    Ok(())
}

pub fn run_label_oracle(db: PathBuf, noise: Option<f64>, noise_seed: u64, labeler: Option<String>) -> Result<()> {
    if let Some(p) = noise {
        anyhow::ensure!((0.0..=1.0).contains(&p), "--noise {p}: a probability in [0, 1]");
    }
    let name = labeler.unwrap_or_else(|| match noise {
        Some(p) => format!("oracle-p{p}"),
        None => "oracle".into(),
    });
    let name = LabelerName::parse(&name)?;
    let mut store = PrefStore::open(&db)?;
    let noise = noise.map(|probability| OracleNoise { probability, seed: noise_seed });
    let pass = label_unlabelled(&mut store, &name, &OracleConfig::default(), noise.as_ref())?;
    println!("{name}: {} states labelled ({} ranked, {} skipped)", pass.labelled, pass.ranked, pass.skipped);
    for (rule, n) in &pass.by_rule {
        println!("  rule {} ({rule}) decided {n}", rule.number());
    }
    Ok(())
}

pub fn run_prefs(command: PrefsCommand) -> Result<()> {
    match command {
        PrefsCommand::Export { db, out, seed, labelers } => {
            let labelers = labelers.iter().map(|n| LabelerName::parse(n)).collect::<Result<Vec<_>, _>>()?;
            let store = PrefStore::open(&db)?;
            let m = export(&store, &out, &ExportOptions { seed, labelers })?;
            println!(
                "{}: {} rankings of {} states -> {} pairs ({} with flips): train {} states / {} pairs, val {} / {}; sha256 {}",
                out.display(),
                m.rankings,
                m.states_ranked,
                m.pairs_unflipped,
                m.pairs_total,
                m.train.states,
                m.train.pairs,
                m.val.states,
                m.val.pairs,
                m.sha256
            );
        }
        PrefsCommand::Merge { into, from } => {
            let mut target = PrefStore::create(&into)?;
            for path in &from {
                let m = merge_into(&mut target, &PrefStore::open(path)?)?;
                println!(
                    "{}: {} states: {} added, {} already there; {} labels added, {} already there; {} pictures",
                    path.display(),
                    m.states,
                    m.added,
                    m.present,
                    m.labels_added,
                    m.labels_present,
                    m.picture_files
                );
            }
            let p = target.progress()?;
            println!("{}: {} states, {} labelled", into.display(), p.states, p.labelled);
        }
        PrefsCommand::Sample { db, out, states } => {
            let store = PrefStore::open(&db)?;
            let keep = spread(&store.state_ids()?, states);
            let m = write_sample(&store, &keep, &out)?;
            println!(
                "{}: {} states ({}), {} labels, {} pictures",
                m.db.display(),
                m.states.len(),
                m.states.iter().map(|s| s.0.to_string()).collect::<Vec<_>>().join(", "),
                m.labels,
                m.picture_files
            );
        }
    }
    Ok(())
}
