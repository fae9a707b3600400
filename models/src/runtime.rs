//! ONNX Runtime: loading the shared library once per process, building sessions, and the
//! allocation-free run.
//!
//! # Which library
//!
//! `ort` is built with `load-dynamic`: `libonnxruntime.so` is opened at run time. The path
//! is resolved in this order ([`resolve_dylib`]):
//!
//! 1. [`RuntimeConfig::dylib_path`] (e.g. from the cell's config file);
//! 2. the `ORT_DYLIB_PATH` environment variable of the running process;
//! 3. `ORT_DYLIB_PATH` as it was **when this crate was compiled** — `.cargo/config.toml`
//!    points it at `.deps/onnxruntime/libonnxruntime.so`, so a binary started straight
//!    from `target/` still finds the library set up by `scripts/setup.sh`;
//! 4. the bare name `libonnxruntime.so`, left to the dynamic loader.
//!
//! ONNX Runtime allows one environment per process, ever (even after the first is
//! dropped), so the environment lives in a process-wide static, created by the first
//! session and shared by all later ones (tests included). Asking for a different library
//! once one is loaded is an error rather than a silent mix-up.
//!
//! # Sessions
//!
//! CPU execution provider **with the memory arena on** (`ort`'s `CPU::default()` turns it
//! off, which costs ~3x), graph optimisation level 3 (`All`: constant folding, Conv+BN
//! fusion, NCHWc layouts), `intra_threads` worker threads (1 = run on the caller's
//! thread), inter-op parallelism off (a chain of convolutions has none to exploit), and
//! spinning off by default so idle pool threads don't steal the 2-core cell PC from the
//! motion thread.
//!
//! # No allocation per call
//!
//! The input is an ORT-owned tensor created once; pre-processing writes into it in place.
//! The output is preallocated through `RunOptions` + `OutputSelector::preallocate`, so ORT
//! writes into the same buffer every run. With both, `ort`'s Rust side allocates nothing
//! per run (its name/pointer arrays are stack `SmallVec`s, the output handle an `Arc`
//! clone); this is proven by `tests/alloc_steady_state.rs`. ONNX Runtime's C++ core does
//! a few small `malloc`s inside every `Run` of its own (execution-frame bookkeeping; 30
//! of 16-511 bytes per run at 1 thread, ~75 at 2 threads where the thread pool adds work
//! items; all freed before `Run` returns). No session option removes them: measured with
//! ORT 1.32, the configuration above is the minimum — without the preallocated output it
//! is 39, without the memory pattern 39, at optimisation level 2 36, level 1 51,
//! optimisations off 76; an `IoBinding` run is 35. The same test measures them on every
//! CI run and fails if a tensor-sized allocation appears.

use std::path::{Path, PathBuf};
use std::sync::Mutex;

use ort::environment::Environment;
use ort::ep;
use ort::memory::Allocator;
use ort::session::builder::GraphOptimizationLevel;
use ort::session::{HasSelectedOutputs, OutputSelector, RunOptions, Session};
use ort::value::{Tensor, TensorElementType, ValueType};

use crate::contract::ModelContract;
use crate::error::{ContractViolation, DylibSource, ModelError, Rule};

/// Environment variable that overrides the ONNX Runtime library path at run time.
pub const DYLIB_ENV: &str = "ORT_DYLIB_PATH";
/// The library path baked in at compile time (from `.cargo/config.toml`), if any.
pub const BUILD_TIME_DYLIB: Option<&str> = option_env!("ORT_DYLIB_PATH");

/// How the 8 rotations of a frame go through ONNX Runtime.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RotationRuns {
    /// One run of the whole `[8, 4, P, P]` batch, pre-processed before it on the caller's
    /// thread. One thread besides ONNX Runtime's own.
    #[default]
    Batched,
    /// Four runs of a rotation pair each, in the order the pre-processing makes them; a
    /// worker thread pre-processes the next pairs while ONNX Runtime runs this one
    /// ([`crate::pipelined`]). Needs a graph whose rotations are independent (rule
    /// `rotations-independent`), and a second core to pay off.
    Pipelined,
}

