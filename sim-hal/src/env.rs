//! The training environment: reset with a seed, observe an RGB-D frame, execute a grasp,
//! get the outcome record — in-process, no IPC. The same grasp primitive as on the real
//! cell (`hpsg_hal::devices::run_grasp_primitive`) drives the simulated arm and gripper;
//! this module adds the ground truth that only a simulator has.
//!
//! # Ground truth, per attempt
//!
//! * **success**: at the moment the primitive starts releasing over the drop-off, an object
//!   is within [`CARRY_RADIUS_M`] of the TCP and at least [`CARRY_MIN_Z_M`] above the table:
//!   it was lifted and carried. (The gripper's own verdict, `gOBJ = 2` at the drop-off, is in
//!   the record's `report` for comparison.)
//! * **collision**: during the descent, a gripper geom touched an object or the table while
//!   the TCP was still more than 3 mm above the target height (`world::Monitor`).
//! * **scene change**: an object in the scene before the attempt moved more than
//!   [`SceneChange::position_m`] or turned more than [`SceneChange::rotation_rad`], or left
//!   the scene. Feeds the stuck rule and the push reward.
//! * After the attempt, objects in the drop-off bin and objects outside the workspace
//!   (pushed out, fallen off) are removed from the scene; **all cleared** = no object left.
//!
//! # Two ways to run an attempt
//!
//! [`EnvConfig::execution`] chooses. [`AttemptExecution::Full`], the default (controller,
//! evaluation, hardware-in-the-loop), runs the whole primitive as the cell does.
//! [`AttemptExecution::Training`] is for bulk training: turn it on with
//! `EnvConfig { execution: AttemptExecution::Training, ..EnvConfig::default() }`. It runs the
//! same `run_grasp_primitive` on the same plan behind the same guard, with the same
//! ground-truth observer and the same verdict ([`SimEnv::execute_grasp`]'s
//! `judge_attempt`); the observer cuts short what decides nothing the learner uses, when
//! each phase starts:
//!
//! * **approach**: the arm is put at the plan's pre-grasp joints (at rest, servo set-points
//!   there); the primitive's approach is then a move in place. If an object still moves
//!   (faster than [`TRAINING_MOVING_SPEED_M_S`] or [`TRAINING_MOVING_TURN_RAD_S`]: a block
//!   rolling after a push or a drop), the world first runs for as long as the approach
//!   would have taken, and the descent starts from the pre-grasp: the gripper meets the
//!   scene where Full mode would meet it.
//! * **descent**: starts [`TRAINING_DESCENT_CLEARANCE_M`] above where a gripper geom could
//!   first meet an object or the table (bounding spheres; at least the last 2 cm are
//!   descended). What is skipped is free air: the descent accelerates within 9 mm, so the
//!   gripper reaches the first contact at the same speed, with the same contact guard and
//!   collision monitor.
//! * **close, lift**: as in Full mode.
//! * **carry**: the same joint move towards the drop-off for [`TRAINING_CARRY_FRACTION`] of
//!   its path: the same accelerations and top speed, which is what shakes a marginal grasp
//!   loose (measured: a 0.5 s hold at the lift height reproduced none of the 5 objects Full
//!   mode lost on the carry in 200 grasps, half the carry 3, the whole carry 4).
//! * **release**: what is then near the TCP is judged carried by the same rule
//!   ([`CARRY_RADIUS_M`], [`CARRY_MIN_Z_M`]) and taken out of the fingers (instead of
//!   dropping into the bin); the fingers open at once.
//! * **return**: the arm is put home. The 150-step settle before judging the scene stays.
//!
//! Training mode runs the full primitive instead wherever the guard would refuse one of the
//! moves it skips, so a refusal is reported as in Full mode.
//!
//! Measured by the `fast_primitive_agreement` example (200 fixed grasps on blocks10, each
//! from the same snapshot both ways): agreement with Full mode on success 98.5 %,
//! collision 100 %, scene change 98.5 %, all three 97.0 %; the noise floor (Full mode
//! against itself with the grasp moved 0.5 mm) is 99.0 / 99.0 / 97.5 / 95.5 %. Success
//! rate 58.0 % vs 57.5 %. 3.27 s of simulated time per attempt instead of 6.45 s, 210 ms
//! of wall time instead of 377 ms (mean, a 2-core machine shared with builds). What
//! differs: a grasp that slips out at the very end of the carry, over the bin (2 of 200,
//! success in Training mode only); an object still rolling after a push is judged 1-2 s
//! earlier (it may leave the workspace during the next attempt instead of this one:
//! carried/lost lists agree on 96.5 %, noise floor 96.0 %); the report's approach, release
//! and return durations are ~0, its carry the shortened one, and its
//! `object_held_at_dropoff` is read at the end of the shortened carry. On
//! [`crate::DriveMode::Mocap`] Training mode is 1.2x faster still but agrees less (all
//! three 88 %), so it is not the default.
//!
//! # Episode rules (paper §IV)
//!
//! At most [`EpisodeRules::max_attempts`] (30) attempts; "stuck" after
//! [`EpisodeRules::stuck_after`] (10) consecutive attempts without a scene change; "cleared"
//! when the workspace is empty. [`SimEnv::execute_grasp`] refuses to run once the episode is
//! over.
//!
//! # Snapshots
//!
//! [`SimEnv::snapshot`] / [`SimEnv::restore`] save and restore physics, controllers and the
//! episode counters, so several candidate grasps can be tried from one state (preference
//! collection). A snapshot is valid until the next [`SimEnv::reset`].
//!
//! # Threads
//!
//! `SimEnv` owns a [`SimCamera`] (an EGL context) once [`SimEnv::observe`] was called, which
//! makes it `!Send`: create one environment per worker thread.

