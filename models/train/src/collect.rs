//! `hpsg-train collect`: the preference dataset's states (paper section III-C.1, Fig. 2).
//!
//! The pre-trained policy is rolled out in the twin with the full-arm primitive, episode
//! after episode, so every object density is covered. At every state:
//!
//! 1. observe (the same render → frame contract → heightmap path as training);
//! 2. the policy's 8 Q maps in ONNX Runtime; the argmax and the 3 best actions that are
//!    distinct from every earlier one by the paper's exploration rule (10 px in x or y, or
//!    45 degrees of yaw) — [`hpsg_models::select::candidates`], as the cell's exploration;
//! 3. snapshot the scene; for each candidate, restored to the snapshot: the ground truth
//!    under the grasp ([`hpsg_sim::inspect`]), the planner (a refused action is not
//!    executed: it changes nothing and succeeds at nothing), the attempt filmed from the
//!    front ([`FrontCamera::close_up`]), then the heightmap after;
//! 4. the exploratory candidates run first and **the argmax last**, so the episode goes on
//!    from the argmax's outcome, as the policy itself would have gone on;
//! 5. the pictures are written into the state's folder, then the state and its four
//!    candidates are committed in one transaction.
//!
//! **Resume.** Episodes are seeded by `(seed, episode)`, candidates are deterministic, and
//! MuJoCo replays bit for bit on one machine. A resumed run re-runs the last episode that
//! has states, fast-forwarding through its committed states by executing only their argmax
//! from a restored snapshot (the same physics as the original run's last execution), and
//! collects from the first missing state. A killed run loses at most the state it was on.

use std::fs;
use std::path::{Path, PathBuf};
use std::time::Instant;

use hpsg_calib::grasp::{GraspAction, grasp_target, plan_action};
use hpsg_calib::heightmap::Heightmap;
use hpsg_hal::frame_png::{write_color_png, write_depth_png};
use hpsg_hal::grasp::GraspCommand;
use hpsg_models::contract::ModelKind;
use hpsg_models::overlay::{OverlayStyle, encode_png, render_grasps};
use hpsg_models::pipeline::Pipeline;
use hpsg_models::runtime::RuntimeConfig;
use hpsg_models::select::{ExplorationRule, ScoredAction, candidates};
use hpsg_prefs::pictures::{HEIGHT_UNIT_M, Picture};
use hpsg_prefs::store::CollectionSpec;
use hpsg_prefs::{
    CANDIDATES, Candidate, CandidateKind, CollectionId, Displacement, GraspGeometry, NewState, ObjectFate, Outcome,
    PrefStore,
};
use hpsg_sim::env::film::{DEFAULT_FILM_PHASES, FrontFilm};
use hpsg_sim::env::{AttemptExecution, EnvConfig};
use hpsg_sim::scene::FrontCamera;
use hpsg_sim::{HOME_JOINTS, ObjectState};
use nalgebra::{Quaternion, UnitQuaternion};
use sha2::{Digest, Sha256};

use crate::env::{EpisodeRules, GraspEnv};
use crate::error::TrainError;
use crate::run::mix;
use crate::sim_env::SimGraspEnv;

/// Order the candidates run in: the argmax last, so the episode continues from it.
const RUN_ORDER: [usize; CANDIDATES] = [1, 2, 3, 0];

/// What to collect.
#[derive(Debug, Clone, PartialEq)]
pub struct CollectConfig {
    pub model: PathBuf,
    pub scenario: String,
    pub calibration: PathBuf,
    /// How much: a number of states, or a range of episodes (a shard).
    pub target: CollectTarget,
    pub db: PathBuf,
    pub seed: u64,
    pub rules: EpisodeRules,
}

/// How much a run collects. Committed states count: a resumed run adds the rest.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CollectTarget {
    /// Episodes 0, 1, ... until the collection holds this many states (the last episode
    /// may stop part-way).
    States(u64),
    /// Every state of the episodes `first..first + count`, each played to its end: one
    /// shard of a collection spread over machines (`hpsg-ray collect`); the shards'
    /// databases are merged by state key (`hpsg-train prefs merge`).
    Episodes { first: u32, count: u32 },
}

