//! [`SimCell`]: the simulated cell, and its device handles [`SimArm`] and [`SimGripper`]
//! that implement `hpsg_hal::devices::{Arm, Gripper}`.
//!
//! # Sharing one world
//!
//! The arm, the gripper and the camera are separate devices on the real cell but one
//! physics world in the twin. The world lives behind an `Arc<Mutex<_>>`; [`SimCell`] and
//! every handle are cheap clones of that `Arc`. A blocking motion steps the world in
//! chunks of [`CHUNK_STEPS`] (20 ms of simulated time), releasing the lock between chunks
//! so a camera thread can copy the state and render while the arm moves.
//!
//! # Time
//!
//! The device clock is simulated time. With [`Pacing::AsFastAsPossible`] (training,
//! tests) motions run as fast as the CPU allows (~20-40x real time); with
//! [`Pacing::RealTime`] each chunk waits for the wall clock, so a controller process
//! under test sees real-cell timing (hardware-in-the-loop).
//!
//! # Arm control
//!
//! Motions are ramped set-points ([`crate::motion::Trapezoid`]) for the joint position
//! servos, updated every physics step (500 Hz, like RTDE). A `movej`-style move
//! interpolates joints; a `movel`-style move interpolates the TCP pose and solves the
//! closed-form IK of `hpsg_hal::kinematics` (the `sim` DH set) at every step, taking the
//! solution nearest the previous set-point. The external force on the robot (net contact
//! force from anything that is not the robot) drives the contact guard and the
//! protective stop at [`CellConfig::protective_stop_force_n`] (the UR5e's 150 N default).

use crate::error::{SimError, SimResult};
use crate::motion::{Trapezoid, slowest};
use crate::objects::ObjectSpec;
use crate::scene::SceneConfig;
pub use crate::world::{FingerContact, FingerSide, FingerTruth};
use crate::world::{World, WorldState};
use hpsg_hal::devices::{
    ActivationStatus, Arm, ArmError, ArmState, Gripper, GripperCommand, GripperError, GripperFault, GripperStatus,
    MoveEnd, MoveOptions, MoveReport, ObjectDetection, ProtectiveStop, ProtectiveStopCause,
};
use hpsg_hal::geometry::{Pose, top_down};
use hpsg_hal::kinematics::Joints;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use std::ops::ControlFlow;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

/// Physics steps per lock hold (20 ms of simulated time).
pub const CHUNK_STEPS: usize = 10;

/// How simulated time relates to wall-clock time.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case", tag = "mode")]
pub enum Pacing {
    /// As fast as the CPU allows.
    #[default]
    AsFastAsPossible,
    /// Simulated time runs at `factor` x wall-clock (1.0 = real time).
    RealTime { factor: f64 },
}

/// Configuration of the cell.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CellConfig {
    pub scene: SceneConfig,
    /// Home joints: TCP high above the drop-off side, arm out of the top camera's view.
    pub home: Joints,
    pub pacing: Pacing,
    /// External force that latches a protective stop (N).
    pub protective_stop_force_n: f64,
    /// Longest allowed settling after a trajectory (s).
    pub settle_timeout_s: f64,
    /// Longest allowed motion (s of device time); longer plans are refused.
    pub max_motion_s: f64,
}

/// Home joints: TCP at (0.30, -0.40, 0.40) m pointing down, elbow up (see
/// [`CellConfig::home`]); found with hal's IK and checked out of view by a test.
pub const HOME_JOINTS: Joints = [-0.6560, -1.5557, -1.4450, -1.7117, std::f64::consts::FRAC_PI_2, 2.4856];

impl Default for CellConfig {
    fn default() -> Self {
        Self {
            scene: SceneConfig::default(),
            home: HOME_JOINTS,
            pacing: Pacing::AsFastAsPossible,
            protective_stop_force_n: 150.0,
            settle_timeout_s: 0.5,
            max_motion_s: 30.0,
        }
    }
}

impl CellConfig {
    fn validate(&self) -> SimResult<()> {
        if self.home.iter().any(|v| !v.is_finite()) {
            return Err(SimError::InvalidConfig("home joints must be finite".into()));
        }
        hpsg_hal::kinematics::UrParams::sim()
            .limits
            .check(&self.home)
            .map_err(|e| SimError::InvalidConfig(format!("home joints: {e}")))?;
        if let Pacing::RealTime { factor } = self.pacing
            && !(factor.is_finite() && factor > 0.0)
        {
            return Err(SimError::InvalidConfig(format!("pacing factor {factor} must be > 0")));
        }
        for (what, v) in [
            ("protective_stop_force_n", self.protective_stop_force_n),
            ("settle_timeout_s", self.settle_timeout_s),
            ("max_motion_s", self.max_motion_s),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(SimError::InvalidConfig(format!("{what} = {v} must be > 0")));
            }
        }
        Ok(())
    }
}

