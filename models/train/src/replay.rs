//! Experience replay: a bounded FIFO of transitions `(s, a, r, s', done)`, sampled
//! uniformly with a seeded RNG, backed by a fixed-size **ring file** so that a checkpoint
//! costs one `fdatasync` and one counter whatever the buffer holds, and a resumed run
//! samples exactly what an uninterrupted one would.
//!
//! # Two modes, one type
//!
//! * [`ReplayBuffer::in_memory`]: no file (tests, the synthetic environment, timings).
//! * [`ReplayBuffer::create`] / [`ReplayBuffer::open`]: the ring file. Every
//!   [`ReplayBuffer::push`] writes its transition into its slot in place (one positioned
//!   write of one slot, never a rewrite of the file) and keeps the in-memory copy, so
//!   sampling and [`ReplayBuffer::get`] never touch the disk.
//!
//! Transition number `n` (0-based over the run's life: the value of
//! [`ReplayBuffer::pushed`] before its push) lives in slot `n % (capacity + slack)`.
//!
//! # Why a checkpoint is O(1)
//!
//! Every transition is already in the file when it is pushed, at a place that depends
//! only on its number, so a checkpoint has nothing to copy: it calls
//! [`ReplayBuffer::sync`] (an `fdatasync`, which flushes what was pushed since the last
//! one, not the buffer) and stores [`ReplayBuffer::pushed`] in its own state. The old
//! format rewrote the whole buffer at every checkpoint (~4 s for 1000 transitions at
//! 224 x 224). A resume calls [`ReplayBuffer::open`] with the stored count `P`: it reads
//! the window of transitions `P - len .. P` (`len = min(P, capacity)`) from their slots.
//!
//! # The invariant: at most `slack` pushes after a checkpoint
//!
//! After the checkpoint at count `P`, the run goes on pushing transitions `P, P + 1, ...`
//! into the slots after the window. The first of them to land in a slot of the window is
//! transition `P - len + capacity + slack`, so the window survives
//! `capacity + slack - len >= slack` more pushes. **A checkpoint stays resumable as long
//! as at most `slack` transitions were pushed after it.** The caller chooses `slack`:
//! the checkpoint interval (in pushes) keeps the latest checkpoint resumable until the
//! next one is written, twice that also keeps the previous one. The file costs `slack`
//! extra slots for it. When the invariant is broken the resume is refused
//! ([`TrainError::ReplaySlot`]), never served from an overwritten slot.
//!
//! # A killed process
//!
//! A process killed mid-push leaves one slot half written: the slot of the transition
//! being pushed, outside the window of any checkpoint the invariant covers. Every slot
//! carries its transition number and a CRC32 of that number and its record, so a slot
//! inside the window that is torn, damaged, never written, or from another transition is
//! an error naming the slot, never garbage. Whatever was pushed after the checkpoint is
//! simply ignored by `open` and overwritten by the resumed run.
//!
//! # File format (`replay.ring`, little endian)
//!
//! ```text
//! offset 0: header, 4096 bytes
//!     0  [u8; 8]  magic "HPSGRING"
//!     8  u32      format version (1)
//!    12  u32      heightmap side S
//!    16  u32      capacity
//!    20  u32      slack
//!    24  u64      slot size in bytes (below)
//!    32  u32      CRC32 of bytes 0..32
//!    36           zeros up to 4096
//! offset 4096 + k * slot_size: slot k, for k in 0 .. capacity + slack
//!     0  u64      transition number n (n % (capacity + slack) == k)
//!     8  u32      CRC32 of bytes 0..8 followed by bytes 12..12 + record length
//!    12           record, 17 + 16 * S * S bytes:
//!                   u32 rotation, u32 row, u32 col, f32 reward, u8 done (0 or 1),
//!                   then state and next state, each: colour 3*S*S u8 (RGB per cell,
//!                   row-major), height S*S f32, validity S*S u8 (0 or 1)
//!                 zeros up to slot_size = 12 + record length rounded up to 4096
//! ```
//!
//! The file has its full length from [`ReplayBuffer::create`] on (sparse until written),
//! and the header is never rewritten. Slots are page aligned, so a push writes whole
//! pages and never reads a page back from disk. At S = 224 a slot is 806 912 bytes.

