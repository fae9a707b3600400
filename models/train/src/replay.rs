//! Experience replay: a bounded ring of transitions `(s, a, r, s', done)`, sampled
//! uniformly with a seeded RNG, and saved with each checkpoint so a resumed run samples
//! exactly what an uninterrupted one would.
//!
//! File format (`replay.bin`, little endian): magic `HPSGRPL1`, `u32` heightmap side S,
//! `u32` capacity, `u64` total pushed, `u32` count, then `count` transitions in ring
//! order (oldest first): `u32` rotation, row, col, `f32` reward, `u8` done, then the two
//! heightmaps (colour `3*S*S` bytes, height `S*S` f32, validity `S*S` bytes).

use std::io::{Read, Write};
use std::path::Path;

use hpsg_calib::heightmap::Heightmap;
use hpsg_models::select::GraspAction;
use rand::Rng;

use crate::error::TrainError;

const MAGIC: &[u8; 8] = b"HPSGRPL1";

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

/// A bounded FIFO of transitions.
#[derive(Debug, Clone)]
pub struct ReplayBuffer {
    capacity: usize,
    items: std::collections::VecDeque<Transition>,
    pushed: u64,
}

impl ReplayBuffer {
    /// An empty buffer holding at most `capacity` (>= 1) transitions.
    pub fn new(capacity: usize) -> Self {
        Self { capacity: capacity.max(1), items: std::collections::VecDeque::new(), pushed: 0 }
    }

    /// Transitions held.
    pub fn len(&self) -> usize {
        self.items.len()
    }

    /// Whether nothing is held.
    pub fn is_empty(&self) -> bool {
        self.items.is_empty()
    }

    /// Transitions pushed over the buffer's life (including evicted ones).
    pub fn pushed(&self) -> u64 {
        self.pushed
    }

    /// Adds a transition, evicting the oldest when full.
    pub fn push(&mut self, t: Transition) -> Result<(), TrainError> {
        if self.items.len() == self.capacity {
            self.items.pop_front();
        }
        self.items.push_back(t);
        self.pushed += 1;
        Ok(())
    }

    /// `n` indices drawn uniformly with replacement (empty if the buffer is).
    pub fn sample_indices(&self, n: usize, rng: &mut impl Rng) -> Vec<usize> {
        if self.items.is_empty() {
            return Vec::new();
        }
        (0..n).map(|_| rng.gen_range(0..self.items.len())).collect()
    }

    /// The transition at `i` (0 = oldest).
    pub fn get(&self, i: usize) -> Option<&Transition> {
        self.items.get(i)
    }

    /// Writes the buffer to `path` (atomically: a temporary file, then a rename).
    pub fn save(&self, path: &Path) -> Result<(), TrainError> {
        let size = self.items.front().map_or(0, |t| t.state.size);
        let mut out = Vec::new();
        out.extend_from_slice(MAGIC);
        out.extend_from_slice(&(size as u32).to_le_bytes());
        out.extend_from_slice(&(self.capacity as u32).to_le_bytes());
        out.extend_from_slice(&self.pushed.to_le_bytes());
        out.extend_from_slice(&(self.items.len() as u32).to_le_bytes());
        for t in &self.items {
            for v in [t.action.rotation, t.action.row, t.action.col] {
                out.extend_from_slice(&(v as u32).to_le_bytes());
            }
            out.extend_from_slice(&t.reward.to_le_bytes());
            out.push(u8::from(t.done));
            write_hm(&mut out, &t.state);
            write_hm(&mut out, &t.next_state);
        }
        let tmp = path.with_extension("bin.tmp");
        let mut f = std::fs::File::create(&tmp).map_err(|e| TrainError::io(&tmp, e))?;
        f.write_all(&out).and_then(|()| f.sync_all()).map_err(|e| TrainError::io(&tmp, e))?;
        std::fs::rename(&tmp, path).map_err(|e| TrainError::io(path, e))
    }

    /// Reads a buffer written by [`Self::save`].
    pub fn load(path: &Path) -> Result<Self, TrainError> {
        let mut bytes = Vec::new();
        std::fs::File::open(path).and_then(|mut f| f.read_to_end(&mut bytes)).map_err(|e| TrainError::io(path, e))?;
        let bad = |reason: &str| TrainError::Parse { path: path.to_owned(), reason: reason.to_owned() };
        let mut r = Reader { bytes: &bytes, pos: 0 };
        if r.take(8).ok_or_else(|| bad("truncated header"))? != MAGIC {
            return Err(bad("not a replay file (bad magic)"));
        }
        let size = r.u32().ok_or_else(|| bad("truncated header"))? as usize;
        let capacity = r.u32().ok_or_else(|| bad("truncated header"))? as usize;
        let pushed = r.u64().ok_or_else(|| bad("truncated header"))?;
        let count = r.u32().ok_or_else(|| bad("truncated header"))? as usize;
        if count > capacity || size > 4096 {
            return Err(bad("inconsistent header"));
        }
        let mut buf = Self::new(capacity);
        buf.pushed = pushed;
        for _ in 0..count {
            let t = (|| {
                let (rotation, row, col) = (r.u32()? as usize, r.u32()? as usize, r.u32()? as usize);
                let reward = f32::from_le_bytes(r.take(4)?.try_into().ok()?);
                let done = r.take(1)?[0] != 0;
                let state = read_hm(&mut r, size)?;
                let next_state = read_hm(&mut r, size)?;
                Some(Transition { state, action: GraspAction { rotation, row, col }, reward, next_state, done })
            })()
            .ok_or_else(|| bad("truncated transition"))?;
            buf.items.push_back(t);
        }
        Ok(buf)
    }
}

fn write_hm(out: &mut Vec<u8>, hm: &Heightmap) {
    out.extend_from_slice(&hm.color);
    for h in &hm.height {
        out.extend_from_slice(&h.to_le_bytes());
    }
    out.extend(hm.valid.iter().map(|&v| u8::from(v)));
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

    #[test]
    fn ring_save_load_and_sampling() {
        let mut b = ReplayBuffer::new(3);
        for i in 0..5 {
            b.push(t(i)).unwrap();
        }
        assert_eq!((b.len(), b.pushed()), (3, 5));
        assert_eq!(b.get(0).unwrap().reward, 2.0);
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("replay.bin");
        b.save(&p).unwrap();
        let c = ReplayBuffer::load(&p).unwrap();
        assert_eq!((c.len(), c.pushed(), c.capacity), (3, 5, 3));
        for i in 0..3 {
            assert_eq!(c.get(i), b.get(i));
        }
        let mut r1 = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let mut r2 = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        assert_eq!(b.sample_indices(4, &mut r1), c.sample_indices(4, &mut r2));
        std::fs::write(&p, b"HPSGRPL1\x01").unwrap();
        assert!(ReplayBuffer::load(&p).is_err());
    }
}
