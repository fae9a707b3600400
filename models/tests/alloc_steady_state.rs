//! Steady state allocates nothing: a counting global allocator proves that
//! `Pipeline::infer` (or `infer_best_timed` + the maps on demand) + `argmax` + exploration + candidates make **zero** Rust heap
//! allocations (and frees) per call, at 1 and 2 intra-op threads.
//!
//! ONNX Runtime's C++ core allocates through `malloc`, which a Rust global allocator
//! never sees. To measure it too, this test binary interposes the C allocator
//! (`malloc`/`calloc`/`realloc`/`posix_memalign`/`aligned_alloc`/`memalign`/`free`
//! forward to glibc's `__libc_*` and count). The dynamic linker binds the dlopened
//! `libonnxruntime.so` (and its libstdc++ `operator new`) to these definitions because an
//! executable's symbols come first in the global lookup scope. The native count is
//! reported (ORT does a few small bookkeeping allocations inside every `Run`, which no
//! session option removes; see the numbers in the assertion comment) and bounded, so a
//! regression — losing the preallocated output, the arena or the memory pattern — fails.
//!
//! One `#[test]` only: the counters are process-wide, so nothing may run beside it.

use std::alloc::{GlobalAlloc, Layout, System};
use std::ffi::c_void;
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering::Relaxed};

use hpsg_calib::prelude::{Calibration, HeightmapProjector};
use hpsg_calib::synthetic::{Scene, SceneBox, render};
use hpsg_models::prelude::*;
use hpsg_models::reference::reference_model_bytes;
use hpsg_models::runtime::RotationRuns;
use hpsg_models::synthetic::blocks_heightmap;

// ---- Rust allocations ---------------------------------------------------------------

static RUST_ALLOCS: AtomicU64 = AtomicU64::new(0);
static RUST_FREES: AtomicU64 = AtomicU64::new(0);

struct Counting;

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        RUST_ALLOCS.fetch_add(1, Relaxed);
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        RUST_ALLOCS.fetch_add(1, Relaxed);
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        RUST_ALLOCS.fetch_add(1, Relaxed);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        RUST_FREES.fetch_add(1, Relaxed);
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

// ---- C allocations (all of them, Rust's included, since System calls malloc) --------

static C_ALLOCS: AtomicU64 = AtomicU64::new(0);
static C_BYTES: AtomicU64 = AtomicU64::new(0);
static C_FREES: AtomicU64 = AtomicU64::new(0);
/// Size histogram of C allocations: bucket k counts sizes in [2^k, 2^(k+1)).
static C_SIZES: [AtomicU64; 40] = [const { AtomicU64::new(0) }; 40];

unsafe extern "C" {
    fn __libc_malloc(size: usize) -> *mut c_void;
    fn __libc_calloc(n: usize, size: usize) -> *mut c_void;
    fn __libc_realloc(p: *mut c_void, size: usize) -> *mut c_void;
    fn __libc_memalign(align: usize, size: usize) -> *mut c_void;
    fn __libc_free(p: *mut c_void);
}

fn count_c(size: usize) {
    C_ALLOCS.fetch_add(1, Relaxed);
    C_BYTES.fetch_add(size as u64, Relaxed);
    let bucket = (usize::BITS - size.max(1).leading_zeros() - 1) as usize;
    C_SIZES[bucket.min(39)].fetch_add(1, Relaxed);
}

/// # Safety
/// The C allocator's contract; forwards to glibc.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn malloc(size: usize) -> *mut c_void {
    count_c(size);
    unsafe { __libc_malloc(size) }
}

/// # Safety
/// The C allocator's contract; forwards to glibc.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn calloc(n: usize, size: usize) -> *mut c_void {
    count_c(n.saturating_mul(size));
    unsafe { __libc_calloc(n, size) }
}

/// # Safety
/// The C allocator's contract; forwards to glibc.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn realloc(p: *mut c_void, size: usize) -> *mut c_void {
    count_c(size);
    unsafe { __libc_realloc(p, size) }
}

/// # Safety
/// The C allocator's contract; forwards to glibc.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn memalign(align: usize, size: usize) -> *mut c_void {
    count_c(size);
    unsafe { __libc_memalign(align, size) }
}

/// # Safety
/// The C allocator's contract; forwards to glibc.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn aligned_alloc(align: usize, size: usize) -> *mut c_void {
    count_c(size);
    unsafe { __libc_memalign(align, size) }
}

/// # Safety
/// The C allocator's contract; forwards to glibc.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn posix_memalign(out: *mut *mut c_void, align: usize, size: usize) -> i32 {
    count_c(size);
    let p = unsafe { __libc_memalign(align, size) };
    if p.is_null() {
        return 12; // ENOMEM
    }
    unsafe { *out = p };
    0
}

/// # Safety
/// The C allocator's contract; forwards to glibc.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn free(p: *mut c_void) {
    if !p.is_null() {
        C_FREES.fetch_add(1, Relaxed);
    }
    unsafe { __libc_free(p) }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Counts {
    rust_allocs: u64,
    rust_frees: u64,
    c_allocs: u64,
    c_bytes: u64,
    c_frees: u64,
}

fn counts() -> Counts {
    Counts {
        rust_allocs: RUST_ALLOCS.load(Relaxed),
        rust_frees: RUST_FREES.load(Relaxed),
        c_allocs: C_ALLOCS.load(Relaxed),
        c_bytes: C_BYTES.load(Relaxed),
        c_frees: C_FREES.load(Relaxed),
    }
}

