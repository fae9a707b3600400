//! The safety layer in front of every arm: [`MotionGuard`] checks a motion's whole path
//! against the [`SafetyEnvelope`], and [`GuardedArm`] refuses any motion whose path leaves
//! it, before the motion is sent.
//!
//! One implementation for the planner (which checks the plan it is about to hand over), the
//! controller's motion thread, training and the twin: what is checked is exactly what the
//! arm executes, segment by segment, from the joints the arm is at.
//!
//! * A **joint move** (`movej(q)`) interpolates the joints linearly; its TCP path is curved
//!   and is checked at [`JOINT_PATH_SAMPLES`] interior samples plus both ends.
//! * A **linear move** (`movel(q)`) moves the TCP on a straight line between the forward
//!   kinematics of its end joints (slerped orientation). The line is walked in steps of at
//!   most [`LINEAR_STEP_M`]; at each step the envelope is checked and IK is solved nearest the
//!   previous step, as the arm's controller does. A joint jump between steps (an IK branch
//!   change near a singularity), or a walk that ends on another branch than the commanded
//!   joints, is refused.
//!
//! A violation is an error ([`ArmError::SafetyRefused`] at the arm), never a clamp.

use crate::config::Calibration;
use crate::safety::{EnvelopeError, SafetyEnvelope};
use hpsg_hal::arm::{Arm, ArmError, ArmState, MoveOptions, MoveReport, ProtectiveStop};
use hpsg_hal::geometry::{Pose, pendant_array};
use hpsg_hal::grasp::PathVerdict;
use hpsg_hal::kinematics::{Joints, KinematicsError, UrParams};
use serde::Serialize;

/// Interior samples of a joint-space move's TCP path.
pub const JOINT_PATH_SAMPLES: usize = 24;

/// Longest TCP step (m) when walking a linear move.
pub const LINEAR_STEP_M: f64 = 0.005;

/// Longest rotation step (rad) when walking a linear move.
const LINEAR_STEP_RAD: f64 = 0.05;

/// Largest joint change between two steps of a linear walk before it counts as a branch
/// change (rad).
const MAX_STEP_JUMP_RAD: f64 = 0.25;

/// How close (rad, per joint) a linear walk must end to the commanded joints.
const END_TOLERANCE_RAD: f64 = 1e-3;

/// Why a path is refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PathError {
    #[error("{what} joints are not finite")]
    NotFinite { what: &'static str },
    #[error("{0}")]
    Envelope(EnvelopeError),
    #[error("linear path unreachable at step {step}: {error}")]
    Unreachable { step: usize, error: KinematicsError },
    #[error("linear path needs a jump of {jump_rad:.3} rad on joint {joint} at step {step}: it crosses a singularity")]
    Discontinuity { step: usize, joint: usize, jump_rad: f64 },
    #[error("linear path ends {off_rad:.4} rad from the commanded joints (another IK branch)")]
    WrongBranch { off_rad: f64 },
}

/// The kind of a guarded motion.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, strum::Display)]
#[serde(rename_all = "snake_case")]
#[strum(serialize_all = "snake_case")]
pub enum MotionKind {
    Joint,
    Linear,
}

/// Checks paths against the envelope with the arm's kinematics and TCP.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotionGuard {
    envelope: SafetyEnvelope,
    kinematics: UrParams,
    flange_from_tcp: Pose,
}

/// What a path check covered.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PathCheck {
    pub samples: u32,
    pub min_clearance_m: f64,
}

impl PathCheck {
    /// Nothing checked yet; the start of a sum over segments.
    pub const EMPTY: PathCheck = PathCheck { samples: 0, min_clearance_m: f64::INFINITY };

    /// Adds another segment's check (samples add up, the clearance is the smaller).
    pub fn add(&mut self, other: PathCheck) {
        self.samples += other.samples;
        self.min_clearance_m = self.min_clearance_m.min(other.min_clearance_m);
    }