pub(crate) struct Shared {
    pub world: Mutex<World>,
    pub config: CellConfig,
    /// Set by [`Arm::stop`] from any handle; a running motion halts at its next step.
    pub halt: AtomicBool,
}

/// An object's state in the scene.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObjectState {
    pub name: String,
    /// Position (m) and orientation (w, x, y, z) in the base frame.
    pub position: [f64; 3],
    pub quat: [f64; 4],
    /// False once removed (dropped off, or fell out of the workspace).
    pub in_scene: bool,
}

/// A saved state of the whole cell: physics (MuJoCo's full integration state: time, qpos,
/// qvel, actuator state, warm start, controls, mocap, ...) plus the twin's own controller
/// state (servo set-points, the gripper's state machine, which objects are parked). Restoring
/// it and running the same commands reproduces the same outcome bit for bit.
#[derive(Debug, Clone, PartialEq)]
pub struct Snapshot {
    pub(crate) state: WorldState,
}

impl Snapshot {
    /// Simulated time when it was taken (s).
    pub fn time_s(&self) -> f64 {
        self.state.physics.first().copied().unwrap_or(0.0)
    }
}

/// The simulated cell (cheap to clone: a handle to one shared world).
#[derive(Clone)]
pub struct SimCell {
    pub(crate) shared: Arc<Shared>,
}

impl std::fmt::Debug for SimCell {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SimCell").field("config", &self.shared.config).finish_non_exhaustive()
    }
}

impl SimCell {
    /// Build the scene (no objects yet), arm at home, gripper activated and open.
    pub fn new(config: CellConfig) -> SimResult<Self> {
        config.validate()?;
        let mut world = World::new(&config.scene, Vec::new(), &config.home, 1)?;
        world.gripper_ready_open();
        Ok(Self { shared: Arc::new(Shared { world: Mutex::new(world), config, halt: AtomicBool::new(false) }) })
    }

    /// The configuration.
    pub fn config(&self) -> &CellConfig {
        &self.shared.config
    }

    /// Lock the world. A panic while holding the lock cannot leave MuJoCo's data
    /// half-written in a way that matters more than a dropped step, so a poisoned lock is
    /// taken over rather than propagated as a panic.
    pub(crate) fn lock(&self) -> MutexGuard<'_, World> {
        self.shared.world.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Rebuild the model with `objects` (all parked), arm at home, gripper open. Old
    /// snapshots become invalid.
    pub fn load_objects(&self, objects: Vec<ObjectSpec>) -> SimResult<()> {
        let mut w = self.lock();
        let generation = w.generation + 1;
        let mut fresh = World::new(&self.shared.config.scene, objects, &self.shared.config.home, generation)?;
        fresh.gripper_ready_open();
        *w = fresh;
        Ok(())
    }

    /// The arm device.
    pub fn arm(&self) -> SimArm {
        SimArm { cell: self.clone() }
    }

    /// The gripper device.
    pub fn gripper(&self) -> SimGripper {
        SimGripper { cell: self.clone() }
    }

    /// Fault injection (hardware-in-the-loop tests): latch a protective stop now, as the
    /// UR controller does on an external stop request or a safety-limit violation. The
    /// arm holds its joints and refuses motions until the stop is cleared.
    pub fn inject_protective_stop(&self, code: i32) -> ProtectiveStop {
        self.lock().protective_stop(ProtectiveStopCause::Other { code })
    }

    /// Fault injection: the gripper reports `fault` (e.g. 0x0E over-current), holds its
    /// fingers and refuses actions until re-activated.
    pub fn inject_gripper_fault(&self, fault: GripperFault) {
        let mut w = self.lock();
        let (q, _) = w.finger();
        w.gripper.target = q;
        w.gripper.setpoint = q;
        w.gripper.object = ObjectDetection::AtPosition;
        w.gripper.fault = fault;
    }

    /// Save the full state.
    pub fn snapshot(&self) -> Snapshot {
        Snapshot { state: self.lock().save() }
    }

