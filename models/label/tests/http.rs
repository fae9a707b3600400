//! The HTTP interface in-process: the axum `Router` driven with `tower::ServiceExt::oneshot`
//! (no sockets): name validation, the next state, submitting ranked and skipped labels,
//! 409 on a second label, the picture routes' safety, and the stats in JSON and HTML.

mod common;

use axum::Router;
use axum::body::Body;
use axum::http::{Request, StatusCode, header};
use hpsg_label::{AppState, router};
use hpsg_prefs::{LabelerKind, LabelerName, NewLabel, Ranking, Rule, Verdict};
use tower::ServiceExt;

struct Reply {
    status: StatusCode,
    content_type: String,
    body: Vec<u8>,
}

impl Reply {
    fn text(&self) -> String {
        String::from_utf8_lossy(&self.body).into_owned()
    }
    fn json(&self) -> serde_json::Value {
        serde_json::from_slice(&self.body).unwrap_or_else(|e| panic!("not JSON ({e}): {}", self.text()))
    }
}

async fn send(app: &Router, req: Request<Body>) -> Reply {
    let res = app.clone().oneshot(req).await.expect("infallible");
    let status = res.status();
    let content_type =
        res.headers().get(header::CONTENT_TYPE).map(|v| v.to_str().unwrap_or("").to_owned()).unwrap_or_default();
    let body = axum::body::to_bytes(res.into_body(), 64 << 20).await.expect("body").to_vec();
    Reply { status, content_type, body }
}

async fn get(app: &Router, uri: &str) -> Reply {
    send(app, Request::get(uri).body(Body::empty()).expect("request")).await
}

async fn post_json(app: &Router, uri: &str, json: &serde_json::Value) -> Reply {
    let req = Request::post(uri)
        .header(header::CONTENT_TYPE, "application/json")
        .body(Body::from(json.to_string()))
        .expect("request");
    send(app, req).await
}

fn app(f: &common::Fixture) -> Router {
    router(AppState::new(f.open()))
}

#[tokio::test]
async fn start_page_and_name_validation() {
    let f = common::fixture(2);
    let app = app(&f);
    let r = get(&app, "/").await;
    assert_eq!(r.status, StatusCode::OK);
    assert!(r.content_type.starts_with("text/html"));
    assert!(r.text().contains("action=\"/label\""));

    for bad in ["/label", "/label?name=", "/label?name=..%2Fetc", "/label?name=%3Cscript%3E", "/label?name=a%20b"] {
        let r = get(&app, bad).await;
        assert_eq!(r.status, StatusCode::BAD_REQUEST, "{bad}");
        let text = r.text();
        assert!(text.contains("id=\"error\""), "{bad}: the start page with the error: {text}");
        assert!(!text.contains("<script>"), "{bad}: the name is escaped");
    }
    let r = get(&app, &format!("/api/next?name={}", "a".repeat(40))).await;
    assert_eq!(r.status, StatusCode::BAD_REQUEST);
    assert!(r.text().contains("invalid labeler name"), "{}", r.text());

    // A person cannot label under an oracle's name.
    f.open().labeler(&LabelerName::parse("oracle").unwrap(), LabelerKind::Oracle).unwrap();
    let r = get(&app, "/api/next?name=oracle").await;
    assert_eq!(r.status, StatusCode::CONFLICT, "{}", r.text());
    assert!(r.text().contains("oracle labeler"));
    let r = get(&app, "/label?name=oracle").await;
    assert_eq!(r.status, StatusCode::CONFLICT);
    assert!(r.content_type.starts_with("text/html"));
}

#[tokio::test]
async fn next_state_and_label_page() {
    let f = common::fixture(3);
    let app = app(&f);
    let r = get(&app, "/api/next?name=ana").await;
    assert_eq!(r.status, StatusCode::OK, "{}", r.text());
    let j = r.json();
    assert_eq!(j["labeler"], "ana");
    assert_eq!(j["state"], f.states[0].0);
    assert_eq!(j["candidates"].as_array().unwrap().len(), 4);
    assert_eq!(j["candidates"][0]["kind"], "argmax");
    assert_eq!(j["candidates"][1]["kind"], "explore");
    assert_eq!(j["progress"], serde_json::json!({"states": 3, "labelled": 0, "mine": 0}));

    let r = get(&app, "/label?name=%20ana%20").await;
    assert_eq!(r.status, StatusCode::OK);
    let page = r.text();
    assert!(page.contains(&format!("data-state=\"{}\"", f.states[0].0)));
    assert!(page.contains("data-name=\"ana\""));
    for i in 0..4 {
        for kind in ["before", "after", "front"] {
            assert!(page.contains(&format!("/picture/{}/{i}/{kind}", f.states[0].0)), "{i} {kind}");
        }
    }
    for rule in <Rule as strum::IntoEnumIterator>::iter() {
        assert!(page.contains(&hpsg_label::html::escape(rule.text())), "guideline {}", rule.number());
    }
}

