//! The RGB-D frame contract: what a camera process publishes and the controller reads.
//!
//! # Contract, version 1
//!
//! One message type, [`RgbdFrame`], is a `#[repr(C)]` plain-old-data struct of fixed size
//! (about 4.6 MB) that lives in iceoryx2 shared memory and is never copied on the way.
//!
//! * **Registered RGB-D.** Depth is registered to the colour camera: both images share one
//!   `width x height` grid and one set of intrinsics (the calibration file's). On an Azure
//!   Kinect this is `k4a_transformation_depth_image_to_color_camera` in 720p colour mode;
//!   in the MuJoCo twin it is what the renderer produces. One grid means the heightmap
//!   projection needs one ray table, and no per-frame reprojection.
//! * **Capacity** [`MAX_WIDTH`] x [`MAX_HEIGHT`] = 1280 x 720 (Azure Kinect 720p colour,
//!   which also holds its 640x576 NFOV depth). Smaller frames use the top-left part of the
//!   buffers, row-major with no padding between rows (`stride = width`).
//! * **Colour** [`ColorFormat::Rgb8`]: 3 bytes per pixel, R, G, B.
//! * **Depth** [`DepthFormat::U16`]: one `u16` per pixel; metres = value x `depth_scale_m`;
//!   0 means "no measurement" (the Kinect and RealSense convention).
//! * **Timestamps** are `CLOCK_MONOTONIC` nanoseconds of the host at exposure
//!   (Python: `time.monotonic_ns()`), so age can be computed across processes on one PC.
//! * **Sequence** starts at 1 and increases by one per published frame; gaps are drops.
//! * **Checksum** (optional, [`FLAG_HAS_CHECKSUM`]): CRC-32 (IEEE) over the used colour
//!   bytes followed by the used depth bytes (little-endian), to detect torn or corrupted
//!   payloads in tests and while bringing up a new camera driver.
//!
//! The header starts with [`FRAME_MAGIC`] and [`FRAME_CONTRACT_VERSION`]; a reader refuses
//! anything else. The iceoryx2 type name is [`FRAME_TYPE_NAME`], which a publisher written
//! in another language (the Python binding) must use for its payload type.
//!
//! Validation ([`FrameValidator`]) turns a received message into a borrowed, checked
//! [`FrameView`] or a typed [`FrameError`], and counts each kind of rejection.

use iceoryx2::prelude::ZeroCopySend;
use std::fmt;

/// Largest image width the message can carry, in pixels.
pub const MAX_WIDTH: usize = 1280;
/// Largest image height the message can carry, in pixels.
pub const MAX_HEIGHT: usize = 720;
/// Pixel capacity of one frame.
pub const MAX_PIXELS: usize = MAX_WIDTH * MAX_HEIGHT;
/// `b"HPSG"` read as a little-endian `u32`: first field of every header.
pub const FRAME_MAGIC: u32 = u32::from_le_bytes(*b"HPSG");
/// Version of this contract. Bump on any layout or meaning change.
pub const FRAME_CONTRACT_VERSION: u32 = 1;
/// iceoryx2 payload type name; peers in other languages must declare the same.
pub const FRAME_TYPE_NAME: &str = "hpsg::RgbdFrame::v1";
/// Header flag: `checksum` holds the CRC-32 of the used payload.
pub const FLAG_HAS_CHECKSUM: u32 = 1;

/// Colour pixel layout.
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ColorFormat {
    /// 8-bit R, G, B.
    Rgb8 = 1,
}

/// Depth pixel layout.
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DepthFormat {
    /// Unsigned 16-bit depth units; metres = value * `depth_scale_m`; 0 = invalid.
    U16 = 1,
}