    /// Restore a state saved from this scene (same generation).
    pub fn restore(&self, snapshot: &Snapshot) -> SimResult<()> {
        self.lock().restore(&snapshot.state)
    }

    /// Simulated time (s).
    pub fn time_s(&self) -> f64 {
        self.lock().time()
    }

    /// Advance physics by `n` steps with the controllers holding their set-points.
    pub fn step(&self, n: usize) {
        let dt = self.lock().dt;
        let _ = self.run_chunks::<()>(n as f64 * dt + 1.0, |w, done| {
            w.step();
            if *done + 1 >= n {
                return ControlFlow::Break(());
            }
            *done += 1;
            ControlFlow::Continue(())
        });
    }

    /// Every object's state.
    pub fn objects(&self) -> Vec<ObjectState> {
        let w = self.lock();
        (0..w.objects.len())
            .map(|i| {
                let (position, quat) = w.object_pose(i);
                ObjectState { name: w.objects[i].name.clone(), position, quat, in_scene: !w.parked[i] }
            })
            .collect()
    }

    /// The objects' specs (geometry, colour).
    pub fn object_specs(&self) -> Vec<ObjectSpec> {
        self.lock().objects.clone()
    }

    /// Place object `index` at rest at `position` with orientation `quat` (w, x, y, z).
    pub fn place_object(&self, index: usize, position: [f64; 3], quat: [f64; 4]) -> SimResult<()> {
        let mut w = self.lock();
        if index >= w.objects.len() {
            return Err(SimError::InvalidConfig(format!(
                "object {index} does not exist ({} objects)",
                w.objects.len()
            )));
        }
        let n: f64 = quat.iter().map(|v| v * v).sum::<f64>().sqrt();
        if position.iter().chain(&quat).any(|v| !v.is_finite()) || n < 1e-9 {
            return Err(SimError::InvalidConfig(format!(
                "object pose {position:?} {quat:?} is not finite/normalisable"
            )));
        }
        w.place_object(index, position, quat.map(|v| v / n));
        w.data.forward();
        Ok(())
    }

    /// Remove object `index` from the scene.
    pub fn remove_object(&self, index: usize) -> SimResult<()> {
        let mut w = self.lock();
        if index >= w.objects.len() {
            return Err(SimError::InvalidConfig(format!("object {index} does not exist")));
        }
        w.park_object(index);
        w.data.forward();
        Ok(())
    }

    /// Put the arm at `q` at rest, instantly (scene set-up; never within an attempt).
    pub fn teleport_arm(&self, q: &Joints) -> SimResult<()> {
        hpsg_hal::kinematics::UrParams::sim()
            .limits
            .check(q)
            .map_err(|e| SimError::InvalidConfig(format!("teleport target: {e}")))?;
        self.lock().teleport_arm(q);
        Ok(())
    }

    /// Number of physics steps taken since the scene was built.
    pub fn steps(&self) -> u64 {
        self.lock().steps
    }

    /// Run `tick` (which must call `World::step` itself) until it breaks, in locked chunks,
    /// pacing against the wall clock if configured. `None` after `timeout_s` of device time.
    pub(crate) fn run_chunks<R>(
        &self,
        timeout_s: f64,
        mut tick: impl FnMut(&mut World, &mut usize) -> ControlFlow<R>,
    ) -> Option<R> {
        let wall0 = Instant::now();
        let (t0, dt) = {
            let w = self.lock();
            (w.time(), w.dt)
        };
        let mut counter = 0usize;
        loop {
            let sim_elapsed = {
                let mut w = self.lock();
                for _ in 0..CHUNK_STEPS {
                    if let ControlFlow::Break(r) = tick(&mut w, &mut counter) {
                        return Some(r);
                    }
                }
                w.time() - t0
            };
            if sim_elapsed > timeout_s + dt {
                return None;
            }
            if let Pacing::RealTime { factor } = self.shared.config.pacing {
                let due = Duration::from_secs_f64(sim_elapsed / factor);
                if let Some(wait) = due.checked_sub(wall0.elapsed()) {
                    std::thread::sleep(wait);
                }
            }
        }
    }
}

/// A motion plan: set-point and set-point velocity at time `t` from its start.
enum Plan {
    Joint { q0: Joints, q1: Joints, profile: Trapezoid },
    Linear { p0: Pose, p1: Pose, q1: Joints, profile: Trapezoid, last_q: Joints, tcp_from_flange: Pose },
}

/// Largest joint change (rad) in one 2 ms physics step of a linear move: only an IK branch
/// change does more (25 rad/s).
const MAX_STEP_JUMP_RAD: f64 = 0.05;

