//! The physics world: the compiled model, its data, the arm's and gripper's low-level
//! controllers, and the ground-truth contact monitor. One [`World`] sits behind the mutex
//! that [`crate::SimCell`], the device handles and the camera share.
//!
//! Every physics step runs, in this order: the arm servo set-points (+ velocity
//! feed-forward) and the gripper's force-limited set-point go into `ctrl`; `mj_step`; then
//! the contacts of that step are scanned once for the external force on the robot (contact
//! guard, protective stop) and for gripper contacts (collision ground truth), and the
//! gripper's `gOBJ` state machine is updated from the finger motion.

use crate::error::SimError;
use crate::objects::ObjectSpec;
use crate::scene::{self, ARM_JOINTS, DriveMode, GRIPPER_KP, GRIPPER_MAX_TORQUE, SERVO_KP, SERVO_KV, SceneConfig};
use hpsg_hal::devices::{
    ActivationStatus, GraspPhase, GripperFault, ObjectDetection, ProtectiveStop, ProtectiveStopCause,
};
use hpsg_hal::geometry::{Isometry3, Pose, pose_distance};
use hpsg_hal::kinematics::{Joints, UrParams};
use mujoco_rs::prelude::*;
use nalgebra::{Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use std::sync::Arc;

/// `finger_joint` travel: 0 open .. 0.8 rad closed.
pub const FINGER_CLOSED_RAD: f64 = 0.8;
/// 2F-85 finger speed range (full stroke 85 mm at 20..150 mm/s) as rad/s of `finger_joint`.
const FINGER_SPEED_MIN: f64 = FINGER_CLOSED_RAD * 20.0 / 85.0;
const FINGER_SPEED_MAX: f64 = FINGER_CLOSED_RAD * 150.0 / 85.0;
/// Torque range of the software force limit (N m at `finger_joint`) for force 0..1. At the
/// maximum the pads squeeze a block with ~60 N in total.
const FINGER_TORQUE_MIN: f64 = 1.0;
/// "At the requested position" tolerance (rad, ~1.5 % of the stroke).
const FINGER_AT_TOL: f64 = 0.012;
/// The fingers count as stopped when, over the last [`FINGER_STALL_WINDOW`] steps (40 ms at
/// 2 ms), they made less than this progress towards the target (rad, ~0.4 mm of stroke;
/// i.e. slower than ~0.1 rad/s, half the 2F-85's slowest speed). Net progress over a
/// window, not the instantaneous speed: fingers pressed on an object or the table chatter
/// at a few hundredths of a rad/s, and a speed threshold then never holds long enough.
const FINGER_STALL_PROGRESS_RAD: f64 = 0.004;
/// Length of the stop-detection window (physics steps).
pub(crate) const FINGER_STALL_WINDOW: usize = 20;
/// Fraction of the force limit the servo must exert before a stop counts as a contact.
const FINGER_PUSH_FRACTION: f64 = 0.25;
/// Activation takes this long in the twin (the real gripper opens and closes once).
const ACTIVATION_TIME_S: f64 = 0.3;

/// Model element ids the twin uses every step (looked up once by name).
#[derive(Debug, Clone)]
pub(crate) struct Ids {
    /// The six arm joints and their servos ([`DriveMode::Arm`]).
    pub arm: Option<ArmIds>,
    /// The mocap target and the welded hand's free joint ([`DriveMode::Mocap`]).
    pub mocap: Option<MocapIds>,
    pub finger_qpos: usize,
    pub finger_dof: usize,
    /// `(qpos, dof)` of every hinge or slide joint of the gripper's linkage.
    pub gripper_joints: Vec<(usize, usize)>,
    pub right_finger_qpos: usize,
    pub gripper_act: usize,
    pub flange_body: usize,
    pub tcp_site: usize,
    pub top_cam: usize,
    pub front_cam: usize,
    pub table_geom: usize,
    /// Per geom: part of the robot (arm or gripper).
    pub robot_geom: Vec<bool>,
    /// Per geom: part of the gripper.
    pub gripper_geom: Vec<bool>,
    /// Per geom: part of the left (`finger_joint`) or right (mirrored) finger linkage.
    pub finger_side: Vec<Option<FingerSide>>,
    /// Per geom: index of the object it belongs to.
    pub geom_object: Vec<Option<usize>>,
    pub objects: Vec<ObjectIds>,
}

#[derive(Debug, Clone, Copy)]
pub(crate) struct ArmIds {
    pub qpos: [usize; 6],
    pub dof: [usize; 6],
    pub act: [usize; 6],
}

#[derive(Debug, Clone, Copy)]
pub(crate) struct MocapIds {
    pub mocap: usize,
    pub hand_qpos: usize,
    pub hand_dof: usize,
}

#[derive(Debug, Clone, Copy)]
pub(crate) struct ObjectIds {
    pub body: usize,
    pub qpos: usize,
    pub dof: usize,
}

fn lookup(model: &MjModel, kind: MjtObjBase, kind_name: &'static str, name: &str) -> Result<usize, SimError> {
    model.name_to_id(kind, name).ok_or_else(|| SimError::MissingElement { kind: kind_name, name: name.into() })
}

impl Ids {
    fn new(model: &MjModel, objects: &[ObjectSpec], drive: DriveMode) -> Result<Self, SimError> {
        let joint = |n: &str| lookup(model, MjtObjBase::mjOBJ_JOINT, "joint", n);
        let body = |n: &str| lookup(model, MjtObjBase::mjOBJ_BODY, "body", n);
        let (arm, mocap, robot_root) = match drive {
            DriveMode::Arm => {
                let mut ids = ArmIds { qpos: [0; 6], dof: [0; 6], act: [0; 6] };
                for (j, name) in ARM_JOINTS.iter().enumerate() {
                    let id = joint(name)?;
                    ids.qpos[j] = model.jnt_qposadr()[id] as usize;
                    ids.dof[j] = model.jnt_dofadr()[id] as usize;
                    ids.act[j] = lookup(model, MjtObjBase::mjOBJ_ACTUATOR, "actuator", &format!("servo_j{}", j + 1))?;
                }
                (Some(ids), None, body("base")?)
            }
            DriveMode::Mocap => {
                let target = body("flange_target")?;
                let mocap = model.body_mocapid()[target];
                let free = joint("hand_free")?;
                let ids = MocapIds {
                    mocap: usize::try_from(mocap)
                        .map_err(|_| SimError::MissingElement { kind: "mocap body", name: "flange_target".into() })?,
                    hand_qpos: model.jnt_qposadr()[free] as usize,
                    hand_dof: model.jnt_dofadr()[free] as usize,
                };
                (None, Some(ids), body("right_hand")?)
            }
        };
        let finger = joint("finger_joint")?;
        let base = robot_root;
        let adapter = body("robotiq_85_adapter_link")?;
        let parent = model.body_parentid();
        let in_subtree = |mut b: usize, root: usize| loop {
            if b == root {
                return true;
            }
            if b == 0 {
                return false;
            }
            b = parent[b] as usize;
        };
        let geom_body = model.geom_bodyid();
        let ngeom = geom_body.len();
        let robot_geom: Vec<bool> = (0..ngeom).map(|g| in_subtree(geom_body[g] as usize, base)).collect();
        let gripper_geom: Vec<bool> = (0..ngeom).map(|g| in_subtree(geom_body[g] as usize, adapter)).collect();
        let sides = [
            (body("left_outer_knuckle")?, FingerSide::Left),
            (body("left_inner_knuckle")?, FingerSide::Left),
            (body("right_outer_knuckle")?, FingerSide::Right),
            (body("right_inner_knuckle")?, FingerSide::Right),
        ];
        let finger_side: Vec<Option<FingerSide>> = (0..ngeom)
            .map(|g| sides.iter().find(|(root, _)| in_subtree(geom_body[g] as usize, *root)).map(|&(_, side)| side))
            .collect();
        let gripper_joints = (0..model.jnt_type().len())
            .filter(|&j| matches!(model.jnt_type()[j], MjtJoint::mjJNT_HINGE | MjtJoint::mjJNT_SLIDE))
            .filter(|&j| in_subtree(model.jnt_bodyid()[j] as usize, adapter))
            .map(|j| (model.jnt_qposadr()[j] as usize, model.jnt_dofadr()[j] as usize))
            .collect();
        let mut object_ids = Vec::with_capacity(objects.len());
        let mut geom_object = vec![None; ngeom];
        for (i, o) in objects.iter().enumerate() {
            let b = body(&o.name)?;
            let j = joint(&format!("{}_free", o.name))?;
            object_ids.push(ObjectIds {
                body: b,
                qpos: model.jnt_qposadr()[j] as usize,
                dof: model.jnt_dofadr()[j] as usize,
            });
            for (g, slot) in geom_object.iter_mut().enumerate() {
                if geom_body[g] as usize == b {
                    *slot = Some(i);
                }
            }
        }
        Ok(Self {
            arm,
            mocap,
            finger_qpos: model.jnt_qposadr()[finger] as usize,
            finger_dof: model.jnt_dofadr()[finger] as usize,
            gripper_joints,
            right_finger_qpos: model.jnt_qposadr()[joint("right_outer_knuckle_joint")?] as usize,
            gripper_act: lookup(model, MjtObjBase::mjOBJ_ACTUATOR, "actuator", "gripper")?,
            flange_body: body("right_hand")?,
            tcp_site: lookup(model, MjtObjBase::mjOBJ_SITE, "site", "tcp")?,
            top_cam: lookup(model, MjtObjBase::mjOBJ_CAMERA, "camera", "top")?,
            front_cam: lookup(model, MjtObjBase::mjOBJ_CAMERA, "camera", "front")?,
            table_geom: lookup(model, MjtObjBase::mjOBJ_GEOM, "geom", "table")?,
            robot_geom,
            gripper_geom,
            finger_side,
            geom_object,
            objects: object_ids,
        })
    }
}

/// The arm's servo set-point state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct ArmServo {
    pub setpoint: Joints,
    pub setpoint_vel: Joints,
    pub stop: Option<ProtectiveStop>,
}