impl RotationRuns {
    /// The configuration spelling.
    pub fn as_str(self) -> &'static str {
        match self {
            RotationRuns::Batched => "batched",
            RotationRuns::Pipelined => "pipelined",
        }
    }
}

impl std::str::FromStr for RotationRuns {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "batched" => Ok(RotationRuns::Batched),
            "pipelined" => Ok(RotationRuns::Pipelined),
            other => Err(format!("`{other}` is not a rotation-runs mode (batched or pipelined)")),
        }
    }
}

impl std::fmt::Display for RotationRuns {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Session settings.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RuntimeConfig {
    /// Intra-op worker threads (1 = the caller's thread only). Default 1.
    pub intra_threads: usize,
    /// Explicit ONNX Runtime library; `None` = see [`resolve_dylib`].
    pub dylib_path: Option<PathBuf>,
    /// Warm-up runs at load (first runs allocate the arena and pick kernels). Default 2.
    pub warmup_runs: usize,
    /// Let idle pool threads spin (lower latency, burns CPU). Default off.
    pub intra_op_spinning: bool,
    /// One batched run per frame, or four pipelined ones. Default batched.
    pub rotation_runs: RotationRuns,
}

impl Default for RuntimeConfig {
    fn default() -> Self {
        Self {
            intra_threads: 1,
            dylib_path: None,
            warmup_runs: 2,
            intra_op_spinning: false,
            rotation_runs: RotationRuns::Batched,
        }
    }
}

/// The library path and where it came from.
pub fn resolve_dylib(explicit: Option<&Path>) -> (PathBuf, DylibSource) {
    if let Some(p) = explicit {
        return (p.to_owned(), DylibSource::Config);
    }
    if let Some(p) = std::env::var_os(DYLIB_ENV).filter(|p| !p.is_empty()) {
        return (PathBuf::from(p), DylibSource::EnvVar);
    }
    if let Some(p) = BUILD_TIME_DYLIB.filter(|p| !p.is_empty()) {
        return (PathBuf::from(p), DylibSource::BuildTime);
    }
    (PathBuf::from("libonnxruntime.so"), DylibSource::LoaderDefault)
}

struct LoadedEnv {
    env: Environment,
    path: PathBuf,
}

static ENVIRONMENT: Mutex<Option<LoadedEnv>> = Mutex::new(None);

/// The process-wide ONNX Runtime environment, loading the library on first use.
pub fn environment(explicit_dylib: Option<&Path>) -> Result<Environment, ModelError> {
    let (path, source_kind) = resolve_dylib(explicit_dylib);
    // A poisoned lock only means another thread panicked while holding it; the Option
    // inside is still consistent (it is written last), so carry on.
    let mut slot = ENVIRONMENT.lock().unwrap_or_else(|p| p.into_inner());
    if let Some(loaded) = slot.as_ref() {
        if loaded.path != path {
            return Err(ModelError::RuntimeLibrary {
                path,
                source_kind,
                reason: format!(
                    "ONNX Runtime is already loaded from {} in this process; one library per process",
                    loaded.path.display()
                ),
            });
        }
        return Ok(loaded.env.clone());
    }
    let lib_err = |reason: String| ModelError::RuntimeLibrary { path: path.clone(), source_kind, reason };
    // Checked here because after a failed load any other `ort` call would fall back to
    // the default library name and could panic inside `ort`.
    if source_kind != DylibSource::LoaderDefault && !path.exists() {
        return Err(lib_err("the file does not exist (run scripts/setup.sh, or set ORT_DYLIB_PATH)".to_owned()));
    }
    let builder = ort::init_from(&path).map_err(|e| lib_err(e.to_string()))?;
    let env = builder.with_name("hpsg").with_telemetry(false).build().map_err(|e| lib_err(e.to_string()))?;
    // Every ONNX Runtime failure is returned to the caller as a `ModelError` (handled
    // once, by whoever decides what to do); ORT's own coloured stderr print of the same
    // error would be a second report. Keep only fatal messages unless the operator asked
    // for ORT's diagnostics with ORT_LOG=warning|info|verbose.
    if std::env::var_os("ORT_LOG").is_none() {
        env.set_log_level(ort::logging::LogLevel::Fatal);
    }
    *slot = Some(LoadedEnv { env: env.clone(), path });
    Ok(env)
}

/// A session with its preallocated input and output, for one contract: the whole batch
/// (`[8, 4, P, P]` in, `[8, 1, L, L]` out) or, for the per-rotation graph, a pair.
pub(crate) struct OrtRunner {
    session: Session,
    options: RunOptions<HasSelectedOutputs>,
    input: Tensor<f32>,
    output_shape: [usize; 4],
    label: PathBuf,
}

impl OrtRunner {
    /// Builds the session from model bytes already checked against `contract`, for
    /// batches of `rotations` (8, or 2 for the per-rotation graph).
    pub(crate) fn new(
        bytes: &[u8],
        contract: &ModelContract,
        rotations: usize,
        cfg: &RuntimeConfig,
        label: &Path,
    ) -> Result<Self, ModelError> {
        if cfg.intra_threads == 0 {
            return Err(ModelError::Config("intra_threads must be >= 1 (0 would mean one per core)".to_owned()));
        }
        let env = environment(cfg.dylib_path.as_deref())?;
        let session = build_session(&env, bytes, cfg).map_err(|e| ModelError::Refused {
            path: label.to_owned(),
            violation: ContractViolation::new(Rule::RuntimeLoad, format!("ONNX Runtime cannot load the graph: {e}")),
        })?;
        check_session_signature(&session, contract)
            .map_err(|violation| ModelError::Refused { path: label.to_owned(), violation })?;
        let rt = |action: &'static str| {
            let label = label.to_owned();
            move |error| ModelError::Runtime { path: label, action, error }
        };
        let [_, channels, p, _] = contract.input_shape();
        let [_, one, l, _] = contract.output_shape();
        let output_shape = [rotations, one, l, l];
        let input = new_tensor([rotations, channels, p, p]).map_err(rt("allocate the input tensor"))?;
        let output = new_tensor(output_shape).map_err(rt("allocate the output tensor"))?;
        let options = RunOptions::new()
            .map_err(rt("create run options"))?
            .with_outputs(OutputSelector::default().preallocate(contract.output_name.clone(), output));
        Ok(Self { session, options, input, output_shape, label: label.to_owned() })
    }