    /// As recorded with a plan.
    pub fn verdict(&self) -> PathVerdict {
        PathVerdict { samples_checked: self.samples, min_clearance_m: self.min_clearance_m }
    }
}

fn finite(q: &Joints, what: &'static str) -> Result<(), PathError> {
    if q.iter().all(|v| v.is_finite()) { Ok(()) } else { Err(PathError::NotFinite { what }) }
}

impl MotionGuard {
    pub fn new(envelope: SafetyEnvelope, kinematics: UrParams, flange_from_tcp: Pose) -> Self {
        Self { envelope, kinematics, flange_from_tcp }
    }

    /// The guard of a calibrated cell: its envelope, kinematics and TCP offset.
    pub fn for_calibration(cal: &Calibration) -> Self {
        Self::new(*cal.envelope(), *cal.robot(), *cal.flange_from_tcp())
    }

    pub fn envelope(&self) -> &SafetyEnvelope {
        &self.envelope
    }

    /// `base_from_tcp` at joints `q`.
    pub fn tcp_of(&self, q: &Joints) -> Pose {
        self.kinematics.fk(q) * self.flange_from_tcp
    }

    fn check_pose(&self, tcp: &Pose, sample: usize, check: &mut PathCheck) -> Result<(), PathError> {
        self.envelope
            .check_tcp(tcp)
            .map_err(|e| PathError::Envelope(EnvelopeError { waypoint: Some(sample), violation: e.violation }))?;
        check.samples += 1;
        check.min_clearance_m = check.min_clearance_m.min(self.envelope.clearance_m(tcp));
        Ok(())
    }

    /// The TCP path of a joint-space move from `from` to `to`.
    pub fn check_joint_path(&self, from: &Joints, to: &Joints) -> Result<PathCheck, PathError> {
        finite(from, "start")?;
        finite(to, "target")?;
        let mut check = PathCheck::EMPTY;
        let n = JOINT_PATH_SAMPLES + 1;
        for i in 0..=n {
            let s = i as f64 / n as f64;
            let q: Joints = std::array::from_fn(|j| from[j] + s * (to[j] - from[j]));
            self.check_pose(&self.tcp_of(&q), i, &mut check)?;
        }
        Ok(check)
    }

    /// The straight TCP line of a linear move from `from` to `to`, walked as the arm's
    /// controller walks it (see the module docs).
    pub fn check_linear_path(&self, from: &Joints, to: &Joints) -> Result<PathCheck, PathError> {
        finite(from, "start")?;
        finite(to, "target")?;
        let (p0, p1) = (self.tcp_of(from), self.tcp_of(to));
        let dist = (p1.translation.vector - p0.translation.vector).norm();
        let angle = p0.rotation.angle_to(&p1.rotation);
        // (A path of exactly k steps must not become k + 1 by rounding.)
        let steps = (((dist / LINEAR_STEP_M).max(angle / LINEAR_STEP_RAD) - 1e-9).ceil() as usize).max(1);
        let tcp_from_flange = self.flange_from_tcp.inverse();
        let mut check = PathCheck::EMPTY;
        self.check_pose(&p0, 0, &mut check)?;
        let mut last = *from;
        for step in 1..=steps {
            let s = step as f64 / steps as f64;
            let pos = p0.translation.vector.lerp(&p1.translation.vector, s);
            let tcp = Pose::from_parts(pos.into(), p0.rotation.slerp(&p1.rotation, s));
            self.check_pose(&tcp, step, &mut check)?;
            let q = self
                .kinematics
                .ik_nearest(&(tcp * tcp_from_flange), &last)
                .map_err(|error| PathError::Unreachable { step, error })?;
            if let Some((joint, jump_rad)) =
                (0..6).map(|j| (j, (q[j] - last[j]).abs())).find(|(_, d)| *d > MAX_STEP_JUMP_RAD)
            {
                return Err(PathError::Discontinuity { step, joint, jump_rad });
            }
            last = q;
        }
        let off_rad = (0..6).map(|j| (last[j] - to[j]).abs()).fold(0.0, f64::max);
        if off_rad > END_TOLERANCE_RAD {
            return Err(PathError::WrongBranch { off_rad });
        }
        Ok(check)
    }