/// Fixed-size header at the start of every frame (64 bytes).
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend, PartialEq)]
pub struct FrameHeader {
    /// Always [`FRAME_MAGIC`].
    pub magic: u32,
    /// Always [`FRAME_CONTRACT_VERSION`] for this layout.
    pub version: u32,
    /// 1, 2, 3, ... per publisher; gaps mean dropped frames.
    pub sequence: u64,
    /// `CLOCK_MONOTONIC` nanoseconds at exposure.
    pub capture_time_ns: u64,
    /// Image width in pixels (colour and depth share it).
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// [`ColorFormat`] as `u32`.
    pub color_format: u32,
    /// [`DepthFormat`] as `u32`.
    pub depth_format: u32,
    /// Metres per depth unit (0.001 for millimetre depth).
    pub depth_scale_m: f32,
    /// Which camera of the cell produced it (matches the calibration file).
    pub camera_id: u32,
    /// Bit set of `FLAG_*`.
    pub flags: u32,
    /// CRC-32 of the used payload when [`FLAG_HAS_CHECKSUM`] is set.
    pub checksum: u32,
    /// Zero; room for later fields without changing the size.
    pub reserved: [u32; 2],
}

/// One registered RGB-D frame as it sits in shared memory.
///
/// Far too large for a stack: create it in place through the transport's loan, or on the
/// heap with [`RgbdFrame::new_boxed`].
#[repr(C)]
#[derive(Debug, ZeroCopySend)]
#[type_name("hpsg::RgbdFrame::v1")]
pub struct RgbdFrame {
    /// See [`FrameHeader`].
    pub header: FrameHeader,
    /// Row-major RGB8, `width * height * 3` bytes used.
    pub color: [u8; MAX_PIXELS * 3],
    /// Row-major depth units, `width * height` values used.
    pub depth: [u16; MAX_PIXELS],
}

// The Python peer and any C++ driver rely on these exact offsets.
const _: () = assert!(std::mem::size_of::<FrameHeader>() == 64);
const _: () = assert!(std::mem::offset_of!(RgbdFrame, color) == 64);
const _: () = assert!(std::mem::offset_of!(RgbdFrame, depth) == 64 + MAX_PIXELS * 3);

impl FrameHeader {
    /// A header for a `width x height` frame with everything else at its default.
    pub fn new(sequence: u64, capture_time_ns: u64, width: u32, height: u32, depth_scale_m: f32) -> Self {
        Self {
            magic: FRAME_MAGIC,
            version: FRAME_CONTRACT_VERSION,
            sequence,
            capture_time_ns,
            width,
            height,
            color_format: ColorFormat::Rgb8 as u32,
            depth_format: DepthFormat::U16 as u32,
            depth_scale_m,
            camera_id: 0,
            flags: 0,
            checksum: 0,
            reserved: [0; 2],
        }
    }

    /// Number of pixels this header says are used, if its size is within capacity.
    pub fn pixel_count(&self) -> Option<usize> {
        let (w, h) = (self.width as usize, self.height as usize);
        (w > 0 && h > 0 && w <= MAX_WIDTH && h <= MAX_HEIGHT).then_some(w * h)
    }
}

impl RgbdFrame {
    /// A zeroed frame on the heap (without ever building 4.6 MB on the stack).
    pub fn new_boxed() -> Box<Self> {
        let layout = std::alloc::Layout::new::<Self>();
        // SAFETY: every field is an integer, float or array of them: all-zero is valid.
        unsafe {
            let ptr = std::alloc::alloc_zeroed(layout) as *mut Self;
            if ptr.is_null() {
                std::alloc::handle_alloc_error(layout);
            }
            Box::from_raw(ptr)
        }
    }

    /// Used colour bytes, or empty if the header's size is invalid.
    pub fn color_used(&self) -> &[u8] {
        let n = self.header.pixel_count().unwrap_or(0);
        &self.color[..n * 3]
    }

    /// Used depth values, or empty if the header's size is invalid.
    pub fn depth_used(&self) -> &[u16] {
        let n = self.header.pixel_count().unwrap_or(0);
        &self.depth[..n]
    }

