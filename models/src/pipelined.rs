//! The pipelined front end ([`RotationRuns::Pipelined`](crate::runtime::RotationRuns)):
//! pre-processing on a worker thread, overlapped with four ONNX Runtime runs of two
//! rotations each.
//!
//! ```text
//! caller thread                           worker thread ("hpsg-pre")
//! copy heightmap -> staging  --Frame-->   pack; rotation 0 sampled, 4 copied
//!                            <--Ready 0-  rotations 1 and 5 ...
//! run rotations 0, 4         <--Ready 1-  rotations 2 and 6 ...
//! run 1, 5   --Give 0-->                  rotations 3 and 7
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
//! whole pre-processing adds to the frame's latency. Here only the first pair of
//! rotations does (the heightmap copy, the packing and rotation 0); the rest is written on
//! the other core while ONNX Runtime runs the rotations before it.
//!
//! # The projection, split
//!
//! Before the frame's first pair the worker is idle, so [`PipelinedFront::project`] gives
//! it half the image rows to project into a heightmap of its own while the caller projects
//! the other half ([`HeightmapProjector::halves`]), and merges the two: the same heightmap
//! as one thread makes, to the bit. The frame and the projector are lent to the worker for
//! that one call (raw pointers, see [`RowsJob`]): the caller does not return before the
//! worker is done with them.
//!
//! # Ownership, no locks, no allocation per frame
//!
//! The four `[2, 4, P, P]` input tensors move between the threads through two bounded
//! channels (capacity 9: one frame's 8 tensors and its `Frame`/`Done` message never wait
//! for room), so a tensor is only ever touched by the thread that owns it; the worker gets
//! each tensor back right after its run and owns all four again when the next frame
//! arrives (the channel is FIFO). The heightmap travels the same way, in a staging buffer
//! the caller copies the frame into. Bounded `std::sync::mpsc` channels allocate their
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
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use std::ops::Range;

use hpsg_calib::heightmap::Heightmap;
use hpsg_calib::projection::{HeightmapProjector, ProjectionError, ProjectionStats};
use hpsg_hal::frame::{FrameHeader, FrameView};
use ort::value::Tensor;

use crate::contract::{ModelContract, ROTATIONS};
use crate::error::ModelError;
use crate::preprocess::Preprocessor;
use crate::runtime::{OrtRunner, new_tensor};

/// Rotations per run: a pair `(i, i + 4)`.
pub(crate) const PAIR: usize = 2;
/// Runs per frame.
const PAIRS: usize = ROTATIONS / PAIR;

/// Caller → worker.
enum ToWorker {
    /// Project these rows of a frame (the caller projects the others meanwhile).
    Project(RowsJob),
    /// Write every rotation of this heightmap.
    Frame(Box<Heightmap>),
    /// Pair `i`'s tensor, back from its run.
    Give(usize, Tensor<f32>),
    /// Run this on the worker thread (scheduling settings; set-up only, it allocates).
    Call(Box<dyn FnOnce() + Send>),
    /// End the thread.
    Stop,
}

/// Worker → caller.
enum FromWorker {
    /// The rows of a [`ToWorker::Project`], projected into the heightmap that comes back.
    Projected(Box<Heightmap>, Result<ProjectionStats, ProjectionError>),
    /// Pair `i` (rotations `i` and `i + 4`) is written.
    Ready(usize, Tensor<f32>),
    /// The frame is done (the staging buffer comes back), or failed.
    Done(Box<Heightmap>, Result<(), ModelError>),
}

/// Messages in flight per direction and frame: the tensors and one frame message.
const CHANNEL_SLOTS: usize = PAIRS + 1;

/// A frame and its projector lent to the worker for one [`PipelinedFront::project`], and
/// the worker's own heightmap for the rows it projects.
///
/// The frame lives in a shared-memory sample and the projector in the perception loop,
/// neither `'static`, so they travel as raw pointers. That is sound because the lender,
/// [`PipelinedFront::project`], does not return or unwind before it has received the job's
/// [`FromWorker::Projected`] (or seen the worker gone, which drops the job): [`AwaitRows`]
/// waits in its `Drop`. The worker only reads through them, and all three types are `Sync`.
struct RowsJob {
    projector: *const HeightmapProjector,
    header: *const FrameHeader,
    color: (*const u8, usize),
    depth: (*const u16, usize),
    rows: Range<usize>,
    out: Box<Heightmap>,
}