/// The 2F-85 twin's controller: ramped, force-limited set-point + `gOBJ` state machine.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct GripperServo {
    pub activation: ActivationStatus,
    pub activation_done_at: f64,
    /// Requested position as a fraction (0 open .. 1 closed).
    pub requested: f64,
    /// Target `finger_joint` angle and the ramped set-point towards it.
    pub target: f64,
    pub setpoint: f64,
    pub speed_rad_s: f64,
    pub max_torque: f64,
    pub object: ObjectDetection,
    /// Measured `finger_joint` angle of the last [`FINGER_STALL_WINDOW`] steps (a ring,
    /// `history_len` of them valid, the oldest at `history_head`): what the gripper's own
    /// encoder gives it.
    pub history: [f64; FINGER_STALL_WINDOW],
    pub history_len: usize,
    pub history_head: usize,
    /// `gFLT`. A fault (only ever injected: the twin has no over-current or supply model)
    /// holds the fingers and refuses actions until the gripper is re-activated.
    pub fault: GripperFault,
}

impl GripperServo {
    fn new() -> Self {
        Self {
            activation: ActivationStatus::Reset,
            activation_done_at: 0.0,
            requested: 0.0,
            target: 0.0,
            setpoint: 0.0,
            speed_rad_s: FINGER_SPEED_MAX,
            max_torque: GRIPPER_MAX_TORQUE,
            object: ObjectDetection::AtPosition,
            history: [0.0; FINGER_STALL_WINDOW],
            history_len: 0,
            history_head: 0,
            fault: GripperFault::None,
        }
    }

