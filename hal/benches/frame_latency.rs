//! One-way latency of a full-size (1280x720) RGB-D frame through the iceoryx2 transport:
//! from the publisher stamping `capture_time_ns` and sending, to the subscriber holding the
//! sample after its blocking WaitSet wake-up. Publisher and subscriber are separate
//! threads with their own iceoryx2 nodes (the same code path as separate processes).
//!
//! Two cases: `header_only` (the transport itself: the camera's pixels are already in the
//! loaned slot) and `full_copy_and_crc` (the publisher copies a full frame into the slot,
//! and the subscriber verifies its CRC — what `hpsg camera replay` + validation cost).
//!
//! Run: `cargo bench -p hpsg-hal --bench frame_latency`. Besides criterion's estimate it
//! prints p50/p99/max over every measured frame.

use criterion::{Criterion, criterion_group, criterion_main};
use hpsg_hal::frame::{FrameHeader, MAX_HEIGHT, MAX_PIXELS, MAX_WIDTH, monotonic_now_ns};
use hpsg_hal::transport::{FramePublisher, FrameSubscriber, PublisherOptions, SubscriberOptions, WaitOutcome};
use std::sync::mpsc;
use std::time::Duration;

fn run_case(c: &mut Criterion, name: &str, full_copy: bool) {
    let service = format!("hpsg-bench/latency/{}/{name}", std::process::id());
    let mut sub = FrameSubscriber::open(&service, &SubscriberOptions::default()).unwrap();
    let (go_tx, go_rx) = mpsc::channel::<bool>();
    let svc = service.clone();
    let publisher = std::thread::spawn(move || {
        let mut p = FramePublisher::create(&svc, &PublisherOptions::default()).unwrap();
        let color: Vec<u8> = (0..MAX_PIXELS * 3).map(|i| (i % 253) as u8).collect();
        let depth: Vec<u16> = (0..MAX_PIXELS).map(|i| 500 + (i % 1000) as u16).collect();
        while let Ok(true) = go_rx.recv() {
            p.publish_with(|f| {
                f.header = FrameHeader::new(0, 0, MAX_WIDTH as u32, MAX_HEIGHT as u32, 0.001);
                if full_copy {
                    f.color.copy_from_slice(&color);
                    f.depth.copy_from_slice(&depth);
                    f.seal_checksum();
                }
                f.header.capture_time_ns = monotonic_now_ns();
            })
            .unwrap();
        }
    });
    let mut all_ns: Vec<u64> = Vec::new();
    c.bench_function(&format!("frame_one_way_latency/{name}"), |b| {
        b.iter_custom(|iters| {
            let mut total = Duration::ZERO;
            for _ in 0..iters {
                go_tx.send(true).unwrap();
                let frame = loop {
                    if let WaitOutcome::Frame(f) = sub.wait_for_frame(Duration::from_secs(5)).unwrap() {
                        break f;
                    }
                };
                let ns = monotonic_now_ns() - frame.header.capture_time_ns;
                if full_copy {
                    assert_eq!(frame.compute_checksum(), frame.header.checksum);
                }
                all_ns.push(ns);
                total += Duration::from_nanos(ns);
            }
            total
        })
    });
    go_tx.send(false).unwrap();
    publisher.join().unwrap();
    all_ns.sort_unstable();
    let pct = |p: f64| all_ns[((all_ns.len() - 1) as f64 * p).round() as usize] as f64 / 1e3;
    println!(
        "frame_one_way_latency/{name}: n={} p50={:.1} us p99={:.1} us max={:.1} us",
        all_ns.len(),
        pct(0.5),
        pct(0.99),
        pct(1.0)
    );
}

fn bench(c: &mut Criterion) {
    run_case(c, "header_only", false);
    run_case(c, "full_copy_and_crc", true);
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(200).measurement_time(Duration::from_secs(5));
    targets = bench
}
criterion_main!(benches);
