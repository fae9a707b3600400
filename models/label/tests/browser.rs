//! The labelling page in a real browser: headless Chromium driven through chromedriver
//! (WebDriver, `fantoccini`). A labeler logs in by name, ranks three states from the
//! keyboard (one with a Backspace inside the ranking, one with its deciding guideline
//! marked by Shift+3, one by a click), enlarges a picture, skips one with S, and reorders
//! one by drag and drop; then the rows in SQLite must be exactly what was typed.
//! Screenshots go to `<target>/test-artifacts/`.
//!
//! Needs Debian's `chromium` and `chromium-driver` (`scripts/setup.sh` installs them);
//! without them this test fails and says so. `HPSG_CHROMIUM` and `HPSG_CHROMEDRIVER`
//! override their paths.

mod common;

use std::net::{Ipv4Addr, SocketAddr, TcpListener as StdListener, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use fantoccini::actions::{InputSource, KeyAction, KeyActions};
use fantoccini::key::Key;
use fantoccini::{Client, ClientBuilder, Locator};
use hpsg_label::AppState;
use hpsg_prefs::{Ranking, Rule, Verdict};

const WAIT: Duration = Duration::from_secs(20);

/// chromedriver, killed when the test ends however it ends.
struct Driver(Child);

impl Drop for Driver {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn tool(var: &str, default: &str) -> PathBuf {
    let path = std::env::var_os(var).map_or_else(|| PathBuf::from(default), PathBuf::from);
    assert!(
        path.is_file(),
        "{} not found: the browser test needs Debian's chromium and chromium-driver. \
         Run ./scripts/setup.sh (it installs them), or point {var} at the binary.",
        path.display()
    );
    path
}

fn free_port() -> u16 {
    let l = StdListener::bind((Ipv4Addr::LOCALHOST, 0)).expect("bind a free port");
    l.local_addr().expect("local addr").port()
}

fn start_chromedriver(bin: &Path, log: &Path) -> (Driver, u16) {
    let port = free_port();
    let child = Command::new(bin)
        .arg(format!("--port={port}"))
        .arg(format!("--log-path={}", log.display()))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap_or_else(|e| panic!("starting {}: {e}", bin.display()));
    let driver = Driver(child);
    let t0 = Instant::now();
    while TcpStream::connect(SocketAddr::from((Ipv4Addr::LOCALHOST, port))).is_err() {
        assert!(
            t0.elapsed() < WAIT,
            "chromedriver did not listen on port {port} within {WAIT:?}; see {}",
            log.display()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    (driver, port)
}

fn artifacts_dir() -> PathBuf {
    let target = std::env::var_os("CARGO_TARGET_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../../target"));
    let dir = target.join("test-artifacts");
    std::fs::create_dir_all(&dir).expect("create test-artifacts");
    dir
}

async fn press(client: &Client, keys: &[char]) {
    let mut seq = KeyActions::new("keyboard".into());
    for &k in keys {
        seq = seq.then(KeyAction::Down { value: k }).then(KeyAction::Up { value: k });
    }
    client.perform_actions(seq).await.expect("key actions");
}

async fn wait_for_state(client: &Client, id: i64) {
    client
        .wait()
        .at_most(WAIT)
        .for_element(Locator::Css(&format!("main#labeler[data-state=\"{id}\"][data-ready]")))
        .await
        .unwrap_or_else(|e| panic!("state {id} was not shown: {e}"));
}

async fn text(client: &Client, css: &str) -> String {
    client.find(Locator::Css(css)).await.unwrap_or_else(|e| panic!("{css}: {e}")).text().await.expect("text")
}

/// The candidate indices of the ranking row, left to right, and how many are ranked.
async fn ranking_row(client: &Client) -> (Vec<u64>, usize) {
    let v = client
        .execute(
            "const li = [...document.querySelectorAll('#order li')];
             return [li.map(l => Number(l.dataset.candidate)), li.filter(l => l.classList.contains('ranked')).length];",
            vec![],
        )
        .await
        .expect("read the ranking row");
    let row = v[0].as_array().expect("row").iter().map(|x| x.as_u64().expect("index")).collect();
    (row, v[1].as_u64().expect("count") as usize)
}

async fn save_screenshot(client: &Client, name: &str) -> PathBuf {
    let png = client.screenshot().await.expect("screenshot");
    assert!(png.starts_with(b"\x89PNG"), "the screenshot is a PNG");
    let path = artifacts_dir().join(name);
    std::fs::write(&path, png).expect("write screenshot");
    eprintln!("screenshot: {}", path.display());
    path
}

async fn session(client: &Client, base: &str, states: &[i64]) {
    client.goto(base).await.expect("open the start page");
    let name = client.wait().at_most(WAIT).for_element(Locator::Id("name")).await.expect("name field");
    name.send_keys("tester").await.expect("type the name");
    client.find(Locator::Id("start")).await.expect("start button").click().await.expect("click start");

    // State 1: 3, 1, 4, 2 then Enter.
    wait_for_state(client, states[0]).await;
    assert!(text(client, "header").await.contains("tester"));
    press(client, &['3', '1', '4', '2']).await;
    assert_eq!(ranking_row(client).await, (vec![2, 0, 3, 1], 4));
    assert!(text(client, "#place2").await.contains("1st"));
    // Shift+3 marks guideline 3 as the deciding one (and ranks nothing).
    let shift: char = Key::Shift.into();
    let mut seq = KeyActions::new("keyboard".into());
    for action in [
        KeyAction::Down { value: shift },
        KeyAction::Down { value: '3' },
        KeyAction::Up { value: '3' },
        KeyAction::Up { value: shift },
    ] {
        seq = seq.then(action);
    }
    client.perform_actions(seq).await.expect("shift+3");
    let chosen = client.find(Locator::Css("#rules li.chosen")).await.expect("a chosen guideline");
    assert_eq!(chosen.attr("data-rule").await.expect("attr").as_deref(), Some("3"));
    assert_eq!(ranking_row(client).await, (vec![2, 0, 3, 1], 4));
    press(client, &[Key::Enter.into()]).await;

    // State 2: 2, 4, Backspace (undoes the 4), 1, 4, 3, Enter: order 2, 1, 4, 3.
    wait_for_state(client, states[1]).await;
    press(client, &['2', '4']).await;
    assert_eq!(ranking_row(client).await.1, 2);
    press(client, &[Key::Backspace.into()]).await;
    assert_eq!(ranking_row(client).await, (vec![1, 0, 2, 3], 1));
    // Enter with an incomplete ranking submits nothing.
    press(client, &[Key::Enter.into()]).await;
    press(client, &['1', '4', '3', Key::Enter.into()]).await;

    // State 3: a click enlarges a front view, Esc closes it; then S skips.
    wait_for_state(client, states[2]).await;
    client.find(Locator::Css("#card0 img.strip")).await.expect("front view").click().await.expect("click it");
    let zoomed = client.find(Locator::Id("zoomimg")).await.expect("zoom picture");
    assert!(zoomed.is_displayed().await.expect("displayed?"), "a click shows the picture enlarged");
    let src = zoomed.attr("src").await.expect("src").unwrap_or_default();
    assert!(src.ends_with(&format!("/picture/{}/0/front", states[2])), "{src}");
    save_screenshot(client, "label-zoom.png").await;
    press(client, &[Key::Escape.into()]).await;
    assert!(!zoomed.is_displayed().await.expect("displayed?"), "Esc closes the enlarged picture");
    press(client, &['s']).await;

    // State 4: 4, 3, the deciding guideline by a click, a screenshot, then 2, 1, Enter.
    wait_for_state(client, states[3]).await;
    press(client, &['4', '3']).await;
    client.find(Locator::Id("rule2")).await.expect("guideline 2").click().await.expect("click guideline 2");
    assert!(text(client, "#status").await.contains("2 left"));
    save_screenshot(client, "label-page.png").await;
    press(client, &['2', '1', Key::Enter.into()]).await;

    // State 5: drag candidate 4's chip onto candidate 1's. WebDriver's pointer actions do
    // not start HTML5 drags in Chromium, so the drag events are dispatched from script,
    // with one DataTransfer, as the browser would: dragstart, dragover, drop, dragend.
    wait_for_state(client, states[4]).await;
    client
        .execute(
            "const src = document.getElementById('chip3'), dst = document.getElementById('chip0');
             const dt = new DataTransfer();
             const fire = (el, type) => el.dispatchEvent(new DragEvent(type, {bubbles: true, cancelable: true, dataTransfer: dt}));
             fire(src, 'dragstart'); fire(dst, 'dragenter'); fire(dst, 'dragover'); fire(dst, 'drop'); fire(src, 'dragend');",
            vec![],
        )
        .await
        .expect("drag and drop");
    assert_eq!(ranking_row(client).await, (vec![3, 0, 1, 2], 4));
    press(client, &[Key::Enter.into()]).await;

    client.wait().at_most(WAIT).for_element(Locator::Id("done")).await.expect("the all-done page");
    client.goto(&format!("{base}stats")).await.expect("open the stats page");
    assert!(text(client, "#labelers").await.contains("tester"));
    save_screenshot(client, "stats-page.png").await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn label_in_headless_chromium() {
    let chromium = tool("HPSG_CHROMIUM", "/usr/bin/chromium");
    let chromedriver = tool("HPSG_CHROMEDRIVER", "/usr/bin/chromedriver");
    let f = common::fixture(5);
    let states: Vec<i64> = f.states.iter().map(|s| s.0).collect();

    let listener = tokio::net::TcpListener::bind((Ipv4Addr::LOCALHOST, 0)).await.expect("bind the server");
    let base = format!("http://{}/", listener.local_addr().expect("server addr"));
    let server = tokio::spawn(hpsg_label::serve(listener, AppState::new(f.open())));

    let profile = tempfile::tempdir().expect("profile dir");
    let (_driver, port) = start_chromedriver(&chromedriver, &artifacts_dir().join("chromedriver.log"));
    let mut caps = serde_json::Map::new();
    caps.insert(
        "goog:chromeOptions".into(),
        serde_json::json!({
            "binary": chromium,
            "args": [
                "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                "--disable-background-networking", "--disable-component-update", "--disable-sync",
                "--disable-dev-shm-usage", "--window-size=1600,1000",
                format!("--user-data-dir={}", profile.path().display()),
            ],
        }),
    );
    let client = ClientBuilder::new(hyper_util::client::legacy::connect::HttpConnector::new())
        .capabilities(caps)
        .connect(&format!("http://127.0.0.1:{port}"))
        .await
        .unwrap_or_else(|e| panic!("starting headless Chromium through chromedriver: {e}"));

    // Run the session, then always close the browser before reporting a failure.
    let outcome = tokio::spawn({
        let client = client.clone();
        let base = base.clone();
        let states = states.clone();
        async move { session(&client, &base, &states).await }
    })
    .await;
    let _ = client.close().await;
    server.abort();
    if let Err(e) = outcome {
        std::panic::resume_unwind(e.into_panic());
    }

    let labels: Vec<_> = f.labels().into_iter().filter(|l| l.labeler.as_str() == "tester").collect();
    let got: Vec<_> = labels.iter().map(|l| (l.state.0, l.verdict, l.deciding_rule)).collect();
    let ranked = |order| Verdict::Ranked(Ranking::from_order(order).unwrap());
    assert_eq!(
        got,
        vec![
            (states[0], ranked([2, 0, 3, 1]), Some(Rule::Slope)),
            (states[1], ranked([1, 0, 3, 2]), None),
            (states[2], Verdict::Skip, Some(Rule::Success)),
            (states[3], ranked([3, 2, 1, 0]), Some(Rule::Collision)),
            (states[4], ranked([3, 0, 1, 2]), None),
        ]
    );
    for l in &labels {
        assert!(l.duration_ms > 0, "state {}: duration {} ms", l.state, l.duration_ms);
    }
}