    /// Start a motion to `position` (fraction) with `speed`, `force` fractions.
    pub fn command(&mut self, position: f64, speed: f64, force: f64, q: f64) {
        self.requested = position;
        self.target = position * FINGER_CLOSED_RAD;
        self.speed_rad_s = FINGER_SPEED_MIN + speed * (FINGER_SPEED_MAX - FINGER_SPEED_MIN);
        self.max_torque = FINGER_TORQUE_MIN + force * (GRIPPER_MAX_TORQUE - FINGER_TORQUE_MIN);
        // Start the ramp from where the fingers are, not from an old set-point.
        self.setpoint = q;
        self.object = ObjectDetection::Moving;
        self.history_len = 0;
    }

    /// Record this step's finger angle; returns the angle [`FINGER_STALL_WINDOW`] steps ago
    /// once the window is full.
    fn push_history(&mut self, q: f64) -> Option<f64> {
        let n = FINGER_STALL_WINDOW;
        if self.history_len < n {
            self.history[(self.history_head + self.history_len) % n] = q;
            self.history_len += 1;
            return None;
        }
        let oldest = self.history[self.history_head];
        self.history[self.history_head] = q;
        self.history_head = (self.history_head + 1) % n;
        Some(oldest)
    }

    /// The 2F-85's `gOBJ` logic, after a physics step that left the fingers at `q_rad`
    /// moving at `qd_rad_s`. Only what the gripper senses goes in: its finger position and
    /// motion against its own set-point (the real one infers contact from the motor
    /// current and the fingers not advancing); never the simulator's contacts.
    ///
    /// Every motion ends in 1, 2 or 3: at the requested position, or stopped short of it
    /// (no progress over the window, the ramp done or running ahead) — a contact in the
    /// direction of the target.
    pub fn update_object_flag(&mut self, q_rad: f64, qd_rad_s: f64) {
        let q = q_rad;
        let at_target = (q - self.target).abs() < FINGER_AT_TOL;
        let ramp_done = (self.setpoint - self.target).abs() < 1e-9;
        // +1 while the target lies in the closing direction.
        let towards = if self.target >= q { 1.0 } else { -1.0 };
        let window_start = self.push_history(q);
        let stopped = window_start.is_some_and(|q0| towards * (q - q0) < FINGER_STALL_PROGRESS_RAD);
        match self.object {
            ObjectDetection::Moving => {
                if at_target && ramp_done && (qd_rad_s.abs() < 0.2 || stopped) {
                    self.object = ObjectDetection::AtPosition;
                } else if stopped && !at_target {
                    // The servo pushes: the ramp is done, or its set-point runs so far ahead
                    // that the motor works at a quarter of the force limit or more (at the
                    // start of a motion the fingers lag a little behind a set-point that
                    // has barely moved; that is not a stop).
                    let lead = towards * (self.setpoint - q);
                    let pushing =
                        ramp_done || lead >= (FINGER_PUSH_FRACTION * self.max_torque / GRIPPER_KP).max(FINGER_AT_TOL);
                    if pushing {
                        self.object = if towards > 0.0 {
                            ObjectDetection::ContactClosing
                        } else {
                            ObjectDetection::ContactOpening
                        };
                    }
                }
            }
            ObjectDetection::ContactClosing | ObjectDetection::ContactOpening => {
                // Latched until the next command, as on the 2F-85: a held object that slips
                // out lets the fingers run on to the target (2 -> 3). Fingers that shake with
                // a jolt of the arm, or close further on a block turning in the grasp, still
                // hold it; reporting 0 ("moving, no object") there was the twin's flag
                // dropping carried blocks.
                if at_target {
                    self.object = ObjectDetection::AtPosition;
                }
            }
            ObjectDetection::AtPosition => {}
        }
    }
}

/// First gripper contact during the descent (the collision ground truth).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ContactEvent {
    /// `"table"`, an object's name, or another geom's name.
    pub with: String,
    /// TCP z at the contact (m).
    pub tcp_z_m: f64,
    /// Simulation time (s).
    pub time_s: f64,
}

/// Which finger linkage of the 2F-85 a geom belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FingerSide {
    /// The `finger_joint` side (the driven joint the twin measures).
    Left,
    /// The mirrored side (follows `finger_joint` through an equality constraint).
    Right,
}