impl CollectTarget {
    /// The episodes this target may touch.
    fn episodes(self) -> std::ops::Range<u32> {
        match self {
            CollectTarget::States(_) => 0..u32::MAX,
            CollectTarget::Episodes { first, count } => first..first.saturating_add(count),
        }
    }

    /// Whether a run with `states` committed, about to play `episode`, is done.
    fn reached(self, states: u64, episode: u32) -> bool {
        match self {
            CollectTarget::States(n) => states >= n,
            CollectTarget::Episodes { .. } => episode >= self.episodes().end,
        }
    }

    /// Progress in the target's unit: `(done, total)`.
    fn progress(self, states: u64, episode: u32) -> (u64, u64) {
        match self {
            CollectTarget::States(n) => (states, n),
            CollectTarget::Episodes { first, count } => (u64::from(episode.saturating_sub(first)), u64::from(count)),
        }
    }
}

/// What a collection run did.
#[derive(Debug, Clone, PartialEq)]
pub struct CollectSummary {
    pub collection: CollectionId,
    pub states_before: u64,
    pub states_after: u64,
    /// Episodes started by this run (a resumed episode included).
    pub episodes: u32,
    /// Committed states this run replayed to get back to where the last run stopped.
    pub fast_forwarded: u64,
    pub wall_s: f64,
}

/// Called after each committed state and each finished episode: `(done, total)` in the
/// target's unit (states, or episodes of the range).
pub type Progress<'a> = &'a mut dyn FnMut(u64, u64);

