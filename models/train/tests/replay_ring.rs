//! The replay ring file: a resume at a checkpoint's count holds and samples exactly what
//! an uninterrupted buffer would, and every way the window can be lost (overwritten,
//! torn, damaged, never written, another layout) is an error, never garbage.

use std::io::{Seek, SeekFrom, Write};
use std::path::Path;

use hpsg_calib::heightmap::Heightmap;
use hpsg_models::select::GraspAction;
use hpsg_train::TrainError;
use hpsg_train::replay::{ReplayBuffer, RingSpec, Transition};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

const SPEC: RingSpec = RingSpec { capacity: 5, slack: 3, heightmap_size: 8 };
/// Bytes before slot 0, and before a slot's record.
const HEADER: u64 = 4096;
const SLOT_HEAD: u64 = 12;

/// Transition `n` of a run: every field depends on `n`.
fn transition(n: u64, side: usize) -> Transition {
    let hm = |salt: u64| {
        let mut hm = Heightmap::new(side);
        for (i, c) in hm.color.iter_mut().enumerate() {
            *c = (n.wrapping_mul(31) + salt + i as u64) as u8;
        }
        for (i, h) in hm.height.iter_mut().enumerate() {
            *h = 0.001 * n as f32 + 1e-6 * (i as u64 + salt) as f32;
        }
        for (i, v) in hm.valid.iter_mut().enumerate() {
            *v = !(i as u64 + n + salt).is_multiple_of(3);
        }
        hm
    };
    let s = side as u64;
    Transition {
        state: hm(0),
        action: GraspAction { rotation: (n % 16) as usize, row: (n % s) as usize, col: (n * 3 % s) as usize },
        reward: 0.5 * n as f32 - 1.0,
        next_state: hm(1000),
        done: n.is_multiple_of(5),
    }
}

fn push_range(b: &mut ReplayBuffer, range: std::ops::Range<u64>) {
    for n in range {
        assert_eq!(b.pushed(), n);
        b.push(transition(n, SPEC.heightmap_size)).unwrap();
    }
}

/// An in-memory buffer that saw transitions `0..pushed`.
fn reference(pushed: u64) -> ReplayBuffer {
    let mut b = ReplayBuffer::in_memory(SPEC.capacity);
    push_range(&mut b, 0..pushed);
    b
}

fn assert_same(a: &ReplayBuffer, b: &ReplayBuffer) {
    assert_eq!((a.len(), a.pushed(), a.is_empty()), (b.len(), b.pushed(), b.is_empty()));
    for i in 0..=a.len() {
        assert_eq!(a.get(i), b.get(i), "transition {i} of {}", a.len());
    }
    for seed in 0..8 {
        let (mut r1, mut r2) = (ChaCha8Rng::seed_from_u64(seed), ChaCha8Rng::seed_from_u64(seed));
        assert_eq!(a.sample_indices(4, &mut r1), b.sample_indices(4, &mut r2));
    }
}

/// A run that pushes `0..checkpoint`, syncs (the checkpoint: remember the count), pushes
/// `extra` more and is killed. Returns the count the checkpoint stored.
fn run_then_kill(path: &Path, checkpoint: u64, extra: u64) -> u64 {
    let mut live = ReplayBuffer::create(path, SPEC).unwrap();
    push_range(&mut live, 0..checkpoint);
    live.sync().unwrap();
    let saved = live.pushed();
    push_range(&mut live, checkpoint..checkpoint + extra);
    saved
}

fn slot_error(e: TrainError) -> (u64, u64, String) {
    match e {
        TrainError::ReplaySlot { slot, transition, reason, .. } => (slot, transition, reason),
        other => panic!("expected a slot error, got {other:?}"),
    }
}

fn overwrite(path: &Path, at: u64, bytes: &[u8]) {
    let mut f = std::fs::OpenOptions::new().write(true).open(path).unwrap();
    f.seek(SeekFrom::Start(at)).unwrap();
    f.write_all(bytes).unwrap();
}

fn slot_at(slot: u64) -> u64 {
    HEADER + slot * SPEC.slot_size()
}