    /// The input batch, written in place by pre-processing.
    pub(crate) fn input_mut(&mut self) -> &mut [f32] {
        self.input.extract_tensor_mut().1
    }

    /// Runs the model on its own input and hands the output values to `f` (no copy, no
    /// allocation).
    pub(crate) fn run<R>(&mut self, f: impl FnOnce(&[f32]) -> R) -> Result<R, ModelError> {
        let Self { session, options, input, label, .. } = self;
        run_session(session, options, input, label, f)
    }

    /// [`Self::run`] on another input tensor of the same shape (the pipelined front end's
    /// rotation-pair tensors).
    pub(crate) fn run_on<R>(&mut self, input: &Tensor<f32>, f: impl FnOnce(&[f32]) -> R) -> Result<R, ModelError> {
        let Self { session, options, label, .. } = self;
        run_session(session, options, input, label, f)
    }
}

/// A float32 tensor of `shape` in ONNX Runtime's default CPU allocator.
pub(crate) fn new_tensor(shape: [usize; 4]) -> ort::Result<Tensor<f32>> {
    Tensor::<f32>::new(&Allocator::default(), shape)
}

fn run_session<R>(
    session: &mut Session,
    options: &RunOptions<HasSelectedOutputs>,
    input: &Tensor<f32>,
    label: &Path,
    f: impl FnOnce(&[f32]) -> R,
) -> Result<R, ModelError> {
    let outputs = session.run_with_options(ort::inputs![input], options).map_err(|error| ModelError::Runtime {
        path: label.to_owned(),
        action: "run inference",
        error,
    })?;
    let (_, data) = outputs[0].try_extract_tensor::<f32>().map_err(|error| ModelError::Runtime {
        path: label.to_owned(),
        action: "read the output tensor",
        error,
    })?;
    Ok(f(data))
}