#[tokio::test]
async fn submit_ranked_skip_and_conflict() {
    let f = common::fixture(3);
    let app = app(&f);
    let s = &f.states;
    let ranked = serde_json::json!({"name": "ana", "state": s[0].0, "order": [2, 0, 3, 1], "deciding_rule": 2, "duration_ms": 1234});
    let r = post_json(&app, "/api/labels", &ranked).await;
    assert_eq!(r.status, StatusCode::CREATED, "{}", r.text());
    let j = r.json();
    assert_eq!(j["next_state"], s[1].0);
    assert_eq!(j["progress"], serde_json::json!({"states": 3, "labelled": 1, "mine": 1}));

    // The same state again: 409 and nothing changes, even with a different ranking.
    let again = serde_json::json!({"name": "ana", "state": s[0].0, "order": [0, 1, 2, 3], "duration_ms": 5});
    let r = post_json(&app, "/api/labels", &again).await;
    assert_eq!(r.status, StatusCode::CONFLICT, "{}", r.text());
    assert!(r.text().contains("already been labelled by ana"));

    let skip =
        serde_json::json!({"name": "ana", "state": s[1].0, "skip": true, "deciding_rule": 6, "duration_ms": 800});
    let r = post_json(&app, "/api/labels", &skip).await;
    assert_eq!(r.status, StatusCode::CREATED, "{}", r.text());
    assert_eq!(r.json()["next_state"], s[2].0);

    let labels = f.labels();
    assert_eq!(labels.len(), 2);
    assert_eq!(labels[0].state, s[0]);
    assert_eq!(labels[0].verdict, Verdict::Ranked(Ranking::new([1, 3, 0, 2]).unwrap()));
    assert_eq!(labels[0].deciding_rule, Some(Rule::Collision));
    assert_eq!(labels[0].duration_ms, 1234);
    assert_eq!(labels[0].labeler_kind, LabelerKind::Human);
    assert_eq!(
        (labels[1].verdict, labels[1].deciding_rule, labels[1].duration_ms),
        (Verdict::Skip, Some(Rule::Success), 800)
    );

    // The next state skips what ana labelled; bo still starts at the first.
    assert_eq!(get(&app, "/api/next?name=ana").await.json()["state"], s[2].0);
    assert_eq!(get(&app, "/api/next?name=bo").await.json()["state"], s[0].0);
}

#[tokio::test]
async fn bad_submissions_are_4xx_and_store_nothing() {
    let f = common::fixture(1);
    let app = app(&f);
    let id = f.states[0].0;
    let cases = [
        (
            serde_json::json!({"name": "ana", "state": id, "order": [0, 0, 1, 2], "duration_ms": 1}),
            400,
            "invalid ranking",
        ),
        (
            serde_json::json!({"name": "ana", "state": id, "order": [0, 1, 2, 4], "duration_ms": 1}),
            400,
            "invalid ranking",
        ),
        (
            serde_json::json!({"name": "ana", "state": id, "skip": true, "order": [0, 1, 2, 3], "duration_ms": 1}),
            400,
            "skip",
        ),
        (serde_json::json!({"name": "ana", "state": id, "duration_ms": 1}), 400, "order"),
        (
            serde_json::json!({"name": "ana", "state": id, "skip": true, "deciding_rule": 7, "duration_ms": 1}),
            400,
            "guideline 7",
        ),
        (serde_json::json!({"name": "ana", "state": id, "skip": true, "duration_ms": 999_999_999_999u64}), 400, "week"),
        (serde_json::json!({"name": "../x", "state": id, "skip": true, "duration_ms": 1}), 400, "invalid labeler name"),
        (serde_json::json!({"name": "ana", "state": 999, "skip": true, "duration_ms": 1}), 404, "no state 999"),
        (serde_json::json!({"name": "ana", "state": id, "skip": true, "duration_ms": -1}), 422, ""),
        (serde_json::json!({"name": "ana", "state": id, "skip": true, "duration_ms": 1, "extra": 1}), 422, ""),
        (serde_json::json!({"name": "ana", "state": id, "order": [0, 1, 2], "duration_ms": 1}), 422, ""),
    ];
    for (body, status, says) in cases {
        let r = post_json(&app, "/api/labels", &body).await;
        assert_eq!(r.status.as_u16(), status, "{body}: {}", r.text());
        assert!(r.text().contains(says), "{body}: {}", r.text());
    }
    let r = send(
        &app,
        Request::post("/api/labels")
            .header(header::CONTENT_TYPE, "application/json")
            .body(Body::from("{not json"))
            .unwrap(),
    )
    .await;
    assert_eq!(r.status, StatusCode::BAD_REQUEST);
    let r = send(&app, Request::post("/api/labels").body(Body::from("{}")).unwrap()).await;
    assert_eq!(r.status, StatusCode::UNSUPPORTED_MEDIA_TYPE);
    assert_eq!(get(&app, "/api/labels").await.status, StatusCode::METHOD_NOT_ALLOWED);
    assert_eq!(get(&app, "/no/such/page").await.status, StatusCode::NOT_FOUND);
    assert!(f.labels().is_empty());
}

