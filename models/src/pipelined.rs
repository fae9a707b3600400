//! The pipelined front end ([`RotationRuns::Pipelined`](crate::runtime::RotationRuns)):
//! pre-processing on a worker thread, overlapped with four ONNX Runtime runs of two
//! rotations each.
//!
//! ```text
//! caller thread                           worker thread ("hpsg-pre")
//! lend heightmap, planes;   --Frame-->
//! give tensors 1-3
//! rotations 0, 4: r, g                    rotations 0, 4: b, height
//!                            <--PairZero  pack the heightmap
//! run rotations 0, 4                      rotation 1 sampled, 5 copied
//!                            <--Ready 1-  rotations 2 and 6 ...
//! run 1, 5                   <--Ready 2-  rotations 3 and 7
//! run 2, 6; run 3, 7         <--Done---
//! ```
//!
//! The pre-processing makes rotations in pairs (rotation `i + 4` is a copy of rotation `i`
//! turned a quarter, see [`crate::preprocess`]), so each run takes one pair, a `[2, 4, P,
//! P]` batch. Measured on the 2-core development machine, eight one-rotation runs cost
//! ONNX Runtime ~9 % more than the one batched run, which ate what the overlap saved; pairs
//! halve the number of runs.
//!
//! In the batched front end every rotation is written before the one run starts, so the
//! whole pre-processing adds to the frame's latency. Here only the first pair does, and
//! it is written straight from the heightmap ([`FirstPair`](crate::preprocess::FirstPair):
//! rotation 0 needs no packed source and no gathers), by both threads at once, two
//! channels each. The worker then packs the heightmap for the other three pairs, which it
//! writes on the other core while ONNX Runtime runs the pairs before them.
//!
//! # Waiting without sleeping
//!
//! A thread blocked on a channel takes 35-45 µs at the median and 75-95 µs at p99 to wake
//! on the 2-core development VM (measured with a two-thread ping over `sync_channel`), more
//! than the work it waits for. Where a message is due within microseconds (the worker's
//! rows of the projection, its half of pair 0, the next frame right after a projection)
//! the waiting thread spins for it, up to [`SPIN_LIMIT`], before it blocks; only with at
//! least two CPUs (on one, a spinning thread would hold up the one it waits for).
//!
//! # The projection, split
//!
//! Before the frame's first pair the worker is idle, so [`PipelinedFront::project`] gives
//! it part of the image rows to project into a heightmap of its own while the caller
//! projects the others ([`HeightmapProjector::split`]), and merges the two: the same
//! heightmap as one thread makes, to the bit. Where the rows are split is tuned from frame
//! to frame so that both parts end together ([`split`]).
//!
//! # Loans, ownership, no locks, no allocation per frame
//!
//! What the worker only reads is lent, not copied: the frame and the projector for
//! `project` ([`RowsJob`]), the heightmap for `run` ([`FrameJob`]), with the planes of pair
//! 0's tensor it writes (disjoint from the caller's). They are not
//! `'static`, so they travel as raw pointers, and a [`Loan`] guard makes the lender wait
//! for the worker's reply that ends the loan, in its `Drop` too (a panic), before the
//! borrow can end.
//!
//! The caller owns the four `[2, 4, P, P]` input tensors between frames. The three of
//! pairs 1-3 travel to the worker with the frame and come back one by one, written, through
//! two bounded channels (capacity 5: one frame's messages never wait for room), so a
//! tensor is only ever touched by the thread that owns it. They go out with the frame, not
//! back after each run, because the worker is blocked then and each send would be a wake-up
//! system call on the perception thread. Bounded `std::sync::mpsc` channels allocate their
//! slots once, at creation, so a frame allocates nothing.
//!
//! # Failure
//!
//! A failed run is reported after the frame's remaining messages are drained, so the
//! tensors are all home and the next frame starts clean. A worker that is gone (it ran
//! into an error it cannot report, or the thread could not be started) makes every call
//! fail with [`ModelError::WorkerStopped`]; nothing is left half-written, because the
//! output is only read when all four runs succeeded.
//!
//! # Scheduling
//!
//! The worker is created when the model is loaded and inherits that thread's scheduling
//! policy and CPU affinity. The controller then gives it its own settings through
//! [`crate::Pipeline::run_on_worker`] (`[realtime] preprocess_cpus`, and the perception
//! thread's priority: the perception thread waits for it, so it must not be preempted by
//! anything the perception thread would not be).

