//! [`SeqLock`]: the latest value of a single writer, read by any number of readers without a
//! lock, built on atomics only (no `unsafe`).
//!
//! The writer makes the sequence odd, stores the words, makes it even again; a reader
//! retries while the sequence is odd or changed during its read. Every word is an
//! `AtomicU64`, so a torn read is detected by the sequence and never a data race.
//!
//! # Why not `triple_buffer` or a `Mutex`
//!
//! The receive thread must never wait on the controller loop, and the controller loop must
//! read the latest state in well under a microsecond. A mutex makes either side wait for the
//! other. `triple_buffer` is wait-free too, but has exactly one reader that needs `&mut`
//! access (so a second reader, such as a logger or the CLI, would need a lock again) and is
//! one more dependency; the state here is ~30 words, for which a seqlock over atomics is a
//! few dozen lines. The writer never waits; a reader retries only while a write (a few
//! hundred nanoseconds every 2 ms) is in flight.

use std::sync::atomic::{AtomicU64, Ordering, fence};

/// The latest `N` words of one writer.
#[derive(Debug)]
pub struct SeqLock<const N: usize> {
    seq: AtomicU64,
    words: [AtomicU64; N],
}

impl<const N: usize> Default for SeqLock<N> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const N: usize> SeqLock<N> {
    /// All words zero, sequence 0 (nothing written yet).
    pub fn new() -> Self {
        Self { seq: AtomicU64::new(0), words: std::array::from_fn(|_| AtomicU64::new(0)) }
    }

    /// Publishes `words`. Only one thread may write (the receive thread).
    pub fn write(&self, words: &[u64; N]) {
        let s = self.seq.load(Ordering::Relaxed);
        self.seq.store(s.wrapping_add(1), Ordering::Relaxed);
        fence(Ordering::Release);
        for (slot, w) in self.words.iter().zip(words) {
            slot.store(*w, Ordering::Relaxed);
        }
        self.seq.store(s.wrapping_add(2), Ordering::Release);
    }

    /// The latest words and the number of writes so far (0: never written).
    pub fn read(&self) -> ([u64; N], u64) {
        loop {
            let s1 = self.seq.load(Ordering::Acquire);
            if s1 % 2 == 1 {
                std::hint::spin_loop();
                continue;
            }
            let words = std::array::from_fn(|i| self.words[i].load(Ordering::Relaxed));
            fence(Ordering::Acquire);
            let s2 = self.seq.load(Ordering::Relaxed);
            if s1 == s2 {
                return (words, s1 / 2);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;

    #[test]
    fn readers_never_see_a_torn_write() {
        let lock = Arc::new(SeqLock::<8>::new());
        assert_eq!(lock.read(), ([0; 8], 0));
        let writer = {
            let lock = lock.clone();
            std::thread::spawn(move || {
                for i in 1..=20_000u64 {
                    lock.write(&[i; 8]);
                }
            })
        };
        let mut last = 0;
        while last < 20_000 {
            let (words, writes) = lock.read();
            assert!(words.iter().all(|w| *w == words[0]), "torn read {words:?}");
            assert_eq!(words[0], writes, "the words are the writes-th write");
            assert!(words[0] >= last, "went back in time");
            last = words[0];
        }
        writer.join().expect("writer");
    }
}