/// One contact between a finger and something outside the robot (simulator ground truth).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FingerContact {
    pub side: FingerSide,
    /// `"table"`, an object's name, or another geom's name.
    pub with: String,
    /// Normal force of the contact (N).
    pub normal_force_n: f64,
}

/// What the simulator knows about the fingers: diagnostics and tests only. The device
/// side ([`hpsg_hal::devices::GripperStatus`]) reports only what a real 2F-85 senses.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FingerTruth {
    /// `finger_joint` angle (rad, 0 open .. 0.8 closed) and velocity (rad/s).
    pub finger_rad: f64,
    pub finger_rad_s: f64,
    /// The mirrored right driver's angle (rad).
    pub right_finger_rad: f64,
    /// The motion's target and the ramped set-point (rad).
    pub target_rad: f64,
    pub setpoint_rad: f64,
    /// Finger contacts with anything that is not the robot.
    pub contacts: Vec<FingerContact>,
}

/// Ground-truth bookkeeping of the grasp primitive.
#[derive(Debug, Clone, Default, PartialEq)]
pub(crate) struct Monitor {
    pub phase: Option<GraspPhase>,
    /// Gripper contacts during the descent above this TCP z count as a collision.
    pub descent_target_z: f64,
    pub first_descent_contact: Option<ContactEvent>,
    pub descent_collision: Option<ContactEvent>,
    /// The first object a gripper geom touched from the descent to the end of the lift.
    pub first_object_touched: Option<usize>,
}

/// Result of one physics step's contact scan.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct StepForces {
    /// Magnitude of the net external force on the robot (N).
    pub external_n: f64,
}

/// A saved world state (see [`crate::Snapshot`]).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct WorldState {
    pub generation: u64,
    pub physics: Box<[f64]>,
    pub arm: ArmServo,
    pub gripper: GripperServo,
    pub parked: Vec<bool>,
    pub monitor: Monitor,
}

/// The physics world.
pub(crate) struct World {
    pub model: Arc<MjModel>,
    pub data: MjData<Arc<MjModel>>,
    pub ids: Ids,
    pub objects: Vec<ObjectSpec>,
    /// Objects taken out of the scene (in the bin, fallen off): kept far away.
    pub parked: Vec<bool>,
    pub arm: ArmServo,
    pub gripper: GripperServo,
    pub monitor: Monitor,
    pub last_forces: StepForces,
    pub kin: UrParams,
    pub flange_from_tcp: Pose,
    pub tcp_from_flange: Pose,
    /// Bumped whenever the model is rebuilt (snapshots and camera copies check it).
    pub generation: u64,
    pub dt: f64,
    pub steps: u64,
}

fn mat3(m: &[f64; 9]) -> Rotation3<f64> {
    Rotation3::from_matrix_unchecked(Matrix3::new(m[0], m[1], m[2], m[3], m[4], m[5], m[6], m[7], m[8]))
}

/// MuJoCo position and (w, x, y, z) quaternion of a pose.
pub(crate) fn mj_pose(p: &Pose) -> ([f64; 3], [f64; 4]) {
    let t = p.translation.vector;
    let q = p.rotation.quaternion();
    ([t.x, t.y, t.z], [q.w, q.i, q.j, q.k])
}

/// Pose from MuJoCo's position + row-major rotation matrix.
pub(crate) fn pose_from(pos: &[f64; 3], mat: &[f64; 9]) -> Pose {
    Isometry3::from_parts(Translation3::new(pos[0], pos[1], pos[2]), UnitQuaternion::from_rotation_matrix(&mat3(mat)))
}

impl World {
    /// Compile the scene with `objects` (all parked) and put the arm at `home`.
    pub fn new(
        scene_config: &SceneConfig,
        objects: Vec<ObjectSpec>,
        home: &Joints,
        generation: u64,
    ) -> Result<Self, SimError> {
        let xml = scene::build_mjcf(scene_config, &objects)?;
        let model = MjModel::from_xml_string(&xml).map_err(|e| SimError::Compile(format!("{e}")))?;
        let model = Arc::new(model);
        let ids = Ids::new(&model, &objects, scene_config.drive)?;
        let data = MjData::new(model.clone());
        let dt = model.opt().timestep;
        let n = objects.len();
        let flange_from_tcp = scene::flange_from_tcp();
        let mut w = Self {
            model,
            data,
            ids,
            objects,
            parked: vec![true; n],
            arm: ArmServo { setpoint: *home, setpoint_vel: [0.0; 6], stop: None },
            gripper: GripperServo::new(),
            monitor: Monitor::default(),
            last_forces: StepForces::default(),
            kin: UrParams::sim(),
            flange_from_tcp,
            tcp_from_flange: flange_from_tcp.inverse(),
            generation,
            dt,
            steps: 0,
        };
        w.teleport_arm(home);
        w.check_kinematics()?;
        Ok(w)
    }

