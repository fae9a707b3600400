//! The motion side of the loop, in its own thread: runs the grasp primitive on the arm and
//! gripper, behind the safety layer ([`hpsg_calib::guard::GuardedArm`]).
//!
//! The thread receives [`MotionJob`]s on a bounded channel and answers with
//! [`MotionDone`]; it never waits on perception. A grasp job carries the planner's
//! [`GraspPlan`]: the joints it sends are exactly the plan's, and the guard checks exactly
//! the segments between them. Every failure crosses back as a typed [`MotionError`].

use crossbeam_channel::{Receiver, Sender};
use hpsg_calib::guard::{CommandRecord, GuardedArm};
use hpsg_hal::devices::{
    Arm, ArmError, GraspObserver, GraspPlan, GraspPrimitiveConfig, GraspReport, Gripper, GripperError, GripperFault,
    GripperStatus, MoveOptions, PrimitiveError, ProtectiveStop, run_grasp_primitive,
};
use hpsg_hal::frame::monotonic_now_ns;
use hpsg_hal::kinematics::Joints;

/// Work for the motion thread.
#[derive(Debug, Clone)]
pub enum MotionJob {
    /// Run the grasp primitive on a plan.
    Grasp { attempt: u32, plan: Box<GraspPlan> },
    /// Activate the gripper and move home (start of a run, recovery after a fault).
    Home { clear_protective_stop: bool },
    /// Stop the arm and end the thread.
    Shutdown,
}

/// Why a motion job failed before or instead of running its primitive.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MotionError {
    /// The primitive refused to start (protective stop latched, gripper not ready, bad plan).
    #[error("grasp refused before any motion: {0}")]
    Refused(#[from] PrimitiveError),
    /// Homing: the arm failed at `step`.
    #[error("{step}: {source}")]
    Arm { step: &'static str, source: ArmError },
    /// Homing: the gripper failed at `step`.
    #[error("{step}: {source}")]
    Gripper { step: &'static str, source: GripperError },
    /// Homing: the gripper reports a fault after activation.
    #[error("gripper reports {0} after activation")]
    GripperFault(GripperFault),
}

/// The motion thread's answer to one job.
#[derive(Debug, Clone)]
pub struct MotionDone {
    pub attempt: u32,
    /// The primitive's report (an empty one for homing jobs), or why the job failed.
    pub result: Result<GraspReport, MotionError>,
    /// Set when the arm reported a protective stop (during the job or before it).
    pub protective_stop: Option<ProtectiveStop>,
    pub gripper: Option<GripperStatus>,
    /// Monotonic ns when the arm was back home, out of the camera's view: frames captured
    /// before this show a stale scene.
    pub out_of_view_ns: u64,
    pub joints: Option<Joints>,
}

/// The motion thread: owns the devices, runs jobs in order. Returns the guard's log of
/// every commanded motion.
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
                (0, go_home(&mut arm, &mut gripper, &primitive, clear_protective_stop).map(|()| GraspReport::not_run()))
            }
            MotionJob::Grasp { attempt, plan } => (
                attempt,
                run_grasp_primitive(&mut arm, &mut gripper, &plan, &primitive, observer.as_mut())
                    .map_err(MotionError::Refused),
            ),
        };
        let state = arm.state().ok();
        let msg = MotionDone {
            attempt,
            result,
            protective_stop: state.as_ref().and_then(|s| s.protective_stop),
            gripper: gripper.status().ok(),
            out_of_view_ns: monotonic_now_ns(),
            joints: state.map(|s| s.joints),
        };
        if done.send(msg).is_err() {
            break; // supervisor gone
        }
    }
    // Whatever ended the thread, leave the arm holding still.
    if let Err(e) = arm.stop() {
        tracing::warn!("stopping the arm at shutdown failed: {e}");
    }
    std::mem::take(&mut arm.commands)
}

fn go_home<A: Arm, G: Gripper>(
    arm: &mut GuardedArm<A>,
    gripper: &mut G,
    primitive: &GraspPrimitiveConfig,
    clear_protective_stop: bool,
) -> Result<(), MotionError> {
    if clear_protective_stop {
        arm.clear_protective_stop()
            .map_err(|source| MotionError::Arm { step: "clearing the protective stop", source })?;
    }
    let status =
        gripper.activate().map_err(|source| MotionError::Gripper { step: "activating the gripper", source })?;
    if status.fault.is_fault() {
        return Err(MotionError::GripperFault(status.fault));
    }
    gripper
        .open(primitive.open_speed, primitive.open_force)
        .map_err(|source| MotionError::Gripper { step: "opening the gripper", source })?;
    arm.move_joints(&primitive.home, &MoveOptions::new(primitive.transit))
        .map_err(|source| MotionError::Arm { step: "moving home", source })?;
    Ok(())
}