    /// The path of a motion of `kind`.
    pub fn check(&self, kind: MotionKind, from: &Joints, to: &Joints) -> Result<PathCheck, PathError> {
        match kind {
            MotionKind::Joint => self.check_joint_path(from, to),
            MotionKind::Linear => self.check_linear_path(from, to),
        }
    }
}

/// One commanded motion as the guard saw it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CommandRecord {
    pub kind: MotionKind,
    /// The joint target sent (or refused).
    pub target: Joints,
    /// Its TCP pose in UR pose format.
    pub tcp: [f64; 6],
    pub accepted: bool,
}

/// An [`Arm`] that refuses any motion whose path leaves the envelope. Every command is
/// recorded, so a test can prove what was sent and that nothing outside the envelope was.
pub struct GuardedArm<A: Arm> {
    inner: A,
    guard: MotionGuard,
    pub commands: Vec<CommandRecord>,
    pub refusals: u64,
}

impl<A: Arm> GuardedArm<A> {
    pub fn new(inner: A, guard: MotionGuard) -> Self {
        Self { inner, guard, commands: Vec::new(), refusals: 0 }
    }

    /// The wrapped arm.
    pub fn inner_mut(&mut self) -> &mut A {
        &mut self.inner
    }

    fn guarded(
        &mut self,
        kind: MotionKind,
        target: &Joints,
        options: &MoveOptions,
        send: impl FnOnce(&mut A, &Joints, &MoveOptions) -> Result<MoveReport, ArmError>,
    ) -> Result<MoveReport, ArmError> {
        let tcp = pendant_array(&self.guard.tcp_of(target));
        let from = match self.inner.state() {
            Ok(s) => s.joints,
            Err(e) => {
                self.refusals += 1;
                self.commands.push(CommandRecord { kind, target: *target, tcp, accepted: false });
                return Err(ArmError::SafetyRefused {
                    reason: format!("cannot read the arm's joints to check the path: {e}"),
                });
            }
        };
        if let Err(e) = self.guard.check(kind, &from, target) {
            self.refusals += 1;
            self.commands.push(CommandRecord { kind, target: *target, tcp, accepted: false });
            tracing::error!(%kind, "motion refused by the safety envelope: {e}");
            return Err(ArmError::SafetyRefused { reason: e.to_string() });
        }
        self.commands.push(CommandRecord { kind, target: *target, tcp, accepted: true });
        send(&mut self.inner, target, options)
    }
}