use std::path::Path;
use std::sync::mpsc::{Receiver, RecvError, SyncSender, TryRecvError, sync_channel};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use std::ops::Range;

use hpsg_calib::heightmap::Heightmap;
use hpsg_calib::projection::{HeightmapProjector, ProjectionError, ProjectionStats};
use hpsg_hal::frame::{FrameHeader, FrameView};
use ort::value::Tensor;

use crate::contract::{INPUT_CHANNELS, ModelContract, ROTATIONS};
use crate::error::ModelError;
use crate::preprocess::{FirstPair, Preprocessor};
use crate::runtime::{OrtRunner, new_tensor};

mod split;
use split::{RowShare, WorkerTimes};

/// Rotations per run: a pair `(i, i + 4)`.
pub(crate) const PAIR: usize = 2;
/// Runs per frame.
const PAIRS: usize = ROTATIONS / PAIR;
/// The pairs the worker writes, `1..PAIRS` (the caller writes pair 0); the tensor of pair
/// `i` is `tensors[i - 1]`.
const WORKER_PAIRS: usize = PAIRS - 1;
/// The channels of pair 0 the caller writes; the worker writes the others.
const CALLER_CHANNELS: Range<usize> = 0..2;
const WORKER_CHANNELS: Range<usize> = CALLER_CHANNELS.end..INPUT_CHANNELS;

/// The longest a thread spins for a message that is due within microseconds before it
/// blocks (see the module docs).
const SPIN_LIMIT: Duration = Duration::from_millis(2);

/// Caller → worker.
enum ToWorker {
    /// Project these rows of a frame (the caller projects the others meanwhile).
    Project(RowsJob),
    /// Write the worker's channels of pair 0, then pairs 1.. of this heightmap.
    Frame(FrameJob),
    /// Run this on the worker thread (scheduling settings; set-up only, it allocates).
    Call(Box<dyn FnOnce() + Send>),
    /// End the thread.
    Stop,
}

/// Worker → caller.
enum FromWorker {
    /// The rows of a [`ToWorker::Project`], projected into the heightmap that comes back,
    /// and how long that took.
    Projected(Box<Heightmap>, Result<ProjectionStats, ProjectionError>, WorkerTimes),
    /// The worker's channels of pair 0 are written (the planes lent with the frame are the
    /// caller's again), or failed.
    PairZero(Result<(), ModelError>),
    /// Pair `i` (rotations `i` and `i + 4`) is written.
    Ready(usize, Tensor<f32>),
    /// The worker's pairs of the frame are written (and it is done with the heightmap), or
    /// failed; with the tensors it did not hand over (after a failure).
    Done(Result<(), ModelError>, Tensors),
}

/// Messages in flight per direction and frame: the worker's tensors and two frame
/// messages.
const CHANNEL_SLOTS: usize = WORKER_PAIRS + 2;

/// A frame and its projector lent to the worker for one [`PipelinedFront::project`], and
/// the worker's own heightmap for the rows it projects. The loan ends with the job's
/// [`FromWorker::Projected`] (see [`Loan`]); the worker only reads through the pointers,
/// and all three types are `Sync`.
struct RowsJob {
    projector: *const HeightmapProjector,
    header: *const FrameHeader,
    color: (*const u8, usize),
    depth: (*const u16, usize),
    rows: Range<usize>,
    out: Box<Heightmap>,
    /// When the caller sent the job (the worker's start delay is measured from it).
    sent: Instant,
}