#[test]
fn resume_at_a_checkpoint_holds_and_samples_what_an_uninterrupted_buffer_would() {
    let slots = SPEC.slots();
    // Before the buffer is full, full, and after wrapping the file more than once; with
    // nothing and with `slack` transitions pushed after the checkpoint.
    for checkpoint in [0, 1, 4, 5, 7, 11, 3 * slots + 2] {
        for extra in [0, SPEC.slack as u64] {
            let dir = tempfile::tempdir().unwrap();
            let path = dir.path().join("replay.ring");
            let saved = run_then_kill(&path, checkpoint, extra);
            assert_eq!(saved, checkpoint);
            let mut resumed = ReplayBuffer::open(&path, SPEC, saved).unwrap();
            let mut uninterrupted = reference(saved);
            assert_same(&resumed, &uninterrupted);
            // The resumed run goes on, overwriting what the killed one pushed, and is
            // still the uninterrupted one at every count...
            for n in saved..saved + 2 * slots {
                resumed.push(transition(n, SPEC.heightmap_size)).unwrap();
                uninterrupted.push(transition(n, SPEC.heightmap_size)).unwrap();
                assert_same(&resumed, &uninterrupted);
            }
            // ...and at its own next checkpoint.
            resumed.sync().unwrap();
            let count = resumed.pushed();
            drop(resumed);
            assert_same(&ReplayBuffer::open(&path, SPEC, count).unwrap(), &uninterrupted);
        }
    }
}

#[test]
fn a_window_overwritten_by_more_than_slack_pushes_is_refused() {
    let slots = SPEC.slots();
    for checkpoint in [2, 5, 11, 20] {
        let len = checkpoint.min(SPEC.capacity as u64);
        // The window survives capacity + slack - len pushes (>= slack)...
        let survives = slots - len;
        assert!(survives >= SPEC.slack as u64);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("replay.ring");
        let saved = run_then_kill(&path, checkpoint, survives);
        assert_same(&ReplayBuffer::open(&path, SPEC, saved).unwrap(), &reference(saved));
        // ...and not one more: its oldest slot now holds a newer transition.
        run_then_kill(&path, checkpoint, survives + 1);
        let (slot, n, reason) = slot_error(ReplayBuffer::open(&path, SPEC, saved).unwrap_err());
        assert_eq!((slot, n), ((checkpoint - len) % slots, checkpoint - len));
        assert!(reason.contains("overwritten"), "{reason}");
    }
}

#[test]
fn a_damaged_or_torn_slot_in_the_window_is_refused_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("replay.ring");
    // Window of the checkpoint at 11: transitions 6..11 in slots 6, 7, 0, 1, 2.
    let saved = run_then_kill(&path, 11, 2);
    let clean = std::fs::read(&path).unwrap();
    let reset = || std::fs::write(&path, &clean).unwrap();
    let record = (SLOT_HEAD as usize) + 17 + 16 * SPEC.heightmap_size * SPEC.heightmap_size;
    // One byte anywhere in the number, the record (action, heightmaps) or the CRC.
    for (slot, offset) in [(0, 0), (0, 9), (0, 12), (1, 500), (2, record as u64 - 1), (7, 40)] {
        reset();
        let at = slot_at(slot) + offset;
        overwrite(&path, at, &[clean[at as usize] ^ 0x10]);
        let e = ReplayBuffer::open(&path, SPEC, saved).unwrap_err();
        assert!(e.to_string().contains(&format!("slot {slot}")), "{e}");
        let (s, n, reason) = slot_error(e);
        assert_eq!((s, n % SPEC.slots()), (slot, slot));
        assert!(reason.contains("checksum"), "{reason}");
    }
    // A torn write: the first half of another transition's slot over slot 6's, as a
    // process killed mid-push would leave it.
    reset();
    let half = record / 2;
    let other = slot_at(3) as usize;
    overwrite(&path, slot_at(6), &clean[other..other + half]);
    assert_eq!(slot_error(ReplayBuffer::open(&path, SPEC, saved).unwrap_err()).0, 6);
    // The same outside the window (slot 3, transition 11, pushed after the checkpoint),
    // or in a slot's padding: ignored.
    reset();
    overwrite(&path, slot_at(3), &clean[slot_at(6) as usize..slot_at(6) as usize + half]);
    overwrite(&path, slot_at(1) + record as u64, &[0xff; 16]);
    assert_same(&ReplayBuffer::open(&path, SPEC, saved).unwrap(), &reference(saved));
}

#[test]
fn a_count_the_ring_never_reached_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("replay.ring");
    // Slot 2 was never written (zeros: number 0, CRC 0).
    run_then_kill(&path, 2, 0);
    let (slot, n, reason) = slot_error(ReplayBuffer::open(&path, SPEC, 3).unwrap_err());
    assert_eq!((slot, n), (2, 2));
    assert!(reason.contains("checksum"), "{reason}");
    // Slot 4 holds transition 4, the window of count 17 needs transition 12 there.
    run_then_kill(&path, 9, 0);
    let (slot, n, reason) = slot_error(ReplayBuffer::open(&path, SPEC, 17).unwrap_err());
    assert_eq!((slot, n), (4, 12));
    assert!(reason.contains("holds transition 4"), "{reason}");
    // create replaces a ring: nothing of the old one is served.
    ReplayBuffer::create(&path, SPEC).unwrap();
    assert!(ReplayBuffer::open(&path, SPEC, 0).unwrap().is_empty());
    assert!(ReplayBuffer::open(&path, SPEC, 1).is_err());
}

