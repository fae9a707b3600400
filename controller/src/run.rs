//! Running a cell: wire the threads together, run episodes, write the report.
//!
//! ```text
//!  camera process ──iceoryx2──▶ perception thread ──plan──▶ supervisor ──job──▶ motion thread ──TCP──▶ devices
//!                                (wait…pose, budgets)      (state machine)     (primitive, envelope)
//! ```
//!
//! The same code runs the real cell and the MuJoCo twin: [`DeviceChoice`] (from the cell
//! file's typed `[device]`) picks the arm and gripper once — the device link's, or
//! [`UrArm`] and [`Robotiq2f85`] — and one generic loop drives them. Only the twin reports
//! ground truth (the paper's metrics); a real cell's report says it has none.

use crate::cell::{AttemptRecord, AttemptTruth, CellFault, EpisodeRecord, PosePlanner, Supervisor, TruthSource};
use crate::config::CellConfig;
use crate::config::real::RealDeviceConfig;
use crate::journal::{Journal, JournalEntry};
use crate::motion::{MotionDone, MotionJob, motion_thread};
use crate::perception::{Perception, PerceptionFault, PerceptionRequest, PlannedGrasp};
use crate::realtime::{RtRefused, RtThread};
use crate::telemetry::{Stage, StageSummary};
use anyhow::{Context, bail};
use crossbeam_channel::bounded;
use hpsg_calib::config::Calibration;
use hpsg_calib::guard::{CommandRecord, GuardedArm, MotionGuard};
use hpsg_hal::devices::{Arm, GraspCommand, GraspObserver, Gripper};
use hpsg_hal::frame::FrameStats;
use hpsg_hal::grasp::NoObserver;
use hpsg_hal::link::{LinkOptions, RemoteDevices, RemoteTwin};
use hpsg_hal::robotiq::Robotiq2f85;
use hpsg_hal::ur::UrArm;
use hpsg_models::Pipeline;
use hpsg_models::contract::ModelKind;
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// Which pictures a run writes into its report folder.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Pictures {
    /// A Q-map overlay per attempt (~120 kB each) and each episode's front view.
    All,
    /// Only each episode's front view (the twin's, ~15 kB): what long evaluations keep.
    /// Per-attempt overlays of a 300-episode Table II cell are ~3.5 GB.
    Episodes,
    /// None.
    None,
}

impl Pictures {
    /// Whether each attempt's Q-map overlay is drawn.
    pub fn attempts(self) -> bool {
        self == Pictures::All
    }

    /// Whether each episode's front view is saved.
    pub fn episodes(self) -> bool {
        self != Pictures::None
    }
}

/// What `run_cell` needs beyond the cell file.
#[derive(Debug, Clone)]
pub struct RunOptions {
    pub cell: CellConfig,
    /// Where the arm and gripper are.
    pub devices: DeviceChoice,
    pub episodes: u32,
    /// Seed of episode 0; episode k uses `seed + k`.
    pub seed: u64,
    /// Report directory (created).
    pub out_dir: PathBuf,
    /// Ask the device for ground truth (the twin can; a real cell cannot).
    pub truth: bool,
    /// Which pictures go into the report folder.
    pub pictures: Pictures,
    /// Show a progress bar (off in tests and when stderr is not a terminal).
    pub progress: bool,
    /// Grasps from the twin's scripted ground-truth policy instead of the model.
    pub oracle: bool,
    /// What a fault that leaves the cell stopped ends.
    pub stop_scope: StopScope,
}

/// What a fault that leaves the cell stopped (a second protective stop in one episode)
/// ends.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum StopScope {
    /// The whole run: the cell stays stopped for a person to look (a real cell, always).
    #[default]
    Run,
    /// Only the episode, in the twin: the stop is cleared, the arm retreats home and the
    /// next episode's scene reset starts afresh; the episode's record keeps the fault. For
    /// long evaluations, where one cluttered scene should not end hundreds of episodes.
    Episode,
}

/// The arm and gripper a run drives.
#[derive(Debug, Clone)]
pub enum DeviceChoice {
    /// Over the device link (the twin: `hpsg sim serve` prints its address).
    Link { addr: String },
    /// The cell file's UR arm and 2F-85.
    Real(RealDeviceConfig),
}

