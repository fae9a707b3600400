//! Fuzz target: the labelling server's requests, through the real axum router over a real
//! preference database (the label tests' fixture: three states with their pictures).
//!
//! Input: one selector byte (method and route), then the path-and-query and the body,
//! separated by the first zero byte. Checked: no panic, never a server error (every bad
//! request is the client's, a 4xx with a message), and the label count grows by exactly
//! one for an accepted submission and not at all otherwise.

#![no_main]

#[allow(dead_code, unused_imports)]
#[path = "../../models/label/tests/common/mod.rs"]
mod common;

use std::sync::OnceLock;

use axum::Router;
use axum::body::Body;
use axum::http::{Method, Request, header};
use hpsg_label::{AppState, router};
use libfuzzer_sys::fuzz_target;
use tower::ServiceExt;

struct Server {
    fixture: common::Fixture,
    app: Router,
    runtime: tokio::runtime::Runtime,
}

fn server() -> &'static Server {
    static SERVER: OnceLock<Server> = OnceLock::new();
    SERVER.get_or_init(|| {
        let fixture = common::fixture(3);
        let app = router(AppState::new(fixture.open()));
        let runtime = tokio::runtime::Builder::new_current_thread().build().expect("runtime");
        Server { fixture, app, runtime }
    })
}

const ROUTES: [&str; 8] =
    ["/", "/label", "/api/next", "/api/labels", "/stats", "/api/stats", "/picture/", "/heightmap/"];

fuzz_target!(|data: &[u8]| {
    let [selector, rest @ ..] = data else { return };
    let (target, body) = match rest.iter().position(|&b| b == 0) {
        Some(i) => (&rest[..i], &rest[i + 1..]),
        None => (rest, &[][..]),
    };
    let Ok(target) = std::str::from_utf8(target) else { return };
    let method = if selector & 0x80 != 0 { Method::POST } else { Method::GET };
    let uri = format!("{}{target}", ROUTES[usize::from(selector & 7)]);
    let Ok(request) = Request::builder()
        .method(method.clone())
        .uri(&uri)
        .header(header::CONTENT_TYPE, if selector & 0x40 != 0 { "application/json" } else { "text/plain" })
        .body(Body::from(body.to_vec()))
    else {
        return;
    };
    let s = server();
    let labels_before = s.fixture.labels().len();
    let status = s.runtime.block_on(async { s.app.clone().oneshot(request).await.map(|r| r.status()) });
    let status = match status {
        Ok(status) => status,
        Err(never) => match never {},
    };
    assert!(!status.is_server_error(), "{method} {uri} with {} body bytes: {status}", body.len());
    let labels_after = s.fixture.labels().len();
    let accepted = method == Method::POST && uri.starts_with("/api/labels") && status.is_success();
    assert_eq!(labels_after, labels_before + usize::from(accepted), "{method} {uri}: {status}");
});
