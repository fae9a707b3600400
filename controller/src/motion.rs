//! The motion side of the loop, in its own thread: runs the grasp primitive on the arm and
//! gripper, behind the safety envelope.
//!
//! [`GuardedArm`] wraps any [`Arm`] and checks **every** commanded motion against the
//! calibration's [`SafetyEnvelope`] before it is forwarded: the target TCP pose, and for
//! joint-space motions (whose TCP path is curved) samples along the joint interpolation.
//! A violation is an error ([`ArmError::Communication`] carrying the envelope message, so
//! the primitive stops and goes home); nothing is clamped. Every command is recorded, so a
//! test can prove that nothing outside the envelope was ever sent.
//!
//! The thread receives [`MotionJob`]s on a bounded channel and answers with
//! [`MotionDone`]; it never waits on perception.

use crossbeam_channel::{Receiver, Sender};
use hpsg_calib::safety::SafetyEnvelope;
use hpsg_hal::devices::{
    Arm, ArmError, ArmState, GraspCommand, GraspError, GraspObserver, GraspPrimitiveConfig, GraspReport, Gripper,
    GripperStatus, MoveOptions, MoveReport, PathKind, ProtectiveStop, run_grasp_primitive,
};
use hpsg_hal::frame::monotonic_now_ns;
use hpsg_hal::geometry::Pose;
use hpsg_hal::geometry::pendant_array;
use hpsg_hal::kinematics::{Joints, UrParams};

/// Joint-space moves are checked at this many interior samples (plus both ends).
const JOINT_PATH_SAMPLES: usize = 24;

/// One commanded motion as the guard saw it.
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct CommandRecord {
    pub kind: &'static str,
    /// TCP target in UR pose format.
    pub tcp: [f64; 6],
    pub accepted: bool,
}

/// An [`Arm`] that refuses any motion leaving the envelope.
pub struct GuardedArm<A: Arm> {
    inner: A,
    envelope: SafetyEnvelope,
    kinematics: UrParams,
    flange_from_tcp: Pose,
    pub commands: Vec<CommandRecord>,
    pub refusals: u64,
}

impl<A: Arm> GuardedArm<A> {
    pub fn new(inner: A, envelope: SafetyEnvelope, kinematics: UrParams) -> Self {
        let flange_from_tcp = inner.flange_from_tcp();
        Self { inner, envelope, kinematics, flange_from_tcp, commands: Vec::new(), refusals: 0 }
    }

    fn tcp_of(&self, q: &Joints) -> Pose {
        self.kinematics.fk(q) * self.flange_from_tcp
    }

    fn refuse(&mut self, kind: &'static str, tcp: &Pose, why: String) -> ArmError {
        self.refusals += 1;
        self.commands.push(CommandRecord { kind, tcp: pendant_array(tcp), accepted: false });
        tracing::error!(kind, "motion refused by the safety envelope: {why}");
        ArmError::Communication(format!("refused by the safety envelope: {why}"))
    }

    /// TCP poses along a joint-space interpolation from the current joints to `target`.
    fn joint_path_ok(&mut self, target: &Joints) -> Result<(), String> {
        let from = self.inner.state().map_err(|e| format!("cannot read the arm state to check the path: {e}"))?.joints;
        for i in 0..=JOINT_PATH_SAMPLES + 1 {
            let s = i as f64 / (JOINT_PATH_SAMPLES + 1) as f64;
            let mut q = from;
            for (j, qj) in q.iter_mut().enumerate() {
                *qj += s * (target[j] - from[j]);
            }
            if let Err(e) = self.envelope.check_tcp(&self.tcp_of(&q)) {
                return Err(format!("joint path sample {i}/{}: {e}", JOINT_PATH_SAMPLES + 1));
            }
        }
        Ok(())
    }
}