    /// Put the arm at `q` at rest (set-up, and Training mode's shortcuts in `crate::env`:
    /// never during a motion). Clears a protective stop.
    pub fn teleport_arm(&mut self, q: &Joints) {
        if let Some(arm) = self.ids.arm {
            for (j, &qj) in q.iter().enumerate() {
                self.data.qpos_mut()[arm.qpos[j]] = qj;
                self.data.qvel_mut()[arm.dof[j]] = 0.0;
            }
        }
        if let Some(m) = self.ids.mocap {
            let (pos, quat) = mj_pose(&self.kin.fk(q));
            self.data.mocap_pos_mut()[m.mocap] = pos;
            self.data.mocap_quat_mut()[m.mocap] = quat;
            let qpos = self.data.qpos_mut();
            qpos[m.hand_qpos..m.hand_qpos + 3].copy_from_slice(&pos);
            qpos[m.hand_qpos + 3..m.hand_qpos + 7].copy_from_slice(&quat);
            self.data.qvel_mut()[m.hand_dof..m.hand_dof + 6].fill(0.0);
        }
        self.arm = ArmServo { setpoint: *q, setpoint_vel: [0.0; 6], stop: None };
        self.park_objects();
        self.data.forward();
    }

    /// hal's analytic FK must match the compiled model (mount, assets, DH set).
    fn check_kinematics(&mut self) -> Result<(), SimError> {
        let Some(arm) = self.ids.arm else { return Ok(()) };
        let saved: Vec<f64> = self.data.qpos().to_vec();
        let q = [0.3, -1.2, 1.4, -1.9, -1.4, 0.6];
        for (j, &qj) in q.iter().enumerate() {
            self.data.qpos_mut()[arm.qpos[j]] = qj;
        }
        self.data.forward();
        let mj = self.flange_pose();
        let (dp, dr) = pose_distance(&mj, &self.kin.fk(&q));
        self.data.qpos_mut().copy_from_slice(&saved);
        self.data.forward();
        if dp > 1e-6 || dr > 1e-6 {
            return Err(SimError::KinematicsMismatch { position_error_m: dp, rotation_error_rad: dr });
        }
        Ok(())
    }

    pub fn time(&self) -> f64 {
        self.data.time()
    }

    /// Measured joints (mocap drive: there are no arm joints, the set-point is reported).
    pub fn joints(&self) -> Joints {
        match self.ids.arm {
            Some(arm) => {
                let qpos = self.data.qpos();
                std::array::from_fn(|j| qpos[arm.qpos[j]])
            }
            None => self.arm.setpoint,
        }
    }

    pub fn joint_velocities(&self) -> Joints {
        match self.ids.arm {
            Some(arm) => {
                let qvel = self.data.qvel();
                std::array::from_fn(|j| qvel[arm.dof[j]])
            }
            None => self.arm.setpoint_vel,
        }
    }

    pub fn finger(&self) -> (f64, f64) {
        (self.data.qpos()[self.ids.finger_qpos], self.data.qvel()[self.ids.finger_dof])
    }

    pub fn flange_pose(&self) -> Pose {
        let b = self.ids.flange_body;
        pose_from(&self.data.xpos()[b], &self.data.xmat()[b])
    }

    pub fn tcp_pose(&self) -> Pose {
        let s = self.ids.tcp_site;
        pose_from(&self.data.site_xpos()[s], &self.data.site_xmat()[s])
    }

    /// Object `i`'s position and orientation (w, x, y, z).
    pub fn object_pose(&self, i: usize) -> ([f64; 3], [f64; 4]) {
        let a = self.ids.objects[i].qpos;
        let q = self.data.qpos();
        ([q[a], q[a + 1], q[a + 2]], [q[a + 3], q[a + 4], q[a + 5], q[a + 6]])
    }

    /// Place object `i` (and un-park it), at rest.
    pub fn place_object(&mut self, i: usize, pos: [f64; 3], quat: [f64; 4]) {
        let o = self.ids.objects[i];
        let qpos = self.data.qpos_mut();
        qpos[o.qpos..o.qpos + 3].copy_from_slice(&pos);
        qpos[o.qpos + 3..o.qpos + 7].copy_from_slice(&quat);
        self.data.qvel_mut()[o.dof..o.dof + 6].fill(0.0);
        self.parked[i] = false;
    }

    /// Take object `i` out of the scene.
    pub fn park_object(&mut self, i: usize) {
        self.parked[i] = true;
        self.park_objects();
    }

    /// Hold every parked object at its spot, at rest: far away and apart, they never touch
    /// anything, and freezing them keeps them from falling forever.
    fn park_objects(&mut self) {
        for i in 0..self.objects.len() {
            if !self.parked[i] {
                continue;
            }
            let o = self.ids.objects[i];
            let p = scene::park_position(i);
            let qpos = self.data.qpos_mut();
            qpos[o.qpos..o.qpos + 3].copy_from_slice(&p);
            qpos[o.qpos + 3..o.qpos + 7].copy_from_slice(&[1.0, 0.0, 0.0, 0.0]);
            self.data.qvel_mut()[o.dof..o.dof + 6].fill(0.0);
        }
    }