use std::collections::VecDeque;
use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use hpsg_calib::heightmap::Heightmap;
use hpsg_models::select::GraspAction;
use rand::Rng;

use crate::error::TrainError;

/// The ring file's magic.
const RING_MAGIC: &[u8; 8] = b"HPSGRING";
/// The ring file format this build reads and writes.
pub const RING_VERSION: u32 = 1;
/// Bytes of the header, and the slot alignment.
const PAGE: u64 = 4096;
/// Bytes before a slot's record: transition number, CRC.
const SLOT_HEAD: usize = 12;
/// Bytes of a record before its heightmaps: rotation, row, col, reward, done.
const RECORD_FIXED: usize = 17;
/// Largest heightmap side a ring accepts (a sanity bound for headers).
const MAX_SIDE: usize = 4096;

/// One step of experience.
#[derive(Debug, Clone, PartialEq)]
pub struct Transition {
    /// State the action was chosen in.
    pub state: Heightmap,
    /// The executed action (rotation, row, col; `q` is not stored).
    pub action: GraspAction,
    /// Reward received.
    pub reward: f32,
    /// State after the action (meaningless when `done`).
    pub next_state: Heightmap,
    /// The episode ended with this step: no bootstrapping from `next_state`.
    pub done: bool,
}

/// The layout of a ring file; [`ReplayBuffer::open`] refuses a file made with another.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RingSpec {
    /// Transitions held (>= 1).
    pub capacity: usize,
    /// Extra slots: how many pushes after a checkpoint leave it resumable (see the
    /// module doc). The checkpoint interval, or twice it to keep the previous one too.
    pub slack: usize,
    /// Heightmap side S of every transition (1 ..= 4096).
    pub heightmap_size: usize,
}

impl RingSpec {
    /// Slots in the file: `capacity + slack`.
    pub fn slots(&self) -> u64 {
        self.capacity as u64 + self.slack as u64
    }

    /// Bytes of one transition's record.
    fn record_len(&self) -> usize {
        RECORD_FIXED + 16 * self.heightmap_size * self.heightmap_size
    }

    /// Bytes of one slot: its head and record, rounded up to whole pages.
    pub fn slot_size(&self) -> u64 {
        ((SLOT_HEAD + self.record_len()) as u64).div_ceil(PAGE) * PAGE
    }

    /// Bytes of the whole file (`None` if that overflows).
    pub fn file_len(&self) -> Option<u64> {
        self.slots().checked_mul(self.slot_size())?.checked_add(PAGE)
    }

    fn validate(&self) -> Result<u64, TrainError> {
        let bad = |what: String| Err(TrainError::Config(format!("replay ring: {what}")));
        if self.capacity == 0 || u32::try_from(self.capacity).is_err() {
            return bad(format!("capacity {} is not in 1 ..= {}", self.capacity, u32::MAX));
        }
        if u32::try_from(self.slack).is_err() {
            return bad(format!("slack {} is above {}", self.slack, u32::MAX));
        }
        if self.heightmap_size == 0 || self.heightmap_size > MAX_SIDE {
            return bad(format!("heightmap side {} is not in 1 ..= {MAX_SIDE}", self.heightmap_size));
        }
        match self.file_len() {
            Some(len) if usize::try_from(self.slot_size()).is_ok() => Ok(len),
            _ => bad(format!("{self:?} does not fit a file")),
        }
    }

    /// The slot of transition `n`.
    fn slot_of(&self, n: u64) -> u64 {
        n % self.slots()
    }

    fn header(&self) -> Vec<u8> {
        let mut h = vec![0u8; PAGE as usize];
        let fields = [
            &RING_MAGIC[..],
            &RING_VERSION.to_le_bytes(),
            &(self.heightmap_size as u32).to_le_bytes(),
            &(self.capacity as u32).to_le_bytes(),
            &(self.slack as u32).to_le_bytes(),
            &self.slot_size().to_le_bytes(),
        ];
        let mut pos = 0;
        for f in fields {
            h[pos..pos + f.len()].copy_from_slice(f);
            pos += f.len();
        }
        let crc = crc32fast::hash(&h[..pos]);
        h[pos..pos + 4].copy_from_slice(&crc.to_le_bytes());
        h
    }
}