// SAFETY: the pointers are only read, while the lender waits for the reply (see `Loan`);
// the pointees are `Sync`.
unsafe impl Send for RowsJob {}

impl RowsJob {
    /// Projects the job's rows into its heightmap, and says how long it waited and took.
    fn run(&mut self) -> (Result<ProjectionStats, ProjectionError>, WorkerTimes) {
        let started = Instant::now();
        let result = self.project();
        (result, WorkerTimes { delay: started.saturating_duration_since(self.sent), busy: started.elapsed() })
    }

    fn project(&mut self) -> Result<ProjectionStats, ProjectionError> {
        // SAFETY: the lender keeps the frame and the projector alive and unchanged until
        // this job's reply arrives (see `Loan`); the slices are the frame's own.
        let (projector, view) = unsafe {
            let view = FrameView {
                header: &*self.header,
                color: std::slice::from_raw_parts(self.color.0, self.color.1),
                depth: std::slice::from_raw_parts(self.depth.0, self.depth.1),
            };
            (&*self.projector, view)
        };
        projector.project_rows(&view, self.rows.clone(), &mut self.out)
    }
}

/// A heightmap lent to the worker for one [`PipelinedFront::run`], which it only reads,
/// until the frame's [`FromWorker::Done`]; and the [`WORKER_CHANNELS`] planes of pair 0's
/// rotations 0 and 4, which it writes, until its [`FromWorker::PairZero`] (see [`Loan`]).
/// The caller touches neither the planes nor anything else of that tensor meanwhile.
struct FrameJob {
    heightmap: *const Heightmap,
    rotation: (*mut f32, usize),
    turned: (*mut f32, usize),
    /// The tensors of pairs 1.., to write and hand back.
    tensors: Tensors,
}

/// The tensors of the worker's pairs, `tensors[i - 1]` for pair `i`.
type Tensors = [Option<Tensor<f32>>; WORKER_PAIRS];

// SAFETY: the heightmap is only read, the planes only written by the worker, while the
// lender waits for the replies (see `FrameJob`); `Heightmap` is `Sync`, `f32` is `Send`.
unsafe impl Send for FrameJob {}

impl FrameJob {
    /// The lent heightmap and planes of rotations 0 and 4.
    ///
    /// # Safety
    ///
    /// The planes only before the worker has sent the frame's `PairZero`, the heightmap
    /// only before its `Done` (the lender keeps both alive, and does not touch the planes
    /// or change the heightmap, until then; see `Loan`).
    unsafe fn parts<'a>(self) -> (&'a Heightmap, &'a mut [f32], &'a mut [f32], Tensors) {
        // SAFETY: see above; the planes are two disjoint parts of one live tensor.
        unsafe {
            (
                &*self.heightmap,
                std::slice::from_raw_parts_mut(self.rotation.0, self.rotation.1),
                std::slice::from_raw_parts_mut(self.turned.0, self.turned.1),
                self.tensors,
            )
        }
    }
}

/// Which reply ends a loan.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum LoanEnd {
    /// A [`RowsJob`]'s: [`FromWorker::Projected`].
    Projected,
    /// A [`FrameJob`]'s: [`FromWorker::Done`].
    Done,
}

/// The worker's replies to a loan: whoever lends something to the worker receives through
/// this, and may not return (or unwind) before the reply that ends the loan has arrived or
/// the worker is gone. `Drop` waits for it if the lender leaves early (a panic; the
/// messages drained then are dropped, tensors included, so the next frame fails cleanly
/// with a `Config` error).
struct Loan<'a> {
    from_worker: &'a Receiver<FromWorker>,
    end: LoanEnd,
    pending: bool,
}

impl<'a> Loan<'a> {
    /// A loan just sent to the worker.
    fn new(from_worker: &'a Receiver<FromWorker>, end: LoanEnd) -> Self {
        Self { from_worker, end, pending: true }
    }