impl Plan {
    fn duration(&self) -> f64 {
        match self {
            Plan::Joint { profile, .. } | Plan::Linear { profile, .. } => profile.duration(),
        }
    }

    fn target_joints(&self) -> Joints {
        match self {
            Plan::Joint { q1, .. } | Plan::Linear { q1, .. } => *q1,
        }
    }

    fn sample(&mut self, w: &World, t: f64, dt: f64) -> Result<(Joints, Joints), ArmError> {
        match self {
            Plan::Joint { q0, q1, profile } => {
                let (s, ds) = profile.progress(t);
                Ok((
                    std::array::from_fn(|j| q0[j] + s * (q1[j] - q0[j])),
                    std::array::from_fn(|j| ds * (q1[j] - q0[j])),
                ))
            }
            Plan::Linear { p0, p1, q1, profile, last_q, tcp_from_flange } => {
                let (s, _) = profile.progress(t);
                if s >= 1.0 {
                    // The end of the line: the commanded joints themselves, if the walk
                    // arrived on their IK branch.
                    let (joint, off) = (0..6)
                        .map(|j| (j, (q1[j] - last_q[j]).abs()))
                        .fold((0, 0.0), |a, b| if b.1 > a.1 { b } else { a });
                    if off > MAX_STEP_JUMP_RAD {
                        return Err(ArmError::PathDiscontinuity { joint, jump_rad: off });
                    }
                    let qd = std::array::from_fn(|j| (q1[j] - last_q[j]) / dt);
                    *last_q = *q1;
                    return Ok((*q1, qd));
                }
                let pos = p0.translation.vector.lerp(&p1.translation.vector, s);
                let rot = p0.rotation.slerp(&p1.rotation, s);
                let tcp = Pose::from_parts(pos.into(), rot);
                let q = w.kin.ik_nearest(&(tcp * *tcp_from_flange), last_q).map_err(ArmError::Unreachable)?;
                for j in 0..6 {
                    let jump = (q[j] - last_q[j]).abs();
                    if jump > MAX_STEP_JUMP_RAD {
                        return Err(ArmError::PathDiscontinuity { joint: j, jump_rad: jump });
                    }
                }
                let qd = std::array::from_fn(|j| (q[j] - last_q[j]) / dt);
                *last_q = q;
                Ok((q, qd))
            }
        }
    }
}

/// The simulated UR5e.
#[derive(Clone)]
pub struct SimArm {
    cell: SimCell,
}

impl std::fmt::Debug for SimArm {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("SimArm")
    }
}

fn check_pose(p: &Pose) -> Result<(), ArmError> {
    let ok = p.translation.vector.iter().chain(p.rotation.coords.iter()).all(|v| v.is_finite());
    if ok { Ok(()) } else { Err(ArmError::NotFinite { what: "TCP target pose" }) }
}