    /// Mutable used colour bytes (header size must be set first).
    pub fn color_used_mut(&mut self) -> &mut [u8] {
        let n = self.header.pixel_count().unwrap_or(0);
        &mut self.color[..n * 3]
    }

    /// Mutable used depth values (header size must be set first).
    pub fn depth_used_mut(&mut self) -> &mut [u16] {
        let n = self.header.pixel_count().unwrap_or(0);
        &mut self.depth[..n]
    }

    /// CRC-32 of the used payload as the contract defines it.
    pub fn compute_checksum(&self) -> u32 {
        payload_checksum(self.color_used(), self.depth_used())
    }

    /// Compute the checksum and set [`FLAG_HAS_CHECKSUM`].
    pub fn seal_checksum(&mut self) {
        self.header.checksum = self.compute_checksum();
        self.header.flags |= FLAG_HAS_CHECKSUM;
    }
}

/// CRC-32 (IEEE) of colour bytes followed by depth values as little-endian bytes.
pub fn payload_checksum(color: &[u8], depth: &[u16]) -> u32 {
    let mut h = crc32fast::Hasher::new();
    h.update(color);
    // SAFETY: u16 has no padding; on little-endian hosts (x86_64, aarch64) the in-memory
    // bytes are the contract's little-endian encoding.
    #[cfg(target_endian = "little")]
    h.update(unsafe { std::slice::from_raw_parts(depth.as_ptr() as *const u8, depth.len() * 2) });
    #[cfg(target_endian = "big")]
    for d in depth {
        h.update(&d.to_le_bytes());
    }
    h.finalize()
}

/// Why a frame was rejected. Every variant is counted by [`FrameValidator`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FrameError {
    /// Not an HPSG frame or another contract version.
    #[error(
        "frame contract mismatch: magic {magic:#010x}, version {version} (expected {FRAME_MAGIC:#010x}, version {FRAME_CONTRACT_VERSION})"
    )]
    WrongVersion { magic: u32, version: u32 },
    /// Width/height zero or beyond the message capacity.
    #[error("frame size {width}x{height} is invalid (must be 1..={MAX_WIDTH} x 1..={MAX_HEIGHT})")]
    BadSize { width: u32, height: u32 },
    /// Unknown pixel format codes.
    #[error("unsupported pixel formats: colour {color}, depth {depth}")]
    BadFormat { color: u32, depth: u32 },
    /// Depth scale not a positive finite number.
    #[error("depth scale {0} m/unit is not a positive finite number")]
    BadDepthScale(f32),
    /// Sequence 0 is reserved for "never set".
    #[error("frame sequence is 0 (publishers start at 1)")]
    ZeroSequence,
    /// Sequence did not increase.
    #[error("frame sequence {got} is not after the last accepted {last}")]
    OutOfOrder { got: u64, last: u64 },
    /// Captured too long ago (or in the future, beyond clock tolerance).
    #[error("frame is stale: captured {age_ms:.1} ms ago, limit {limit_ms:.1} ms")]
    Stale { age_ms: f64, limit_ms: f64 },
    /// Timestamp ahead of this host's clock.
    #[error("frame timestamp is {ahead_ms:.1} ms in the future")]
    FromTheFuture { ahead_ms: f64 },
    /// Not enough valid depth pixels to build a heightmap.
    #[error("depth has {valid} valid pixels of {total} ({:.2} %), need at least {:.2} %", 100.0 * *valid as f64 / (*total).max(1) as f64, 100.0 * min_fraction)]
    NoValidDepth { valid: usize, total: usize, min_fraction: f64 },
    /// Checksum mismatch: torn or corrupted payload.
    #[error("payload checksum mismatch: header {expected:#010x}, computed {computed:#010x}")]
    Corrupt { expected: u32, computed: u32 },
    /// Wrong camera for this subscriber.
    #[error("frame from camera {got}, expected camera {expected}")]
    WrongCamera { got: u32, expected: u32 },
}