    /// The worker's next message, spun for first if `spin` (see [`recv_soon`]); `None`
    /// once the worker is gone (it dropped the job).
    fn recv(&mut self, spin: bool) -> Option<FromWorker> {
        let message = recv_soon(self.from_worker, spin).ok();
        let ends = match &message {
            None => true,
            Some(FromWorker::Projected(..)) => self.end == LoanEnd::Projected,
            Some(FromWorker::Done(..)) => self.end == LoanEnd::Done,
            Some(FromWorker::PairZero(_) | FromWorker::Ready(..)) => false,
        };
        if ends {
            self.pending = false;
        }
        message
    }
}

impl Drop for Loan<'_> {
    fn drop(&mut self) {
        while self.pending {
            self.recv(false);
        }
    }
}

/// The next message of `rx`: spun for up to [`SPIN_LIMIT`] first if `spin` (it is due
/// within microseconds, see the module docs), then waited for.
fn recv_soon<T>(rx: &Receiver<T>, spin: bool) -> Result<T, RecvError> {
    if spin {
        let start = Instant::now();
        while start.elapsed() < SPIN_LIMIT {
            match rx.try_recv() {
                Ok(message) => return Ok(message),
                Err(TryRecvError::Disconnected) => return Err(RecvError),
                Err(TryRecvError::Empty) => std::hint::spin_loop(),
            }
        }
    }
    rx.recv()
}

/// The rotation-pair session and the worker that feeds it.
pub(crate) struct PipelinedFront {
    runner: OrtRunner,
    to_worker: SyncSender<ToWorker>,
    from_worker: Receiver<FromWorker>,
    /// Writes the caller's channels of pair 0 into `first_tensor`, which never leaves this
    /// thread (its other channels are lent to the worker for each frame).
    first: FirstPair,
    first_tensor: Tensor<f32>,
    /// The tensors of pairs 1.. (home between frames).
    tensors: Tensors,
    /// Whether waits for messages due soon spin first: with two CPUs or more, from the
    /// second frame on (see `run`).
    spin: bool,
    spin_allowed: bool,
    /// The heightmap the worker projects its rows into (home between frames).
    rows: Option<Box<Heightmap>>,
    /// Where the next frame's rows are split between the threads.
    share: RowShare,
    worker: Option<JoinHandle<()>>,
    /// Output values per rotation, `L * L`.
    rotation_output_len: usize,
}

impl PipelinedFront {
    /// Prepares the four two-rotation tensors (kept by the caller between frames) and
    /// starts the worker with the pre-processor; `runner` is the session for batches of
    /// [`PAIR`].
    pub(crate) fn start(
        pre: Preprocessor,
        runner: OrtRunner,
        contract: &ModelContract,
        label: &Path,
    ) -> Result<Self, ModelError> {
        let [_, channels, p, _] = contract.input_shape();
        let [_, _, l, _] = contract.output_shape();
        let prepared = || -> Result<Tensor<f32>, ModelError> {
            let mut tensor = new_tensor([PAIR, channels, p, p]).map_err(|error| ModelError::Runtime {
                path: label.to_owned(),
                action: "allocate a rotation pair's input tensor",
                error,
            })?;
            for rotation in tensor.extract_tensor_mut().1.chunks_exact_mut(pre.rotation_len()) {
                pre.prepare_rotation(rotation)?;
            }
            Ok(tensor)
        };
        let first_tensor = prepared()?;
        let mut tensors: Tensors = Default::default();
        for slot in &mut tensors {
            *slot = Some(prepared()?);
        }
        let first = pre.first_pair().clone();
        let spin_allowed = std::thread::available_parallelism().is_ok_and(|n| n.get() >= 2);
        let (to_worker, worker_rx) = sync_channel(CHANNEL_SLOTS);
        let (worker_tx, from_worker) = sync_channel(CHANNEL_SLOTS);
        let worker = std::thread::Builder::new()
            .name("hpsg-pre".to_owned())
            .spawn(move || serve(pre, spin_allowed, &worker_rx, &worker_tx))
            .map_err(ModelError::WorkerSpawn)?;
        Ok(Self {
            runner,
            to_worker,
            from_worker,
            first,
            first_tensor,
            tensors,
            spin: false,
            spin_allowed,
            rows: Some(Box::new(Heightmap::new(contract.heightmap_size))),
            share: RowShare::new(),
            worker: Some(worker),
            rotation_output_len: l * l,
        })
    }