use crate::camera::{CameraOptions, SimCamera};
use crate::cell::{CellConfig, SimCell, Snapshot};
use crate::error::{SimError, SimResult};
use crate::objects::{ObjectSource, Scenario, random_quat};
use crate::world::ContactEvent;
use hpsg_calib::config::Calibration;
use hpsg_calib::guard::{GuardedArm, MotionGuard};
use hpsg_hal::devices::{
    Arm, ArmError, GraspAttemptRecord, GraspCommand, GraspObserver, GraspPhase, GraspPlan, GraspPrimitiveConfig,
    MoveOptions, OutcomeSource, run_grasp_primitive,
};
use hpsg_hal::frame::RgbdFrame;
use hpsg_hal::geometry::{UrPose, top_down};
use hpsg_hal::kinematics::Joints;
use nalgebra::{UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::time::Instant;

mod external;
pub mod film;

pub use external::ExternalAttempt;
use film::{Filmed, FrontFilm};

/// An object this close to the TCP (m) at release time was carried.
pub const CARRY_RADIUS_M: f64 = 0.10;
/// ... and at least this high above the table (m).
pub const CARRY_MIN_Z_M: f64 = 0.04;

/// Training mode carries this fraction of the carry's joint path (see
/// [`AttemptExecution::Training`]).
pub const TRAINING_CARRY_FRACTION: f64 = 0.5;
/// Training mode starts the descent this much (m) above where the gripper's bounding
/// spheres could first meet an object or the table.
pub const TRAINING_DESCENT_CLEARANCE_M: f64 = 0.025;
/// Training mode keeps the full timeline when an object moves faster than this (m/s) ...
pub const TRAINING_MOVING_SPEED_M_S: f64 = 0.01;
/// ... or turns faster than this (rad/s) as the attempt starts.
pub const TRAINING_MOVING_TURN_RAD_S: f64 = 0.2;
/// A shortened descent still covers at least its last this much (m).
const TRAINING_MIN_DESCENT_M: f64 = 0.02;

/// How [`SimEnv::execute_grasp`] runs an attempt (see the module docs, "Two ways to run an
/// attempt").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AttemptExecution {
    /// The whole primitive, as the controller runs it on the cell: approach from home,
    /// descend, close, lift, carry to the drop-off, release, return home.
    #[default]
    Full,
    /// The part of the primitive that decides the ground truth, for bulk training: the arm
    /// is put at the pre-grasp pose instead of the approach, the descent starts just above
    /// whatever it can meet, close and lift run as in `Full`, the carry covers
    /// [`TRAINING_CARRY_FRACTION`] of its path, what is carried leaves the fingers there,
    /// and the arm is put back home instead of the return. ~2x less simulated time.
    Training,
}

/// The episode rules.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EpisodeRules {
    pub max_attempts: u32,
    pub stuck_after: u32,
}

impl Default for EpisodeRules {
    fn default() -> Self {
        Self { max_attempts: 30, stuck_after: 10 }
    }
}

/// Thresholds of the scene-change ground truth.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneChange {
    pub position_m: f64,
    pub rotation_rad: f64,
}

impl Default for SceneChange {
    fn default() -> Self {
        Self { position_m: 0.01, rotation_rad: 10f64.to_radians() }
    }
}

/// How objects are dropped at reset (VPG's recipe).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DropConfig {
    /// Drop height of the object's centre above the table (m).
    pub height_m: f64,
    /// Drop positions keep this distance from the workspace border (m).
    pub margin_m: f64,
    /// Simulated time between two drops (s), and after the last one.
    pub interval_s: f64,
    pub settle_s: f64,
    /// Objects that land outside the workspace are dropped again up to this many times.
    pub retries: u32,
}

impl Default for DropConfig {
    fn default() -> Self {
        Self { height_m: 0.15, margin_m: 0.06, interval_s: 0.25, settle_s: 0.75, retries: 3 }
    }
}

