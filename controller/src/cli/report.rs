//! `hpsg report …`: run reports after the fact (`merge`: one report from shards' reports).

use clap::{Args, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Debug, Subcommand)]
pub enum ReportCmd {
    /// One run report (report.json + report.html) from the reports of shards of one
    /// evaluation: the same model, cell and scene over disjoint seeds. Counts are summed and
    /// rates recomputed from them; every episode and attempt is kept; a shard's `shard.json`
    /// (tries, node, earlier failures) is listed per shard.
    Merge(MergeArgs),
}

#[derive(Debug, Args)]
pub struct MergeArgs {
    /// Folder of the merged report.
    #[arg(long)]
    pub out: PathBuf,
    /// The shards' run folders (each with its report.json).
    #[arg(required = true)]
    pub shards: Vec<PathBuf>,
}

pub fn run(cmd: ReportCmd) -> anyhow::Result<ExitCode> {
    match cmd {
        ReportCmd::Merge(args) => merge(&args),
    }
}

fn merge(args: &MergeArgs) -> anyhow::Result<ExitCode> {
    use crate::report::{MergeInfo, Shard, merge, summarize, summary_line, write_report};
    let shards = args.shards.iter().map(|d| Shard::read(d)).collect::<Result<Vec<_>, _>>()?;
    let n = shards.len();
    let merged = merge(shards, &args.out)?;
    let (json, html) = write_report(&args.out, &merged.run_report())?;
    println!("{}", summary_line(&summarize(&merged.episodes, &merged.attempts)));
    let retries = merged.merge.as_ref().map_or(0, MergeInfo::retries);
    println!("merged {n} shards ({retries} retried tries): {} ({})", html.display(), json.display());
    Ok(ExitCode::SUCCESS)
}
