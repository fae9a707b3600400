//! The frame transport end to end: separate processes, real iceoryx2 shared memory.
//!
//! No test here asserts a wall-clock duration; limits on waits are hang guards only.

use hpsg_e2e::{ChildGuard, hpsg, peer_python, repo_root, summary_json, unique_service};
use hpsg_hal::frame::{FRAME_MAGIC, FrameHeader, FrameLimits, FrameValidator, RgbdFrame, monotonic_now_ns};
use hpsg_hal::transport::{FramePublisher, FrameSubscriber, PublisherOptions, SubscriberOptions, WaitOutcome};
use std::io::{BufRead, BufReader};
use std::time::{Duration, Instant};

const HANG_GUARD: Duration = Duration::from_secs(60);

fn synth_dir(frames: u32) -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    let out = hpsg()
        .args(["camera", "synth", "--frames", &frames.to_string(), "--width", "320", "--height", "240", "--out"])
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(out.status.success(), "synth failed: {}", String::from_utf8_lossy(&out.stderr));
    dir
}

/// Wait until a subscriber is connected to `publisher` (the watcher process started).
fn await_subscriber(publisher: &FramePublisher) {
    let start = Instant::now();
    while publisher.subscriber_count() == 0 {
        assert!(start.elapsed() < HANG_GUARD, "subscriber never connected");
        std::thread::sleep(Duration::from_millis(10));
    }
}

#[test]
fn replay_to_watch_across_two_processes() {
    let service = unique_service("replay-watch");
    let dir = synth_dir(10);
    let watch = ChildGuard::spawn(hpsg().args(["frames", "watch", "--quiet", "--count", "25", "--service", &service]));
    let replay = ChildGuard::spawn(
        hpsg()
            .args(["camera", "replay", "--loop", "--count", "200", "--rate", "50", "--wait-for-subscriber", "30"])
            .args(["--service", &service, "--dir"])
            .arg(dir.path()),
    );
    let out = watch.wait_output(HANG_GUARD);
    assert!(out.status.success(), "watch failed: {}", String::from_utf8_lossy(&out.stderr));
    let s = summary_json(&out);
    assert_eq!(s["accepted"], 25, "{s}");
    assert_eq!(s["rejected_total"], 0, "{s}");
    // Every frame carried a CRC and it matched what the other process computed.
    assert_eq!(s["checksum_verified"], 25, "{s}");
    assert_eq!(s["timed_out"], false);
    drop(replay);
}

#[test]
fn bad_frames_are_rejected_and_counted_by_kind() {
    let service = unique_service("bad-frames");
    let mut publisher = FramePublisher::create(&service, &PublisherOptions::default()).unwrap();
    let watch = ChildGuard::spawn(hpsg().args([
        "frames",
        "watch",
        "--quiet",
        "--count",
        "3",
        "--timeout-ms",
        "20000",
        "--service",
        &service,
    ]));
    await_subscriber(&publisher);
    let good = |f: &mut RgbdFrame| {
        f.header = FrameHeader::new(0, monotonic_now_ns(), 32, 24, 0.001);
        f.depth_used_mut().fill(900);
        f.color_used_mut().fill(77);
        f.seal_checksum();
    };
    type Fault = Box<dyn Fn(&mut RgbdFrame)>;
    let faults: Vec<(u64, Fault)> = vec![
        (1, Box::new(good)),
        (
            2,
            Box::new(move |f| {
                good(f);
                f.header.version = 99;
            }),
        ),
        (
            3,
            Box::new(move |f| {
                good(f);
                f.header.magic = FRAME_MAGIC ^ 1;
            }),
        ),
        (
            4,
            Box::new(move |f| {
                good(f);
                f.header.width = 5000;
            }),
        ),
        (0, Box::new(good)),
        (1, Box::new(good)), // repeats the accepted sequence number
        (
            5,
            Box::new(move |f| {
                good(f);
                f.header.capture_time_ns -= 2_000_000_000;
            }),
        ),
        (
            6,
            Box::new(move |f| {
                good(f);
                f.depth_used_mut().fill(0);
                f.seal_checksum();
            }),
        ),
        (
            7,
            Box::new(move |f| {
                good(f);
                f.color[3] ^= 0x40; // corrupted after sealing
            }),
        ),
        (8, Box::new(good)),
        (9, Box::new(good)),
    ];
    for (seq, fault) in &faults {
        publisher.publish_with_sequence(*seq, |f| fault(f)).unwrap();
        // The subscriber keeps only the newest frame; pace so each one is seen.
        std::thread::sleep(Duration::from_millis(60));
    }
    let out = watch.wait_output(HANG_GUARD);
    let s = summary_json(&out);
    assert!(out.status.success(), "{s}");
    assert_eq!(s["accepted"], 3, "{s}");
    let r = &s["rejected"];
    assert_eq!(r["wrong_version"], 2, "{s}");
    assert_eq!(r["bad_size"], 1, "{s}");
    assert_eq!(r["zero_sequence"], 1, "{s}");
    assert_eq!(r["out_of_order"], 1, "{s}");
    assert_eq!(r["stale"], 1, "{s}");
    assert_eq!(r["no_valid_depth"], 1, "{s}");
    assert_eq!(r["corrupt"], 1, "{s}");
    assert_eq!(s["rejected_total"], 8, "{s}");
    // The error messages reach the log with their kind.
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("payload checksum mismatch"), "{stderr}");
    assert!(stderr.contains("frame is stale"), "{stderr}");
}