    /// [`HeightmapProjector::project`] of `frame` into `out`, the second half of the rows
    /// on the worker (see the module doc). The worker's heightmap must have the
    /// projector's size, as the contract's does when the cell's grid is the model's input;
    /// otherwise, and if the worker is gone, the caller projects the whole frame alone.
    pub(crate) fn project(
        &mut self,
        projector: &HeightmapProjector,
        frame: &FrameView<'_>,
        out: &mut Heightmap,
    ) -> Result<ProjectionStats, ProjectionError> {
        let [first, second] = projector.split(self.share.share());
        let Some(part) = self.rows.take() else { return projector.project(frame, out) };
        let job = RowsJob {
            projector,
            header: frame.header,
            color: (frame.color.as_ptr(), frame.color.len()),
            depth: (frame.depth.as_ptr(), frame.depth.len()),
            rows: second,
            out: part,
            sent: Instant::now(),
        };
        if let Err(std::sync::mpsc::SendError(message)) = self.to_worker.send(ToWorker::Project(job)) {
            if let ToWorker::Project(job) = message {
                self.rows = Some(job.out);
            }
            return projector.project(frame, out);
        }
        let mut loan = Loan::new(&self.from_worker, LoanEnd::Projected);
        let t = Instant::now();
        let mine = projector.project_rows(frame, first, out);
        let caller = t.elapsed();
        let (part, theirs) = loop {
            match loan.recv(self.spin) {
                Some(FromWorker::Projected(part, theirs, times)) => {
                    if mine.is_ok() && theirs.is_ok() {
                        self.share.update(caller, times);
                    }
                    break (part, theirs);
                }
                // Nothing else is in flight between frames (`run` drains each frame to its
                // `Done`); should a tensor turn up all the same, it goes home, not astray.
                Some(FromWorker::Ready(i, tensor)) => {
                    debug_assert!(false, "pair {i}'s tensor arrived outside a frame");
                    home(&mut self.tensors, i, tensor);
                }
                Some(FromWorker::Done(_, rest)) => {
                    debug_assert!(false, "a frame's Done arrived outside a frame");
                    home_all(&mut self.tensors, rest);
                }
                Some(FromWorker::PairZero(_)) => debug_assert!(false, "a frame's reply arrived outside a frame"),
                None => return projector.project(frame, out),
            }
        };
        let merged = match (&mine, &theirs) {
            (Ok(mine), Ok(theirs)) => projector.merge(out, mine, &part, theirs),
            (Err(e), _) | (_, Err(e)) => Err(e.clone()),
        };
        self.rows = Some(part);
        merged
    }