/// The fields of a ring file's header.
struct Header {
    side: u32,
    capacity: u32,
    slack: u32,
    slot_size: u64,
}

fn parse_header(h: &[u8]) -> Result<Header, String> {
    let mut r = Reader { bytes: h, pos: 0 };
    let short = || "truncated header".to_owned();
    if r.take(8).ok_or_else(short)? != RING_MAGIC {
        return Err("not a replay ring (bad magic)".to_owned());
    }
    let version = r.u32().ok_or_else(short)?;
    if version != RING_VERSION {
        return Err(format!("replay ring format version {version}; this build reads version {RING_VERSION}"));
    }
    let (side, capacity, slack) = (r.u32().ok_or_else(short)?, r.u32().ok_or_else(short)?, r.u32().ok_or_else(short)?);
    let slot_size = r.u64().ok_or_else(short)?;
    let end = r.pos;
    let crc = r.u32().ok_or_else(short)?;
    if h.get(..end).map(crc32fast::hash) != Some(crc) {
        return Err("header checksum mismatch (damaged header)".to_owned());
    }
    Ok(Header { side, capacity, slack, slot_size })
}

/// The ring file of a file-backed buffer.
struct Ring {
    path: PathBuf,
    file: File,
    spec: RingSpec,
    /// One slot's bytes, reused by every push and read (its padding stays zero).
    slot: Vec<u8>,
}

impl std::fmt::Debug for Ring {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Ring").field("path", &self.path).field("spec", &self.spec).finish_non_exhaustive()
    }
}

impl Ring {
    fn new(path: &Path, file: File, spec: RingSpec) -> Self {
        // validate() checked that a slot's size fits usize.
        let slot = vec![0u8; usize::try_from(spec.slot_size()).unwrap_or(0)];
        Self { path: path.to_owned(), file, spec, slot }
    }

    fn offset(&self, slot: u64) -> u64 {
        PAGE + slot * self.spec.slot_size()
    }

    /// Writes transition `n` into its slot. Checks everything before writing a byte, so
    /// a refused transition leaves the file as it was.
    fn write(&mut self, n: u64, t: &Transition) -> Result<(), TrainError> {
        let side = self.spec.heightmap_size;
        for (name, hm) in [("state", &t.state), ("next state", &t.next_state)] {
            let cells = side * side;
            if hm.size != side || hm.color.len() != 3 * cells || hm.height.len() != cells || hm.valid.len() != cells {
                return Err(TrainError::Config(format!(
                    "replay ring {}: the transition's {name} is a {}-cell heightmap ({} colour bytes, {} heights, \
                     {} flags), the ring holds {side} x {side}",
                    self.path.display(),
                    hm.size,
                    hm.color.len(),
                    hm.height.len(),
                    hm.valid.len()
                )));
            }
        }
        let mut action = [0u32; 3];
        for (a, v) in action.iter_mut().zip([t.action.rotation, t.action.row, t.action.col]) {
            *a = u32::try_from(v)
                .map_err(|_| TrainError::Config(format!("replay ring: action {:?} does not fit u32", t.action)))?;
        }
        encode(&mut self.slot, n, t, action).ok_or_else(|| {
            TrainError::Config(format!("replay ring {}: a transition does not fit its slot", self.path.display()))
        })?;
        let at = self.offset(self.spec.slot_of(n));
        let io = |e| TrainError::io(&self.path, e);
        (&self.file).seek(SeekFrom::Start(at)).map_err(io)?;
        // The whole slot, padding (always zero) included: whole pages, none read back.
        (&self.file).write_all(&self.slot).map_err(io)
    }