// SAFETY: the pointers are only read, by one thread at a time, while the lender waits for
// the reply (see `RowsJob`); the pointees are `Sync`.
unsafe impl Send for RowsJob {}

impl RowsJob {
    /// Projects the job's rows into its heightmap.
    fn run(&mut self) -> Result<ProjectionStats, ProjectionError> {
        // SAFETY: the lender keeps the frame and the projector alive and unchanged until
        // this job's reply arrives (see `RowsJob`); the slices are the frame's own.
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

/// Waits for the worker's [`FromWorker::Projected`], now or, if the lender leaves early
/// (a panic), in `Drop`: the worker must be done with the lent frame first.
struct AwaitRows<'a> {
    from_worker: &'a Receiver<FromWorker>,
    pending: bool,
}

impl AwaitRows<'_> {
    /// The worker's heightmap and result; `None` if the worker is gone (it dropped the job).
    fn wait(mut self) -> Option<(Box<Heightmap>, Result<ProjectionStats, ProjectionError>)> {
        self.pending = false;
        Self::receive(self.from_worker)
    }

    fn receive(
        from_worker: &Receiver<FromWorker>,
    ) -> Option<(Box<Heightmap>, Result<ProjectionStats, ProjectionError>)> {
        // Between frames nothing else is in flight (`run` drains every frame to `Done`).
        loop {
            match from_worker.recv() {
                Ok(FromWorker::Projected(hm, result)) => return Some((hm, result)),
                Ok(_) => continue,
                Err(_) => return None,
            }
        }
    }
}

impl Drop for AwaitRows<'_> {
    fn drop(&mut self) {
        if self.pending {
            let _ = Self::receive(self.from_worker);
        }
    }
}

/// The rotation-pair session and the worker that feeds it.
pub(crate) struct PipelinedFront {
    runner: OrtRunner,
    to_worker: SyncSender<ToWorker>,
    from_worker: Receiver<FromWorker>,
    staging: Option<Box<Heightmap>>,
    /// The heightmap the worker projects its rows into (home between frames).
    rows: Option<Box<Heightmap>>,
    worker: Option<JoinHandle<()>>,
    /// Output values per rotation, `L * L`.
    rotation_output_len: usize,
}