/// Everything about an environment.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EnvConfig {
    pub cell: CellConfig,
    pub scenario: Scenario,
    pub primitive: GraspPrimitiveConfig,
    pub rules: EpisodeRules,
    pub scene_change: SceneChange,
    pub drop: DropConfig,
    /// The whole primitive (default) or the training shortcut (see the module docs).
    pub execution: AttemptExecution,
    /// Depth scale and checksum of observed frames.
    #[serde(skip)]
    pub camera: CameraOptions,
    /// Pin glibc's mmap threshold at 128 KiB for the whole process (see
    /// [`pin_malloc_mmap_threshold`]); on by default.
    pub pin_mmap_threshold: bool,
}

/// Pin glibc malloc's mmap threshold (process-wide, once).
///
/// Every [`SimEnv::reset`] compiles a new MuJoCo model (the blocks' geometry changes), i.e.
/// frees and allocates a few MB of large blocks. glibc raises its mmap threshold
/// dynamically after such frees, after which the large blocks come from the heap and
/// fragment it: resident memory then creeps up by ~0.3 MB per reset (measured: +40 MB over
/// 1,000 attempts). With a fixed threshold they are always mmap'ed and returned on free,
/// and memory stays flat. No effect on other C libraries.
pub fn pin_malloc_mmap_threshold() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        #[cfg(all(target_os = "linux", target_env = "gnu"))]
        // SAFETY: mallopt only changes allocator tuning; it is thread-safe in glibc.
        unsafe {
            libc::mallopt(libc::M_MMAP_THRESHOLD, 128 * 1024);
        }
    });
}

/// The primitive's motion settings in the twin: home out of view, drop-off over the bin.
pub fn default_primitive(cell: &CellConfig) -> GraspPrimitiveConfig {
    let b = &cell.scene.dropoff;
    let dropoff = UrPose::from_isometry(&top_down(Vector3::new(b.centre_m[0], b.centre_m[1], 0.22), 0.0));
    GraspPrimitiveConfig::standard(cell.home, dropoff)
}

impl Default for EnvConfig {
    fn default() -> Self {
        let cell = CellConfig::default();
        let primitive = default_primitive(&cell);
        Self {
            cell,
            scenario: Scenario::Blocks10,
            primitive,
            rules: EpisodeRules::default(),
            scene_change: SceneChange::default(),
            drop: DropConfig::default(),
            execution: AttemptExecution::Full,
            camera: CameraOptions::default(),
            pin_mmap_threshold: true,
        }
    }
}

/// Where an episode stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EpisodeStatus {
    Running,
    /// Every object removed from the workspace (completion).
    Cleared,
    /// `max_attempts` reached.
    AttemptLimit,
    /// `stuck_after` attempts in a row without a scene change.
    Stuck,
}

impl EpisodeStatus {
    pub fn is_over(self) -> bool {
        self != EpisodeStatus::Running
    }
    pub fn name(self) -> &'static str {
        match self {
            EpisodeStatus::Running => "running",
            EpisodeStatus::Cleared => "cleared",
            EpisodeStatus::AttemptLimit => "attempt limit",
            EpisodeStatus::Stuck => "stuck",
        }
    }
}

/// Episode counters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Episode {
    pub seed: u64,
    pub scenario: Scenario,
    pub objects_at_start: usize,
    pub attempts: u32,
    pub successes: u32,
    pub collisions: u32,
    /// Consecutive attempts without a scene change.
    pub unchanged_streak: u32,
    pub status: EpisodeStatus,
}

/// One attempt in the twin: the shared record plus what only the simulator knows.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SimAttempt {
    pub record: GraspAttemptRecord,
    /// Objects carried to the drop-off.
    pub carried: Vec<String>,
    /// Objects that left the workspace without being carried (pushed out, fell off).
    pub lost: Vec<String>,
    /// First gripper contact during the descent (collision or not).
    pub first_descent_contact: Option<ContactEvent>,
    /// The contact that made it a collision.
    pub collision_contact: Option<ContactEvent>,
    /// The first object the gripper touched from the descent to the end of the lift (the
    /// object it aimed at, or one it hit on the way).
    pub touched: Option<String>,
    pub objects_remaining: usize,
    pub episode: EpisodeStatus,
    /// Simulated seconds the attempt took (including post-attempt settling).
    pub sim_time_s: f64,
    /// Wall-clock seconds.
    pub wall_time_s: f64,
    pub physics_steps: u64,
}

/// A saved environment state (physics, controllers, episode counters).
#[derive(Debug, Clone)]
pub struct EnvSnapshot {
    cell: Snapshot,
    episode: Episode,
}

impl EnvSnapshot {
    /// The episode counters at the snapshot.
    pub fn episode(&self) -> &Episode {
        &self.episode
    }
}

/// The training environment (see the module docs).
pub struct SimEnv {
    cell: SimCell,
    camera: Option<SimCamera>,
    config: EnvConfig,
    /// What resets draw from (the scenario's mesh folder is loaded once, here).
    objects: ObjectSource,
    episode: Episode,
}