/// Everything a run produced.
pub struct RunOutcome {
    pub episodes: Vec<EpisodeRecord>,
    pub attempts: Vec<AttemptRecord>,
    pub stages: Vec<StageSummary>,
    pub frames: FrameStats,
    pub commands: Vec<CommandRecord>,
    pub envelope_refusals: u64,
    pub stopped_by_fault: bool,
    /// SIGINT / SIGTERM ended the run (after the attempt in progress).
    pub interrupted: bool,
    pub wall_s: f64,
    /// What drove the run, for the report (and whether it has ground truth).
    pub devices: String,
}

/// Ground truth over the device link's typed twin requests.
struct LinkTruth(RemoteTwin);

impl TruthSource for LinkTruth {
    fn reset(&mut self, seed: u64) -> anyhow::Result<usize> {
        Ok(self.0.reset(seed)?)
    }
    fn begin_attempt(&mut self, command: &GraspCommand) -> anyhow::Result<()> {
        Ok(self.0.begin_attempt(command)?)
    }
    fn end_attempt(&mut self) -> anyhow::Result<AttemptTruth> {
        Ok(self.0.end_attempt()?)
    }
    fn oracle_grasp(&mut self) -> anyhow::Result<Option<GraspCommand>> {
        Ok(self.0.oracle_grasp()?)
    }
    fn save_picture(&mut self, path: &std::path::Path) -> anyhow::Result<()> {
        Ok(self.0.save_front_png(path)?)
    }
}

struct PerceptionExit {
    stages: Vec<StageSummary>,
    frames: FrameStats,
}

/// The Q-map picture of the plan made from frame `sequence` (written by the perception
/// thread, linked from the attempt's record: one name for both).
fn picture_name(sequence: u64) -> String {
    format!("frame-{sequence:08}.png")
}

/// Run `opts.episodes` episodes on the cell. Errors before the first motion (bad model,
/// bad calibration, device unreachable) are returned; faults during the run end it in the
/// safe state and are in the outcome.
pub fn run_cell(opts: &RunOptions) -> anyhow::Result<RunOutcome> {
    let started = Instant::now();
    let file = &opts.cell.file;
    std::fs::create_dir_all(&opts.out_dir).with_context(|| format!("creating {}", opts.out_dir.display()))?;
    let calibration = Calibration::from_file(&opts.cell.calibration_path)
        .with_context(|| format!("loading calibration {}", opts.cell.calibration_path.display()))?;
    // Fault "model refused": the model is checked before anything moves.
    let runtime = file.policy.runtime();
    // (Its errors name the model and the rule.)
    let pipeline = Pipeline::load(&opts.cell.model_path, ModelKind::Policy, &runtime)?;
    tracing::info!(model = %opts.cell.model_path.display(), "model accepted");

    // The devices, chosen once from the typed cell file; everything after runs the same
    // loop on either.
    match &opts.devices {
        DeviceChoice::Link { addr } => {
            let devices = RemoteDevices::connect(addr, LinkOptions::default())
                .with_context(|| format!("connecting to the devices at {addr}"))?;
            tracing::info!(device = devices.device(), %addr, "device link up");
            let name = devices.device().to_string();
            let (arm, gripper, twin) = devices.split();
            let observer = Box::new(twin.phase_observer());
            let truth: Option<Box<dyn TruthSource>> =
                if opts.truth { Some(Box::new(LinkTruth(twin.clone()))) } else { None };
            let devices = format!(
                "device link at {addr} ({name}); ground truth {}",
                if truth.is_some() { "from the simulator" } else { "not requested" }
            );
            drive(opts, started, calibration, pipeline, arm, gripper, observer, truth, devices)
        }
        DeviceChoice::Real(real) => {
            if opts.truth {
                bail!("a real cell has no ground truth (only the twin has): drop --truth");
            }
            let arm_config = real.arm.arm_config();
            let arm = UrArm::connect(arm_config.clone()).with_context(|| {
                format!(
                    "connecting to the UR controller at {} (RTDE port {})",
                    arm_config.rtde.host, arm_config.rtde.port
                )
            })?;
            tracing::info!(host = %arm_config.rtde.host, frequency_hz = arm.client().frequency_hz(), "UR arm up");
            let gripper_config = real.gripper.gripper_config();
            let gripper = Robotiq2f85::open(gripper_config.clone())
                .with_context(|| format!("opening the 2F-85 on {}", gripper_config.port))?;
            tracing::info!(port = %gripper_config.port, "2F-85 up");
            let devices = format!(
                "real cell: UR arm at {} (RTDE {} Hz), Robotiq 2F-85 on {}; no ground truth (a real cell \
                 has none: the metrics that need it are n/a)",
                arm_config.rtde.host,
                arm.client().frequency_hz(),
                gripper_config.port
            );
            drive(opts, started, calibration, pipeline, arm, gripper, Box::new(NoObserver), None, devices)
        }
    }
}

