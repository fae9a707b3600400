//! `hpsg-train table2`: the paper's Table II (the binary's side: arguments and printing;
//! the work is `hpsg_train::table2`).

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use hpsg_train::reward::RewardKind;
use hpsg_train::table2::{DOMAINS, ROWS, Table2Plan, run_table2};

/// Arguments of `hpsg-train table2`.
#[derive(clap::Args, Debug)]
pub struct Table2Args {
    #[arg(long)]
    out: PathBuf,
    /// The folder of the shipped Table I models whose Binary, RM-only and WSR rows are
    /// evaluated (`<dir>/<row>.onnx`); --binary, --rm-only and --wsr override single rows.
    #[arg(long, default_value = "models/shipped/table1")]
    models: PathBuf,
    #[arg(long)]
    binary: Option<PathBuf>,
    #[arg(long)]
    rm_only: Option<PathBuf>,
    #[arg(long)]
    wsr: Option<PathBuf>,
    /// Episodes per cell.
    #[arg(long, default_value_t = 300)]
    episodes: u64,
    /// Scene seed of the first episode of every cell.
    #[arg(long, default_value_t = 1000)]
    eval_seed: u64,
    /// Evaluate only these domains now (repeatable: blocks30, dexnet, daily; default all).
    #[arg(long = "domain")]
    domains: Vec<String>,
    /// Evaluate only these rows now (repeatable; default Binary, RM-only and WSR).
    #[arg(long = "row", value_enum)]
    rows: Vec<RewardKind>,
    #[command(flatten)]
    executor: crate::executor_cli::ExecutorArgs,
    /// Evaluate nothing: write and print the table of what is done so far (while another
    /// call is evaluating, for instance).
    #[arg(long)]
    status: bool,
}

pub fn run(a: Table2Args) -> Result<()> {
    let executor = a.executor.executor()?;
    for d in &a.domains {
        if !DOMAINS.contains(&d.as_str()) {
            bail!("unknown Table II domain '{d}' (expected one of {})", DOMAINS.join(", "));
        }
    }
    for r in &a.rows {
        if !ROWS.contains(r) {
            bail!("Table II has no {} row (its rows: Binary, RM-only, WSR)", r.paper_name());
        }
    }
    let pick = |explicit: Option<PathBuf>, kind: RewardKind| -> Result<PathBuf> {
        let p = explicit.unwrap_or_else(|| a.models.join(format!("{}.onnx", kind.name())));
        p.canonicalize().with_context(|| format!("the {} model {}", kind.paper_name(), p.display()))
    };
    let paths = [
        pick(a.binary.clone(), RewardKind::Binary)?,
        pick(a.rm_only.clone(), RewardKind::RmOnly)?,
        pick(a.wsr.clone(), RewardKind::Wsr)?,
    ];
    let plan = Table2Plan::new(paths, a.episodes, a.eval_seed)?;
    println!("{}", serde_json::to_string_pretty(&plan)?);
    let domains: Vec<&str> = match (a.status, a.domains.is_empty()) {
        (true, _) => Vec::new(),
        (false, true) => DOMAINS.to_vec(),
        (false, false) => a.domains.iter().map(String::as_str).collect(),
    };
    let rows = if a.rows.is_empty() { ROWS.to_vec() } else { a.rows };
    let table = run_table2(&plan, &domains, &rows, &a.out, &executor, Some(crate::stop_flag()?))?;
    print!("{}", std::fs::read_to_string(a.out.join("table2.md")).unwrap_or_default());
    let partial = table.cells.iter().filter(|c| c.partial).count();
    if partial + table.missing.len() > 0 {
        println!(
            "{partial} cell(s) partial and {} not started; run the same command again to continue.",
            table.missing.len()
        );
    }
    Ok(())
}