impl std::fmt::Debug for SimEnv {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SimEnv").field("episode", &self.episode).finish_non_exhaustive()
    }
}

/// Wall clock, simulated time and physics steps when an attempt started.
#[derive(Debug, Clone, Copy)]
pub(crate) struct AttemptStart {
    wall: Instant,
    sim_time_s: f64,
    physics_steps: u64,
}

/// Training mode's shortcuts (see [`AttemptExecution::Training`]), taken by the
/// ground-truth observer when a phase starts.
#[derive(Debug, Clone, Copy)]
struct TrainingShortcut {
    /// The approach starts with the arm put here (the plan's pre-grasp joints), so the
    /// primitive's approach move is a move in place.
    pre_grasp: Joints,
    /// The return starts with the arm put here (home): a move in place too.
    home: Joints,
    /// Physics steps the full approach would take (the wait when the scene moves).
    approach_steps: usize,
    /// An object moved when the approach started: keep the full timeline (wait out the
    /// approach, descend from the pre-grasp).
    scene_moving: bool,
}

impl TrainingShortcut {
    /// At the start of the descent, with the arm at the pre-grasp: put it lower on the
    /// descent line, [`TRAINING_DESCENT_CLEARANCE_M`] above where it could first touch
    /// anything (more than the descent's acceleration distance, so the gripper meets the
    /// first object at the descent's cruise speed as in Full mode). Unchanged where IK
    /// leaves the pre-grasp's branch.
    fn lower_descent_start(&self, w: &mut crate::world::World, target_z: f64) {
        let tcp = w.tcp_pose();
        let drop =
            (w.free_drop_m() - TRAINING_DESCENT_CLEARANCE_M).min(tcp.translation.z - target_z - TRAINING_MIN_DESCENT_M);
        if !drop.is_finite() || drop <= 0.0 {
            return;
        }
        let mut start = tcp;
        start.translation.z -= drop;
        let (kin, tcp_from_flange) = (w.kin, w.tcp_from_flange);
        if let Ok(q) = kin.ik_nearest(&(start * tcp_from_flange), &self.pre_grasp)
            && kin.limits.contains(&q)
            && (0..6).all(|j| (q[j] - self.pre_grasp[j]).abs() < 0.5)
        {
            w.teleport_arm(&q);
        }
    }
}

/// Records ground truth at phase boundaries of the primitive.
struct GroundTruth {
    cell: SimCell,
    target_z: f64,
    carried_phase_seen: bool,
    carried: Vec<usize>,
    training: Option<TrainingShortcut>,
}

impl GroundTruth {
    fn new(cell: SimCell, target_z: f64, training: Option<TrainingShortcut>) -> Self {
        Self { cell, target_z, carried_phase_seen: false, carried: Vec::new(), training }
    }
}

impl GraspObserver for GroundTruth {
    fn phase_started(&mut self, phase: GraspPhase) {
        if let Some(t) = self.training.as_mut() {
            match phase {
                // (The primitive has checked that no protective stop is latched.)
                GraspPhase::Approach => {
                    let mut w = self.cell.lock();
                    w.teleport_arm(&t.pre_grasp);
                    t.scene_moving = w.objects_moving(TRAINING_MOVING_SPEED_M_S, TRAINING_MOVING_TURN_RAD_S);
                    drop(w);
                    if t.scene_moving {
                        // The scene evolves during the approach it skips (a rolling block).
                        self.cell.step(t.approach_steps);
                    }
                }
                GraspPhase::Descend if !t.scene_moving => t.lower_descent_start(&mut self.cell.lock(), self.target_z),
                GraspPhase::Return => self.cell.lock().teleport_arm(&t.home),
                _ => {}
            }
        }
        let mut w = self.cell.lock();
        if phase == GraspPhase::Descend {
            w.monitor.descent_target_z = self.target_z;
            w.monitor.first_descent_contact = None;
            w.monitor.descent_collision = None;
            w.monitor.first_object_touched = None;
        }
        if phase == GraspPhase::Carry {
            self.carried_phase_seen = true;
        }
        if phase == GraspPhase::Release && self.carried_phase_seen {
            let tcp = w.tcp_pose().translation.vector;
            self.carried = (0..w.objects.len())
                .filter(|&i| !w.parked[i])
                .filter(|&i| {
                    let (p, _) = w.object_pose(i);
                    (Vector3::from(p) - tcp).norm() < CARRY_RADIUS_M && p[2] > CARRY_MIN_Z_M
                })
                .collect();
        }
        if phase == GraspPhase::Release && self.training.is_some() {
            // Training mode releases on the way, over the workspace: what would have gone
            // to the drop-off leaves the fingers now (judged as carried) instead of falling
            // onto the scene, and the fingers open at once.
            for &i in &self.carried {
                w.park_object(i);
            }
            w.snap_fingers_open();
        }
        w.monitor.phase = Some(phase);
    }