impl<A: Arm> Arm for GuardedArm<A> {
    fn state(&mut self) -> Result<ArmState, ArmError> {
        self.inner.state()
    }
    fn flange_from_tcp(&self) -> Pose {
        self.flange_from_tcp
    }
    fn clock_s(&mut self) -> f64 {
        self.inner.clock_s()
    }
    fn move_joints(&mut self, target: &Joints, options: &MoveOptions) -> Result<MoveReport, ArmError> {
        let tcp = self.tcp_of(target);
        if let Err(why) = self.joint_path_ok(target) {
            return Err(self.refuse("move_joints", &tcp, why));
        }
        self.commands.push(CommandRecord { kind: "move_joints", tcp: pendant_array(&tcp), accepted: true });
        self.inner.move_joints(target, options)
    }
    fn move_tcp(
        &mut self,
        base_from_tcp: &Pose,
        path: PathKind,
        options: &MoveOptions,
    ) -> Result<MoveReport, ArmError> {
        if let Err(e) = self.envelope.check_tcp(base_from_tcp) {
            return Err(self.refuse("move_tcp", base_from_tcp, e.to_string()));
        }
        if path == PathKind::Joint {
            // The arm picks the IK solution nearest its joints; so do we, to check its path.
            let current = self.inner.state()?.joints;
            let flange = base_from_tcp * self.flange_from_tcp.inverse();
            match self.kinematics.ik_nearest(&flange, &current) {
                Ok(q) => {
                    if let Err(why) = self.joint_path_ok(&q) {
                        return Err(self.refuse("move_tcp(joint)", base_from_tcp, why));
                    }
                }
                Err(e) => return Err(self.refuse("move_tcp(joint)", base_from_tcp, format!("unreachable: {e}"))),
            }
        }
        self.commands.push(CommandRecord { kind: "move_tcp", tcp: pendant_array(base_from_tcp), accepted: true });
        self.inner.move_tcp(base_from_tcp, path, options)
    }
    fn protective_stop(&mut self) -> Result<Option<ProtectiveStop>, ArmError> {
        self.inner.protective_stop()
    }
    fn clear_protective_stop(&mut self) -> Result<(), ArmError> {
        self.inner.clear_protective_stop()
    }
}

/// Work for the motion thread.
#[derive(Debug, Clone)]
pub enum MotionJob {
    /// Run the grasp primitive.
    Grasp { attempt: u32, command: GraspCommand },
    /// Activate the gripper and move home (start of a run, recovery after a fault).
    Home { clear_protective_stop: bool },
    /// End the thread.
    Shutdown,
}

/// The motion thread's answer to one job.
#[derive(Debug, Clone)]
pub struct MotionDone {
    pub attempt: u32,
    pub result: Result<GraspReport, String>,
    /// Set when the arm reported a protective stop (during the job or before it).
    pub protective_stop: Option<ProtectiveStop>,
    pub gripper: Option<GripperStatus>,
    /// Monotonic ns when the arm was back home, out of the camera's view: frames captured
    /// before this show a stale scene.
    pub out_of_view_ns: u64,
    pub joints: Option<Joints>,
}

/// The motion thread: owns the devices, runs jobs in order.
pub fn motion_thread<A: Arm, G: Gripper>(
    mut arm: GuardedArm<A>,
    mut gripper: G,
    mut observer: Box<dyn GraspObserver + Send>,
    primitive: GraspPrimitiveConfig,
    jobs: Receiver<MotionJob>,
    done: Sender<MotionDone>,
) -> Vec<CommandRecord> {
    for job in jobs {
        let (attempt, result) = match job {
            MotionJob::Shutdown => break,
            MotionJob::Home { clear_protective_stop } => {
                let r = go_home(&mut arm, &mut gripper, &primitive, clear_protective_stop);
                (0, r.map(|_| None))
            }
            MotionJob::Grasp { attempt, command } => {
                let r = run_grasp_primitive(&mut arm, &mut gripper, &command, &primitive, observer.as_mut())
                    .map(Some)
                    .map_err(|e: GraspError| e.to_string());
                (attempt, r)
            }
        };
        let state = arm.state().ok();
        let protective_stop = state.as_ref().and_then(|s| s.protective_stop);
        let msg = MotionDone {
            attempt,
            // Homing answers with an empty report, so every answer has the same shape.
            result: result
                .map(|r| r.unwrap_or_else(|| GraspReport::not_run(GraspCommand { x: 0.0, y: 0.0, z: 0.0, yaw: 0.0 }))),
            protective_stop,
            gripper: gripper.status().ok(),
            out_of_view_ns: monotonic_now_ns(),
            joints: state.map(|s| s.joints),
        };
        if done.send(msg).is_err() {
            break; // supervisor gone
        }
    }
    std::mem::take(&mut arm.commands)
}

fn go_home<A: Arm, G: Gripper>(
    arm: &mut GuardedArm<A>,
    gripper: &mut G,
    primitive: &GraspPrimitiveConfig,
    clear_protective_stop: bool,
) -> Result<(), String> {
    if clear_protective_stop {
        arm.clear_protective_stop().map_err(|e| format!("clearing the protective stop: {e}"))?;
    }
    let status = gripper.activate().map_err(|e| format!("activating the gripper: {e}"))?;
    if status.fault.is_fault() {
        return Err(format!("gripper reports {}", status.fault));
    }
    gripper.open(primitive.open_speed, primitive.open_force).map_err(|e| format!("opening the gripper: {e}"))?;
    arm.move_joints(&primitive.home, &MoveOptions::new(primitive.transit)).map_err(|e| format!("moving home: {e}"))?;
    Ok(())
}