impl OrtRunner {
    /// One run without the preallocated output, to compare the shape ONNX Runtime computes
    /// with the contract's (rule `runtime-output-shape`) and to check its values are finite
    /// (rule `runtime-finite-outputs`); with the preallocated output a
    /// mismatch would only surface as an opaque run error. Load time only: it allocates.
    pub(crate) fn probe_output_shape(&mut self) -> Result<(), ModelError> {
        let refused = |detail: String, rule| ModelError::Refused {
            path: self.label.clone(),
            violation: ContractViolation::new(rule, detail),
        };
        let outputs = match self.session.run(ort::inputs![&self.input]) {
            Ok(o) => o,
            Err(e) => {
                return Err(refused(
                    format!("ONNX Runtime cannot run the graph on a [{},4,P,P] input: {e}", self.output_shape[0]),
                    Rule::RuntimeLoad,
                ));
            }
        };
        let expected: Vec<i64> = self.output_shape.iter().map(|&d| d as i64).collect();
        let (found, values): (Vec<i64>, &[f32]) = match outputs[0].try_extract_tensor::<f32>() {
            Ok((shape, values)) => (shape.to_vec(), values),
            Err(e) => return Err(refused(format!("the output is not a float32 tensor: {e}"), Rule::ElementType)),
        };
        if found != expected {
            return Err(refused(
                format!(
                    "running the model gives output shape {found:?}, the contract says {expected:?} \
                     ([rotations, 1, P/stride, P/stride]; is `hpsg.output_stride` right?)"
                ),
                Rule::RuntimeOutputShape,
            ));
        }
        // The input is the empty scene (every pixel "nothing"): a sound model answers with
        // numbers there. NaN or infinite Q values would never be selected, so the cell would
        // not move on them, but a model that makes them is broken and is refused here.
        if let Some((i, v)) = values.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            let bad = values.iter().filter(|v| !v.is_finite()).count();
            return Err(refused(
                format!(
                    "on the empty scene output element {i} is {v} ({bad} of {} values are not finite)",
                    values.len()
                ),
                Rule::RuntimeFiniteOutputs,
            ));
        }
        Ok(())
    }
}

fn build_session(env: &Environment, bytes: &[u8], cfg: &RuntimeConfig) -> ort::Result<Session> {
    Session::builder(env)?
        .with_optimization_level(GraphOptimizationLevel::All)?
        .with_intra_threads(cfg.intra_threads)?
        .with_inter_threads(1)?
        .with_parallel_execution(false)?
        .with_intra_op_spinning(cfg.intra_op_spinning)?
        .with_memory_pattern(true)?
        .with_execution_providers([ep::CPU::default().with_arena_allocator(true).build().error_on_failure()])?
        .commit_from_memory(bytes)
}

/// ONNX Runtime's view of the graph must match the contract too (it may differ from the
/// declared ValueInfos, e.g. after shape inference).
fn check_session_signature(session: &Session, contract: &ModelContract) -> Result<(), ContractViolation> {
    let (inputs, outputs) = (session.inputs(), session.outputs());
    if inputs.len() != 1 || outputs.len() != 1 {
        return Err(ContractViolation::new(
            Rule::SingleInputOutput,
            format!(
                "ONNX Runtime sees {} inputs and {} outputs, the contract requires one each",
                inputs.len(),
                outputs.len()
            ),
        ));
    }
    for (role, outlet, name) in
        [("input", &inputs[0], &contract.input_name), ("output", &outputs[0], &contract.output_name)]
    {
        if outlet.name() != name {
            return Err(ContractViolation::new(
                Rule::IoNames,
                format!("ONNX Runtime's {role} is `{}`, the metadata says `{name}`", outlet.name()),
            ));
        }
        match outlet.dtype() {
            ValueType::Tensor { ty: TensorElementType::Float32, .. } => {}
            other => {
                return Err(ContractViolation::new(
                    Rule::ElementType,
                    format!("ONNX Runtime's {role} `{name}` is {other}, the contract requires float32 tensors"),
                ));
            }
        }
    }
    Ok(())
}