fn histogram() -> Vec<(usize, u64)> {
    C_SIZES.iter().enumerate().map(|(k, c)| (1usize << k, c.load(Relaxed))).filter(|(_, c)| *c > 0).collect()
}

fn reset_histogram() {
    for c in &C_SIZES {
        c.store(0, Relaxed);
    }
}

const CALLS: u64 = 20;

fn measure(threads: usize, rotation_runs: RotationRuns) {
    let bytes = reference_model_bytes(4, &ReferenceNetConfig::default()).unwrap();
    let cfg = RuntimeConfig { intra_threads: threads, rotation_runs, ..RuntimeConfig::default() };
    let before_load = counts();
    let mut p = Pipeline::from_bytes(&bytes, Path::new("<alloc>"), ModelKind::Policy, &cfg).unwrap();
    let after_load = counts();
    assert!(
        after_load.c_allocs - before_load.c_allocs > 100,
        "the malloc interposition does not see ONNX Runtime's allocations; the native count below would be meaningless"
    );
    let scenes = [blocks_heightmap(224, 10, 1), blocks_heightmap(224, 4, 2)];
    // A frame to project each call (pipelined: half of it on the worker).
    let calibration =
        Calibration::from_file(Path::new(env!("CARGO_MANIFEST_DIR")).join("../calib/cells/sim.toml")).unwrap();
    let projector = HeightmapProjector::new(&calibration).unwrap();
    let boxes = vec![SceneBox { min: [0.45, -0.02, 0.0], max: [0.5, 0.03, 0.03], color: [200, 30, 30] }];
    let frame = render(calibration.camera(), &Scene { table_z: 0.0, table_color: [90, 90, 90], boxes }, 0.0001);
    let mut projected = projector.new_heightmap();
    p.project(&projector, &frame.view(), &mut projected).unwrap();
    let mut explorer = Explorer::new(9, ExplorationRule::PAPER);
    let mut cands = Vec::with_capacity(4);
    // Warm-up beyond the load-time one: the first calls with real content may still grow
    // ORT's arena.
    for hm in &scenes {
        p.infer(hm).unwrap();
    }

    reset_histogram();
    let start = counts();
    let mut sink = 0.0f32;
    for i in 0..CALLS {
        let hm = &scenes[(i % 2) as usize];
        sink += p.project(&projector, &frame.view(), &mut projected).unwrap().used as f32;
        // Every other call the cell's greedy path: the argmax from the post-processing
        // pass, then the maps built on demand (exploration, candidates).
        let greedy = if i % 4 < 2 {
            p.infer(hm).unwrap();
            argmax(p.qmaps().unwrap().view()).unwrap()
        } else {
            p.infer_best_timed(hm).unwrap().1.unwrap()
        };
        let q = p.qmaps().unwrap();
        let sel = explorer.select(q.view(), 0.5).unwrap();
        candidates(q.view(), 4, &ExplorationRule::PAPER, &mut cands);
        sink += greedy.q + sel.action.q + cands[3].q;
    }
    let end = counts();
    std::hint::black_box(sink);

    let rust = end.rust_allocs - start.rust_allocs;
    let rust_frees = end.rust_frees - start.rust_frees;
    // Rust allocations go through malloc too; the rest is ONNX Runtime's own.
    let native = (end.c_allocs - start.c_allocs) - rust;
    let native_bytes = end.c_bytes - start.c_bytes;
    let native_frees = (end.c_frees - start.c_frees) - rust_frees;
    eprintln!(
        "intra_threads={threads}, {rotation_runs}: per call (infer + argmax + select + 4 candidates): Rust allocations {:.1}, \
         frees {:.1}; ONNX Runtime (C/C++) mallocs {:.1} ({:.0} bytes), frees {:.1}; size histogram (bucket start, count over {CALLS} calls): {:?}",
        rust as f64 / CALLS as f64,
        rust_frees as f64 / CALLS as f64,
        native as f64 / CALLS as f64,
        native_bytes as f64 / CALLS as f64,
        native_frees as f64 / CALLS as f64,
        histogram()
    );
    assert_eq!(rust, 0, "Rust heap allocations in the steady-state loop");
    assert_eq!(rust_frees, 0, "Rust heap frees in the steady-state loop");
    // ORT's per-Run bookkeeping is small and constant (measured with ORT 1.32: 30 per run
    // at 1 thread, ~75 at 2 threads, 16-511 bytes each). A lost preallocation, arena or
    // memory pattern would add tensor-sized allocations and more of them: bound both.
    // The thread pool's share varies a little with scheduling, hence the wide margin there.
    let runs_per_call = match rotation_runs {
        RotationRuns::Batched => 1,
        RotationRuns::Pipelined => 4,
    };
    let per_call_bound = runs_per_call * if threads == 1 { 40 } else { 160 };
    assert!(native <= per_call_bound * CALLS, "ONNX Runtime allocates {native} times in {CALLS} calls");
    let largest = histogram().last().map_or(0, |&(bucket, _)| bucket);
    assert!(largest < 4096, "an allocation of >= {largest} bytes per call: a tensor is being allocated per run");
    assert!(
        native_frees + 8 >= native,
        "ONNX Runtime keeps per-call allocations alive ({native} vs {native_frees} frees)"
    );
}

#[test]
fn steady_state_allocates_nothing() {
    measure(1, RotationRuns::Batched);
    measure(2, RotationRuns::Batched);
    // The worker thread's allocations count too (the counters are process-wide).
    measure(1, RotationRuns::Pipelined);
}