impl PipelinedFront {
    /// Starts the worker with its own copy of the pre-processor and four prepared
    /// two-rotation tensors; `runner` is the session for batches of [`PAIR`].
    pub(crate) fn start(
        pre: Preprocessor,
        runner: OrtRunner,
        contract: &ModelContract,
        label: &Path,
    ) -> Result<Self, ModelError> {
        let [_, channels, p, _] = contract.input_shape();
        let [_, _, l, _] = contract.output_shape();
        let mut tensors: [Option<Tensor<f32>>; PAIRS] = Default::default();
        for slot in &mut tensors {
            let mut tensor = new_tensor([PAIR, channels, p, p]).map_err(|error| ModelError::Runtime {
                path: label.to_owned(),
                action: "allocate a rotation pair's input tensor",
                error,
            })?;
            for rotation in tensor.extract_tensor_mut().1.chunks_exact_mut(pre.rotation_len()) {
                pre.prepare_rotation(rotation)?;
            }
            *slot = Some(tensor);
        }
        let (to_worker, worker_rx) = sync_channel(CHANNEL_SLOTS);
        let (worker_tx, from_worker) = sync_channel(CHANNEL_SLOTS);
        let worker = std::thread::Builder::new()
            .name("hpsg-pre".to_owned())
            .spawn(move || serve(pre, tensors, &worker_rx, &worker_tx))
            .map_err(ModelError::WorkerSpawn)?;
        Ok(Self {
            runner,
            to_worker,
            from_worker,
            staging: Some(Box::new(Heightmap::new(contract.heightmap_size))),
            rows: Some(Box::new(Heightmap::new(contract.heightmap_size))),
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
        let [first, second] = projector.halves();
        let Some(part) = self.rows.take() else { return projector.project(frame, out) };
        let job = RowsJob {
            projector,
            header: frame.header,
            color: (frame.color.as_ptr(), frame.color.len()),
            depth: (frame.depth.as_ptr(), frame.depth.len()),
            rows: second,
            out: part,
        };
        let waiting = match self.to_worker.send(ToWorker::Project(job)) {
            Ok(()) => AwaitRows { from_worker: &self.from_worker, pending: true },
            Err(std::sync::mpsc::SendError(message)) => {
                if let ToWorker::Project(job) = message {
                    self.rows = Some(job.out);
                }
                return projector.project(frame, out);
            }
        };
        let mine = projector.project_rows(frame, first, out);
        let Some((part, theirs)) = waiting.wait() else { return projector.project(frame, out) };
        let merged = match (&mine, &theirs) {
            (Ok(mine), Ok(theirs)) => projector.merge(out, mine, &part, theirs),
            (Err(e), _) | (_, Err(e)) => Err(e.clone()),
        };
        self.rows = Some(part);
        merged
    }

    /// Pre-processing and the four runs of one frame, writing the `[8, 1, L, L]` output
    /// into `raw`. Returns (caller time not spent in ONNX Runtime, time in ONNX Runtime):
    /// the first is what pre-processing adds to the frame, the wait for rotation 0 and
    /// any later wait for the worker. `hm` has been checked against the contract.
    pub(crate) fn run(&mut self, hm: &Heightmap, raw: &mut [f32]) -> Result<(Duration, Duration), ModelError> {
        let t0 = Instant::now();
        let expected = ROTATIONS * self.rotation_output_len;
        if raw.len() != expected {
            return Err(ModelError::Config(format!(
                "the output buffer has {} values, the contract's [8,1,L,L] has {expected}",
                raw.len()
            )));
        }
        let mut staging = self.staging.take().ok_or(ModelError::WorkerStopped)?;
        copy_heightmap(hm, &mut staging);
        self.to_worker.send(ToWorker::Frame(staging)).map_err(|_| ModelError::WorkerStopped)?;
        let mut ort = Duration::ZERO;
        let mut failure = None;
        loop {
            match self.from_worker.recv().map_err(|_| ModelError::WorkerStopped)? {
                FromWorker::Ready(i, tensor) => {
                    if failure.is_none() {
                        let t = Instant::now();
                        let result =
                            self.runner.run_on(&tensor, |values| copy_pair(values, i, self.rotation_output_len, raw));
                        ort += t.elapsed();
                        failure = result.and_then(|copied| copied).err();
                    }
                    self.to_worker.send(ToWorker::Give(i, tensor)).map_err(|_| ModelError::WorkerStopped)?;
                }
                // Only `project` lends rows, and it waits for them itself.
                FromWorker::Projected(part, _) => self.rows = Some(part),
                FromWorker::Done(staging, result) => {
                    self.staging = Some(staging);
                    if let Err(e) = result {
                        failure.get_or_insert(e);
                    }
                    break;
                }
            }
        }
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

/// The worker's loop: write frames, take tensors back, until told to stop or the caller
/// is gone.
fn serve(
    mut pre: Preprocessor,
    mut tensors: [Option<Tensor<f32>>; PAIRS],
    rx: &Receiver<ToWorker>,
    tx: &SyncSender<FromWorker>,
) {
    while let Ok(message) = rx.recv() {
        match message {
            ToWorker::Give(k, tensor) => {
                if let Some(slot) = tensors.get_mut(k) {
                    *slot = Some(tensor);
                }
            }
            ToWorker::Frame(hm) => {
                let result = write_frame(&mut pre, &hm, &mut tensors, tx);
                if tx.send(FromWorker::Done(hm, result)).is_err() {
                    return;
                }
            }
            ToWorker::Project(mut job) => {
                let result = job.run();
                if tx.send(FromWorker::Projected(job.out, result)).is_err() {
                    return;
                }
            }
            ToWorker::Call(f) => f(),
            ToWorker::Stop => return,
        }
    }
}

/// Writes the pairs (0, 4), (1, 5), (2, 6), (3, 7), handing each over as soon as it is
/// written.
fn write_frame(
    pre: &mut Preprocessor,
    hm: &Heightmap,
    tensors: &mut [Option<Tensor<f32>>; PAIRS],
    tx: &SyncSender<FromWorker>,
) -> Result<(), ModelError> {
    pre.load(hm)?;
    let len = pre.rotation_len();
    for (i, slot) in tensors.iter_mut().enumerate() {
        let Some(mut tensor) = slot.take() else {
            return Err(ModelError::Config(format!(
                "rotation pair {i}'s tensor was not returned before the next frame"
            )));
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

/// `staging := hm`, reusing its buffers (both have the contract's size).
fn copy_heightmap(hm: &Heightmap, staging: &mut Heightmap) {
    staging.size = hm.size;
    staging.color.clear();
    staging.color.extend_from_slice(&hm.color);
    staging.height.clear();
    staging.height.extend_from_slice(&hm.height);
    staging.valid.clear();
    staging.valid.extend_from_slice(&hm.valid);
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