/// Collects (see the module docs).
pub fn collect(cfg: &CollectConfig, progress: Progress<'_>) -> Result<CollectSummary, TrainError> {
    let t0 = Instant::now();
    let model_bytes =
        fs::read(&cfg.model).map_err(|e| TrainError::Config(format!("model {}: {e}", cfg.model.display())))?;
    let spec = CollectionSpec {
        model: cfg.model.file_name().map_or_else(|| cfg.model.display().to_string(), |n| n.to_string_lossy().into()),
        model_sha256: format!("{:x}", Sha256::digest(&model_bytes)),
        scenario: cfg.scenario.clone(),
        seed: cfg.seed,
    };
    let mut pipeline = Pipeline::load(&cfg.model, ModelKind::Policy, &RuntimeConfig::default())
        .map_err(|e| TrainError::Config(format!("model {}: {e}", cfg.model.display())))?;
    let mut store = PrefStore::create(&cfg.db).map_err(prefs_err)?;
    let collection = store.collection(&spec).map_err(prefs_err)?;
    let scenario = cfg.scenario.parse().map_err(|e| TrainError::Config(format!("scenario '{}': {e}", cfg.scenario)))?;
    let mut env_config =
        EnvConfig { scenario, rules: cfg.rules, execution: AttemptExecution::Full, ..EnvConfig::default() };
    env_config.cell.scene.front_camera = FrontCamera::close_up();
    let mut env = SimGraspEnv::with_config(&cfg.calibration, env_config)?;
    let size = env.heightmap_size();
    pipeline
        .set_workspace_mask(&vec![true; size * size])
        .map_err(|e| TrainError::Config(format!("model {}: {e}", cfg.model.display())))?;

    let states_before = store.collection_states(collection).map_err(prefs_err)?;
    let mut states = states_before;
    let range = cfg.target.episodes();
    let mut episode = store.last_episode(collection, range.clone()).map_err(prefs_err)?.unwrap_or(range.start);
    let (mut episodes, mut fast_forwarded) = (0u32, 0u64);
    let mut before = Heightmap::new(size);
    let mut after = Heightmap::new(size);
    let mut scored: Vec<ScoredAction> = Vec::with_capacity(CANDIDATES);
    let rule = ExplorationRule::default();
    'episodes: while !cfg.target.reached(states, episode) {
        env.reset(episode_seed(cfg.seed, episode))?;
        episodes += 1;
        let mut step = 0u32;
        let mut over = false;
        // After a collected state the argmax ran last, so `after` already holds the next
        // state's observation; a fast-forwarded state rendered nothing after its grasp.
        let mut next_observed = false;
        while !over {
            if matches!(cfg.target, CollectTarget::States(n) if states >= n) {
                break 'episodes;
            }
            if next_observed {
                std::mem::swap(&mut before, &mut after);
            } else {
                env.observe(&mut before)?;
            }
            let q = pipeline.infer(&before).map_err(|e| TrainError::Env(format!("policy: {e}")))?;
            scored.clear();
            if candidates(q.view(), CANDIDATES, &rule, &mut scored) < CANDIDATES {
                return Err(TrainError::Env(format!("fewer than {CANDIDATES} distinct actions on the Q maps")));
            }
            let chosen: [ScoredAction; CANDIDATES] = std::array::from_fn(|i| scored[i]);
            let snapshot = env.sim().snapshot();
            if store.has_state(collection, episode, step).map_err(prefs_err)? {
                env.sim().restore(&snapshot).map_err(sim_err("restoring the state"))?;
                let changed = execute_plain(&mut env, &before, chosen[0].action)?;
                over = env.count_attempt(changed);
                fast_forwarded += 1;
                next_observed = false;
            } else {
                let dir = store.state_dir(collection, episode, step);
                if dir.exists() {
                    fs::remove_dir_all(&dir).map_err(io_err(&dir))?;
                }
                fs::create_dir_all(&dir).map_err(io_err(&dir))?;
                write_heightmap(&dir, &before)?;
                let objects_in_scene = env.sim().objects_remaining() as u32;
                let mut done: [Option<Candidate>; CANDIDATES] = Default::default();
                for i in RUN_ORDER {
                    env.sim().restore(&snapshot).map_err(sim_err("restoring the state"))?;
                    let others: Vec<GraspAction> =
                        (0..CANDIDATES).filter(|&k| k != i).map(|k| chosen[k].action).collect();
                    let pictures = CandidatePictures { dir: &dir, index: i, others: &others };
                    done[i] = Some(run_candidate(&mut env, &before, &mut after, chosen[i], i == 0, &pictures)?);
                }
                let candidates = done.map(|c| c.unwrap_or_else(|| unreachable!("every index is in RUN_ORDER")));
                // The episode goes on from the argmax, which ran last.
                over = env.count_attempt(candidates[0].outcome.scene_changed);
                let state = NewState {
                    collection,
                    episode,
                    step,
                    episode_seed: episode_seed(cfg.seed, episode),
                    objects_in_scene,
                    candidates,
                };
                store.insert_state(&state).map_err(prefs_err)?;
                states += 1;
                next_observed = true;
                let (done, total) = cfg.target.progress(states, episode);
                progress(done, total);
            }
            step += 1;
        }
        episode += 1;
        let (done, total) = cfg.target.progress(states, episode);
        progress(done, total);
    }
    Ok(CollectSummary {
        collection,
        states_before,
        states_after: states,
        episodes,
        fast_forwarded,
        wall_s: t0.elapsed().as_secs_f64(),
    })
}

/// The seed episode `episode` of a collection seeded `seed` resets with.
pub fn episode_seed(seed: u64, episode: u32) -> u64 {
    mix(seed, u64::from(episode), 0x0C01_1EC7)
}

/// Where one candidate's pictures go, and the other candidates drawn beside it.
struct CandidatePictures<'a> {
    dir: &'a Path,
    index: usize,
    others: &'a [GraspAction],
}

impl CandidatePictures<'_> {
    fn path(&self, picture: fn(usize) -> Picture) -> PathBuf {
        let name = picture(self.index).file_name().unwrap_or_else(|| unreachable!("candidate index < 4"));
        self.dir.join(name)
    }
}