    /// Reads transition `n` from its slot, checking its CRC and number.
    fn read(&mut self, n: u64) -> Result<Transition, TrainError> {
        let slot = self.spec.slot_of(n);
        let at = self.offset(slot);
        let used = SLOT_HEAD + self.spec.record_len();
        let io = |e| TrainError::io(&self.path, e);
        let buf = self.slot.get_mut(..used).unwrap_or_default();
        (&self.file).seek(SeekFrom::Start(at)).map_err(io)?;
        (&self.file).read_exact(buf).map_err(io)?;
        let fail = |reason: String| TrainError::ReplaySlot { path: self.path.clone(), slot, transition: n, reason };
        let stored = buf.get(8..12).and_then(|b| b.try_into().ok()).map(u32::from_le_bytes);
        if stored != Some(slot_crc(buf)) {
            return Err(fail(
                "checksum mismatch: the slot is torn or damaged, or was never written (was the count saved \
                 with a checkpoint of this run?)"
                    .to_owned(),
            ));
        }
        let found = buf.get(..8).and_then(|b| b.try_into().ok()).map(u64::from_le_bytes).unwrap_or(u64::MAX);
        if found != n {
            return Err(fail(if found > n {
                format!(
                    "holds transition {found}: overwritten, more than slack ({}) transitions were pushed after \
                     the checkpoint",
                    self.spec.slack
                )
            } else {
                format!("holds transition {found}, an older one: the ring is behind the count it was opened at")
            }));
        }
        decode(buf, self.spec.heightmap_size)
            .ok_or_else(|| fail("a record with a valid checksum does not decode (a bug)".to_owned()))
    }
}

/// CRC32 of a slot's transition number and record (`buf` = head + record).
fn slot_crc(buf: &[u8]) -> u32 {
    let mut h = crc32fast::Hasher::new();
    h.update(buf.get(..8).unwrap_or_default());
    h.update(buf.get(SLOT_HEAD..).unwrap_or_default());
    h.finalize()
}

/// Writes head and record of transition `n` into `slot`; returns the bytes used.
fn encode(slot: &mut [u8], n: u64, t: &Transition, action: [u32; 3]) -> Option<usize> {
    let mut w = Writer { bytes: slot, pos: SLOT_HEAD };
    for a in action {
        w.put(&a.to_le_bytes())?;
    }
    w.put(&t.reward.to_le_bytes())?;
    w.put(&[u8::from(t.done)])?;
    for hm in [&t.state, &t.next_state] {
        w.take(hm.color.len())?.copy_from_slice(&hm.color);
        for (d, h) in w.take(4 * hm.height.len())?.chunks_exact_mut(4).zip(&hm.height) {
            d.copy_from_slice(&h.to_le_bytes());
        }
        for (d, &v) in w.take(hm.valid.len())?.iter_mut().zip(&hm.valid) {
            *d = u8::from(v);
        }
    }
    let used = w.pos;
    let buf = slot.get_mut(..used)?;
    buf.get_mut(..8)?.copy_from_slice(&n.to_le_bytes());
    let crc = slot_crc(buf);
    buf.get_mut(8..12)?.copy_from_slice(&crc.to_le_bytes());
    Some(used)
}

/// The transition in a slot's head + record.
fn decode(buf: &[u8], side: usize) -> Option<Transition> {
    let mut r = Reader { bytes: buf, pos: SLOT_HEAD };
    let (rotation, row, col) = (r.u32()? as usize, r.u32()? as usize, r.u32()? as usize);
    let reward = f32::from_le_bytes(r.take(4)?.try_into().ok()?);
    let done = r.take(1)?[0] != 0;
    let state = read_hm(&mut r, side)?;
    let next_state = read_hm(&mut r, side)?;
    Some(Transition { state, action: GraspAction { rotation, row, col }, reward, next_state, done })
}

/// Makes a new file's directory entry durable (unix; elsewhere a no-op).
fn sync_parent_dir(path: &Path) -> Result<(), TrainError> {
    #[cfg(unix)]
    {
        let parent = match path.parent() {
            Some(p) if !p.as_os_str().is_empty() => p,
            _ => Path::new("."),
        };
        File::open(parent).and_then(|d| d.sync_all()).map_err(|e| TrainError::io(parent, e))?;
    }
    #[cfg(not(unix))]
    let _ = path;
    Ok(())
}

