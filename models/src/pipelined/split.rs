//! Where the pipelined front end splits a frame's projection between its two threads.
//!
//! [`HeightmapProjector::halves`](hpsg_calib::projection::HeightmapProjector::halves)
//! splits by pixels read, which is not an even split of time: pixels outside the footprint
//! are dropped early, the two parts of the image see the table at different angles, and the
//! worker starts late by the time it takes to wake (35-95 µs on the development VM). Measured
//! on a recorded twin frame (`cargo bench -p hpsg-calib --bench heightmap`), the first half
//! of the pixels took 70 % of the whole frame's time.
//!
//! So the share of the caller is tuned from frame to frame. Each frame both threads say how
//! long they took for their part and how late the worker started; with the time per unit of
//! share measured for each part, the share at which both end at once is
//!
//! ```text
//! s* · caller_per_share = delay + (1 - s*) · worker_per_share
//! s* = (delay + worker_per_share) / (caller_per_share + worker_per_share)
//! ```
//!
//! and the share moves a quarter of the way there, within [`MIN_SHARE`, `MAX_SHARE`]: a
//! frame that took long for reasons of its own (preemption) moves it only a little. Where
//! the split falls changes nothing in the heightmap (the merge makes the one-thread
//! heightmap to the bit at any split).

use std::time::Duration;

/// The caller's share is kept within these bounds, so that each thread keeps some rows
/// and a run of bad measurements cannot starve either.
pub(super) const MIN_SHARE: f64 = 0.2;
pub(super) const MAX_SHARE: f64 = 0.8;

/// How far the share moves towards a frame's balance point.
const GAIN: f64 = 0.25;

/// The caller's share of the pixels to project (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct RowShare {
    share: f64,
}

/// What the worker measured of its part of one projection.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct WorkerTimes {
    /// From the caller's send to the worker's start.
    pub delay: Duration,
    /// The worker's projection of its rows.
    pub busy: Duration,
}

impl RowShare {
    /// Half of the pixels each, to begin with.
    pub(super) fn new() -> Self {
        Self { share: 0.5 }
    }

    /// The caller's share for the next frame.
    pub(super) fn share(&self) -> f64 {
        self.share
    }

    /// Moves the share towards where a frame with these times would have ended on both
    /// threads at once. `caller` is the caller's projection of its rows.
    pub(super) fn update(&mut self, caller: Duration, worker: WorkerTimes) {
        let s = self.share;
        let caller_per_share = caller.as_secs_f64() / s;
        let worker_per_share = worker.busy.as_secs_f64() / (1.0 - s);
        let per_share = caller_per_share + worker_per_share;
        if !(per_share > 0.0 && per_share.is_finite()) {
            return;
        }
        let balance = (worker.delay.as_secs_f64() + worker_per_share) / per_share;
        self.share = (s + GAIN * (balance - s)).clamp(MIN_SHARE, MAX_SHARE);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn us(v: u64) -> Duration {
        Duration::from_micros(v)
    }

    /// Frames of a model in which the caller costs `c` and the worker `w` (µs) for the
    /// whole frame, and the worker starts `d` late: the share after `n` of them.
    fn settle(c: f64, w: f64, d: u64, n: usize) -> RowShare {
        let mut split = RowShare::new();
        for _ in 0..n {
            let s = split.share();
            let caller = Duration::from_secs_f64(c * s * 1e-6);
            let busy = Duration::from_secs_f64(w * (1.0 - s) * 1e-6);
            split.update(caller, WorkerTimes { delay: us(d), busy });
        }
        split
    }

    #[test]
    fn equal_threads_that_start_together_keep_half_each() {
        let split = settle(400.0, 400.0, 0, 20);
        assert!((split.share() - 0.5).abs() < 1e-12, "{}", split.share());
    }

    #[test]
    fn a_late_worker_gets_fewer_rows_until_both_end_together() {
        // 400 µs a frame on either thread, the worker 40 µs late: the balance is at 0.55.
        let split = settle(400.0, 400.0, 40, 40);
        let s = split.share();
        assert!((s - 0.55).abs() < 1e-3, "{s}");
        // At that share both parts end at once.
        assert!((400.0 * s - (40.0 + 400.0 * (1.0 - s))).abs() < 0.5);
    }

    #[test]
    fn the_slower_part_of_the_image_gets_the_smaller_share() {
        // The caller's rows cost twice the worker's: it should take a third.
        let s = settle(800.0, 400.0, 0, 40).share();
        assert!((s - 1.0 / 3.0).abs() < 1e-3, "{s}");
        // And it moves only part of the way per frame, from a half.
        let one = settle(800.0, 400.0, 0, 1).share();
        assert!(one < 0.5 && one > 0.45, "{one}");
    }

    #[test]
    fn the_share_stays_within_its_bounds_and_ignores_empty_times() {
        assert_eq!(settle(400.0, 400.0, 100_000, 40).share(), MAX_SHARE);
        assert_eq!(settle(100_000.0, 1.0, 0, 40).share(), MIN_SHARE);
        let mut split = RowShare::new();
        split.update(Duration::ZERO, WorkerTimes { delay: us(50), busy: Duration::ZERO });
        assert_eq!(split, RowShare::new());
    }
}