    /// One physics step with both controllers and the contact scan.
    pub fn step(&mut self) {
        if let Some(arm) = self.ids.arm {
            let ctrl = self.data.ctrl_mut();
            for j in 0..6 {
                // Velocity feed-forward: kp (q* - q) + kv (qd* - qd) through MuJoCo's
                // position actuator, whose own damping term is -kv qd.
                ctrl[arm.act[j]] = self.arm.setpoint[j] + SERVO_KV[j] / SERVO_KP[j] * self.arm.setpoint_vel[j];
            }
        }
        if let Some(m) = self.ids.mocap {
            // The weld pulls the hand to the flange pose of the joint set-point.
            let (pos, quat) = mj_pose(&self.kin.fk(&self.arm.setpoint));
            self.data.mocap_pos_mut()[m.mocap] = pos;
            self.data.mocap_quat_mut()[m.mocap] = quat;
        }
        self.gripper_control();
        self.data.step();
        self.steps += 1;
        self.park_objects();
        self.scan_contacts();
        self.gripper_status_update();
    }

    fn gripper_control(&mut self) {
        let (q, _) = self.finger();
        let g = &mut self.gripper;
        if g.activation == ActivationStatus::Activating && self.data.time() >= g.activation_done_at {
            g.activation = ActivationStatus::Activated;
        }
        let step = g.speed_rad_s * self.dt;
        g.setpoint += (g.target - g.setpoint).clamp(-step, step);
        // Software force limit: the servo's torque kp (ctrl - q) never exceeds max_torque.
        let reach = g.max_torque / GRIPPER_KP;
        let ctrl = q + (g.setpoint - q).clamp(-reach, reach);
        self.data.ctrl_mut()[self.ids.gripper_act] = ctrl;
    }

    /// The 2F-85's `gOBJ` logic from the finger motion (see
    /// [`GripperServo::update_object_flag`]).
    fn gripper_status_update(&mut self) {
        let (q, qd) = self.finger();
        self.gripper.update_object_flag(q, qd);
    }

    /// Net external force on the robot, and gripper contacts for the collision monitor.
    fn scan_contacts(&mut self) {
        let mut net = Vector3::zeros();
        let ncon = self.data.contact().len();
        let descending = self.monitor.phase == Some(GraspPhase::Descend) && self.monitor.descent_collision.is_none();
        let grasping = matches!(self.monitor.phase, Some(GraspPhase::Descend | GraspPhase::Close | GraspPhase::Lift))
            && self.monitor.first_object_touched.is_none();
        let mut touched: Option<usize> = None;
        for i in 0..ncon {
            let (g1, g2, frame, exclude) = {
                let c = &self.data.contact()[i];
                (c.geom1, c.geom2, c.frame, c.exclude)
            };
            if g1 < 0 || g2 < 0 || exclude != 0 {
                continue;
            }
            let (g1, g2) = (g1 as usize, g2 as usize);
            let (r1, r2) = (self.ids.robot_geom[g1], self.ids.robot_geom[g2]);
            if r1 == r2 {
                continue; // self-contact or environment-only
            }
            let f = self.data.contact_force(i);
            let n = Vector3::new(frame[0], frame[1], frame[2]);
            let t1 = Vector3::new(frame[3], frame[4], frame[5]);
            let t2 = Vector3::new(frame[6], frame[7], frame[8]);
            // MuJoCo's contact normal points from geom1 to geom2; the force acts on geom2
            // along it and on geom1 against it.
            let on_geom2 = n * f[0] + t1 * f[1] + t2 * f[2];
            net += if r2 { on_geom2 } else { -on_geom2 };
            if descending || grasping {
                let (robot, other) = if r1 { (g1, g2) } else { (g2, g1) };
                if self.ids.gripper_geom[robot] {
                    if descending && touched.is_none() {
                        touched = Some(other);
                    }
                    if grasping && self.monitor.first_object_touched.is_none() {
                        self.monitor.first_object_touched = self.ids.geom_object[other];
                    }
                }
            }
        }
        self.last_forces = StepForces { external_n: net.norm() };
        if let Some(other) = touched {
            let with = self.geom_label(other);
            let tcp_z = self.tcp_pose().translation.z;
            let event = ContactEvent { with, tcp_z_m: tcp_z, time_s: self.data.time() };
            if self.monitor.first_descent_contact.is_none() {
                self.monitor.first_descent_contact = Some(event.clone());
            }
            // Contact at the target height is the grasp itself, not a collision.
            if tcp_z > self.monitor.descent_target_z + 0.003 {
                self.monitor.descent_collision = Some(event);
            }
        }
    }

    /// `"table"`, the object's name, or the geom's own name.
    fn geom_label(&self, geom: usize) -> String {
        if geom == self.ids.table_geom {
            "table".to_string()
        } else if let Some(o) = self.ids.geom_object[geom] {
            self.objects[o].name.clone()
        } else {
            self.model.id_to_name(MjtObjBase::mjOBJ_GEOM, geom).unwrap_or("geom").to_string()
        }
    }

    /// The fingers' ground truth (see [`FingerTruth`]), from the last step's contacts.
    pub fn finger_truth(&self) -> FingerTruth {
        let (q, qd) = self.finger();
        let mut contacts = Vec::new();
        for i in 0..self.data.contact().len() {
            let (g1, g2, exclude) = {
                let c = &self.data.contact()[i];
                (c.geom1, c.geom2, c.exclude)
            };
            if g1 < 0 || g2 < 0 || exclude != 0 {
                continue;
            }
            let (g1, g2) = (g1 as usize, g2 as usize);
            let (finger, other) = match (self.ids.finger_side[g1], self.ids.finger_side[g2]) {
                (Some(side), None) if !self.ids.robot_geom[g2] => (side, g2),
                (None, Some(side)) if !self.ids.robot_geom[g1] => (side, g1),
                _ => continue,
            };
            let normal_force_n = self.data.contact_force(i)[0];
            contacts.push(FingerContact { side: finger, with: self.geom_label(other), normal_force_n });
        }
        FingerTruth {
            finger_rad: q,
            finger_rad_s: qd,
            right_finger_rad: self.data.qpos()[self.ids.right_finger_qpos],
            target_rad: self.gripper.target,
            setpoint_rad: self.gripper.setpoint,
            contacts,
        }
    }