/// A bounded FIFO of transitions, in memory only or backed by a ring file (see the
/// module doc).
pub struct ReplayBuffer {
    capacity: usize,
    items: VecDeque<Transition>,
    pushed: u64,
    ring: Option<Ring>,
}

impl std::fmt::Debug for ReplayBuffer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ReplayBuffer")
            .field("capacity", &self.capacity)
            .field("len", &self.items.len())
            .field("pushed", &self.pushed)
            .field("ring", &self.ring)
            .finish()
    }
}

impl ReplayBuffer {
    /// An empty buffer holding at most `capacity` (>= 1) transitions, with no file.
    pub fn in_memory(capacity: usize) -> Self {
        Self { capacity: capacity.max(1), items: VecDeque::new(), pushed: 0, ring: None }
    }

    /// An empty buffer backed by a new ring file at `path` (replacing any file there),
    /// of its full length from the start (sparse), header and directory entry durable.
    pub fn create(path: &Path, spec: RingSpec) -> Result<Self, TrainError> {
        let len = spec.validate()?;
        let io = |e| TrainError::io(path, e);
        let mut file = OpenOptions::new().read(true).write(true).create(true).truncate(true).open(path).map_err(io)?;
        file.write_all(&spec.header()).map_err(io)?;
        file.set_len(len).map_err(io)?;
        file.sync_all().map_err(io)?;
        sync_parent_dir(path)?;
        Ok(Self { capacity: spec.capacity, items: VecDeque::new(), pushed: 0, ring: Some(Ring::new(path, file, spec)) })
    }

    /// Re-opens the ring file at `path` as it was when [`Self::pushed`] was `pushed`
    /// (the count a checkpoint stored after its [`Self::sync`]): reads the transitions
    /// `pushed - len .. pushed`, `len = min(pushed, capacity)`, and goes on pushing at
    /// `pushed`. Refuses a file of another layout than `spec`
    /// ([`TrainError::Resume`]), a file that is not a ring or is truncated
    /// ([`TrainError::Parse`]), and a slot of the window that fails its CRC or holds
    /// another transition ([`TrainError::ReplaySlot`]; e.g. more than `slack`
    /// transitions were pushed after that checkpoint).
    pub fn open(path: &Path, spec: RingSpec, pushed: u64) -> Result<Self, TrainError> {
        let len = spec.validate()?;
        let io = |e| TrainError::io(path, e);
        let bad = |reason: String| TrainError::Parse { path: path.to_owned(), reason };
        let mut file = OpenOptions::new().read(true).write(true).open(path).map_err(io)?;
        let file_len = file.metadata().map_err(io)?.len();
        let mut header = vec![0u8; PAGE as usize];
        if file_len < PAGE {
            return Err(bad(format!("not a replay ring ({file_len} bytes, shorter than its header)")));
        }
        file.read_exact(&mut header).map_err(io)?;
        let h = parse_header(&header).map_err(bad)?;
        for (what, found, expected) in [
            ("heightmap side", h.side as usize, spec.heightmap_size),
            ("capacity", h.capacity as usize, spec.capacity),
            ("slack", h.slack as usize, spec.slack),
        ] {
            if found != expected {
                return Err(TrainError::Resume(format!(
                    "{}: the replay ring was made with {what} {found}, the run needs {expected}",
                    path.display()
                )));
            }
        }
        if h.slot_size != spec.slot_size() {
            return Err(bad(format!("slot size {} in the header, {} for its layout", h.slot_size, spec.slot_size())));
        }
        if file_len != len {
            return Err(bad(format!("{file_len} bytes, a ring of this layout has {len} (truncated or extended)")));
        }
        let mut ring = Ring::new(path, file, spec);
        let held = pushed.min(spec.capacity as u64);
        let mut items = VecDeque::with_capacity(held as usize);
        for n in pushed - held..pushed {
            items.push_back(ring.read(n)?);
        }
        Ok(Self { capacity: spec.capacity, items, pushed, ring: Some(ring) })
    }

    /// Makes every pushed transition durable (`fdatasync` of the ring; a no-op in
    /// memory). A checkpoint calls it, then stores [`Self::pushed`]: its cost is the
    /// pushes since the last sync, not the buffer.
    pub fn sync(&self) -> Result<(), TrainError> {
        match &self.ring {
            Some(r) => r.file.sync_data().map_err(|e| TrainError::io(&r.path, e)),
            None => Ok(()),
        }
    }