    /// Pre-processing and the four runs of one frame, writing the `[8, 1, L, L]` output
    /// into `raw`. Returns (caller time not spent in ONNX Runtime, time in ONNX Runtime):
    /// the first is what pre-processing adds to the frame, writing pair 0 (with the
    /// worker) and any wait for the worker. `hm` has been checked against the contract.
    pub(crate) fn run(&mut self, hm: &Heightmap, raw: &mut [f32]) -> Result<(Duration, Duration), ModelError> {
        let t0 = Instant::now();
        let expected = ROTATIONS * self.rotation_output_len;
        if raw.len() != expected {
            return Err(ModelError::Config(format!(
                "the output buffer has {} values, the contract's [8,1,L,L] has {expected}",
                raw.len()
            )));
        }
        if let Some(k) = self.tensors.iter().position(Option::is_none) {
            return Err(ModelError::Config(format!(
                "rotation pair {}'s tensor was lost by an earlier frame that ended in a panic",
                k + 1
            )));
        }
        // Pair 0's planes: the caller's channels first, the worker's after them.
        let data = self.first_tensor.extract_tensor_mut().1;
        let (rotation, turned) = data.split_at_mut(data.len() / PAIR);
        let mine = CALLER_CHANNELS.len() * rotation.len() / INPUT_CHANNELS;
        let (rotation, rotation_theirs) = rotation.split_at_mut(mine);
        let (turned, turned_theirs) = turned.split_at_mut(mine);
        let job = FrameJob {
            heightmap: hm,
            rotation: (rotation_theirs.as_mut_ptr(), rotation_theirs.len()),
            turned: (turned_theirs.as_mut_ptr(), turned_theirs.len()),
            tensors: std::mem::take(&mut self.tensors),
        };
        if let Err(std::sync::mpsc::SendError(message)) = self.to_worker.send(ToWorker::Frame(job)) {
            if let ToWorker::Frame(job) = message {
                self.tensors = job.tensors;
            }
            return Err(ModelError::WorkerStopped);
        }
        let mut loan = Loan::new(&self.from_worker, LoanEnd::Done);
        let mut ort = Duration::ZERO;
        let mut failure = self.first.write_channels(hm, CALLER_CHANNELS, rotation, turned).err();
        let mut run_pair = |i: usize, tensor: &Tensor<f32>, failure: &mut Option<ModelError>| {
            if failure.is_none() {
                let t = Instant::now();
                let result = self.runner.run_on(tensor, |values| copy_pair(values, i, self.rotation_output_len, raw));
                ort += t.elapsed();
                *failure = result.and_then(|copied| copied).err();
            }
        };
        loop {
            match loan.recv(self.spin).ok_or(ModelError::WorkerStopped)? {
                FromWorker::PairZero(result) => {
                    if let Err(e) = result {
                        failure.get_or_insert(e);
                    }
                    run_pair(0, &self.first_tensor, &mut failure);
                }
                FromWorker::Ready(i, tensor) => {
                    run_pair(i, &tensor, &mut failure);
                    home(&mut self.tensors, i, tensor);
                }
                // Only `project` lends rows, and it waits for them itself.
                FromWorker::Projected(part, ..) => self.rows = Some(part),
                FromWorker::Done(result, rest) => {
                    home_all(&mut self.tensors, rest);
                    if let Err(e) = result {
                        failure.get_or_insert(e);
                    }
                    break;
                }
            }
        }
        // The first frame (a warm-up run at load) waits without spinning: a thread's first
        // blocking wait on a channel allocates its place in the wait list, which must
        // happen before the allocation-free frames.
        self.spin = self.spin_allowed;
        match failure {
            Some(e) => Err(e),
            None => Ok((t0.elapsed().saturating_sub(ort), ort)),
        }
    }
}

impl PipelinedFront {
    /// Runs `f` on the worker thread between frames and returns its result (the caller
    /// applies the cell's real-time settings to the worker this way). Allocates: set-up
    /// only.
    pub(crate) fn run_on_worker<R: Send + 'static>(
        &mut self,
        f: impl FnOnce() -> R + Send + 'static,
    ) -> Result<R, ModelError> {
        let (tx, rx) = sync_channel(1);
        let call = Box::new(move || {
            let _ = tx.send(f());
        });
        self.to_worker.send(ToWorker::Call(call)).map_err(|_| ModelError::WorkerStopped)?;
        rx.recv().map_err(|_| ModelError::WorkerStopped)
    }
}