#[test]
fn slow_subscriber_never_blocks_the_publisher_and_sees_no_torn_frames() {
    let service = unique_service("slow-sub");
    let dir = synth_dir(8);
    // The watcher spends 80 ms per frame; the camera publishes at 100 Hz.
    let watch = ChildGuard::spawn(hpsg().args([
        "frames",
        "watch",
        "--quiet",
        "--count",
        "15",
        "--work-ms",
        "80",
        "--max-age-ms",
        "5000",
        "--service",
        &service,
    ]));
    let replay = ChildGuard::spawn(
        hpsg()
            .args(["camera", "replay", "--loop", "--count", "300", "--rate", "100", "--wait-for-subscriber", "30"])
            .args(["--service", &service, "--dir"])
            .arg(dir.path()),
    );
    // The publisher must finish its 300 frames on its own while the reader lags: with a
    // blocking transport it would stall behind the slow reader.
    let rout = replay.wait_output(HANG_GUARD);
    assert!(rout.status.success(), "replay failed: {}", String::from_utf8_lossy(&rout.stderr));
    assert_eq!(summary_json(&rout)["published"], 300);
    let out = watch.wait_output(HANG_GUARD);
    let s = summary_json(&out);
    assert_eq!(s["accepted"], 15, "{s}");
    assert_eq!(s["rejected"]["corrupt"], 0, "{s}");
    assert_eq!(s["checksum_verified"], 15, "{s}");
    // Frames the slow reader never saw show up as sequence gaps.
    assert!(s["missed"].as_u64().unwrap() > 0, "{s}");
}

#[test]
fn publisher_death_is_reported_after_the_timeout() {
    let service = unique_service("pub-death");
    let dir = synth_dir(4);
    let mut replay = ChildGuard::spawn(
        hpsg()
            .args(["camera", "replay", "--loop", "--rate", "30"])
            .args(["--service", &service, "--dir"])
            .arg(dir.path()),
    );
    // Subscribe in this process and wait for frames, then kill the camera.
    let mut sub = FrameSubscriber::open(&service, &SubscriberOptions::default()).unwrap();
    let mut validator = FrameValidator::new(FrameLimits { max_age_ms: 5000.0, ..Default::default() });
    let mut received = 0;
    let start = Instant::now();
    while received < 5 {
        assert!(start.elapsed() < HANG_GUARD, "no frames from replay");
        if let WaitOutcome::Frame(f) = sub.wait_for_frame(Duration::from_secs(5)).unwrap() {
            validator.validate(&f, monotonic_now_ns()).unwrap();
            received += 1;
        }
    }
    assert_eq!(sub.publisher_count(), 1);
    replay.kill_hard();
    // Drain what was in flight, then the wait must end in a clean timeout.
    let outcome = loop {
        match sub.wait_for_frame(Duration::from_millis(500)).unwrap() {
            WaitOutcome::Frame(_) => continue,
            other => break other,
        }
    };
    assert!(matches!(outcome, WaitOutcome::Timeout));
    // The dead publisher was cleaned up on the timeout.
    assert_eq!(sub.cleanup_and_count_publishers(), 0);
}

#[test]
fn watch_exits_with_code_3_when_the_camera_dies() {
    let service = unique_service("watch-death");
    let dir = synth_dir(4);
    let watch =
        ChildGuard::spawn(hpsg().args(["frames", "watch", "--quiet", "--timeout-ms", "1000", "--service", &service]));
    let mut replay = ChildGuard::spawn(
        hpsg()
            .args(["camera", "replay", "--loop", "--rate", "30", "--wait-for-subscriber", "30"])
            .args(["--service", &service, "--dir"])
            .arg(dir.path()),
    );
    std::thread::sleep(Duration::from_millis(1500));
    replay.kill_hard();
    let out = watch.wait_output(HANG_GUARD);
    assert_eq!(out.status.code(), Some(3), "{}", String::from_utf8_lossy(&out.stderr));
    let s = summary_json(&out);
    assert_eq!(s["timed_out"], true, "{s}");
    assert!(s["accepted"].as_u64().unwrap() > 0, "{s}");
    assert_eq!(s["publishers_at_timeout"], 0, "{s}");
    assert!(String::from_utf8_lossy(&out.stderr).contains("camera process gone"));
}

#[test]
fn python_camera_driver_interoperates() {
    let service = unique_service("python-peer");
    let mut sub = FrameSubscriber::open(&service, &SubscriberOptions::default()).unwrap();
    let mut py = ChildGuard::spawn(
        std::process::Command::new(peer_python())
            .arg(repo_root().join("tests/python/publish_frames.py"))
            .args([&service, "6", "640", "480"]),
    );
    let stdout = py.0.as_mut().unwrap().stdout.take().unwrap();
    let mut sent = BufReader::new(stdout).lines();
    let mut validator = FrameValidator::new(FrameLimits { max_age_ms: 5000.0, ..Default::default() });
    let mut matched = 0;
    let start = Instant::now();
    while matched < 6 {
        assert!(start.elapsed() < HANG_GUARD, "python frames did not arrive");
        let WaitOutcome::Frame(frame) = sub.wait_for_frame(Duration::from_secs(10)).unwrap() else { continue };
        // Validation includes the CRC the Python side computed with zlib.
        let view = validator.validate(&frame, monotonic_now_ns()).expect("python frame valid");
        // Python prints a line per frame after sending it; find this frame's line.
        let meta = loop {
            let line = sent.next().expect("python line").unwrap();
            let meta: serde_json::Value = serde_json::from_str(&line).unwrap();
            if meta["seq"] == view.header.sequence {
                break meta;
            }
        };
        assert_eq!(meta["checksum"], frame.compute_checksum());
        assert_eq!((view.width(), view.height()), (640, 480));
        matched += 1;
    }
    assert_eq!(validator.stats().missed, 0);
    let out = py.wait_output(HANG_GUARD);
    assert!(out.status.success(), "python peer failed: {}", String::from_utf8_lossy(&out.stderr));
}