    /// Transitions held.
    pub fn len(&self) -> usize {
        self.items.len()
    }

    /// Whether nothing is held.
    pub fn is_empty(&self) -> bool {
        self.items.is_empty()
    }

    /// Most transitions held.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Transitions pushed over the buffer's life (including evicted ones).
    pub fn pushed(&self) -> u64 {
        self.pushed
    }

    /// The ring file and its layout (`None` in memory).
    pub fn ring(&self) -> Option<(&Path, RingSpec)> {
        self.ring.as_ref().map(|r| (r.path.as_path(), r.spec))
    }

    /// Adds a transition, evicting the oldest when full. With a ring file, first writes
    /// it into its slot (in place); refuses a transition whose heightmaps are not the
    /// ring's size, and on any error leaves the buffer (and its count) as it was.
    pub fn push(&mut self, t: Transition) -> Result<(), TrainError> {
        if let Some(ring) = &mut self.ring {
            ring.write(self.pushed, &t)?;
        }
        if self.items.len() >= self.capacity {
            self.items.pop_front();
        }
        self.items.push_back(t);
        self.pushed += 1;
        Ok(())
    }

    /// `n` indices drawn uniformly with replacement (empty if the buffer is):
    /// `rng.gen_range(0..len)`, `n` times.
    pub fn sample_indices(&self, n: usize, rng: &mut impl Rng) -> Vec<usize> {
        if self.items.is_empty() {
            return Vec::new();
        }
        (0..n).map(|_| rng.gen_range(0..self.items.len())).collect()
    }

    /// The transition at `i` (0 = oldest held).
    pub fn get(&self, i: usize) -> Option<&Transition> {
        self.items.get(i)
    }
}

struct Writer<'a> {
    bytes: &'a mut [u8],
    pos: usize,
}

impl Writer<'_> {
    fn take(&mut self, n: usize) -> Option<&mut [u8]> {
        let s = self.bytes.get_mut(self.pos..self.pos.checked_add(n)?)?;
        self.pos += n;
        Some(s)
    }
    fn put(&mut self, b: &[u8]) -> Option<()> {
        self.take(b.len())?.copy_from_slice(b);
        Some(())
    }
}

struct Reader<'a> {
    bytes: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Option<&'a [u8]> {
        let s = self.bytes.get(self.pos..self.pos.checked_add(n)?)?;
        self.pos += n;
        Some(s)
    }
    fn u32(&mut self) -> Option<u32> {
        Some(u32::from_le_bytes(self.take(4)?.try_into().ok()?))
    }
    fn u64(&mut self) -> Option<u64> {
        Some(u64::from_le_bytes(self.take(8)?.try_into().ok()?))
    }
}

