//! Load on the labelling server (docs/reliability.md): 16 concurrent labelers over real
//! TCP on loopback, a fixed number of requests (each labels each of 20 states once, every
//! fifth label sent twice at the same moment). What must hold: every label is stored
//! exactly once, every doubled submission gets exactly one 201 and one 409, and nothing
//! else is answered. The latencies are the benchmark's (`cargo bench -p hpsg-label --bench
//! label_load`), not asserted here.

mod common;
#[allow(dead_code)] // the latency quantiles are the benchmark's
#[path = "common/load.rs"]
mod load;

use std::collections::HashSet;

use hpsg_label::AppState;

const LABELERS: usize = 16;
const STATES: usize = 20;

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn sixteen_concurrent_labelers_lose_and_duplicate_no_label() {
    let f = common::fixture(STATES);
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.expect("bind loopback");
    let base = format!("http://{}", listener.local_addr().expect("address"));
    let server = tokio::spawn(hpsg_label::serve(listener, AppState::new(f.open())));
    let run = load::run_load(&base, LABELERS).await;
    server.abort();

    assert!(run.unexpected.is_empty(), "unexpected answers: {:?}", run.unexpected);
    assert_eq!(run.created.len(), LABELERS * STATES, "201 answers");
    assert_eq!(run.conflicts, LABELERS * (STATES / 5), "409 answers to the doubled submissions");
    let created: HashSet<i64> = run.created.iter().copied().collect();
    assert_eq!(created.len(), run.created.len(), "a label id was handed out twice");

    let stored = f.labels();
    assert_eq!(stored.len(), LABELERS * STATES, "labels in the database");
    let ids: HashSet<i64> = stored.iter().map(|l| l.id).collect();
    assert_eq!(ids, created, "the stored labels are exactly the ones the server confirmed");
    let pairs: HashSet<(String, i64)> = stored.iter().map(|l| (l.labeler.as_str().to_owned(), l.state.0)).collect();
    assert_eq!(pairs.len(), stored.len(), "a labeler labelled a state twice");
    for i in 0..LABELERS {
        let name = format!("load-{i:02}");
        assert_eq!(stored.iter().filter(|l| l.labeler.as_str() == name).count(), STATES, "{name}'s labels");
    }
}