/// The loop on connected devices: the motion and perception threads, the supervisor, the
/// episodes. `truth` is `None` on a real cell.
#[allow(clippy::too_many_arguments)]
fn drive<A: Arm + Send + 'static, G: Gripper + Send + 'static>(
    opts: &RunOptions,
    started: Instant,
    calibration: Calibration,
    pipeline: Pipeline,
    arm: A,
    gripper: G,
    observer: Box<dyn GraspObserver + Send>,
    truth: Option<Box<dyn TruthSource>>,
    devices: String,
) -> anyhow::Result<RunOutcome> {
    let file = &opts.cell.file;
    let guarded = GuardedArm::new(arm, MotionGuard::for_calibration(&calibration));
    let primitive = file.motion;
    primitive.validate().context("invalid [motion] settings in the cell file")?;
    let planner = PosePlanner { calibration: calibration.clone(), primitive };

    // Motion thread: bounded channels of one — at most one job in flight, never a queue of
    // stale grasps.
    let (job_tx, job_rx) = bounded::<MotionJob>(1);
    let (done_tx, done_rx) = bounded::<MotionDone>(1);
    // [realtime]: memory locking now, scheduling and affinity first thing in each thread;
    // a refusal under `required = true` stops the start before anything moves.
    let realtime = file.realtime.clone();
    realtime.apply_process()?;
    let (motion_ready_tx, motion_ready_rx) = bounded::<Result<(), RtRefused>>(1);
    let rt = realtime.clone();
    let motion = std::thread::Builder::new()
        .name("motion".into())
        .spawn(move || {
            if let Err(e) = rt.apply_thread(RtThread::Motion) {
                let _ = motion_ready_tx.send(Err(e));
                return Vec::new();
            }
            let _ = motion_ready_tx.send(Ok(()));
            motion_thread(guarded, gripper, observer, primitive, job_rx, done_tx)
        })
        .context("starting the motion thread")?;
    motion_ready_rx.recv().context("motion thread ended during start-up")??;

    // Perception thread: owns the frame subscriber (iceoryx2 ports stay on their thread).
    let (req_tx, req_rx) = bounded::<PerceptionRequest>(1);
    let (plan_tx, plan_rx) = bounded::<Result<PlannedGrasp, PerceptionFault>>(1);
    let (ready_tx, ready_rx) = bounded::<anyhow::Result<()>>(1);
    let cam = file.camera.clone();
    let budgets = file.budgets_ms;
    let seed = file.policy.seed;
    let pictures = opts.pictures.attempts().then(|| opts.out_dir.clone());
    let perception = std::thread::Builder::new()
        .name("perception".into())
        .spawn(move || -> PerceptionExit {
            let mut pipeline = pipeline;
            let applied = realtime
                .apply_thread(RtThread::Perception)
                .map_err(anyhow::Error::from)
                .and_then(|_| realtime.apply_preprocess_worker(&mut pipeline));
            if let Err(e) = applied {
                let _ = ready_tx.send(Err(e));
                return PerceptionExit { stages: Vec::new(), frames: FrameStats::default() };
            }
            let mut p = match Perception::for_cell(&cam, budgets, seed, calibration, primitive, pipeline) {
                Ok(p) => {
                    let _ = ready_tx.send(Ok(()));
                    p
                }
                Err(e) => {
                    let _ = ready_tx.send(Err(e));
                    return PerceptionExit { stages: Vec::new(), frames: FrameStats::default() };
                }
            };
            for req in req_rx {
                let result = p.perceive(&req);
                if let (Ok(plan), Some(dir)) = (&result, &pictures) {
                    // Off the timed path: the cycle is over, the plan already made.
                    let path = dir.join(picture_name(plan.frame_sequence));
                    let action = plan.action.action;
                    let written = p.last_maps().map_err(|e| e.to_string()).and_then(|(hm, q)| {
                        hpsg_models::overlay::write_overlay_png(&path, hm, q, Some(&action), &[])
                            .map_err(|e| e.to_string())
                    });
                    if let Err(e) = written {
                        tracing::warn!("could not write {}: {e}", path.display());
                    }
                }
                if plan_tx.send(result).is_err() {
                    break;
                }
            }
            PerceptionExit { stages: p.histograms.summary(), frames: p.frame_stats().clone() }
        })
        .context("starting the perception thread")?;
    ready_rx.recv().context("perception thread ended during start-up")??;

    // SIGINT / SIGTERM: the attempt in progress finishes (its primitive ends with the arm
    // home), no new one starts, the report is written; see `hpsg sim --help` for the exit
    // code.
    let interrupt = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, std::sync::Arc::clone(&interrupt)).context("installing signal handlers")?;
    }
    let progress = if opts.progress {
        let bar = indicatif::ProgressBar::new(opts.episodes as u64);
        bar.set_style(
            indicatif::ProgressStyle::with_template("{spinner} episode {pos}/{len} [{bar:30}] {elapsed} {msg}")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        Some(bar)
    } else {
        None
    };
    let bar = progress.clone();
    let pictures_on = opts.pictures.attempts();
    let journal = std::rc::Rc::new(std::cell::RefCell::new(
        Journal::open(&opts.out_dir)
            .with_context(|| format!("opening the run journal in {}", opts.out_dir.display()))?,
    ));
    let attempt_journal = std::rc::Rc::clone(&journal);
    let journal_path = journal.borrow().path().to_owned();
    let mut sup = Supervisor {
        perception_tx: req_tx,
        perception_rx: plan_rx,
        motion_tx: job_tx,
        motion_rx: done_rx,
        truth,
        max_attempts: file.episode.max_attempts,
        stuck_after: file.episode.stuck_after,
        epsilon: file.policy.epsilon,
        perception_deadline: Duration::from_millis(file.camera.frame_timeout_ms) * 4 + Duration::from_secs(30),
        motion_deadline: Duration::from_secs(120),
        // A plan is executed only while its frame is younger than the frame age limit plus
        // the perception budgets: a plan that waited longer shows a scene that may be gone.
        max_plan_age: Duration::from_secs_f64(
            (file.camera.max_frame_age_ms + file.budgets_ms.named().iter().map(|(_, b)| b).sum::<f64>()) / 1e3,
        ),
        joints: primitive.home,
        scene_valid_from_ns: 0,
        protective_stops_this_episode: 0,
        oracle: opts.oracle,
        planner: Some(planner),
        interrupt: std::sync::Arc::clone(&interrupt),
        picture_dir: opts.pictures.episodes().then(|| opts.out_dir.clone()),
        on_attempt: Box::new(move |a: &AttemptRecord| {
            if let Err(e) = attempt_journal.borrow_mut().append(&JournalEntry::Attempt(a)) {
                tracing::warn!("journal {}: {e}", journal_path.display());
            }
            let line = attempt_line(a);
            match &bar {
                Some(b) => b.println(line),
                None => println!("{line}"),
            }
        }),
    };

    let mut episodes = Vec::new();
    let mut attempts: Vec<AttemptRecord> = Vec::new();
    let mut stopped = false;
    match sup.home(true) {
        Err((fault, msg)) => {
            tracing::error!(?fault, "cannot bring the cell to its start state: {msg}");
            stopped = true;
        }
        Ok(_) => {
            for k in 0..opts.episodes {
                let (ep, mut atts, stop) = sup.run_episode(k, opts.seed + k as u64);
                for a in &mut atts {
                    if pictures_on && let Some(seq) = a.frame_sequence {
                        a.picture = Some(picture_name(seq));
                    }
                }
                if let Some(b) = &progress {
                    b.inc(1);
                    b.set_message(format!("last: {:?} after {} attempts", ep.end, ep.attempts));
                }
                println!(
                    "episode {} seed {}: {:?}, {} attempts, {} successes, {} collisions",
                    ep.episode, ep.seed, ep.end, ep.attempts, ep.successes, ep.collisions
                );
                if let Err(e) = journal.borrow_mut().append(&JournalEntry::Episode(&ep)) {
                    tracing::warn!("journal {}: {e}", journal.borrow().path().display());
                }
                let interrupted = ep.end == crate::cell::EpisodeEnd::Interrupted;
                let stop_fault = ep.stop_fault;
                episodes.push(ep);
                attempts.append(&mut atts);
                if interrupted {
                    break;
                }
                if stop {
                    if opts.stop_scope == StopScope::Episode && stop_fault == Some(CellFault::ProtectiveStop) {
                        tracing::warn!(
                            "protective stop ended episode {k} (--stop-scope episode): clearing it, retreating home, next scene"
                        );
                        if let Err((fault, msg)) = sup.home(true) {
                            tracing::error!(
                                ?fault,
                                "recovery after the episode's protective stop failed: {msg}; stopping"
                            );
                            stopped = true;
                            break;
                        }
                        continue;
                    }
                    stopped = true;
                    break;
                }
                if sup.interrupted() {
                    tracing::warn!("interrupted between episodes");
                    break;
                }
            }
        }
    }
    if let Some(b) = &progress {
        b.finish_and_clear();
    }
    // Orderly shutdown: the motion thread finishes its job, perception its cycle.
    let _ = sup.motion_tx.send(MotionJob::Shutdown);
    let Supervisor { perception_tx, motion_tx, .. } = sup;
    drop(perception_tx);
    drop(motion_tx);
    let commands = motion.join().map_err(|_| anyhow::anyhow!("motion thread panicked"))?;
    let exit = perception.join().map_err(|_| anyhow::anyhow!("perception thread panicked"))?;
    let envelope_refusals = commands.iter().filter(|c| !c.accepted).count() as u64;
    Ok(RunOutcome {
        episodes,
        attempts,
        stages: exit.stages,
        frames: exit.frames,
        commands,
        envelope_refusals,
        stopped_by_fault: stopped,
        interrupted: interrupt.load(std::sync::atomic::Ordering::Relaxed),
        wall_s: started.elapsed().as_secs_f64(),
        devices,
    })
}

