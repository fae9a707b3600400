//! `hpsg-label serve --db prefs.sqlite [--listen 127.0.0.1:8080]`: the labelling page.
//!
//! It binds to 127.0.0.1 by default; the page has no log-in beyond a name, so give it
//! another address only on a network of trusted labelers.

use std::net::SocketAddr;
use std::path::PathBuf;

use anyhow::Context;
use clap::{Parser, Subcommand};
use hpsg_label::AppState;
use hpsg_prefs::PrefStore;

#[derive(Parser)]
#[command(name = "hpsg-label", about = "HPSG stage 2a: the labelling page for grasp preferences")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Serve the labelling page and the labeler statistics.
    Serve {
        /// The preference database (made by `hpsg-train collect`).
        #[arg(long)]
        db: PathBuf,
        /// Address to listen on.
        #[arg(long, default_value = "127.0.0.1:8080")]
        listen: SocketAddr,
    },
}

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    match Cli::parse().command {
        Command::Serve { db, listen } => {
            let store = PrefStore::open(&db).with_context(|| format!("opening {}", db.display()))?;
            if !listen.ip().is_loopback() {
                eprintln!(
                    "hpsg-label: warning: listening on {listen}, not a loopback address; anyone who can reach it can label"
                );
            }
            let listener = tokio::net::TcpListener::bind(listen).await.with_context(|| format!("binding {listen}"))?;
            let local = listener.local_addr().context("reading the bound address")?;
            eprintln!("hpsg-label: serving {} on http://{local}/", db.display());
            hpsg_label::serve(listener, AppState::new(store)).await.context("serving")?;
            Ok(())
        }
    }
}