/// One candidate from the restored state (see the module docs, step 3).
fn run_candidate(
    env: &mut SimGraspEnv,
    before: &Heightmap,
    after: &mut Heightmap,
    scored: ScoredAction,
    is_argmax: bool,
    pictures: &CandidatePictures<'_>,
) -> Result<Candidate, TrainError> {
    let action = scored.action;
    let aimed = aimed_pose(env, before, action);
    let site = env.sim().grasp_site(aimed.x, aimed.y, aimed.yaw);
    let drawn = render_grasps(before, &action, pictures.others, &OverlayStyle::default())
        .and_then(|img| encode_png(&img))
        .map_err(|e| TrainError::Env(format!("drawing the grasp: {e}")))?;
    let path = pictures.path(Picture::Before);
    fs::write(&path, drawn).map_err(io_err(&path))?;

    let objects_before = env.sim().cell().objects();
    let planned = plan_action(env.calibration(), before, action, &HOME_JOINTS, env.primitive());
    let mut film = FrontFilm::new(&DEFAULT_FILM_PHASES);
    let (pose, outcome) = match planned {
        Ok(plan) => {
            let guard = *env.guard();
            let attempt =
                env.sim().execute_grasp_filmed(&plan, &guard, &mut film).map_err(sim_err("executing the grasp"))?;
            let objects_after = env.sim().cell().objects();
            let displacements = displacements(&objects_before, &objects_after, &attempt.carried, &attempt.lost);
            let r = &attempt.record;
            let outcome = Outcome {
                success: r.success,
                descent_collision: r.collision,
                scene_changed: r.scene_changed.unwrap_or(false),
                touched: attempt.touched.clone(),
                displacements,
            };
            (plan.grasp, outcome)
        }
        Err(e) => {
            tracing::debug!(?action, "candidate refused by the planner, not executed: {e}");
            let displacements = displacements(&objects_before, &objects_before, &[], &[]);
            let outcome = Outcome {
                success: false,
                descent_collision: false,
                scene_changed: false,
                touched: None,
                displacements,
            };
            (aimed, outcome)
        }
    };
    if film.frames.is_empty() {
        // Not executed, or ended before the descent: the scene as it stands.
        let (width, height, rgb) = env.sim().front_view().map_err(sim_err("rendering the front view"))?;
        film.frames.push(hpsg_sim::env::film::FilmFrame { phase: DEFAULT_FILM_PHASES[0], width, height, rgb });
    }
    if let Some(e) = &film.error {
        tracing::warn!("front view: {e}");
    }
    if let Some((w, h, rgb)) = film.strip() {
        let (w2, h2, small) = half_size(w, h, &rgb);
        let path = pictures.path(Picture::Front);
        write_color_png(&path, w2, h2, &small).map_err(|e| TrainError::Env(format!("{}: {e}", path.display())))?;
    }
    env.observe(after)?;
    let path = pictures.path(Picture::After);
    let s = after.size as u32;
    write_color_png(&path, s, s, &after.color).map_err(|e| TrainError::Env(format!("{}: {e}", path.display())))?;

    Ok(Candidate {
        kind: if is_argmax { CandidateKind::Argmax } else { CandidateKind::Explore },
        action,
        pose,
        q_value: scored.q,
        outcome,
        geometry: GraspGeometry {
            target_object: site.target,
            surface_slope_rad: site.surface_slope_rad,
            axis_angle_rad: site.axis_angle_rad,
            com_distance_m: site.com_distance_m,
        },
    })
}

/// The pose an action aims at: the planner's target, or for a cell without depth the cell
/// centre on the table at the bin's yaw.
fn aimed_pose(env: &SimGraspEnv, before: &Heightmap, action: GraspAction) -> GraspCommand {
    if let Ok(t) = grasp_target(env.calibration(), before, action) {
        return t.pose;
    }
    let (x, y) = env.calibration().workspace().cell_center(action.row, action.col).unwrap_or((0.0, 0.0));
    GraspCommand { x, y, z: 0.0, yaw: hpsg_models::rotation::yaw_rad(action.rotation) }
}