#[tokio::test]
async fn picture_routes_serve_only_the_states_pictures() {
    let f = common::fixture(2);
    let store = f.open();
    let id = f.states[0];
    let file = store.picture_path(id, hpsg_prefs::pictures::Picture::Front(2)).unwrap().unwrap();
    let expected = std::fs::read(&file).unwrap();
    // Files a traversal would aim at: beside the database, and the database itself.
    let secret = b"SECRET-NOT-A-PICTURE";
    std::fs::write(f.dir.path().join("secret.png"), secret).unwrap();
    std::fs::write(store.pictures_root().join("secret.png"), secret).unwrap();
    let db_bytes = std::fs::read(&f.db).unwrap();
    let app = app(&f);

    let r = get(&app, &format!("/picture/{}/2/front", id.0)).await;
    assert_eq!(r.status, StatusCode::OK);
    assert_eq!(r.content_type, "image/png");
    assert_eq!(r.body, expected);
    assert_eq!(get(&app, &format!("/heightmap/{}/color", id.0)).await.status, StatusCode::OK);
    assert_eq!(get(&app, &format!("/heightmap/{}/height", id.0)).await.status, StatusCode::OK);

    let i = id.0;
    let attacks = [
        format!("/picture/{i}/0/.."),
        format!("/picture/{i}/0/%2e%2e"),
        format!("/picture/{i}/%2e%2e/before"),
        format!("/picture/{i}/0/..%2F..%2Fsecret.png"),
        format!("/picture/{i}/0/%2E%2E%2F%2E%2E%2Fprefs.sqlite"),
        format!("/picture/{i}/0/before/../../secret.png"),
        format!("/picture/{i}/../../secret.png"),
        "/picture/..%2F..%2Fsecret.png/0/before".to_string(),
        "/picture/%2e%2e/0/before".to_string(),
        "/picture/%2Fetc%2Fpasswd/0/before".to_string(),
        "/picture//etc/passwd".to_string(),
        "/picture/1/0//etc/passwd".to_string(),
        format!("/picture/{i}/0/%2Fetc%2Fpasswd"),
        format!("/picture/{i}/0/secret"),
        format!("/picture/{i}/0/c0-before.png"),
        format!("/picture/{i}/4/before"),
        format!("/picture/{i}/99999999999999999999999/before"),
        format!("/picture/{i}/-1/before"),
        format!("/picture/{i}/0/Before"),
        "/picture/0/0/before".to_string(),
        "/picture/-1/0/before".to_string(),
        "/picture/999/0/before".to_string(),
        format!("/heightmap/{i}/..%2F..%2Fprefs.sqlite"),
        format!("/heightmap/{i}/depth"),
        format!("/heightmap/{i}/%2e%2e"),
        "/secret.png".to_string(),
        "/prefs.pictures/secret.png".to_string(),
        "/%2e%2e/secret.png".to_string(),
    ];
    for uri in &attacks {
        let r = get(&app, uri).await;
        assert!(
            r.status == StatusCode::BAD_REQUEST || r.status == StatusCode::NOT_FOUND,
            "{uri}: {} {}",
            r.status,
            r.text()
        );
        assert!(!r.body.windows(secret.len()).any(|w| w == secret), "{uri} leaked the secret");
        assert!(r.body != db_bytes && !r.body.starts_with(b"SQLite format"), "{uri} leaked the database");
        assert!(r.content_type.starts_with("text/plain"), "{uri}: {}", r.content_type);
    }
    assert_eq!(get(&app, &format!("/picture/{i}/4/before")).await.status, StatusCode::NOT_FOUND);
    assert_eq!(get(&app, &format!("/picture/{i}/0/sideways")).await.status, StatusCode::NOT_FOUND);
    assert_eq!(get(&app, "/picture/x/0/before").await.status, StatusCode::BAD_REQUEST);

    // A committed state whose file has gone: 404, not 500.
    std::fs::remove_file(&file).unwrap();
    let r = get(&app, &format!("/picture/{i}/2/front")).await;
    assert_eq!(r.status, StatusCode::NOT_FOUND);
    assert!(r.text().contains("c2-front.png"), "{}", r.text());
}