    /// Latch a protective stop: the servo holds the current joints.
    pub fn protective_stop(&mut self, cause: ProtectiveStopCause) -> ProtectiveStop {
        let q = self.joints();
        let stop = ProtectiveStop { cause, joints: q, time_s: self.time() };
        self.arm = ArmServo { setpoint: q, setpoint_vel: [0.0; 6], stop: Some(stop) };
        stop
    }

    /// Begin activation (the real gripper takes a moment and moves its fingers once).
    pub fn activate_gripper(&mut self) {
        // As on the 2F-85, re-activation is what clears a fault (rACT 0 -> 1).
        if self.gripper.fault.is_fault() {
            self.gripper.fault = GripperFault::None;
            self.gripper.activation = ActivationStatus::Reset;
        }
        if self.gripper.activation == ActivationStatus::Reset {
            self.gripper.activation = ActivationStatus::Activating;
            self.gripper.activation_done_at = self.time() + ACTIVATION_TIME_S;
        }
    }

    /// Put the fingers' linkage at its open rest pose (the model's reference pose) with the
    /// servo's set-point there, instantly: Training mode's release (see `crate::env`).
    /// Whatever the fingers held is let go of. The servo's target is untouched: the next
    /// gripper command moves on from open.
    pub fn snap_fingers_open(&mut self) {
        for &(qpos, dof) in &self.ids.gripper_joints {
            self.data.qpos_mut()[qpos] = self.model.qpos0()[qpos];
            self.data.qvel_mut()[dof] = 0.0;
        }
        self.gripper.setpoint = self.model.qpos0()[self.ids.finger_qpos];
        self.data.forward();
    }

    /// Whether any object in the scene moves faster than `speed_m_s` (its centre) or turns
    /// faster than `turn_rad_s`.
    pub fn objects_moving(&self, speed_m_s: f64, turn_rad_s: f64) -> bool {
        let qvel = self.data.qvel();
        (0..self.objects.len()).filter(|&i| !self.parked[i]).any(|i| {
            let v = &qvel[self.ids.objects[i].dof..self.ids.objects[i].dof + 6];
            v[0].hypot(v[1]).hypot(v[2]) > speed_m_s || v[3].hypot(v[4]).hypot(v[5]) > turn_rad_s
        })
    }

    /// How far (m) the gripper can move straight down from where it is before any of its
    /// geoms could touch an object in the scene or the table top (z = 0): every geom is
    /// bounded by its bounding sphere, so the true free drop is at least this much.
    pub fn free_drop_m(&self) -> f64 {
        let (xpos, rbound) = (self.data.geom_xpos(), self.model.geom_rbound());
        let mut drop = f64::INFINITY;
        for h in (0..xpos.len()).filter(|&h| self.ids.gripper_geom[h]) {
            let (c, r) = (xpos[h], rbound[h]);
            drop = drop.min(c[2] - r);
            for g in 0..xpos.len() {
                let Some(i) = self.ids.geom_object[g] else { continue };
                if self.parked[i] {
                    continue;
                }
                let reach = r + rbound[g];
                let xy = (c[0] - xpos[g][0]).hypot(c[1] - xpos[g][1]);
                if xy < reach {
                    // The spheres meet after a drop of dz - sqrt(reach^2 - xy^2).
                    drop = drop.min(c[2] - xpos[g][2] - (reach * reach - xy * xy).sqrt());
                }
            }
        }
        drop
    }

    /// Activated and fingers fully open, instantly (scene set-up only).
    pub fn gripper_ready_open(&mut self) {
        let mut g = GripperServo::new();
        g.activation = ActivationStatus::Activated;
        self.gripper = g;
    }

    pub fn save(&self) -> WorldState {
        WorldState {
            generation: self.generation,
            physics: self.data.state(MjtState::mjSTATE_INTEGRATION as u32),
            arm: self.arm,
            gripper: self.gripper,
            parked: self.parked.clone(),
            monitor: self.monitor.clone(),
        }
    }