impl SimArm {
    fn execute(&mut self, mut plan: Plan, options: &MoveOptions) -> Result<MoveReport, ArmError> {
        let cfg = &self.cell.shared.config;
        let duration = plan.duration();
        if duration > cfg.max_motion_s {
            return Err(ArmError::Timeout { timeout_s: cfg.max_motion_s });
        }
        let protective = cfg.protective_stop_force_n;
        let settle_timeout = cfg.settle_timeout_s;
        let (t0, dt) = {
            let w = self.cell.lock();
            (w.time(), w.dt)
        };
        let mut max_force = 0.0f64;
        let mut settle_start: Option<f64> = None;
        let guard = options.stop_on_contact_n;
        self.cell.shared.halt.store(false, Ordering::SeqCst);
        let halt = &self.cell.shared.halt;
        let outcome = self.cell.run_chunks(duration + settle_timeout + 1.0, |w, _| {
            if halt.load(Ordering::SeqCst) {
                // stop(): decelerate to standstill where the arm is (the servo's own ramp).
                let q = w.joints();
                w.arm.setpoint = q;
                w.arm.setpoint_vel = [0.0; 6];
                return ControlFlow::Break(Err(ArmError::Halted));
            }
            let t = w.time() - t0 + dt; // set-point for the end of this step
            if t <= duration + dt {
                match plan.sample(w, t.min(duration), dt) {
                    Ok((q, qd)) => {
                        if !w.kin.limits.contains(&q) {
                            let j = (0..6).find(|&j| !(q[j] >= w.kin.limits.lower[j] && q[j] <= w.kin.limits.upper[j]));
                            let j = j.unwrap_or(0);
                            let stop = w.protective_stop(ProtectiveStopCause::JointLimit { joint: j, value_rad: q[j] });
                            return ControlFlow::Break(Err(ArmError::ProtectiveStop(stop)));
                        }
                        w.arm.setpoint = q;
                        w.arm.setpoint_vel = if t >= duration { [0.0; 6] } else { qd };
                    }
                    Err(e) => {
                        // Hold where the path became impossible.
                        let q = w.joints();
                        w.arm.setpoint = q;
                        w.arm.setpoint_vel = [0.0; 6];
                        return ControlFlow::Break(Err(e));
                    }
                }
            }
            w.step();
            let f = w.last_forces.external_n;
            max_force = max_force.max(f);
            if f > protective {
                let stop = w.protective_stop(ProtectiveStopCause::Collision { force_n: f });
                return ControlFlow::Break(Err(ArmError::ProtectiveStop(stop)));
            }
            if let Some(th) = guard
                && f > th
            {
                let q = w.joints();
                w.arm.setpoint = q;
                w.arm.setpoint_vel = [0.0; 6];
                return ControlFlow::Break(Ok(MoveEnd::ContactStop { force_n: f }));
            }
            let now = w.time() - t0;
            if now + 1e-9 >= duration {
                let start = *settle_start.get_or_insert(now);
                let q = w.joints();
                let qd = w.joint_velocities();
                let target = plan.target_joints();
                let err = (0..6).map(|j| (q[j] - target[j]).abs()).fold(0.0, f64::max);
                let vel = qd.iter().map(|v| v.abs()).fold(0.0, f64::max);
                if (err < 1e-3 && vel < 0.01) || now - start > settle_timeout {
                    return ControlFlow::Break(Ok(MoveEnd::Reached));
                }
            }
            ControlFlow::Continue(())
        });
        let w = self.cell.lock();
        let end = match outcome {
            Some(Ok(end)) => end,
            Some(Err(e)) => return Err(e),
            None => return Err(ArmError::Timeout { timeout_s: duration + settle_timeout + 1.0 }),
        };
        Ok(MoveReport {
            end,
            duration_s: w.time() - t0,
            joints: w.joints(),
            base_from_tcp: w.tcp_pose(),
            max_external_force_n: max_force,
        })
    }

    fn ready(&self) -> Result<Joints, ArmError> {
        let w = self.cell.lock();
        if let Some(stop) = w.arm.stop {
            return Err(ArmError::ProtectiveStop(stop));
        }
        // Plan from the set-point (where the arm is commanded to be), not the measured
        // joints: they differ by the servo's tracking error only.
        Ok(w.arm.setpoint)
    }
}

impl Arm for SimArm {
    fn state(&mut self) -> Result<ArmState, ArmError> {
        let w = self.cell.lock();
        Ok(ArmState {
            joints: w.joints(),
            joint_velocities: w.joint_velocities(),
            base_from_flange: w.flange_pose(),
            base_from_tcp: w.tcp_pose(),
            external_force_n: w.last_forces.external_n,
            protective_stop: w.arm.stop,
        })
    }

    fn flange_from_tcp(&self) -> Pose {
        self.cell.lock().flange_from_tcp
    }

    fn clock_s(&mut self) -> f64 {
        self.cell.lock().time()
    }

    fn move_joints(&mut self, target: &Joints, options: &MoveOptions) -> Result<MoveReport, ArmError> {
        options.validate()?;
        if target.iter().any(|v| !v.is_finite()) {
            return Err(ArmError::NotFinite { what: "joint target" });
        }
        let q0 = self.ready()?;
        let kin = self.cell.lock().kin;
        kin.limits.check(target).map_err(ArmError::OutsideJointLimits)?;
        let distance = (0..6).map(|j| (target[j] - q0[j]).abs()).fold(0.0, f64::max);
        let profile = Trapezoid::new(distance, options.limits.joint_speed_rad_s, options.limits.joint_accel_rad_s2);
        self.execute(Plan::Joint { q0, q1: *target, profile }, options)
    }