impl Drop for PipelinedFront {
    fn drop(&mut self) {
        // A worker that is already gone cannot receive; either way it ends, and is joined.
        let _ = self.to_worker.send(ToWorker::Stop);
        if let Some(worker) = self.worker.take() {
            let _ = worker.join();
        }
    }
}

/// The worker's loop: project rows and write frames, until told to stop or the caller is
/// gone.
fn serve(mut pre: Preprocessor, spin: bool, rx: &Receiver<ToWorker>, tx: &SyncSender<FromWorker>) {
    // After its rows of a projection the frame follows as soon as the caller has merged.
    let mut frame_due = false;
    while let Ok(message) = recv_soon(rx, spin && frame_due) {
        frame_due = matches!(message, ToWorker::Project(_));
        match message {
            ToWorker::Frame(job) => {
                // SAFETY: the planes are used before this frame's `PairZero`, the heightmap
                // before its `Done`, both sent right after (see `FrameJob`).
                let (hm, rotation, turned, mut tensors) = unsafe { job.parts() };
                let result = pre.first_pair().write_channels(hm, WORKER_CHANNELS, rotation, turned);
                if tx.send(FromWorker::PairZero(result)).is_err() {
                    return;
                }
                let result = write_frame(&mut pre, hm, &mut tensors, tx);
                if tx.send(FromWorker::Done(result, tensors)).is_err() {
                    return;
                }
            }
            ToWorker::Project(mut job) => {
                let (result, times) = job.run();
                if tx.send(FromWorker::Projected(job.out, result, times)).is_err() {
                    return;
                }
            }
            ToWorker::Call(f) => f(),
            ToWorker::Stop => return,
        }
    }
}

/// Packs the heightmap and writes the pairs (1, 5), (2, 6), (3, 7), handing each over as
/// soon as it is written.
fn write_frame(
    pre: &mut Preprocessor,
    hm: &Heightmap,
    tensors: &mut Tensors,
    tx: &SyncSender<FromWorker>,
) -> Result<(), ModelError> {
    pre.load(hm)?;
    let len = pre.rotation_len();
    for (k, slot) in tensors.iter_mut().enumerate() {
        let i = k + 1;
        let Some(mut tensor) = slot.take() else {
            return Err(ModelError::Config(format!("rotation pair {i}'s tensor did not come with the frame")));
        };
        let (sampled, turned) = tensor.extract_tensor_mut().1.split_at_mut(len);
        if let Err(e) = pre.write_pair(i, sampled, turned) {
            *slot = Some(tensor);
            return Err(e);
        }
        tx.send(FromWorker::Ready(i, tensor)).map_err(|_| ModelError::WorkerStopped)?;
    }
    Ok(())
}

/// Puts pair `i`'s tensor home.
fn home(tensors: &mut Tensors, i: usize, tensor: Tensor<f32>) {
    if let Some(slot) = i.checked_sub(1).and_then(|k| tensors.get_mut(k)) {
        *slot = Some(tensor);
    }
}

/// Puts home the tensors a `Done` brought back.
fn home_all(tensors: &mut Tensors, rest: Tensors) {
    for (slot, tensor) in tensors.iter_mut().zip(rest) {
        if tensor.is_some() {
            *slot = tensor;
        }
    }
}

/// Pair `i`'s `[2, 1, L, L]` output into rotations `i` and `i + 4` of `raw`.
fn copy_pair(values: &[f32], i: usize, per_rotation: usize, raw: &mut [f32]) -> Result<(), ModelError> {
    if values.len() != PAIR * per_rotation {
        return Err(ModelError::Config(format!(
            "a rotation pair's output has {} values, the contract's [2,1,L,L] has {}",
            values.len(),
            PAIR * per_rotation
        )));
    }
    let (first, second) = values.split_at(per_rotation);
    for (k, part) in [(i, first), (i + PAIRS, second)] {
        raw[k * per_rotation..(k + 1) * per_rotation].copy_from_slice(part);
    }
    Ok(())
}