    pub fn restore(&mut self, s: &WorldState) -> Result<(), SimError> {
        if s.generation != self.generation {
            return Err(SimError::Snapshot(format!(
                "taken in scene generation {}, the cell is now at generation {} (reset in between)",
                s.generation, self.generation
            )));
        }
        self.data
            .set_state(&s.physics, MjtState::mjSTATE_INTEGRATION as u32)
            .map_err(|e| SimError::Snapshot(format!("{e}")))?;
        self.arm = s.arm;
        self.gripper = s.gripper;
        self.parked.clone_from(&s.parked);
        self.monitor = s.monitor.clone();
        // set_state leaves derived quantities (xpos, contacts) stale until forward().
        self.data.forward();
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::TIMESTEP_S;

    /// One step of the servo's set-point ramp (as `World::gripper_control`) with the fingers
    /// measured at `q` moving at `qd`.
    fn step(g: &mut GripperServo, q: f64, qd: f64) {
        let ramp = g.speed_rad_s * TIMESTEP_S;
        g.setpoint += (g.target - g.setpoint).clamp(-ramp, ramp);
        g.update_object_flag(q, qd);
    }

    /// A full-speed, full-force close from `q0`.
    fn closing_from(q0: f64) -> GripperServo {
        let mut g = GripperServo::new();
        g.command(1.0, 1.0, 1.0, q0);
        g
    }

    /// Fingers following the ramp until `stop` (rad), then chattering there with
    /// `amplitude` (rad) at 30 Hz; returns the time (s) at which the flag left "moving".
    fn stop_and_chatter(stop: f64, amplitude: f64, steps: usize) -> (GripperServo, Option<f64>) {
        let mut g = closing_from(0.0);
        let w = 2.0 * std::f64::consts::PI * 30.0;
        for i in 0..steps {
            let t = i as f64 * TIMESTEP_S;
            let free = g.setpoint.min(stop);
            let (q, qd) = if free < stop {
                (free, g.speed_rad_s)
            } else {
                (stop + amplitude * (w * t).sin(), amplitude * w * (w * t).cos())
            };
            step(&mut g, q, qd);
            if g.object != ObjectDetection::Moving {
                return (g, Some(t));
            }
        }
        (g, None)
    }

    #[test]
    fn fingers_chattering_on_an_object_report_contact_within_tens_of_ms() {
        // 0.6 mrad at 30 Hz: up to 0.11 rad/s, as measured on a block pressed on the table.
        let (g, t) = stop_and_chatter(0.45, 0.0006, 3000);
        let t = t.expect("the stop is reported");
        assert_eq!(g.object, ObjectDetection::ContactClosing);
        // The fingers reach 0.45 rad after 0.32 s at full speed; the servo's set-point is a
        // quarter of the force limit ahead 0.09 s later.
        assert!(t < 0.32 + 0.15, "reported at {t} s");
    }

    #[test]
    fn a_free_close_ends_at_the_requested_position() {
        let (g, t) = stop_and_chatter(FINGER_CLOSED_RAD, 0.0, 3000);
        assert_eq!(g.object, ObjectDetection::AtPosition, "{t:?}");
    }

    #[test]
    fn fingers_slow_to_start_are_not_a_contact() {
        // The soft servo needs a moment to get the fingers going: no progress in the first
        // 60 ms is not a stop while the set-point has barely moved.
        let mut g = closing_from(0.0);
        for i in 0..2000 {
            let q = if i < 30 { 0.0 } else { g.setpoint };
            step(&mut g, q, 0.0);
            assert_ne!(g.object, ObjectDetection::ContactClosing, "step {i}");
        }
        assert_eq!(g.object, ObjectDetection::AtPosition);
    }

    #[test]
    fn slow_fingers_are_moving_not_stalled() {
        // The slowest speed: the fingers track the ramp and never count as stopped.
        let mut g = GripperServo::new();
        g.command(1.0, 0.0, 1.0, 0.0);
        let mut q = 0.0;
        for _ in 0..((FINGER_CLOSED_RAD / FINGER_SPEED_MIN / TIMESTEP_S) as usize + 100) {
            q = g.setpoint;
            step(&mut g, q, FINGER_SPEED_MIN);
            if g.object != ObjectDetection::Moving {
                break;
            }
        }
        assert_eq!(g.object, ObjectDetection::AtPosition, "stopped at {q}");
    }

    #[test]
    fn a_jolt_or_a_turning_block_keeps_the_flag_and_a_slip_clears_it() {
        let (mut g, _) = stop_and_chatter(0.45, 0.0006, 3000);
        assert_eq!(g.object, ObjectDetection::ContactClosing);
        // The arm jolts: the fingers swing 10 mrad at up to 1 rad/s and settle again.
        for i in 0..50 {
            let phase = i as f64 / 50.0 * std::f64::consts::PI;
            step(&mut g, 0.45 + 0.01 * phase.sin(), 1.0 * phase.cos());
            assert_eq!(g.object, ObjectDetection::ContactClosing, "step {i}");
        }
        // The block turns in the grasp: the fingers close 0.1 rad further, in bursts.
        for i in 0..500 {
            let q = 0.45 + 0.1 * ((i / 50) as f64 / 10.0);
            step(&mut g, q, if i % 50 < 10 { 0.5 } else { 0.0 });
            assert_eq!(g.object, ObjectDetection::ContactClosing, "step {i}");
        }
        // The block slips out: the fingers run on to the target.
        let mut q = 0.55;
        for _ in 0..1000 {
            let v = g.speed_rad_s;
            q = (q + v * TIMESTEP_S).min(FINGER_CLOSED_RAD);
            step(&mut g, q, v);
        }
        assert_eq!(g.object, ObjectDetection::AtPosition);
    }

    #[test]
    fn a_blocked_opening_reports_contact_while_opening() {
        let mut g = GripperServo::new();
        g.command(0.0, 1.0, 0.5, 0.6);
        for _ in 0..200 {
            let q = g.setpoint.max(0.3);
            step(&mut g, q, 0.0);
        }
        assert_eq!(g.object, ObjectDetection::ContactOpening);
    }
}