#[tokio::test]
async fn stats_json_and_html() {
    let f = common::fixture(3);
    let app = app(&f);
    let s = &f.states;
    let submit = |name: &str, state: i64, order: [usize; 4], rule: Option<u8>, ms: u64| serde_json::json!({"name": name, "state": state, "order": order, "deciding_rule": rule, "duration_ms": ms});
    for body in [
        submit("ana", s[0].0, [0, 1, 2, 3], Some(2), 1000),
        submit("ana", s[1].0, [0, 1, 2, 3], Some(3), 3000),
        submit("bo", s[0].0, [0, 1, 2, 3], None, 500),
        submit("bo", s[1].0, [1, 0, 2, 3], Some(3), 700),
    ] {
        assert_eq!(post_json(&app, "/api/labels", &body).await.status, StatusCode::CREATED);
    }
    let skip =
        serde_json::json!({"name": "ana", "state": s[2].0, "skip": true, "deciding_rule": 6, "duration_ms": 2000});
    assert_eq!(post_json(&app, "/api/labels", &skip).await.status, StatusCode::CREATED);
    {
        let mut store = f.open();
        let oracle = store.labeler(&LabelerName::parse("oracle-p0").unwrap(), LabelerKind::Oracle).unwrap();
        store
            .insert_label(&NewLabel {
                state: s[0],
                labeler: oracle.id,
                verdict: Verdict::Ranked(Ranking::new([3, 2, 1, 0]).unwrap()),
                deciding_rule: Some(Rule::Collision),
                duration_ms: 0,
            })
            .unwrap();
    }

    let r = get(&app, "/api/stats").await;
    assert_eq!(r.status, StatusCode::OK);
    assert!(r.content_type.starts_with("application/json"));
    let j = r.json();
    let labelers = j["labelers"].as_array().unwrap();
    let names: Vec<&str> = labelers.iter().map(|l| l["name"].as_str().unwrap()).collect();
    assert_eq!(names, ["ana", "bo", "oracle-p0"]);
    let ana = &labelers[0];
    assert_eq!(
        (ana["labels"].as_u64(), ana["skipped"].as_u64(), ana["median_ms"].as_u64()),
        (Some(3), Some(1), Some(2000))
    );
    let rules: Vec<u64> = ana["rules"].as_array().unwrap().iter().map(|r| r["count"].as_u64().unwrap()).collect();
    assert_eq!(rules, [0, 1, 1, 0, 0, 1]);
    assert_eq!(labelers[1]["no_rule"], 1);
    assert_eq!(labelers[2]["kind"], "oracle");
    let agreement = j["agreement"].as_array().unwrap();
    let pair = |a: &str, b: &str| agreement.iter().find(|p| p["a"] == a && p["b"] == b).unwrap().clone();
    let ab = pair("ana", "bo");
    assert_eq!((ab["counts"]["states"].as_u64(), ab["counts"]["concordant"].as_u64()), (Some(2), Some(11)));
    assert!((ab["pairwise_agreement"].as_f64().unwrap() - 11.0 / 12.0).abs() < 1e-9);
    assert!((ab["kendall_tau_b"].as_f64().unwrap() - 10.0 / 12.0).abs() < 1e-9);
    let ao = pair("ana", "oracle-p0");
    assert_eq!((ao["counts"]["states"].as_u64(), ao["kendall_tau_b"].as_f64()), (Some(1), Some(-1.0)));

    let r = get(&app, "/stats").await;
    assert_eq!(r.status, StatusCode::OK);
    let html = r.text();
    for needle in [
        "id=\"labelers\"",
        "id=\"agreement\"",
        "ana",
        "oracle-p0",
        "91.7%",
        "0.83",
        "-1.00",
        "2.0 s",
        "person and oracle",
    ] {
        assert!(html.contains(needle), "{needle} in the stats page");
    }
}