impl FrameError {
    /// Stable short name, used as a counter key and in logs.
    pub fn kind(&self) -> FrameErrorKind {
        match self {
            FrameError::WrongVersion { .. } => FrameErrorKind::WrongVersion,
            FrameError::BadSize { .. } => FrameErrorKind::BadSize,
            FrameError::BadFormat { .. } => FrameErrorKind::BadFormat,
            FrameError::BadDepthScale(_) => FrameErrorKind::BadDepthScale,
            FrameError::ZeroSequence => FrameErrorKind::ZeroSequence,
            FrameError::OutOfOrder { .. } => FrameErrorKind::OutOfOrder,
            FrameError::Stale { .. } => FrameErrorKind::Stale,
            FrameError::FromTheFuture { .. } => FrameErrorKind::FromTheFuture,
            FrameError::NoValidDepth { .. } => FrameErrorKind::NoValidDepth,
            FrameError::Corrupt { .. } => FrameErrorKind::Corrupt,
            FrameError::WrongCamera { .. } => FrameErrorKind::WrongCamera,
        }
    }
}

/// The kinds of [`FrameError`], for counting.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(usize)]
pub enum FrameErrorKind {
    WrongVersion,
    BadSize,
    BadFormat,
    BadDepthScale,
    ZeroSequence,
    OutOfOrder,
    Stale,
    FromTheFuture,
    NoValidDepth,
    Corrupt,
    WrongCamera,
}

impl FrameErrorKind {
    /// All kinds, in counter order.
    pub const ALL: [FrameErrorKind; 11] = [
        FrameErrorKind::WrongVersion,
        FrameErrorKind::BadSize,
        FrameErrorKind::BadFormat,
        FrameErrorKind::BadDepthScale,
        FrameErrorKind::ZeroSequence,
        FrameErrorKind::OutOfOrder,
        FrameErrorKind::Stale,
        FrameErrorKind::FromTheFuture,
        FrameErrorKind::NoValidDepth,
        FrameErrorKind::Corrupt,
        FrameErrorKind::WrongCamera,
    ];

    /// snake_case name for reports.
    pub fn name(self) -> &'static str {
        match self {
            FrameErrorKind::WrongVersion => "wrong_version",
            FrameErrorKind::BadSize => "bad_size",
            FrameErrorKind::BadFormat => "bad_format",
            FrameErrorKind::BadDepthScale => "bad_depth_scale",
            FrameErrorKind::ZeroSequence => "zero_sequence",
            FrameErrorKind::OutOfOrder => "out_of_order",
            FrameErrorKind::Stale => "stale",
            FrameErrorKind::FromTheFuture => "from_the_future",
            FrameErrorKind::NoValidDepth => "no_valid_depth",
            FrameErrorKind::Corrupt => "corrupt",
            FrameErrorKind::WrongCamera => "wrong_camera",
        }
    }
}

impl fmt::Display for FrameErrorKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// What a validator accepts. Defaults suit a 30 Hz camera feeding a control loop.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct FrameLimits {
    /// Oldest acceptable frame age at validation time, in milliseconds.
    pub max_age_ms: f64,
    /// Tolerated timestamp lead over this host's clock, in milliseconds.
    pub max_future_ms: f64,
    /// Minimum fraction of pixels with valid (non-zero) depth.
    pub min_valid_depth_fraction: f64,
    /// Verify the CRC when the publisher set one.
    pub verify_checksum: bool,
    /// Only accept this camera id, if set.
    pub camera_id: Option<u32>,
}

impl Default for FrameLimits {
    fn default() -> Self {
        Self {
            max_age_ms: 200.0,
            max_future_ms: 5.0,
            min_valid_depth_fraction: 0.01,
            verify_checksum: true,
            camera_id: None,
        }
    }
}