/// One line per attempt for the terminal.
pub fn attempt_line(a: &AttemptRecord) -> String {
    let fmt_ms = |i: usize| a.stage_ms.map(|s| format!("{:.0}", s[i])).unwrap_or_else(|| "-".into());
    let e2e = fmt_ms(Stage::FrameToGrasp.index());
    let what = match (&a.command, &a.fault) {
        (Some(c), _) => format!("grasp ({:.3}, {:.3}, {:.3}) yaw {:5.1}°", c.x, c.y, c.z, c.yaw.to_degrees()),
        (None, Some(f)) => format!("no grasp ({f:?})"),
        (None, None) => "no grasp".into(),
    };
    let truth = match &a.truth {
        Some(t) => format!(
            "truth: {}{} ({} left)",
            if t.success { "success" } else { "fail" },
            if t.collision { ", collision" } else { "" },
            t.objects_remaining
        ),
        None => String::new(),
    };
    format!(
        "  ep {} #{:02} {what}  device: {}  {truth}  frame→grasp {e2e} ms{}",
        a.episode,
        a.attempt,
        if a.device_success { "held" } else { "empty" },
        a.fault_message.as_ref().map(|m| format!("  [{m}]")).unwrap_or_default()
    )
}

/// Fails if the configured device kind does not match what the caller wants to run.
pub fn require_sim(cell: &CellConfig) -> anyhow::Result<&crate::config::SimDeviceConfig> {
    match &cell.file.device {
        crate::config::DeviceConfig::Sim(s) => Ok(s),
        crate::config::DeviceConfig::Real(_) => bail!("{}: device kind is not 'sim'", cell.path.display()),
    }
}