    fn finished(&mut self) {
        self.cell.lock().monitor.phase = None;
    }
}

impl SimEnv {
    /// Build the cell; the first [`SimEnv::reset`] fills it.
    pub fn new(config: EnvConfig) -> SimResult<Self> {
        let objects = ObjectSource::for_scenario(&config.scenario)?;
        config.primitive.validate()?;
        if config.pin_mmap_threshold {
            pin_malloc_mmap_threshold();
        }
        let cell = SimCell::new(config.cell.clone())?;
        let episode = Episode {
            seed: 0,
            scenario: config.scenario.clone(),
            objects_at_start: 0,
            attempts: 0,
            successes: 0,
            collisions: 0,
            unchanged_streak: 0,
            status: EpisodeStatus::Cleared,
        };
        Ok(Self { cell, camera: None, config, objects, episode })
    }

    /// The cell (for device-level access: `cell().arm()`, `cell().gripper()`).
    pub fn cell(&self) -> &SimCell {
        &self.cell
    }

    pub fn config(&self) -> &EnvConfig {
        &self.config
    }

    pub fn episode(&self) -> &Episode {
        &self.episode
    }

    /// New episode: rebuild the scene with the scenario's objects drawn from `seed` and drop
    /// them into the workspace. The same seed gives the same scene.
    pub fn reset(&mut self, seed: u64) -> SimResult<()> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let objects = self.objects.sample(&mut rng);
        let n = objects.len();
        self.cell.load_objects(objects)?;
        let d = self.config.drop;
        let ws = self.config.cell.scene.workspace;
        let dt = crate::scene::TIMESTEP_S;
        let mut pending: Vec<usize> = (0..n).collect();
        for _round in 0..=d.retries {
            for &i in &pending {
                let x = rng.gen_range(ws.x_m[0] + d.margin_m..ws.x_m[1] - d.margin_m);
                let y = rng.gen_range(ws.y_m[0] + d.margin_m..ws.y_m[1] - d.margin_m);
                self.cell.place_object(i, [x, y, d.height_m], random_quat(&mut rng))?;
                self.cell.step((d.interval_s / dt).round() as usize);
            }
            self.cell.step((d.settle_s / dt).round() as usize);
            // Every object, not only this round's: a later drop can knock one that had
            // landed out of the workspace (seen in blocks30).
            let objects = self.cell.objects();
            pending = (0..n)
                .filter(|&i| {
                    let p = objects[i].position;
                    !(ws.contains(p[0], p[1], 0.0) && p[2] > -0.01)
                })
                .collect();
            if pending.is_empty() {
                break;
            }
        }
        for &i in &pending {
            tracing::debug!(object = i, "object did not land in the workspace; removed");
            self.cell.remove_object(i)?;
        }
        self.episode = Episode {
            seed,
            scenario: self.config.scenario.clone(),
            objects_at_start: n - pending.len(),
            attempts: 0,
            successes: 0,
            collisions: 0,
            unchanged_streak: 0,
            status: EpisodeStatus::Running,
        };
        Ok(())
    }

    /// The objects still in the scene and their poses, renamed `obj0..` in order: what
    /// [`Self::reset_with`] takes to re-create this scene in another environment (the
    /// agreement examples and tests compare two drives or executions on one scene).
    #[allow(clippy::type_complexity)]
    pub fn scene_for_reset(&self) -> (Vec<crate::objects::ObjectSpec>, Vec<([f64; 3], [f64; 4])>) {
        let (objects, specs) = (self.cell.objects(), self.cell.object_specs());
        objects
            .iter()
            .zip(specs)
            .filter(|(o, _)| o.in_scene)
            .enumerate()
            .map(|(k, (o, spec))| {
                (crate::objects::ObjectSpec { name: format!("obj{k}"), ..spec }, (o.position, o.quat))
            })
            .unzip()
    }

    /// New episode with exactly these objects at these poses (position, quaternion w x y z),
    /// at rest: scripted tests and hand-made scenes. The episode's seed is 0.
    pub fn reset_with(
        &mut self,
        objects: Vec<crate::objects::ObjectSpec>,
        poses: &[([f64; 3], [f64; 4])],
    ) -> SimResult<()> {
        if objects.len() != poses.len() {
            return Err(SimError::InvalidConfig(format!("{} objects but {} poses", objects.len(), poses.len())));
        }
        let n = objects.len();
        self.cell.load_objects(objects)?;
        for (i, (p, q)) in poses.iter().enumerate() {
            self.cell.place_object(i, *p, *q)?;
        }
        self.cell.step((self.config.drop.settle_s / crate::scene::TIMESTEP_S).round() as usize);
        self.episode = Episode {
            seed: 0,
            scenario: Scenario::Blocks(n.max(1) as u32),
            objects_at_start: n,
            attempts: 0,
            successes: 0,
            collisions: 0,
            unchanged_streak: 0,
            status: if n == 0 { EpisodeStatus::Cleared } else { EpisodeStatus::Running },
        };
        Ok(())
    }

    fn camera(&mut self) -> SimResult<&mut SimCamera> {
        if self.camera.is_none() {
            self.camera = Some(SimCamera::new(&self.cell, self.config.camera)?);
        }
        self.camera.as_mut().ok_or_else(|| SimError::Render("camera missing".into()))
    }

    /// Render the top RGB-D camera into `frame` (sequence untouched; the rest of the header
    /// is set).
    pub fn observe(&mut self, frame: &mut RgbdFrame) -> SimResult<()> {
        self.camera()?.capture(frame)
    }

    /// The front view for humans: `(width, height, rgb)`.
    pub fn front_view(&mut self) -> SimResult<(u32, u32, Vec<u8>)> {
        self.camera()?.capture_front()
    }

    /// Save the front view as PNG.
    pub fn save_front_png(&mut self, path: &std::path::Path) -> SimResult<()> {
        self.camera()?.save_front_png(path)
    }

    /// Direct access to the camera (metric depth, custom captures).
    pub fn camera_mut(&mut self) -> SimResult<&mut SimCamera> {
        self.camera()
    }

    /// Objects still in the workspace.
    pub fn objects_remaining(&self) -> usize {
        self.cell.objects().iter().filter(|o| o.in_scene).count()
    }

    /// A scripted policy with ground-truth poses (demos, soak tests, sanity baselines): the
    /// block farthest from its neighbours, grasped at its centre (5 mm below, never below
    /// 12 mm), closing across parallel faces (see the code). `None` when the workspace is
    /// empty. Not a good policy in clutter: it ignores neighbours within the finger stroke.
    pub fn oracle_grasp(&self) -> Option<GraspCommand> {
        let objects = self.cell.objects();
        let specs = self.cell.object_specs();
        let live: Vec<usize> = (0..objects.len()).filter(|&i| objects[i].in_scene).collect();
        let clearance = |i: usize| {
            live.iter()
                .filter(|&&j| j != i)
                .map(|&j| {
                    let (a, b) = (objects[i].position, objects[j].position);
                    (a[0] - b[0]).hypot(a[1] - b[1])
                })
                .fold(f64::INFINITY, f64::min)
        };
        let best = *live.iter().max_by(|&&a, &&b| clearance(a).total_cmp(&clearance(b)))?;
        let o = &objects[best];
        let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(o.quat[0], o.quat[1], o.quat[2], o.quat[3]));
        // Close across parallel flat faces: a prism's or cylinder's end caps (body z) when
        // it lies on its side and is short enough, else the narrowest horizontal axis.
        let spec = &specs[best];
        let axes = [q * Vector3::x(), q * Vector3::y(), q * Vector3::z()];
        let (extents, caps_first) = spec.body_extents_m();
        let extent = |k: usize| extents[k];
        let horizontal = |k: usize| axes[k].z.abs() < 0.5 && extent(k) < 0.075;
        let pick = if caps_first && horizontal(2) {
            2
        } else {
            (0..3).filter(|&k| horizontal(k)).min_by(|&a, &b| extent(a).total_cmp(&extent(b))).unwrap_or(0)
        };
        let axis = axes[pick];
        let z = (o.position[2] - 0.005).max(0.012);
        GraspCommand::new(o.position[0], o.position[1], z, axis.y.atan2(axis.x)).ok()
    }

    /// Save the state (see the module docs).
    pub fn snapshot(&self) -> EnvSnapshot {
        EnvSnapshot { cell: self.cell.snapshot(), episode: self.episode.clone() }
    }

    /// Restore a state saved since the last reset.
    pub fn restore(&mut self, snapshot: &EnvSnapshot) -> SimResult<()> {
        self.cell.restore(&snapshot.cell)?;
        self.episode = snapshot.episode.clone();
        Ok(())
    }

    /// Run the grasp primitive on `plan` behind `guard` (the same safety layer as the cell's
    /// motion thread) and return the attempt's record; the whole primitive, or its
    /// training shortcut (see [`EnvConfig::execution`] and the module docs).
    pub fn execute_grasp(&mut self, plan: &GraspPlan, guard: &MotionGuard) -> SimResult<SimAttempt> {
        self.execute_grasp_observed(plan, guard, None)
    }

    /// [`Self::execute_grasp`], filming the front view at `film`'s phases (see
    /// [`film`]): the labelling page's view of the attempt.
    pub fn execute_grasp_filmed(
        &mut self,
        plan: &GraspPlan,
        guard: &MotionGuard,
        film: &mut FrontFilm,
    ) -> SimResult<SimAttempt> {
        self.camera()?;
        self.execute_grasp_observed(plan, guard, Some(film))
    }

    fn execute_grasp_observed(
        &mut self,
        plan: &GraspPlan,
        guard: &MotionGuard,
        film: Option<&mut FrontFilm>,
    ) -> SimResult<SimAttempt> {
        if self.episode.status.is_over() {
            return Err(SimError::EpisodeOver(self.episode.status.name()));
        }
        plan.validate()?;
        let command = plan.grasp;
        let start = self.attempt_start();
        let before = self.cell.objects();
        self.cell.lock().monitor.first_object_touched = None;
        let mut arm = GuardedArm::new(self.cell.arm(), *guard);
        let mut gripper = self.cell.gripper();
        let (training, plan_run) = match self.config.execution {
            AttemptExecution::Full => (None, *plan),
            AttemptExecution::Training => match self.training_shortcut(plan, guard)? {
                Some((t, run)) => (Some(t), run),
                None => (None, *plan),
            },
        };
        let mut truth = GroundTruth::new(self.cell.clone(), command.z, training);
        let primitive = self.config.primitive;
        let report = match (film, self.camera.as_mut()) {
            (Some(film), Some(camera)) => {
                let mut filmed = Filmed { inner: truth, camera, film };
                let report = run_grasp_primitive(&mut arm, &mut gripper, &plan_run, &primitive, &mut filmed)?;
                truth = filmed.inner;
                report
            }
            _ => run_grasp_primitive(&mut arm, &mut gripper, &plan_run, &primitive, &mut truth)?,
        };
        if report.fault.is_some() {
            tracing::debug!(fault = ?report.fault, "grasp primitive ended early");
        }
        self.recover_home()?;
        // Let released or pushed objects come to rest before judging the scene.
        self.cell.step(150);
        self.judge_attempt(&before, &truth.carried, command, report, start)
    }

    /// Training mode's shortcuts for `plan` and the plan it runs (the carry shortened to
    /// [`TRAINING_CARRY_FRACTION`] of its joint path, the same accelerations), or `None`
    /// (run the full primitive) where the guard would refuse a transit move that Training
    /// mode skips (the approach from where the arm is, the carry, the return): the attempt
    /// then fails as in Full mode.
    fn training_shortcut(
        &self,
        plan: &GraspPlan,
        guard: &MotionGuard,
    ) -> SimResult<Option<(TrainingShortcut, GraspPlan)>> {
        let from = self.cell.arm().state()?.joints;
        let home = self.config.primitive.home;
        let skipped =
            [(&from, &plan.pre_grasp), (&plan.lift, &plan.dropoff), (&plan.dropoff, &home), (&plan.lift, &home)];
        let kin = self.cell.lock().kin;
        if skipped.iter().any(|(from, to)| guard.check_joint_path(from, to).is_err())
            || !kin.limits.contains(&plan.pre_grasp)
        {
            return Ok(None);
        }
        let f = TRAINING_CARRY_FRACTION;
        let run = GraspPlan {
            dropoff: std::array::from_fn(|j| plan.lift[j] + f * (plan.dropoff[j] - plan.lift[j])),
            ..*plan
        };
        let transit = self.config.primitive.transit;
        let distance = (0..6).map(|j| (plan.pre_grasp[j] - from[j]).abs()).fold(0.0, f64::max);
        let approach_s =
            crate::motion::Trapezoid::new(distance, transit.joint_speed_rad_s, transit.joint_accel_rad_s2).duration();
        let approach_steps = (approach_s / crate::scene::TIMESTEP_S).round() as usize;
        Ok(Some((TrainingShortcut { pre_grasp: plan.pre_grasp, home, approach_steps, scene_moving: false }, run)))
    }

    /// Clocks at the start of an attempt.
    pub(crate) fn attempt_start(&self) -> AttemptStart {
        let w = self.cell.lock();
        AttemptStart { wall: Instant::now(), sim_time_s: w.time(), physics_steps: w.steps }
    }

    /// Plan `pose` from home with the twin's primitive through `calibration` (the cell's
    /// planner) and run it behind the calibration's guard: scripted grasps of examples,
    /// benches and tests go through the same planner and safety layer as the cell's.
    pub fn execute_pose(&mut self, pose: &GraspCommand, calibration: &Calibration) -> SimResult<SimAttempt> {
        let primitive = self.config.primitive;
        let plan = hpsg_calib::grasp::plan_pose(calibration, pose, &primitive.home, &primitive)?;
        self.execute_grasp(&plan, &MotionGuard::for_calibration(calibration))
    }

    /// The ground-truth verdict on an attempt (shared by [`Self::execute_grasp`] and
    /// external attempts): what was carried, lost, changed, and the episode rules.
    fn judge_attempt(
        &mut self,
        before: &[crate::cell::ObjectState],
        carried_ids: &[usize],
        command: GraspCommand,
        report: hpsg_hal::devices::GraspReport,
        start: AttemptStart,
    ) -> SimResult<SimAttempt> {
        let (first_contact, collision_contact, touched) = {
            let w = self.cell.lock();
            let touched = w.monitor.first_object_touched.map(|i| w.objects[i].name.clone());
            (w.monitor.first_descent_contact.clone(), w.monitor.descent_collision.clone(), touched)
        };
        let ws = self.config.cell.scene.workspace;
        let bin = self.config.cell.scene.dropoff;
        let after = self.cell.objects();
        let mut carried = Vec::new();
        let mut lost = Vec::new();
        for (i, o) in after.iter().enumerate() {
            // (Training mode has taken the carried objects out of the scene already.)
            let was_carried = carried_ids.contains(&i);
            if !o.in_scene && !was_carried {
                continue;
            }
            let in_bin = bin.contains(&o.position);
            let in_workspace = ws.contains(o.position[0], o.position[1], 0.0) && o.position[2] > -0.02;
            if was_carried || in_bin {
                carried.push(o.name.clone());
                self.cell.remove_object(i)?;
            } else if !in_workspace {
                lost.push(o.name.clone());
                self.cell.remove_object(i)?;
            }
        }
        let sc = self.config.scene_change;
        let scene_changed = before.iter().zip(&after).any(|(b, a)| {
            if !b.in_scene {
                return false;
            }
            let moved = (Vector3::from(a.position) - Vector3::from(b.position)).norm() > sc.position_m;
            let qa =
                UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(a.quat[0], a.quat[1], a.quat[2], a.quat[3]));
            let qb =
                UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(b.quat[0], b.quat[1], b.quat[2], b.quat[3]));
            moved || qa.angle_to(&qb) > sc.rotation_rad
        }) || !carried.is_empty()
            || !lost.is_empty();
        let success = !carried_ids.is_empty();
        let collision = collision_contact.is_some();
        let remaining = self.objects_remaining();

        let e = &mut self.episode;
        e.attempts += 1;
        e.successes += success as u32;
        e.collisions += collision as u32;
        e.unchanged_streak = if scene_changed { 0 } else { e.unchanged_streak + 1 };
        let rules = self.config.rules;
        e.status = if remaining == 0 {
            EpisodeStatus::Cleared
        } else if e.attempts >= rules.max_attempts {
            EpisodeStatus::AttemptLimit
        } else if e.unchanged_streak >= rules.stuck_after {
            EpisodeStatus::Stuck
        } else {
            EpisodeStatus::Running
        };
        let (t1, steps1) = {
            let w = self.cell.lock();
            (w.time(), w.steps)
        };
        Ok(SimAttempt {
            record: GraspAttemptRecord {
                attempt: e.attempts,
                command,
                success,
                collision,
                scene_changed: Some(scene_changed),
                source: OutcomeSource::GroundTruth,
                report,
            },
            carried,
            lost,
            first_descent_contact: first_contact,
            collision_contact,
            touched,
            objects_remaining: remaining,
            episode: e.status,
            sim_time_s: t1 - start.sim_time_s,
            wall_time_s: start.wall.elapsed().as_secs_f64(),
            physics_steps: steps1 - start.physics_steps,
        })
    }

    /// After a fault: clear a protective stop and bring the arm home by its own motion; if
    /// even that fails (e.g. wedged against an object), put it home directly — a sim-only
    /// recovery so training continues (the real cell would wait for an operator).
    fn recover_home(&mut self) -> SimResult<()> {
        let mut arm = self.cell.arm();
        let home = self.config.primitive.home;
        let state = arm.state()?;
        let far = (0..6).any(|j| (state.joints[j] - home[j]).abs() > 0.01);
        if state.protective_stop.is_none() && !far {
            return Ok(());
        }
        arm.clear_protective_stop()?;
        let mut up = state.base_from_tcp;
        up.translation.z = (up.translation.z + 0.1).max(self.config.primitive.lift_z_m);
        let transit = MoveOptions::new(self.config.primitive.transit);
        let (kin, tcp_from_flange) = {
            let w = self.cell.lock();
            (w.kin, w.tcp_from_flange)
        };
        let moved = kin
            .ik_nearest(&(up * tcp_from_flange), &state.joints)
            .map_err(ArmError::Unreachable)
            .and_then(|q| arm.move_linear(&q, &MoveOptions::new(self.config.primitive.fine)))
            .and_then(|_| arm.move_joints(&home, &transit));
        if let Err(e) = moved {
            tracing::warn!(error = %e, "arm could not move home after a fault; placing it home");
            arm.clear_protective_stop()?;
            self.cell.teleport_arm(&home)?;
        }
        let mut gripper = self.cell.gripper();
        use hpsg_hal::devices::Gripper as _;
        gripper.open(1.0, 0.5)?;
        Ok(())
    }
}