/// Counters of accepted frames, rejections per kind, and sequence gaps.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FrameStats {
    /// Frames that passed validation.
    pub accepted: u64,
    /// Rejections, indexed by `FrameErrorKind as usize`.
    pub rejected: [u64; FrameErrorKind::ALL.len()],
    /// Frames never seen: gaps in the accepted sequence (publisher overwrote them, or the
    /// reader skipped to the newest).
    pub missed: u64,
}

impl FrameStats {
    /// Rejections of one kind.
    pub fn rejected_of(&self, kind: FrameErrorKind) -> u64 {
        self.rejected[kind as usize]
    }
    /// All rejections.
    pub fn rejected_total(&self) -> u64 {
        self.rejected.iter().sum()
    }
}

/// A checked frame: sizes are consistent and the slices cover exactly the used pixels.
#[derive(Clone, Copy)]
pub struct FrameView<'a> {
    pub header: &'a FrameHeader,
    /// `width * height * 3` bytes.
    pub color: &'a [u8],
    /// `width * height` depth units.
    pub depth: &'a [u16],
}

impl fmt::Debug for FrameView<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("FrameView").field("header", self.header).finish_non_exhaustive()
    }
}

impl FrameView<'_> {
    pub fn width(&self) -> usize {
        self.header.width as usize
    }
    pub fn height(&self) -> usize {
        self.header.height as usize
    }
    /// Depth in metres at (row, col); `None` where the camera had no measurement.
    pub fn depth_m(&self, row: usize, col: usize) -> Option<f32> {
        let d = self.depth[row * self.width() + col];
        (d != 0).then_some(d as f32 * self.header.depth_scale_m)
    }
}

/// Monotonic clock in nanoseconds, the contract's time base.
pub fn monotonic_now_ns() -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_gettime only writes into the struct we own; CLOCK_MONOTONIC always
    // exists on Linux, so the call cannot fail.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Stateful validator: remembers the last accepted sequence and counts outcomes.
#[derive(Debug, Clone, Default)]
pub struct FrameValidator {
    limits: FrameLimits,
    last_sequence: u64,
    stats: FrameStats,
}

impl FrameValidator {
    pub fn new(limits: FrameLimits) -> Self {
        Self { limits, last_sequence: 0, stats: FrameStats::default() }
    }

    pub fn limits(&self) -> &FrameLimits {
        &self.limits
    }

    pub fn stats(&self) -> &FrameStats {
        &self.stats
    }

    /// Last accepted sequence number (0 before the first).
    pub fn last_sequence(&self) -> u64 {
        self.last_sequence
    }

    /// Forget the sequence (e.g. after the camera process restarted and counts from 1).
    pub fn reset_sequence(&mut self) {
        self.last_sequence = 0;
    }

