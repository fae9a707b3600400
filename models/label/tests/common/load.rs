//! The labelling server under load: `labelers` concurrent labelers over real TCP on
//! loopback, each labelling every state of the database once (a fixed number of requests:
//! `next` then `submit`, per state), and every fifth label sent twice at the same moment
//! (a double click, a retry after a lost answer). Used by the load test (what must hold:
//! no label lost, none duplicated) and by the load benchmark (how long the requests take).

use std::time::{Duration, Instant};

use axum::body::Body;
use axum::http::{Request, StatusCode, header};
use hyper_util::client::legacy::Client;
use hyper_util::client::legacy::connect::HttpConnector;
use hyper_util::rt::TokioExecutor;

/// What one load run did.
#[derive(Debug, Clone, Default)]
pub struct LoadRun {
    /// Label ids the server answered 201 with.
    pub created: Vec<i64>,
    /// 409 answers (the second of each doubled submission).
    pub conflicts: usize,
    /// Any other answer: `(status, body)`.
    pub unexpected: Vec<(u16, String)>,
    /// Latency of every request.
    pub latencies: Vec<Duration>,
    pub wall: Duration,
}

impl LoadRun {
    /// The `q` quantile of the request latencies, in milliseconds.
    pub fn quantile_ms(&self, q: f64) -> f64 {
        let mut v: Vec<f64> = self.latencies.iter().map(|d| d.as_secs_f64() * 1e3).collect();
        v.sort_by(f64::total_cmp);
        if v.is_empty() {
            return f64::NAN;
        }
        let i = ((v.len() as f64 - 1.0) * q).round() as usize;
        v[i.min(v.len() - 1)]
    }
}

type HttpClient = Client<HttpConnector, Body>;

async fn send(client: &HttpClient, req: Request<Body>) -> (StatusCode, Vec<u8>, Duration) {
    let start = Instant::now();
    let res = client.request(req).await.expect("the server answers on loopback");
    let status = res.status();
    let body = axum::body::to_bytes(Body::new(res.into_body()), 16 << 20).await.expect("response body").to_vec();
    (status, body, start.elapsed())
}

fn submit(base: &str, name: &str, state: i64) -> Request<Body> {
    let body = serde_json::json!({"name": name, "state": state, "order": [0, 1, 2, 3], "deciding_rule": 1, "duration_ms": 1500});
    Request::post(format!("{base}/api/labels"))
        .header(header::CONTENT_TYPE, "application/json")
        .body(Body::from(body.to_string()))
        .expect("request")
}

/// One labeler's session: next, submit, until the server has nothing left for it.
async fn labeler(client: HttpClient, base: String, name: String) -> LoadRun {
    let mut run = LoadRun::default();
    let mut n = 0usize;
    loop {
        let next = Request::get(format!("{base}/api/next?name={name}")).body(Body::empty()).expect("request");
        let (status, body, took) = send(&client, next).await;
        run.latencies.push(took);
        if status != StatusCode::OK {
            run.unexpected.push((status.as_u16(), String::from_utf8_lossy(&body).into_owned()));
            return run;
        }
        let v: serde_json::Value = serde_json::from_slice(&body).expect("next is JSON");
        let Some(state) = v["state"].as_i64() else { return run };
        n += 1;
        let answers = if n.is_multiple_of(5) {
            let (a, b) =
                tokio::join!(send(&client, submit(&base, &name, state)), send(&client, submit(&base, &name, state)));
            vec![a, b]
        } else {
            vec![send(&client, submit(&base, &name, state)).await]
        };
        for (status, body, took) in answers {
            run.latencies.push(took);
            match status {
                StatusCode::CREATED => {
                    let v: serde_json::Value = serde_json::from_slice(&body).expect("submitted is JSON");
                    run.created.push(v["label_id"].as_i64().expect("label_id"));
                }
                StatusCode::CONFLICT => run.conflicts += 1,
                other => run.unexpected.push((other.as_u16(), String::from_utf8_lossy(&body).into_owned())),
            }
        }
    }
}

/// Runs `labelers` labelers against the server at `base` (`http://127.0.0.1:PORT`).
pub async fn run_load(base: &str, labelers: usize) -> LoadRun {
    let client: HttpClient = Client::builder(TokioExecutor::new()).build_http();
    let start = Instant::now();
    let tasks: Vec<_> = (0..labelers)
        .map(|i| tokio::spawn(labeler(client.clone(), base.to_string(), format!("load-{i:02}"))))
        .collect();
    let mut all = LoadRun::default();
    for t in tasks {
        let r = t.await.expect("labeler task");
        all.created.extend(r.created);
        all.conflicts += r.conflicts;
        all.unexpected.extend(r.unexpected);
        all.latencies.extend(r.latencies);
    }
    all.wall = start.elapsed();
    all
}
