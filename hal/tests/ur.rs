//! The UR link against the fake UR controller over loopback TCP: the RTDE client's
//! handshake, recipe refusals, state streaming, watchdog, dropped connection and protective
//! stop; the dashboard client; and the fake against an independent peer, ur_rtde 1.6.5 (the
//! venv made by scripts/setup.sh) as RTDE and dashboard client.

use hpsg_hal::geometry::UrPose;
use hpsg_hal::kinematics::UrParams;
use hpsg_hal::ur::command::{Command, CommandKind, INPUT_NAMES, ScriptStatus};
use hpsg_hal::ur::rtde::package::ControllerVersion;
use hpsg_hal::ur::rtde::recipe::RecipeError;
use hpsg_hal::ur::script;
use hpsg_hal::ur::state::OUTPUT_NAMES;
use hpsg_hal::ur::{
    DashboardClient, DashboardError, FakeUr, FakeUrConfig, RobotMode, RtdeClient, RtdeConfig, RtdeError, RuntimeState,
    SafetyMode, UrFault,
};
mod common;

use common::{Kill, peer_json, peer_python, script};
use std::io::{BufRead, BufReader, Write};
use std::process::{Command as Process, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

fn fake(config: FakeUrConfig) -> FakeUr {
    FakeUr::spawn(config).expect("fake UR on loopback")
}

/// A client of `fake`; the watchdog is generous (50 ms) except where a test is about it, so
/// a loaded machine does not trip it.
fn config(fake: &FakeUr) -> RtdeConfig {
    RtdeConfig { port: fake.rtde_addr().port(), watchdog_periods: 25, ..RtdeConfig::new("127.0.0.1") }
}

fn wait_until(what: &str, timeout: Duration, mut done: impl FnMut() -> bool) {
    let deadline = Instant::now() + timeout;
    while !done() {
        assert!(Instant::now() < deadline, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(2));
    }
}

fn expected_pose(q: &[f64; 6]) -> UrPose {
    UrPose::from_isometry(&UrParams::official().fk(q))
}

#[test]
fn handshake_then_state_streams_at_500_hz_on_an_e_series_controller() {
    let fake = fake(FakeUrConfig::default());
    let client = RtdeClient::connect(&config(&fake)).expect("handshake");
    assert_eq!(client.controller_version(), ControllerVersion { major: 5, minor: 11, bugfix: 1, build: 108318 });
    assert_eq!(client.frequency_hz(), 500.0);
    assert_eq!(client.output_recipe().payload_len(), 268);
    assert!(client.input_recipe().is_some());

    let log = fake.wait_session(0, Duration::from_secs(2), |s| s.started).expect("session started");
    assert_eq!(log.protocol_version, Some(2));
    assert!(log.asked_version);
    assert_eq!(log.output_frequency_hz, Some(500.0));
    assert_eq!(log.output_names, OUTPUT_NAMES);
    assert_eq!(log.input_names, INPUT_NAMES);

    let first = client.wait_sample(None, Duration::from_secs(2)).expect("a first state");
    let q = FakeUrConfig::default().initial_q;
    assert_eq!(first.state.actual_q_rad, q);
    assert_eq!(first.state.target_q_rad, q);
    assert_eq!(first.state.actual_qd_rad_s, [0.0; 6]);
    assert_eq!(first.state.base_from_tcp, expected_pose(&q), "actual_TCP_pose is the fake's FK, bit for bit");
    assert_eq!(first.state.robot_mode, RobotMode::Running);
    assert_eq!(first.state.safety_mode, SafetyMode::Normal);
    assert_eq!(first.state.runtime_state, RuntimeState::Stopped, "no program uploaded yet");

    std::thread::sleep(Duration::from_millis(600));
    let later = client.latest().expect("state");
    assert!(later.index > first.index + 100, "{} packages in 0.6 s", later.index - first.index);
    assert!(later.received_at_ns > first.received_at_ns);
    let dt = later.state.timestamp_s - first.state.timestamp_s;
    assert!(dt > 0.3 && dt < 1.5, "controller time advanced {dt} s");
    let ticks = later.state.timestamp_s / 0.002;
    assert!((ticks - ticks.round()).abs() < 1e-6, "timestamps on the 2 ms cycle: {}", later.state.timestamp_s);
    let stats = client.stats();
    assert_eq!(stats.packages, later.index + 1);
    assert!(stats.mean_interval_s > 0.0015 && stats.mean_interval_s < 0.004, "{stats:?}");
    assert!(stats.min_interval_s <= stats.mean_interval_s && stats.mean_interval_s <= stats.max_interval_s);
    assert!(client.fault().is_none(), "{:?}", client.fault());
    drop(client);
    let log = fake.wait_session(0, Duration::from_secs(2), |s| s.paused).expect("the client pauses on drop");
    assert!(log.data_packages_sent > 100);
}

#[test]
fn a_cb_series_controller_streams_at_125_hz() {
    let fake = fake(FakeUrConfig {
        version: ControllerVersion { major: 3, minor: 15, bugfix: 7, build: 0 },
        ..FakeUrConfig::default()
    });
    let client = RtdeClient::connect(&config(&fake)).expect("handshake");
    assert_eq!(client.frequency_hz(), 125.0);
    let log = fake.wait_session(0, Duration::from_secs(2), |s| s.started).expect("started");
    assert_eq!(log.output_frequency_hz, Some(125.0));
    let first = client.wait_sample(None, Duration::from_secs(2)).expect("state");
    std::thread::sleep(Duration::from_millis(400));
    let n = client.latest().expect("state").index - first.index;
    assert!((30..=70).contains(&n), "{n} packages in 0.4 s at 125 Hz");
    // A frequency above the controller's maximum is refused before any recipe is set up.
    let err = RtdeClient::connect(&RtdeConfig { frequency_hz: Some(500.0), ..config(&fake) }).err();
    assert!(matches!(err, Some(RtdeError::Frequency { max_hz: 125.0, .. })), "{err:?}");
}

#[test]
fn an_unknown_output_variable_is_refused_naming_it() {
    let fake = fake(FakeUrConfig { missing_outputs: vec!["output_int_register_1".into()], ..FakeUrConfig::default() });
    let err = RtdeClient::connect(&config(&fake)).err().expect("refused");
    let RtdeError::Recipe(RecipeError::NotFound { names, .. }) = &err else { panic!("{err:?}") };
    assert_eq!(names, &["output_int_register_1"]);
    let msg = err.to_string();
    assert!(
        msg.contains("output recipe refused") && msg.contains("output_int_register_1") && msg.contains("NOT_FOUND"),
        "{msg}"
    );
}

#[test]
fn a_taken_input_register_is_refused_naming_it() {
    let taken = FakeUrConfig { inputs_in_use: vec!["input_double_register_3".into()], ..FakeUrConfig::default() };
    let fake = fake(taken);
    let err = RtdeClient::connect(&config(&fake)).err().expect("refused");
    assert_eq!(err, RtdeError::Recipe(RecipeError::InUse { names: vec!["input_double_register_3".into()] }));
    assert!(err.to_string().contains("IN_USE"), "{err}");
    // Without the input recipe the state still streams (a read-only link).
    let client = RtdeClient::connect(&RtdeConfig { inputs: false, ..config(&fake) }).expect("outputs only");
    assert!(client.input_recipe().is_none());
    client.wait_sample(None, Duration::from_secs(2)).expect("state");
    assert_eq!(client.send_command(&Command::stop_j(1, 1.0)), Err(RtdeError::NoInputRecipe));
}

#[test]
fn a_non_rtde_server_is_a_clear_protocol_error() {
    let fake = fake(FakeUrConfig::default());
    // The dashboard greets with text: "Co" read as a size is 17263 bytes.
    let cfg = RtdeConfig { port: fake.dashboard_addr().port(), ..RtdeConfig::new("127.0.0.1") };
    let err = RtdeClient::connect(&cfg).err().expect("refused");
    assert!(err.to_string().contains("17263 bytes exceeds"), "{err}");
    // Nothing listening: a connect error naming the address.
    let closed = { std::net::TcpListener::bind("127.0.0.1:0").expect("bind").local_addr().expect("addr").port() };
    let err = RtdeClient::connect(&RtdeConfig { port: closed, ..RtdeConfig::new("127.0.0.1") }).err().expect("refused");
    assert!(matches!(err, RtdeError::Connect { .. }), "{err:?}");
}

#[test]
fn the_uploaded_motion_script_acknowledges_commands_confirmed_by_the_controller_state() {
    let fake = fake(FakeUrConfig::default());
    let client = RtdeClient::connect(&config(&fake)).expect("handshake");
    let start = client.wait_sample(None, Duration::from_secs(2)).expect("state").state.actual_q_rad;
    let mut target = start;
    target[0] += 0.2;
    target[5] -= 0.1;

    // Negative control: without a running program nothing acknowledges a command.
    let early =
        Command { sequence: 1, kind: CommandKind::MoveJ, target, speed: 2.0, acceleration: 4.0, force_limit_n: 0.0 };
    client.send_command(&early).expect("sent");
    std::thread::sleep(Duration::from_millis(100));
    let s = client.latest().expect("state").state;
    assert_eq!((s.ack_sequence, s.runtime_state, s.actual_q_rad), (0, RuntimeState::Stopped, start));

    // A malformed program is refused and changes nothing.
    let host = "127.0.0.1";
    let port = fake.script_addr().port();
    let mut raw = std::net::TcpStream::connect(fake.script_addr()).expect("script port");
    raw.write_all(b"movej([0,0,0,0,0,0])\n").expect("send");
    drop(raw);
    wait_until("the refusal", Duration::from_secs(3), || fake.programs().len() == 1);
    assert!(fake.programs()[0].as_ref().is_err_and(|e| e.contains("def")), "{:?}", fake.programs());

    let program = script::motion_program(&UrPose::default());
    script::upload(host, port, &program, Duration::from_secs(1)).expect("upload");
    wait_until("the program runs", Duration::from_secs(3), || {
        client.latest().is_some_and(|s| s.state.runtime_state == RuntimeState::Playing)
    });
    assert_eq!(fake.programs().get(1), Some(&Ok(program.text().to_owned())), "received byte for byte");

    let cmd =
        Command { sequence: 2, kind: CommandKind::MoveJ, target, speed: 2.0, acceleration: 4.0, force_limit_n: 0.0 };
    client.send_command(&cmd).expect("sent");
    wait_until("the script acknowledges", Duration::from_secs(2), || {
        client.latest().is_some_and(|s| s.state.ack_sequence == 2)
    });
    wait_until("the motion ends", Duration::from_secs(3), || {
        client.latest().is_some_and(|s| ScriptStatus::from_code(s.state.script_status) == ScriptStatus::Done)
    });
    let s = client.latest().expect("state").state;
    assert_eq!(s.actual_q_rad, target);
    assert_eq!(s.base_from_tcp, expected_pose(&target));
    assert_eq!(fake.commands().last(), Some(&cmd));
    // A stop during a motion: acknowledged, the arm holds short of the target.
    let back = Command {
        sequence: 3,
        kind: CommandKind::MoveL,
        target: start,
        speed: 0.2,
        acceleration: 1.0,
        force_limit_n: 0.0,
    };
    client.send_command(&back).expect("sent");
    wait_until("moving", Duration::from_secs(2), || client.latest().is_some_and(|s| s.state.ack_sequence == 3));
    std::thread::sleep(Duration::from_millis(100));
    client.send_command(&Command::stop_j(4, 4.0)).expect("stop");
    wait_until("the stop is acknowledged", Duration::from_secs(2), || {
        client.latest().is_some_and(|s| s.state.ack_sequence == 4)
    });
    let held = client.latest().expect("state").state.actual_q_rad;
    std::thread::sleep(Duration::from_millis(100));
    let s = client.latest().expect("state").state;
    assert_eq!(s.actual_q_rad, held, "holds after stopj");
    assert!(s.actual_q_rad != start && s.actual_q_rad != target, "stopped on the way: {:?}", s.actual_q_rad);
}

#[test]
fn the_watchdog_fires_on_stalled_packages_and_stops() {
    let fake = fake(FakeUrConfig::default());
    let client = RtdeClient::connect(&RtdeConfig { watchdog_periods: 3, ..config(&fake) }).expect("handshake");
    client.wait_sample(None, Duration::from_secs(2)).expect("state");
    fake.set_stalled(true);
    wait_until("the watchdog", Duration::from_secs(2), || client.is_faulted());
    let Some(UrFault::Watchdog { silent_s, limit_s, periods }) = client.fault() else { panic!("{:?}", client.fault()) };
    assert_eq!(periods, 3);
    assert!((limit_s - 0.006).abs() < 1e-9, "3 periods at 500 Hz: {limit_s}");
    assert!(silent_s >= limit_s, "{silent_s} < {limit_s}");
    // ppoll fires within ~0.1 ms of the limit on an idle machine; allow for a loaded one.
    assert!(silent_s < 0.03, "fired {silent_s} s after the last package");
    // The fault sent one stop through the input registers, and no command goes after it.
    wait_until("the stop reaches the script", Duration::from_secs(2), || {
        fake.commands().last().is_some_and(|c| c.kind == CommandKind::StopJ)
    });
    let before = fake.commands().len();
    let err = client.send_command(&Command::stop_j(99, 1.0)).expect_err("faulted");
    assert!(matches!(err, RtdeError::Faulted(UrFault::Watchdog { .. })), "{err:?}");
    assert!(matches!(client.state(), Err(RtdeError::Faulted(_))));
    fake.set_stalled(false);
    std::thread::sleep(Duration::from_millis(50));
    assert_eq!(fake.commands().len(), before, "nothing sent after the fault");
    assert!(client.is_faulted(), "a link fault stays latched when packages resume");
}

#[test]
fn a_dropped_connection_is_a_fault() {
    let fake = fake(FakeUrConfig::default());
    let client = RtdeClient::connect(&config(&fake)).expect("handshake");
    client.wait_sample(None, Duration::from_secs(2)).expect("state");
    fake.drop_connections();
    wait_until("the fault", Duration::from_secs(2), || client.is_faulted());
    let fault = client.fault().expect("fault");
    assert!(matches!(fault, UrFault::ConnectionLost { .. }), "{fault:?}");
    assert!(fault.is_link_fault());
    let err = client.wait_sample(Some(u64::MAX - 1), Duration::from_millis(200)).expect_err("no more state");
    assert!(matches!(err, RtdeError::Faulted(UrFault::ConnectionLost { .. })), "{err:?}");
}

#[test]
fn a_protective_stop_is_visible_in_rtde_and_the_dashboard_and_is_never_cleared_silently() {
    let fake = fake(FakeUrConfig { unlock_delay: Duration::from_millis(300), ..FakeUrConfig::default() });
    let client = RtdeClient::connect(&config(&fake)).expect("handshake");
    let mut dash =
        DashboardClient::connect("127.0.0.1", fake.dashboard_addr().port(), Duration::from_secs(1)).expect("dashboard");
    assert_eq!(dash.safety_mode(), Ok(SafetyMode::Normal));
    assert_eq!(dash.check_safety(), Ok(Ok(SafetyMode::Normal)));
    client.wait_sample(None, Duration::from_secs(2)).expect("state");

    fake.protective_stop();
    wait_until("the safety fault", Duration::from_secs(2), || client.is_faulted());
    assert_eq!(client.fault(), Some(UrFault::Safety { mode: SafetyMode::ProtectiveStop }));
    wait_until("the stop reaches the script", Duration::from_secs(2), || {
        fake.commands().last().is_some_and(|c| c.kind == CommandKind::StopJ)
    });
    // The state keeps streaming through a safety fault.
    let a = client.latest().expect("state");
    let b = client.wait_sample(Some(a.index), Duration::from_secs(1)).expect("more state");
    assert_eq!(b.state.safety_mode, SafetyMode::ProtectiveStop);
    assert_eq!(dash.safety_mode(), Ok(SafetyMode::ProtectiveStop));
    assert_eq!(dash.check_safety(), Ok(Err(UrFault::Safety { mode: SafetyMode::ProtectiveStop })));
    assert!(client.send_command(&Command::stop_j(5, 1.0)).is_err());
    assert!(client.clear_safety_fault().is_err(), "still stopped");

    // Too early: the controller refuses, and says why.
    let err = dash.unlock_protective_stop().expect_err("within the unlock delay");
    let DashboardError::UnlockRefused(reply) = &err else { panic!("{err:?}") };
    assert!(reply.starts_with("Cannot unlock protective stop until 5s after occurrence"), "{reply}");
    std::thread::sleep(Duration::from_millis(350));
    dash.unlock_protective_stop().expect("unlocked");
    wait_until("normal safety mode", Duration::from_secs(2), || {
        client.latest().is_some_and(|s| s.state.safety_mode == SafetyMode::Normal)
    });
    assert!(client.is_faulted(), "unlocking does not clear the cell's fault by itself");
    client.clear_safety_fault().expect("cleared after the unlock");
    assert!(!client.is_faulted());
    let seq = client.last_sequence() + 1;
    client.send_command(&Command::stop_j(seq, 1.0)).expect("commands flow again");
}

#[test]
fn dashboard_power_on_brake_release_and_typed_replies() {
    let fake = fake(FakeUrConfig { robot_mode: RobotMode::PowerOff, remote_control: false, ..FakeUrConfig::default() });
    let mut dash =
        DashboardClient::connect("127.0.0.1", fake.dashboard_addr().port(), Duration::from_secs(1)).expect("dashboard");
    assert_eq!(dash.robot_mode(), Ok(RobotMode::PowerOff));
    dash.power_on().expect("power on");
    assert_eq!(dash.robot_mode(), Ok(RobotMode::Idle));
    dash.brake_release().expect("brake release");
    assert_eq!(dash.robot_mode(), Ok(RobotMode::Running));
    dash.close_safety_popup().expect("popup");
    assert_eq!(dash.is_in_remote_control(), Ok(false));
    assert_eq!(dash.command("bogus").as_deref(), Ok("could not understand: 'bogus'"));
    assert_eq!(
        fake.dashboard_commands(),
        [
            "robotmode",
            "power on",
            "robotmode",
            "brake release",
            "robotmode",
            "close safety popup",
            "is in remote control",
            "bogus"
        ]
    );
    fake.drop_connections();
    let err = dash.robot_mode().expect_err("connection gone");
    assert!(matches!(err, DashboardError::Closed { .. } | DashboardError::Io { .. }), "{err:?}");
    // The RTDE port sends no greeting: a timeout naming the greeting.
    let err = DashboardClient::connect("127.0.0.1", fake.rtde_addr().port(), Duration::from_millis(200)).err();
    assert!(matches!(&err, Some(DashboardError::Timeout { command, .. }) if command == "<greeting>"), "{err:?}");
}

/// Receive → command latency and receive jitter over 10,000 packages (20 s at 500 Hz):
/// `cargo test -p hpsg-hal --test ur -- --ignored --nocapture latency`.
#[test]
#[ignore = "20 s; run explicitly for the latency report"]
fn latency_and_jitter_over_10000_packages() {
    let fake = fake(FakeUrConfig::default());
    let client = RtdeClient::connect(&config(&fake)).expect("handshake");
    let mut last = client.wait_sample(None, Duration::from_secs(2)).expect("state");
    let mut latencies_us = Vec::with_capacity(10_000);
    let mut missed = 0u64;
    for i in 0..10_000 {
        let s = client.wait_sample(Some(last.index), Duration::from_secs(1)).expect("state");
        missed += s.index - last.index - 1;
        client.send_command(&Command::stop_j(i + 1, 1.0)).expect("send");
        latencies_us.push((hpsg_hal::frame::monotonic_now_ns() - s.received_at_ns) as f64 / 1e3);
        last = s;
    }
    latencies_us.sort_by(f64::total_cmp);
    let p = |q: f64| latencies_us[((latencies_us.len() - 1) as f64 * q) as usize];
    let stats = client.stats();
    println!(
        "receive->send latency us: p50 {:.1} p99 {:.1} max {:.1}; packages {} (missed by the loop: {missed}); \
         interval mean {:.1} us, jitter (sd) {:.1} us, min {:.1} us, max {:.1} us",
        p(0.5),
        p(0.99),
        p(1.0),
        stats.packages,
        stats.mean_interval_s * 1e6,
        stats.jitter_s * 1e6,
        stats.min_interval_s * 1e6,
        stats.max_interval_s * 1e6
    );
    assert!(client.fault().is_none());
}

// ---- ur_rtde peer -------------------------------------------------------------------------

/// The peer tests bind the fixed port 30004: one at a time.
static PORT_30004: Mutex<()> = Mutex::new(());

/// The fake on 127.0.0.1:30004, or `None` (test skipped, reason printed) when it is taken.
fn fake_on_30004(cfg: FakeUrConfig) -> Option<FakeUr> {
    match FakeUr::spawn(FakeUrConfig { rtde_addr: "127.0.0.1:30004".parse().expect("addr"), ..cfg }) {
        Ok(f) => Some(f),
        Err(e) if e.kind() == std::io::ErrorKind::AddrInUse => {
            eprintln!("SKIPPED: 127.0.0.1:30004 is taken ({e}); ur_rtde's RTDEReceiveInterface only connects to 30004");
            None
        }
        Err(e) => panic!("fake UR: {e}"),
    }
}

/// ur_rtde's default receive recipe (no variable list): every variable it asks for, with
/// the versions' extras, decoded by ur_rtde's own type table from the fake's packages.
#[test]
fn ur_rtde_default_recipe_decodes_the_fakes_packages_on_e_series_and_cb3() {
    let _serial = PORT_30004.lock().unwrap_or_else(|p| p.into_inner());
    let script = script("ur_rtde_peer.py");
    for (version, hz) in [
        (ControllerVersion { major: 5, minor: 11, bugfix: 1, build: 108318 }, 500.0),
        (ControllerVersion { major: 3, minor: 15, bugfix: 7, build: 0 }, 125.0),
    ] {
        let Some(fake) = fake_on_30004(FakeUrConfig { version, ..FakeUrConfig::default() }) else { return };
        fake.set_external_force(12.5);
        let v = peer_json(
            Process::new(peer_python()).arg(&script).arg("default").arg("127.0.0.1"),
            &format!("ur_rtde ({version})"),
        );
        let log = &fake.sessions()[0];
        assert_eq!(log.output_frequency_hz, Some(hz), "{version}");
        let names = &log.output_names;
        assert!(names.len() > 40, "{names:?}");
        assert_eq!(names.iter().any(|n| n == "ft_raw_wrench"), version.major == 5, "ft_raw_wrench only from 5.9");
        assert!(names.iter().any(|n| n == "payload_inertia") && names.iter().any(|n| n == "output_double_register_19"));
        // Values after ~50 variables of mixed sizes come out right only if every size matched.
        let q: Vec<f64> = serde_json::from_value(v["actual_q"].clone()).expect("q");
        let want = FakeUrConfig::default().initial_q;
        assert!(q.iter().zip(want).all(|(a, b)| (a - b).abs() < 1e-12), "{q:?}");
        assert_eq!(v["actual_TCP_force"], serde_json::json!([0.0, 0.0, 12.5, 0.0, 0.0, 0.0]));
        assert_eq!(v["joint_mode"], serde_json::json!([0, 0, 0, 0, 0, 0]));
        assert_eq!((v["robot_mode"].clone(), v["safety_mode"].clone()), (serde_json::json!(7), serde_json::json!(1)));
        assert_eq!(v["speed_scaling"], 1.0);
        assert_eq!(
            (v["output_int_register_12"].clone(), v["output_double_register_19"].clone()),
            (serde_json::json!(0), serde_json::json!(0.0))
        );
        drop(fake);
    }
}

#[test]
fn ur_rtde_receive_interface_and_dashboard_client_against_the_fake() {
    let _serial = PORT_30004.lock().unwrap_or_else(|p| p.into_inner());
    let cfg = FakeUrConfig { unlock_delay: Duration::ZERO, robot_mode: RobotMode::PowerOff, ..FakeUrConfig::default() };
    let Some(fake) = fake_on_30004(cfg.clone()) else { return };
    let script = script("ur_rtde_peer.py");
    let mut child = Kill(
        Process::new(peer_python())
            .arg(script)
            .arg("session")
            .arg("127.0.0.1")
            .arg(fake.dashboard_addr().port().to_string())
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("python"),
    );
    let stdout = child.0.stdout.take().expect("stdout");
    let stderr = child.0.stderr.take().expect("stderr");
    let err_text = std::thread::spawn(move || std::io::read_to_string(stderr).unwrap_or_default());
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            let _ = tx.send(line);
        }
    });
    let next_json = |what: &str| -> serde_json::Value {
        match rx.recv_timeout(Duration::from_secs(30)) {
            Ok(line) => serde_json::from_str(&line).unwrap_or_else(|e| panic!("{what}: not JSON ({e}): {line}")),
            Err(_) => panic!("{what}: no line from the ur_rtde peer"),
        }
    };
    let v = match std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| next_json("phase 1"))) {
        Ok(v) => v,
        Err(_) => {
            let _ = child.0.kill();
            panic!("ur_rtde peer failed:\n{}", err_text.join().unwrap_or_default());
        }
    };

    // The NOT_FOUND answer made ur_rtde raise, naming the variable.
    let nf = v["not_found_error"].as_str().expect("ur_rtde raised");
    assert!(nf.contains("no_such_variable") && !nf.contains("actual_q"), "{nf}");
    // What ur_rtde decoded is what the fake serves.
    let s = &v["state"];
    let q = cfg.initial_q;
    let as_vec = |x: &serde_json::Value| -> Vec<f64> {
        x.as_array().expect("array").iter().map(|f| f.as_f64().expect("number")).collect()
    };
    // Within 1e-12: Python prints the shortest round-trip repr, serde_json's default float
    // parser may land one ulp away.
    let close = |got: Vec<f64>, want: [f64; 6], what: &str| {
        assert!(
            got.len() == 6 && got.iter().zip(want).all(|(g, w)| (g - w).abs() < 1e-12),
            "{what}: {got:?} vs {want:?}"
        );
    };
    close(as_vec(&s["actual_q"]), q, "actual_q");
    close(as_vec(&s["target_q"]), q, "target_q");
    close(as_vec(&s["actual_qd"]), [0.0; 6], "actual_qd");
    close(as_vec(&s["actual_TCP_pose"]), expected_pose(&q).to_array(), "actual_TCP_pose");
    assert_eq!(s["robot_mode"], RobotMode::PowerOff.rtde_value(), "the fake started powered off");
    assert_eq!(s["safety_mode"], 1);
    assert_eq!(s["runtime_state"], RuntimeState::Stopped.rtde_value(), "no program uploaded");
    assert_eq!(s["protective_stopped"], false);
    assert_eq!(s["connected"], true);
    assert_eq!(s["output_int_register_12"], 0);
    let ts = as_vec(&v["timestamps"]);
    assert!(ts[1] - ts[0] > 0.3 && ts[1] - ts[0] < 1.5, "controller timestamps {ts:?}");
    // The dashboard replies as ur_rtde parsed them, and the commands it sent.
    let d = &v["dashboard"];
    assert_eq!(d["robotmode"], "Robotmode: POWER_OFF");
    assert_eq!(d["safetymode"], "Safetymode: NORMAL");
    assert_eq!(d["polyscope"], "5.11.1.108318");
    assert_eq!(d["remote"], true);
    assert_eq!(fake.state().robot_mode, RobotMode::Running, "power on + brake release from ur_rtde");

    // What ur_rtde sent: two sessions (the refused recipe, then the real one), both asking
    // protocol version 2 and the controller version, at the e-Series 500 Hz.
    let sessions = fake.sessions();
    assert_eq!(sessions.len(), 2, "{sessions:?}");
    assert_eq!(sessions[0].output_names, ["actual_q", "no_such_variable"]);
    assert!(!sessions[0].started);
    let main = &sessions[1];
    assert_eq!((main.protocol_version, main.asked_version), (Some(2), true));
    assert_eq!(main.output_frequency_hz, Some(500.0));
    assert_eq!(main.output_names.len(), 10);
    assert_eq!(main.output_names[1], "actual_q");
    assert!(main.started && main.input_names.is_empty(), "{main:?}");

    // Phase 2: a protective stop, seen by ur_rtde over RTDE and the dashboard, then unlocked.
    fake.protective_stop();
    let stdin = child.0.stdin.as_mut().expect("stdin");
    stdin.write_all(b"\n").expect("to the peer");
    stdin.flush().expect("flush");
    let v = next_json("phase 2");
    assert_eq!(v["state"]["safety_mode"], 3);
    assert_eq!(v["state"]["protective_stopped"], true, "safety_status_bits bit 2");
    assert_eq!(v["safetymode"], "Safetymode: PROTECTIVE_STOP");
    assert_eq!(v["after_unlock"]["safety_mode"], 1);
    assert_eq!(v["after_unlock"]["safetymode"], "Safetymode: NORMAL");
    let status = child.0.wait().expect("peer exits");
    assert!(status.success(), "peer failed: {}", err_text.join().unwrap_or_default());
    let commands = fake.dashboard_commands();
    for c in [
        "power on",
        "brake release",
        "close safety popup",
        "PolyscopeVersion",
        "is in remote control",
        "unlock protective stop",
    ] {
        assert!(commands.iter().any(|x| x == c), "ur_rtde sent no {c:?}: {commands:?}");
    }
}