    /// Validate `frame` as seen at `now_ns` (monotonic). On success the sequence advances
    /// and gaps are added to `missed`; on failure the error is counted and nothing else
    /// changes.
    pub fn validate<'a>(&mut self, frame: &'a RgbdFrame, now_ns: u64) -> Result<FrameView<'a>, FrameError> {
        match self.check(frame, now_ns) {
            Ok(view) => {
                let seq = view.header.sequence;
                if self.last_sequence != 0 {
                    self.stats.missed += seq - self.last_sequence - 1;
                }
                self.last_sequence = seq;
                self.stats.accepted += 1;
                Ok(view)
            }
            Err(e) => {
                self.stats.rejected[e.kind() as usize] += 1;
                Err(e)
            }
        }
    }

    fn check<'a>(&self, frame: &'a RgbdFrame, now_ns: u64) -> Result<FrameView<'a>, FrameError> {
        let h = &frame.header;
        if h.magic != FRAME_MAGIC || h.version != FRAME_CONTRACT_VERSION {
            return Err(FrameError::WrongVersion { magic: h.magic, version: h.version });
        }
        let Some(pixels) = h.pixel_count() else {
            return Err(FrameError::BadSize { width: h.width, height: h.height });
        };
        if h.color_format != ColorFormat::Rgb8 as u32 || h.depth_format != DepthFormat::U16 as u32 {
            return Err(FrameError::BadFormat { color: h.color_format, depth: h.depth_format });
        }
        if !(h.depth_scale_m.is_finite() && h.depth_scale_m > 0.0) {
            return Err(FrameError::BadDepthScale(h.depth_scale_m));
        }
        if let Some(expected) = self.limits.camera_id
            && h.camera_id != expected
        {
            return Err(FrameError::WrongCamera { got: h.camera_id, expected });
        }
        if h.sequence == 0 {
            return Err(FrameError::ZeroSequence);
        }
        if h.sequence <= self.last_sequence {
            return Err(FrameError::OutOfOrder { got: h.sequence, last: self.last_sequence });
        }
        if h.capture_time_ns > now_ns {
            let ahead_ms = (h.capture_time_ns - now_ns) as f64 / 1e6;
            if ahead_ms > self.limits.max_future_ms {
                return Err(FrameError::FromTheFuture { ahead_ms });
            }
        } else {
            let age_ms = (now_ns - h.capture_time_ns) as f64 / 1e6;
            if age_ms > self.limits.max_age_ms {
                return Err(FrameError::Stale { age_ms, limit_ms: self.limits.max_age_ms });
            }
        }
        let color = &frame.color[..pixels * 3];
        let depth = &frame.depth[..pixels];
        let valid = depth.iter().filter(|&&d| d != 0).count();
        if (valid as f64) < self.limits.min_valid_depth_fraction * pixels as f64 || valid == 0 {
            return Err(FrameError::NoValidDepth {
                valid,
                total: pixels,
                min_fraction: self.limits.min_valid_depth_fraction,
            });
        }
        if self.limits.verify_checksum && h.flags & FLAG_HAS_CHECKSUM != 0 {
            let computed = payload_checksum(color, depth);
            if computed != h.checksum {
                return Err(FrameError::Corrupt { expected: h.checksum, computed });
            }
        }
        Ok(FrameView { header: h, color, depth })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const NOW: u64 = 10_000_000_000;

    fn good_frame(seq: u64) -> Box<RgbdFrame> {
        let mut f = RgbdFrame::new_boxed();
        f.header = FrameHeader::new(seq, NOW - 1_000_000, 64, 48, 0.001);
        for (i, d) in f.depth_used_mut().iter_mut().enumerate() {
            *d = 500 + (i % 100) as u16;
        }
        for (i, c) in f.color_used_mut().iter_mut().enumerate() {
            *c = (i % 251) as u8;
        }
        f.seal_checksum();
        f
    }

    fn expect_kind(v: &mut FrameValidator, f: &RgbdFrame, kind: FrameErrorKind) {
        let err = v.validate(f, NOW).expect_err("frame should be rejected");
        assert_eq!(err.kind(), kind, "{err}");
        assert!(!err.to_string().is_empty());
    }

    #[test]
    fn accepts_a_good_frame_and_exposes_used_slices() {
        let mut v = FrameValidator::new(FrameLimits::default());
        let f = good_frame(1);
        let view = v.validate(&f, NOW).unwrap();
        assert_eq!(view.color.len(), 64 * 48 * 3);
        assert_eq!(view.depth.len(), 64 * 48);
        assert!((view.depth_m(0, 1).unwrap() - 0.501).abs() < 1e-6);
        let mut hole = good_frame(2);
        hole.depth[3] = 0;
        hole.seal_checksum();
        assert_eq!(v.validate(&hole, NOW).unwrap().depth_m(0, 3), None);
        assert_eq!(v.stats().accepted, 2);
        assert_eq!(v.last_sequence(), 2);
    }

    #[test]
    fn every_rejection_is_typed_and_counted() {
        let mut v = FrameValidator::new(FrameLimits { camera_id: Some(0), ..Default::default() });
        let mut f = good_frame(5);
        f.header.version = 2;
        expect_kind(&mut v, &f, FrameErrorKind::WrongVersion);
        let mut f = good_frame(5);
        f.header.magic = 0;
        expect_kind(&mut v, &f, FrameErrorKind::WrongVersion);
        let mut f = good_frame(5);
        f.header.width = 0;
        expect_kind(&mut v, &f, FrameErrorKind::BadSize);
        let mut f = good_frame(5);
        f.header.height = MAX_HEIGHT as u32 + 1;
        expect_kind(&mut v, &f, FrameErrorKind::BadSize);
        let mut f = good_frame(5);
        f.header.depth_format = 7;
        expect_kind(&mut v, &f, FrameErrorKind::BadFormat);
        let mut f = good_frame(5);
        f.header.depth_scale_m = f32::NAN;
        expect_kind(&mut v, &f, FrameErrorKind::BadDepthScale);
        let mut f = good_frame(5);
        f.header.camera_id = 3;
        expect_kind(&mut v, &f, FrameErrorKind::WrongCamera);
        expect_kind(&mut v, &good_frame(0), FrameErrorKind::ZeroSequence);
        let mut f = good_frame(5);
        f.header.capture_time_ns = NOW - 500_000_000;
        expect_kind(&mut v, &f, FrameErrorKind::Stale);
        let mut f = good_frame(5);
        f.header.capture_time_ns = NOW + 50_000_000;
        expect_kind(&mut v, &f, FrameErrorKind::FromTheFuture);
        let mut f = good_frame(5);
        f.depth_used_mut().fill(0);
        f.seal_checksum();
        expect_kind(&mut v, &f, FrameErrorKind::NoValidDepth);
        let mut f = good_frame(5);
        f.color[17] ^= 0xff;
        expect_kind(&mut v, &f, FrameErrorKind::Corrupt);
        // Rejections leave the sequence alone: frame 5 is still acceptable, then 5 is not.
        assert_eq!(v.last_sequence(), 0);
        v.validate(&good_frame(5), NOW).unwrap();
        expect_kind(&mut v, &good_frame(5), FrameErrorKind::OutOfOrder);
        expect_kind(&mut v, &good_frame(4), FrameErrorKind::OutOfOrder);
        let s = v.stats();
        assert_eq!(s.accepted, 1);
        for kind in FrameErrorKind::ALL {
            let expected = match kind {
                FrameErrorKind::WrongVersion | FrameErrorKind::BadSize | FrameErrorKind::OutOfOrder => 2,
                _ => 1,
            };
            assert_eq!(s.rejected_of(kind), expected, "{kind}");
        }
    }

    #[test]
    fn sequence_gaps_are_counted_as_missed() {
        let mut v = FrameValidator::new(FrameLimits::default());
        for seq in [1, 2, 5, 6, 10] {
            v.validate(&good_frame(seq), NOW).unwrap();
        }
        assert_eq!(v.stats().missed, 2 + 3);
    }

    #[test]
    fn checksum_is_skipped_when_not_sealed_and_when_disabled() {
        let mut f = good_frame(1);
        f.header.flags = 0;
        f.color[0] ^= 1;
        FrameValidator::new(FrameLimits::default()).validate(&f, NOW).unwrap();
        f.header.flags = FLAG_HAS_CHECKSUM;
        let mut v = FrameValidator::new(FrameLimits { verify_checksum: false, ..Default::default() });
        v.validate(&f, NOW).unwrap();
    }

    #[test]
    fn checksum_matches_crc32_of_the_little_endian_payload() {
        let color = [1u8, 2, 3];
        let depth = [0x0102u16];
        let mut bytes = color.to_vec();
        bytes.extend_from_slice(&0x0102u16.to_le_bytes());
        assert_eq!(payload_checksum(&color, &depth), crc32fast::hash(&bytes));
    }

    #[test]
    fn monotonic_clock_advances() {
        let a = monotonic_now_ns();
        let b = monotonic_now_ns();
        assert!(a > 0 && b >= a);
    }
}