fn read_hm(r: &mut Reader<'_>, size: usize) -> Option<Heightmap> {
    let n = size * size;
    let mut hm = Heightmap::new(size);
    hm.color.copy_from_slice(r.take(3 * n)?);
    for (h, b) in hm.height.iter_mut().zip(r.take(4 * n)?.chunks_exact(4)) {
        *h = f32::from_le_bytes(b.try_into().ok()?);
    }
    for (v, &b) in hm.valid.iter_mut().zip(r.take(n)?) {
        *v = b != 0;
    }
    Some(hm)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn t(i: usize) -> Transition {
        let mut hm = Heightmap::new(16);
        hm.height[i] = 0.03;
        hm.valid[3] = false;
        Transition {
            state: hm.clone(),
            action: GraspAction { rotation: i % 8, row: i, col: 2 },
            reward: i as f32,
            next_state: hm,
            done: i.is_multiple_of(2),
        }
    }

    const SPEC: RingSpec = RingSpec { capacity: 3, slack: 2, heightmap_size: 16 };

    #[test]
    fn in_memory_fifo_and_sampling() {
        let mut b = ReplayBuffer::in_memory(3);
        assert!(b.sample_indices(4, &mut rand_chacha::ChaCha8Rng::seed_from_u64(1)).is_empty());
        for i in 0..5 {
            b.push(t(i)).unwrap();
        }
        assert_eq!((b.len(), b.pushed(), b.capacity()), (3, 5, 3));
        assert_eq!(b.get(0).unwrap().reward, 2.0);
        assert_eq!(b.get(2).unwrap().reward, 4.0);
        assert!(b.get(3).is_none() && b.ring().is_none());
        b.sync().unwrap();
        // The same draws as ever: gen_range(0..len), n times.
        let mut r1 = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let mut r2 = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let expected: Vec<usize> = (0..4).map(|_| r2.gen_range(0..3)).collect();
        assert_eq!(b.sample_indices(4, &mut r1), expected);
    }

    #[test]
    fn slot_layout() {
        let s = RingSpec { capacity: 1000, slack: 100, heightmap_size: 224 };
        assert_eq!(s.slot_size(), 806_912);
        assert_eq!(s.slot_size() % PAGE, 0);
        assert_eq!(s.file_len(), Some(4096 + 1100 * 806_912));
        assert_eq!(SLOT_HEAD + s.record_len(), 12 + 17 + 16 * 224 * 224);
        let h = SPEC.header();
        assert_eq!(&h[..8], b"HPSGRING");
        assert_eq!(u32::from_le_bytes(h[8..12].try_into().unwrap()), RING_VERSION);
        assert_eq!(u32::from_le_bytes(h[32..36].try_into().unwrap()), crc32fast::hash(&h[..32]));
        assert!(h[36..].iter().all(|&b| b == 0));
    }

    #[test]
    fn ring_push_writes_its_slot_in_place() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("replay.ring");
        let mut b = ReplayBuffer::create(&p, SPEC).unwrap();
        let len = std::fs::metadata(&p).unwrap().len();
        assert_eq!(Some(len), SPEC.file_len());
        for i in 0..7 {
            b.push(t(i)).unwrap();
        }
        b.sync().unwrap();
        assert_eq!(std::fs::metadata(&p).unwrap().len(), len, "the file never grows");
        // Transition 6 is in slot 6 % 5 = 1, with its number and CRC.
        let bytes = std::fs::read(&p).unwrap();
        let at = (PAGE + SPEC.slot_size()) as usize;
        let slot = &bytes[at..at + SLOT_HEAD + SPEC.record_len()];
        assert_eq!(u64::from_le_bytes(slot[..8].try_into().unwrap()), 6);
        assert_eq!(u32::from_le_bytes(slot[8..12].try_into().unwrap()), slot_crc(slot));
        assert_eq!(decode(slot, 16), Some(t(6)));
        let c = ReplayBuffer::open(&p, SPEC, 7).unwrap();
        assert_eq!((c.len(), c.pushed(), c.ring().map(|r| r.1)), (3, 7, Some(SPEC)));
        for i in 0..3 {
            assert_eq!(c.get(i), b.get(i));
        }
    }

    #[test]
    fn a_refused_push_changes_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("replay.ring");
        let mut b = ReplayBuffer::create(&p, SPEC).unwrap();
        b.push(t(0)).unwrap();
        let mut wrong = t(1);
        wrong.next_state = Heightmap::new(8);
        assert!(matches!(b.push(wrong), Err(TrainError::Config(_))));
        let mut huge = t(1);
        huge.action.row = usize::MAX;
        assert!(matches!(b.push(huge), Err(TrainError::Config(_))));
        assert_eq!((b.len(), b.pushed()), (1, 1));
        b.push(t(1)).unwrap();
        let c = ReplayBuffer::open(&p, SPEC, 2).unwrap();
        assert_eq!(c.get(1), Some(&t(1)));
    }

    #[test]
    fn bad_specs_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("replay.ring");
        for s in [
            RingSpec { capacity: 0, ..SPEC },
            RingSpec { heightmap_size: 0, ..SPEC },
            RingSpec { heightmap_size: MAX_SIDE + 1, ..SPEC },
        ] {
            assert!(matches!(ReplayBuffer::create(&p, s), Err(TrainError::Config(_))), "{s:?}");
        }
    }
}