#[test]
fn another_layout_or_a_damaged_header_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("replay.ring");
    let saved = run_then_kill(&path, 7, 0);
    for (spec, what) in [
        (RingSpec { heightmap_size: 16, ..SPEC }, "heightmap side 8, the run needs 16"),
        (RingSpec { capacity: 6, ..SPEC }, "capacity 5, the run needs 6"),
        (RingSpec { slack: 4, ..SPEC }, "slack 3, the run needs 4"),
    ] {
        match ReplayBuffer::open(&path, spec, saved).unwrap_err() {
            TrainError::Resume(m) => assert!(m.contains(what), "{m}"),
            other => panic!("{other:?}"),
        }
    }
    let clean = std::fs::read(&path).unwrap();
    let parse_error = |expect: &str| match ReplayBuffer::open(&path, SPEC, saved).unwrap_err() {
        TrainError::Parse { reason, .. } => assert!(reason.contains(expect), "{reason}"),
        other => panic!("{other:?}"),
    };
    overwrite(&path, 0, b"HPSGRPL1");
    parse_error("bad magic");
    std::fs::write(&path, &clean).unwrap();
    overwrite(&path, 8, &2u32.to_le_bytes());
    parse_error("version 2");
    std::fs::write(&path, &clean).unwrap();
    overwrite(&path, 24, &[0x01]);
    parse_error("header checksum");
    std::fs::write(&path, &clean[..clean.len() - 1]).unwrap();
    parse_error("truncated");
    std::fs::write(&path, &clean[..100]).unwrap();
    parse_error("shorter than its header");
    std::fs::write(&path, &clean).unwrap();
    assert_same(&ReplayBuffer::open(&path, SPEC, saved).unwrap(), &reference(saved));
    assert!(matches!(ReplayBuffer::open(&dir.path().join("missing"), SPEC, 0), Err(TrainError::Io { .. })));
}

/// Timings for the report (ignored: run with
/// `cargo test -p hpsg-train --release --test replay_ring -- --ignored --nocapture`).
#[test]
#[ignore = "timing, not a check"]
fn ring_times_at_224_capacity_1000() {
    use std::time::Instant;
    let spec = RingSpec { capacity: 1000, slack: 100, heightmap_size: 224 };
    let dir = tempfile::tempdir_in(env!("CARGO_TARGET_TMPDIR")).unwrap();
    let path = dir.path().join("replay.ring");
    let t0 = Instant::now();
    let mut b = ReplayBuffer::create(&path, spec).unwrap();
    let create_s = t0.elapsed().as_secs_f64();
    let base = transition(1, 224);
    let (mut push_s, mut sync_s) = (Vec::new(), Vec::new());
    for n in 0..1100u64 {
        let mut t = base.clone();
        t.reward = n as f32;
        let t0 = Instant::now();
        b.push(t).unwrap();
        push_s.push(t0.elapsed().as_secs_f64());
        if (n + 1) % 100 == 0 {
            let t0 = Instant::now();
            b.sync().unwrap();
            sync_s.push(t0.elapsed().as_secs_f64());
        }
    }
    b.push(base.clone()).unwrap();
    let t0 = Instant::now();
    b.sync().unwrap();
    let sync1_s = t0.elapsed().as_secs_f64();
    let pushed = b.pushed();
    drop(b);
    let t0 = Instant::now();
    let c = ReplayBuffer::open(&path, spec, pushed).unwrap();
    let open_s = t0.elapsed().as_secs_f64();
    assert_eq!(c.len(), 1000);
    let stats = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        format!(
            "median {:.2} ms, mean {:.2} ms, max {:.2} ms",
            1e3 * v[v.len() / 2],
            1e3 * v.iter().sum::<f64>() / v.len() as f64,
            1e3 * v[v.len() - 1]
        )
    };
    eprintln!(
        "ring {:?}: {} slots of {} bytes ({:.0} MB)\n  create {:.1} ms\n  push (1100): {}\n  sync after 100 \
         pushes (11): {}\n  sync after 1 push: {:.2} ms\n  open, 1000 transitions: {:.2} s",
        dir.path(),
        spec.slots(),
        spec.slot_size(),
        spec.file_len().unwrap_or(0) as f64 / 1e6,
        1e3 * create_s,
        stats(&mut push_s),
        stats(&mut sync_s),
        1e3 * sync1_s,
        open_s,
    );
}