    fn move_linear(&mut self, target: &Joints, options: &MoveOptions) -> Result<MoveReport, ArmError> {
        options.validate()?;
        if target.iter().any(|v| !v.is_finite()) {
            return Err(ArmError::NotFinite { what: "joint target" });
        }
        let q0 = self.ready()?;
        let (kin, tcp_from_flange) = {
            let w = self.cell.lock();
            (w.kin, w.tcp_from_flange)
        };
        kin.limits.check(target).map_err(ArmError::OutsideJointLimits)?;
        let flange_from_tcp = tcp_from_flange.inverse();
        let p0 = kin.fk(&q0) * flange_from_tcp;
        let p1 = kin.fk(target) * flange_from_tcp;
        check_pose(&p1)?;
        let l = &options.limits;
        let lin =
            Trapezoid::new((p1.translation.vector - p0.translation.vector).norm(), l.tcp_speed_m_s, l.tcp_accel_m_s2);
        let rot = Trapezoid::new(p0.rotation.angle_to(&p1.rotation), l.tcp_angular_speed_rad_s, l.joint_accel_rad_s2);
        let profile = slowest(&[lin, rot]);
        self.execute(Plan::Linear { p0, p1, q1: *target, profile, last_q: q0, tcp_from_flange }, options)
    }

    fn stop(&mut self) -> Result<(), ArmError> {
        // A motion in progress (on another handle) halts at its next step; a still arm
        // simply keeps holding its set-point.
        self.cell.shared.halt.store(true, Ordering::SeqCst);
        Ok(())
    }

    fn protective_stop(&mut self) -> Result<Option<ProtectiveStop>, ArmError> {
        Ok(self.cell.lock().arm.stop)
    }

    fn clear_protective_stop(&mut self) -> Result<(), ArmError> {
        let mut w = self.cell.lock();
        let q = w.joints();
        w.arm.stop = None;
        w.arm.setpoint = q;
        w.arm.setpoint_vel = [0.0; 6];
        Ok(())
    }
}

/// The simulated Robotiq 2F-85.
#[derive(Clone)]
pub struct SimGripper {
    cell: SimCell,
}

impl std::fmt::Debug for SimGripper {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("SimGripper")
    }
}

fn gripper_status(w: &World) -> GripperStatus {
    let (q, _) = w.finger();
    GripperStatus {
        activation: w.gripper.activation,
        object: w.gripper.object,
        fault: w.gripper.fault,
        requested_position: w.gripper.requested,
        position: (q / crate::world::FINGER_CLOSED_RAD).clamp(0.0, 1.0),
    }
}

impl SimGripper {
    /// The fingers' simulator ground truth (angles, contacts and their forces): for
    /// diagnostics and tests only, never part of what the device reports.
    pub fn finger_truth(&self) -> FingerTruth {
        self.cell.lock().finger_truth()
    }
}

/// Longest gripper motion before [`GripperError::Timeout`] (the slowest full stroke is 4.3 s).
pub const GRIPPER_TIMEOUT_S: f64 = 6.0;

impl Gripper for SimGripper {
    fn activate(&mut self) -> Result<GripperStatus, GripperError> {
        self.cell.lock().activate_gripper();
        self.cell
            .run_chunks(2.0, |w, _| {
                if w.gripper.activation == ActivationStatus::Activated {
                    return ControlFlow::Break(gripper_status(w));
                }
                w.step();
                ControlFlow::Continue(())
            })
            .ok_or(GripperError::Timeout { timeout_s: 2.0 })
    }

    fn status(&mut self) -> Result<GripperStatus, GripperError> {
        Ok(gripper_status(&self.cell.lock()))
    }

    fn move_to(&mut self, command: &GripperCommand) -> Result<GripperStatus, GripperError> {
        command.validate()?;
        {
            let mut w = self.cell.lock();
            if w.gripper.fault.is_fault() {
                return Err(GripperError::Fault(w.gripper.fault));
            }
            if w.gripper.activation != ActivationStatus::Activated {
                return Err(GripperError::NotActivated);
            }
            let (q, _) = w.finger();
            w.gripper.command(command.position, command.speed, command.force, q);
        }
        self.cell
            .run_chunks(GRIPPER_TIMEOUT_S, |w, _| {
                w.step();
                if w.gripper.object != ObjectDetection::Moving {
                    return ControlFlow::Break(gripper_status(w));
                }
                ControlFlow::Continue(())
            })
            .ok_or(GripperError::Timeout { timeout_s: GRIPPER_TIMEOUT_S })
    }
}

/// `base_from_tcp` pointing straight down at `(x, y, z)` with tool x at `yaw`.
pub fn top_down_tcp(x: f64, y: f64, z: f64, yaw: f64) -> Pose {
    top_down(Vector3::new(x, y, z), yaw)
}