/// The argmax only, from the restored state (fast-forward on resume); whether the scene
/// changed. A refused argmax is not executed, as when it was collected.
fn execute_plain(env: &mut SimGraspEnv, before: &Heightmap, action: GraspAction) -> Result<bool, TrainError> {
    let Ok(plan) = plan_action(env.calibration(), before, action, &HOME_JOINTS, env.primitive()) else {
        return Ok(false);
    };
    let guard = *env.guard();
    let attempt = env.sim().execute_grasp(&plan, &guard).map_err(sim_err("executing the grasp"))?;
    Ok(attempt.record.scene_changed.unwrap_or(false))
}

/// How every object that was in the scene moved (see [`Displacement`]).
pub fn displacements(
    before: &[ObjectState],
    after: &[ObjectState],
    carried: &[String],
    lost: &[String],
) -> Vec<Displacement> {
    before
        .iter()
        .filter(|b| b.in_scene)
        .map(|b| {
            let fate = if carried.contains(&b.name) {
                ObjectFate::Carried
            } else if lost.contains(&b.name) {
                ObjectFate::Lost
            } else {
                ObjectFate::Stayed
            };
            let a = after.iter().find(|a| a.name == b.name).filter(|_| fate == ObjectFate::Stayed);
            let (moved_m, rotated_rad) = a.map_or((0.0, 0.0), |a| {
                let d = (0..3).map(|k| (a.position[k] - b.position[k]).powi(2)).sum::<f64>().sqrt();
                let q = |s: &ObjectState| {
                    UnitQuaternion::from_quaternion(Quaternion::new(s.quat[0], s.quat[1], s.quat[2], s.quat[3]))
                };
                (d, q(a).angle_to(&q(b)))
            });
            Displacement { object: b.name.clone(), moved_m, rotated_rad, fate }
        })
        .collect()
}

/// Writes the state's network input: colour PNG and 16-bit height PNG.
fn write_heightmap(dir: &Path, hm: &Heightmap) -> Result<(), TrainError> {
    let s = hm.size as u32;
    let name = |p: Picture| dir.join(p.file_name().unwrap_or_default());
    let color = name(Picture::HeightmapColor);
    write_color_png(&color, s, s, &hm.color).map_err(|e| TrainError::Env(format!("{}: {e}", color.display())))?;
    let height: Vec<u16> =
        hm.height.iter().map(|&h| (f64::from(h) / HEIGHT_UNIT_M).round().clamp(0.0, 65535.0) as u16).collect();
    let path = name(Picture::HeightmapDepth);
    write_depth_png(&path, s, s, &height).map_err(|e| TrainError::Env(format!("{}: {e}", path.display())))
}

/// A 2 x 2 box-filtered half-size copy of an RGB image.
fn half_size(w: u32, h: u32, rgb: &[u8]) -> (u32, u32, Vec<u8>) {
    let (w2, h2) = ((w / 2) as usize, (h / 2) as usize);
    let w = w as usize;
    let mut out = vec![0u8; w2 * h2 * 3];
    for y in 0..h2 {
        for x in 0..w2 {
            for c in 0..3 {
                let at = |dx: usize, dy: usize| u16::from(rgb[((2 * y + dy) * w + 2 * x + dx) * 3 + c]);
                out[(y * w2 + x) * 3 + c] = ((at(0, 0) + at(1, 0) + at(0, 1) + at(1, 1) + 2) / 4) as u8;
            }
        }
    }
    (w2 as u32, h2 as u32, out)
}

fn prefs_err(e: hpsg_prefs::PrefError) -> TrainError {
    TrainError::Env(format!("preference store: {e}"))
}

fn sim_err(what: &'static str) -> impl Fn(hpsg_sim::SimError) -> TrainError {
    move |e| TrainError::Env(format!("{what}: {e}"))
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> TrainError + '_ {
    move |e| TrainError::Env(format!("{}: {e}", path.display()))
}