impl<A: Arm> Arm for GuardedArm<A> {
    fn state(&mut self) -> Result<ArmState, ArmError> {
        self.inner.state()
    }
    fn flange_from_tcp(&self) -> Pose {
        self.inner.flange_from_tcp()
    }
    fn clock_s(&mut self) -> f64 {
        self.inner.clock_s()
    }
    fn move_joints(&mut self, target: &Joints, options: &MoveOptions) -> Result<MoveReport, ArmError> {
        self.guarded(MotionKind::Joint, target, options, |a, t, o| a.move_joints(t, o))
    }
    fn move_linear(&mut self, target: &Joints, options: &MoveOptions) -> Result<MoveReport, ArmError> {
        self.guarded(MotionKind::Linear, target, options, |a, t, o| a.move_linear(t, o))
    }
    fn stop(&mut self) -> Result<(), ArmError> {
        self.inner.stop()
    }
    fn protective_stop(&mut self) -> Result<Option<ProtectiveStop>, ArmError> {
        self.inner.protective_stop()
    }
    fn clear_protective_stop(&mut self) -> Result<(), ArmError> {
        self.inner.clear_protective_stop()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::tests::sim;
    use hpsg_hal::arm::{MotionLimits, MoveEnd};
    use hpsg_hal::geometry::top_down;
    use nalgebra::Vector3;
    use std::f64::consts::PI;

    /// The sim cell's home (cells/sim.toml `[motion]`).
    const HOME: Joints = [-0.6560, -1.5557, -1.4450, -1.7117, PI / 2.0, 2.4856];

    fn ik(cal: &Calibration, x: f64, y: f64, z: f64, yaw: f64, near: &Joints) -> Joints {
        let flange = top_down(Vector3::new(x, y, z), yaw) * cal.flange_from_tcp().inverse();
        cal.robot().ik_nearest(&flange, near).unwrap()
    }

    /// An arm that moves instantly and logs what it was sent.
    struct LogArm {
        joints: Joints,
        sent: Vec<(MotionKind, Joints)>,
        stops: u32,
    }

    impl Arm for LogArm {
        fn state(&mut self) -> Result<ArmState, ArmError> {
            Ok(ArmState {
                joints: self.joints,
                joint_velocities: [0.0; 6],
                base_from_flange: Pose::identity(),
                base_from_tcp: Pose::identity(),
                external_force_n: 0.0,
                protective_stop: None,
            })
        }
        fn flange_from_tcp(&self) -> Pose {
            Pose::identity()
        }
        fn clock_s(&mut self) -> f64 {
            0.0
        }
        fn move_joints(&mut self, target: &Joints, _: &MoveOptions) -> Result<MoveReport, ArmError> {
            self.sent.push((MotionKind::Joint, *target));
            self.joints = *target;
            Ok(report(target))
        }
        fn move_linear(&mut self, target: &Joints, _: &MoveOptions) -> Result<MoveReport, ArmError> {
            self.sent.push((MotionKind::Linear, *target));
            self.joints = *target;
            Ok(report(target))
        }
        fn stop(&mut self) -> Result<(), ArmError> {
            self.stops += 1;
            Ok(())
        }
        fn protective_stop(&mut self) -> Result<Option<ProtectiveStop>, ArmError> {
            Ok(None)
        }
        fn clear_protective_stop(&mut self) -> Result<(), ArmError> {
            Ok(())
        }
    }

    fn report(q: &Joints) -> MoveReport {
        MoveReport {
            end: MoveEnd::Reached,
            duration_s: 0.0,
            joints: *q,
            base_from_tcp: Pose::identity(),
            max_external_force_n: 0.0,
        }
    }

    #[test]
    fn inside_paths_pass_with_their_samples_and_clearance() {
        let cal = sim();
        let g = MotionGuard::for_calibration(&cal);
        let above = ik(&cal, 0.5, 0.0, 0.15, 0.3, &HOME);
        let at = ik(&cal, 0.5, 0.0, 0.03, 0.3, &above);
        let j = g.check_joint_path(&HOME, &above).unwrap();
        assert_eq!(j.samples as usize, JOINT_PATH_SAMPLES + 2);
        let l = g.check_linear_path(&above, &at).unwrap();
        // 12 cm in steps of at most 5 mm, plus the start.
        assert_eq!(l.samples, 25);
        assert!(l.min_clearance_m > 0.0 && l.min_clearance_m < 0.03, "{l:?}");
        let mut sum = PathCheck::EMPTY;
        sum.add(j);
        sum.add(l);
        assert_eq!(sum.verdict().samples_checked, j.samples + l.samples);
        assert_eq!(sum.verdict().min_clearance_m, j.min_clearance_m.min(l.min_clearance_m));
    }

    #[test]
    fn a_linear_path_below_the_table_is_refused_at_its_first_bad_step() {
        let cal = sim();
        let g = MotionGuard::for_calibration(&cal);
        let above = ik(&cal, 0.5, 0.0, 0.10, 0.0, &HOME);
        let below = ik(&cal, 0.5, 0.0, -0.02, 0.0, &above);
        match g.check_linear_path(&above, &below) {
            Err(PathError::Envelope(e)) => {
                // 0.10 m → -0.02 m in 5 mm steps: the minimum height is crossed near the end.
                let step = e.waypoint.unwrap();
                assert!((17..=24).contains(&step), "{e}");
            }
            other => panic!("expected an envelope refusal, got {other:?}"),
        }
        // The same two poses as a joint move are refused too (its end is below the table).
        assert!(matches!(g.check_joint_path(&above, &below), Err(PathError::Envelope(_))));
    }

    #[test]
    fn a_linear_path_to_another_ik_branch_is_refused() {
        let cal = sim();
        let g = MotionGuard::for_calibration(&cal);
        let above = ik(&cal, 0.5, 0.0, 0.15, 0.0, &HOME);
        let at = ik(&cal, 0.5, 0.0, 0.05, 0.0, &above);
        // The same grasp pose in another arm configuration (another IK branch, within the
        // joint limits): a straight line from `above` arrives on `at`'s branch instead.
        let flange = cal.robot().fk(&at);
        let far = |q: &Joints| (0..6).map(|j| (q[j] - at[j]).abs()).fold(0.0, f64::max);
        let other = *cal
            .robot()
            .ik(&flange)
            .unwrap()
            .as_slice()
            .iter()
            .filter(|q| cal.robot().limits.contains(q))
            .max_by(|a, b| far(a).total_cmp(&far(b)))
            .unwrap();
        assert!(far(&other) > 0.5, "the cell has a second branch for this pose");
        match g.check_linear_path(&above, &other) {
            Err(PathError::WrongBranch { off_rad }) => assert!(off_rad > 0.5, "{off_rad}"),
            r => panic!("expected a wrong-branch refusal, got {r:?}"),
        }
        // The commanded branch itself passes.
        g.check_linear_path(&above, &at).unwrap();
        // Not finite: refused before anything else.
        let mut nan = at;
        nan[2] = f64::NAN;
        assert!(matches!(g.check_linear_path(&above, &nan), Err(PathError::NotFinite { what: "target" })));
        assert!(matches!(g.check_joint_path(&nan, &above), Err(PathError::NotFinite { what: "start" })));
    }

    #[test]
    fn a_turn_in_place_is_walked_in_rotation_steps() {
        let cal = sim();
        let g = MotionGuard::for_calibration(&cal);
        let a = ik(&cal, 0.5, 0.0, 0.10, 0.0, &HOME);
        let b = ik(&cal, 0.5, 0.0, 0.10, 0.5, &a);
        // No translation: 0.5 rad in steps of at most 0.05 rad, plus the start.
        assert_eq!(g.check_linear_path(&a, &b).unwrap().samples, 11);
    }

    #[test]
    fn the_guarded_arm_sends_only_checked_paths_and_logs_everything() {
        let cal = sim();
        let g = MotionGuard::for_calibration(&cal);
        let mut arm = GuardedArm::new(LogArm { joints: HOME, sent: Vec::new(), stops: 0 }, g);
        let opts = MoveOptions::new(MotionLimits::TRANSIT);
        let above = ik(&cal, 0.5, 0.0, 0.15, 0.0, &HOME);
        arm.move_joints(&above, &opts).unwrap();
        let below = ik(&cal, 0.5, 0.0, -0.02, 0.0, &above);
        let e = arm.move_linear(&below, &opts).unwrap_err();
        assert!(matches!(e, ArmError::SafetyRefused { ref reason } if reason.contains("envelope")), "{e}");
        let at = ik(&cal, 0.5, 0.0, 0.03, 0.0, &above);
        arm.move_linear(&at, &opts).unwrap();
        arm.stop().unwrap();
        assert_eq!(arm.refusals, 1);
        let kinds: Vec<_> = arm.commands.iter().map(|c| (c.kind, c.accepted)).collect();
        assert_eq!(kinds, [(MotionKind::Joint, true), (MotionKind::Linear, false), (MotionKind::Linear, true)]);
        assert_eq!(arm.commands[1].target, below);
        // The refused motion never reached the arm; the others did, with exactly their joints.
        let inner = arm.inner_mut();
        assert_eq!(inner.sent, [(MotionKind::Joint, above), (MotionKind::Linear, at)]);
        assert_eq!(inner.stops, 1);
    }
}
