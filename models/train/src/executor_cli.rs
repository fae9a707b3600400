//! `--executor local|ray --address ADDR [--hpsg-ray PATH] [--hpsg PATH]`: where `hpsg-train
//! eval`, `table1` and `table2` run their controller evaluations (the binary's side; the
//! work is `hpsg_train::eval_chunks`).

use std::path::PathBuf;

use anyhow::{Context, Result};
use hpsg_train::eval_chunks::Executor;

/// Which executor.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum ExecutorKind {
    /// `hpsg sim` on this machine, one chunk after another.
    Local,
    /// The chunks as shards of `hpsg-ray eval` on a Ray cluster (tools/ray).
    Ray,
}

/// The executor's arguments, shared by the commands that evaluate.
#[derive(clap::Args, Debug)]
pub struct ExecutorArgs {
    /// Where the controller runs: here, or as parallel shards on a Ray cluster (--address).
    #[arg(long, value_enum, default_value = "local")]
    executor: ExecutorKind,
    /// The Ray cluster's address (HOST:PORT of its head), for --executor ray.
    #[arg(long, required_if_eq("executor", "ray"))]
    address: Option<String>,
    /// The Ray driver (default: `hpsg-ray` of the set-up's .deps/ray-venv, else on PATH).
    #[arg(long)]
    hpsg_ray: Option<PathBuf>,
    /// Ray CPUs each shard reserves (the controller and the twin are one process each).
    #[arg(long, default_value_t = 2.0)]
    ray_cpus_per_shard: f64,
    /// The controller binary (default: `hpsg` next to this binary); for --executor ray, its
    /// path on every node.
    #[arg(long)]
    hpsg: Option<PathBuf>,
}

impl ExecutorArgs {
    pub fn executor(self) -> Result<Executor> {
        let hpsg = self
            .hpsg
            .or_else(hpsg_train::eval::default_hpsg_binary)
            .context("no hpsg binary next to hpsg-train: build it (cargo build -p hpsg-controller) or pass --hpsg")?;
        Ok(match self.executor {
            ExecutorKind::Local => Executor::Local { hpsg },
            ExecutorKind::Ray => {
                let address = self.address.context("--executor ray needs --address HOST:PORT")?;
                let driver = self.hpsg_ray.or_else(default_driver).context(
                    "no hpsg-ray: run HPSG_SETUP_RAY=1 scripts/setup.sh (it installs .deps/ray-venv) or pass --hpsg-ray",
                )?;
                // Every node runs the controller from this path: it must not be relative.
                let hpsg = hpsg.canonicalize().with_context(|| format!("the controller {}", hpsg.display()))?;
                anyhow::ensure!(self.ray_cpus_per_shard > 0.0, "--ray-cpus-per-shard must be positive");
                Executor::Ray { hpsg, driver, address, cpus_per_shard: self.ray_cpus_per_shard }
            }
        })
    }
}

/// `.deps/ray-venv/bin/hpsg-ray` (the set-up's), else `hpsg-ray` on PATH.
fn default_driver() -> Option<PathBuf> {
    let deps = std::env::var_os("HPSG_DEPS_DIR")
        .map(PathBuf::from)
        .or_else(|| option_env!("HPSG_DEPS_DIR").map(PathBuf::from));
    let venv = deps.map(|d| d.join("ray-venv/bin/hpsg-ray")).filter(|p| p.is_file());
    venv.or_else(|| {
        std::env::var_os("PATH")
            .and_then(|path| std::env::split_paths(&path).map(|d| d.join("hpsg-ray")).find(|p| p.is_file()))
    })
}
