//! Fuzz target: the frame header and its validation, as the controller reads a frame from
//! shared memory (`FrameValidator::validate`).
//!
//! Input: `now_ns` (8 bytes), two 64-byte headers, then payload bytes. Both headers are
//! validated in turn against the same frame buffer (so sequence order, wrap and clock jumps
//! between two frames are reached), with the payload repeated over the used pixels.
//! Checked: no panic, and the validator's contract: an accepted frame's slices cover
//! exactly its used pixels, its sequence is newer than the last accepted one, and every
//! call is counted exactly once (accepted or rejected by kind).

#![no_main]

use std::sync::Mutex;

use hpsg_hal::frame::{FrameHeader, FrameLimits, FrameValidator, RgbdFrame};
use libfuzzer_sys::fuzz_target;

static FRAME: Mutex<Option<Box<RgbdFrame>>> = Mutex::new(None);

fn header_from(b: &[u8; 64]) -> FrameHeader {
    let u32_at = |i: usize| u32::from_le_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]]);
    let u64_at = |i: usize| u64::from_le_bytes(b[i..i + 8].try_into().unwrap_or([0; 8]));
    FrameHeader {
        magic: u32_at(0),
        version: u32_at(4),
        sequence: u64_at(8),
        capture_time_ns: u64_at(16),
        width: u32_at(24),
        height: u32_at(28),
        color_format: u32_at(32),
        depth_format: u32_at(36),
        depth_scale_m: f32::from_bits(u32_at(40)),
        camera_id: u32_at(44),
        flags: u32_at(48),
        checksum: u32_at(52),
        reserved: [u32_at(56), u32_at(60)],
    }
}

fn fill(frame: &mut RgbdFrame, payload: &[u8]) {
    let Some(n) = frame.header.pixel_count() else { return };
    if payload.is_empty() {
        frame.color[..n * 3].fill(0);
        frame.depth[..n].fill(0);
        return;
    }
    for (i, c) in frame.color[..n * 3].iter_mut().enumerate() {
        *c = payload[i % payload.len()];
    }
    for (i, d) in frame.depth[..n].iter_mut().enumerate() {
        let j = (2 * i) % payload.len();
        *d = u16::from_le_bytes([payload[j], payload[(j + 1) % payload.len()]]);
    }
}

fuzz_target!(|data: &[u8]| {
    if data.len() < 8 + 128 {
        return;
    }
    let now_ns = u64::from_le_bytes(data[..8].try_into().unwrap_or([0; 8]));
    let headers = [&data[8..72], &data[72..136]].map(|h| header_from(h.try_into().unwrap_or(&[0; 64])));
    let payload = &data[136..];

    let mut slot = FRAME.lock().unwrap_or_else(|p| p.into_inner());
    let frame = slot.get_or_insert_with(RgbdFrame::new_boxed);
    let mut validator = FrameValidator::new(FrameLimits::default());
    for (i, header) in headers.into_iter().enumerate() {
        frame.header = header;
        fill(frame, payload);
        let last = validator.last_sequence();
        let before = validator.stats().clone();
        match validator.validate(frame, now_ns.wrapping_add(i as u64 * 33_000_000)) {
            Ok(view) => {
                let n = view.width() * view.height();
                assert_eq!(view.color.len(), n * 3);
                assert_eq!(view.depth.len(), n);
                assert!(view.header.sequence > last, "accepted sequence {} after {last}", view.header.sequence);
                let _ = view.depth_m(view.height() - 1, view.width() - 1);
                assert_eq!(validator.stats().accepted, before.accepted + 1);
                assert_eq!(validator.stats().rejected_total(), before.rejected_total());
                assert_eq!(validator.last_sequence(), header.sequence);
            }
            Err(e) => {
                assert!(!e.to_string().is_empty());
                assert_eq!(validator.stats().rejected_of(e.kind()), before.rejected_of(e.kind()) + 1);
                assert_eq!(validator.stats().accepted, before.accepted);
                assert_eq!(validator.last_sequence(), last);
            }
        }
    }
});
