//! Benchmark: request latency of the labelling server under 16 concurrent labelers over
//! loopback TCP (the load test's driver, `tests/common/load.rs`), on a database of 40
//! states. Prints p50, p99 and max per request and the throughput; with `--json PATH`
//! also writes them.
//!
//! `cargo bench -p hpsg-label --bench label_load -- [--labelers N] [--states N] [--json PATH]`

#[path = "../tests/common/mod.rs"]
mod common;
#[allow(dead_code)]
#[path = "../tests/common/load.rs"]
mod load;

use hpsg_label::AppState;

fn arg(name: &str) -> Option<String> {
    let args: Vec<String> = std::env::args().collect();
    args.iter().position(|a| a == name).and_then(|i| args.get(i + 1).cloned())
}

fn main() {
    let labelers: usize = arg("--labelers").and_then(|v| v.parse().ok()).unwrap_or(16);
    let states: usize = arg("--states").and_then(|v| v.parse().ok()).unwrap_or(40);
    let f = common::fixture(states);
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().expect("runtime");
    let run = rt.block_on(async {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.expect("bind loopback");
        let base = format!("http://{}", listener.local_addr().expect("address"));
        let server = tokio::spawn(hpsg_label::serve(listener, AppState::new(f.open())));
        let run = load::run_load(&base, labelers).await;
        server.abort();
        run
    });
    let stored = f.labels().len();
    let requests = run.latencies.len();
    let result = serde_json::json!({
        "labelers": labelers,
        "states": states,
        "requests": requests,
        "labels_confirmed": run.created.len(),
        "labels_stored": stored,
        "labels_lost": (labelers * states).saturating_sub(stored),
        "conflicts": run.conflicts,
        "unexpected": run.unexpected.len(),
        "p50_ms": run.quantile_ms(0.5),
        "p99_ms": run.quantile_ms(0.99),
        "max_ms": run.quantile_ms(1.0),
        "wall_s": run.wall.as_secs_f64(),
        "requests_per_s": requests as f64 / run.wall.as_secs_f64(),
    });
    println!(
        "labelling server, {labelers} labelers x {states} states over loopback: {requests} requests in {:.2} s \
         ({:.0}/s); p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms; labels stored {stored} of {}, lost {}, 409s {}",
        run.wall.as_secs_f64(),
        requests as f64 / run.wall.as_secs_f64(),
        run.quantile_ms(0.5),
        run.quantile_ms(0.99),
        run.quantile_ms(1.0),
        labelers * states,
        (labelers * states).saturating_sub(stored),
        run.conflicts,
    );
    if let Some(path) = arg("--json") {
        std::fs::write(&path, serde_json::to_string_pretty(&result).expect("json")).expect("write the result");
    }
}
