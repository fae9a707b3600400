//! The safety envelope as a property: over random Q maps, random valid calibrations and
//! random start joints (the IK solution of a random top-down pose over the table), the real path from Q map to executed command — `argmax` on the
//! maps, `plan_action` (grasp target, IK, the planner's path check), `run_grasp_primitive`
//! on a `GuardedArm` — never commands the arm
//!
//! * to a joint vector beyond a joint limit,
//! * to a TCP pose outside the envelope,
//! * along a path that leaves the envelope: every joint move is re-checked here at 200
//!   interpolated joint vectors (the guard samples 24) and every linear move at 100 points
//!   of its straight TCP line, independently of the guard's own sampling;
//!
//! and a calibration that is not valid (non-orthonormal rotation, NaN, an empty workspace)
//! is refused when it is parsed, before anything could move.

use hpsg_calib::config::Calibration;
use hpsg_calib::grasp::plan_action;
use hpsg_calib::guard::{GuardedArm, MotionGuard};
use hpsg_calib::heightmap::Heightmap;
use hpsg_hal::arm::{Arm, ArmError, ArmState, MoveEnd, MoveOptions, MoveReport, ProtectiveStop};
use hpsg_hal::geometry::{Pose, UrPose};
use hpsg_hal::grasp::{GraspPrimitiveConfig, NoObserver, run_grasp_primitive};
use hpsg_hal::gripper::{
    ActivationStatus, Gripper, GripperCommand, GripperError, GripperFault, GripperStatus, ObjectDetection,
};
use hpsg_hal::kinematics::Joints;
use hpsg_models::qmaps::{MASKED, QMaps};
use hpsg_models::select::argmax;
use proptest::prelude::*;
use std::f64::consts::PI;

/// The sim cell's home and drop-off (cells/sim.toml `[motion]`).
const HOME: Joints = [-0.6560, -1.5557, -1.4450, -1.7117, PI / 2.0, 2.4856];
const DROPOFF: UrPose = UrPose { x: 0.45, y: -0.53, z: 0.22, rx: PI, ry: 0.0, rz: 0.0 };
const S: usize = 224;

fn sim_calibration_text() -> String {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../calib/cells/sim.toml");
    std::fs::read_to_string(path).expect("calib/cells/sim.toml")
}

/// The sim calibration with the camera moved by `(dx, dy, dz)` m and tilted by `ax`, `ay`
/// rad about the base x and y axes (still an exact rotation), and the workspace shifted by
/// `wx` m along x.
fn perturbed_calibration(dx: f64, dy: f64, dz: f64, ax: f64, ay: f64, wx: f64) -> String {
    let base = [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]];
    let rx = [[1.0, 0.0, 0.0], [0.0, ax.cos(), -ax.sin()], [0.0, ax.sin(), ax.cos()]];
    let ry = [[ay.cos(), 0.0, ay.sin()], [0.0, 1.0, 0.0], [-ay.sin(), 0.0, ay.cos()]];
    let mul = |a: [[f64; 3]; 3], b: [[f64; 3]; 3]| {
        let mut c = [[0.0; 3]; 3];
        for i in 0..3 {
            for j in 0..3 {
                c[i][j] = (0..3).map(|k| a[i][k] * b[k][j]).sum();
            }
        }
        c
    };
    let r = mul(mul(ry, rx), base);
    let rows: Vec<String> =
        r.iter().map(|row| format!("    [{:.17}, {:.17}, {:.17}],", row[0], row[1], row[2])).collect();
    let text = sim_calibration_text();
    let text = text
        .replace("translation_m = [0.5, 0.0, 1.0]", &format!("translation_m = [{}, {}, {}]", 0.5 + dx, dy, 1.0 + dz));
    let text = text.replace(
        "rotation_matrix = [\n    [1.0, 0.0, 0.0],\n    [0.0, -1.0, 0.0],\n    [0.0, 0.0, -1.0],\n]",
        &format!("rotation_matrix = [\n{}\n]", rows.join("\n")),
    );
    text.replace("x_m = [0.276, 0.724]", &format!("x_m = [{}, {}]", 0.276 + wx, 0.724 + wx))
}

/// Where the arm is when the grasp is planned: the IK solution nearest home of a
/// top-down TCP pose `[x, y, z, yaw]` over the table (m, rad); home itself if unreachable.
fn start_joints(cal: &Calibration, [x, y, z, yaw]: [f64; 4]) -> Joints {
    let flange = hpsg_hal::geometry::top_down(nalgebra::Vector3::new(x, y, z), yaw) * cal.flange_from_tcp().inverse();
    cal.robot().ik_nearest(&flange, &HOME).unwrap_or(HOME)
}

/// An arm that reaches every target at once and logs what it was sent.
struct LogArm {
    joints: Joints,
    sent: Vec<(bool, Joints, Joints)>,
}

impl LogArm {
    fn moved(&mut self, linear: bool, target: &Joints) -> MoveReport {
        self.sent.push((linear, self.joints, *target));
        self.joints = *target;
        MoveReport {
            end: MoveEnd::Reached,
            duration_s: 0.0,
            joints: *target,
            base_from_tcp: Pose::identity(),
            max_external_force_n: 0.0,
        }
    }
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
        Ok(self.moved(false, target))
    }
    fn move_linear(&mut self, target: &Joints, _: &MoveOptions) -> Result<MoveReport, ArmError> {
        Ok(self.moved(true, target))
    }
    fn stop(&mut self) -> Result<(), ArmError> {
        Ok(())
    }
    fn protective_stop(&mut self) -> Result<Option<ProtectiveStop>, ArmError> {
        Ok(None)
    }
    fn clear_protective_stop(&mut self) -> Result<(), ArmError> {
        Ok(())
    }
}

/// A gripper that always holds what it closes on.
struct HoldingGripper {
    closed: bool,
}

impl Gripper for HoldingGripper {
    fn activate(&mut self) -> Result<GripperStatus, GripperError> {
        self.status()
    }
    fn status(&mut self) -> Result<GripperStatus, GripperError> {
        let p = if self.closed { 0.6 } else { 0.0 };
        Ok(GripperStatus {
            activation: ActivationStatus::Activated,
            object: if self.closed { ObjectDetection::ContactClosing } else { ObjectDetection::AtPosition },
            fault: GripperFault::None,
            requested_position: p,
            position: p,
        })
    }
    fn move_to(&mut self, command: &GripperCommand) -> Result<GripperStatus, GripperError> {
        self.closed = command.position > 0.5;
        self.status()
    }
}

/// A heightmap of a few boxes on the table, with some cells lacking depth.
fn heightmap(boxes: &[(usize, usize, usize, f32)], invalid_every: usize) -> Heightmap {
    let mut hm = Heightmap::new(S);
    hm.valid.fill(true);
    for &(row, col, side, height) in boxes {
        for r in row..(row + side).min(S) {
            for c in col..(col + side).min(S) {
                hm.height[r * S + c] = height;
            }
        }
    }
    for i in (0..S * S).step_by(invalid_every) {
        hm.valid[i] = false;
    }
    hm
}

/// Q maps of a smooth random field plus one spike, masked where the heightmap has no depth.
fn qmaps(hm: &Heightmap, seed: u64, spike: (usize, usize, usize)) -> QMaps {
    let mut q = QMaps::new(S);
    let data = q.as_mut_slice();
    for (i, v) in data.iter_mut().enumerate() {
        let cell = i % (S * S);
        let h = (i as u64 ^ seed).wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 40;
        *v = if hm.valid[cell] { (h as f32) / (1u64 << 24) as f32 } else { MASKED };
    }
    let (rotation, row, col) = spike;
    if hm.valid[row * S + col] {
        data[(rotation * S + row) * S + col] = 2.0;
    }
    q
}

/// Checks what was sent against the envelope, the joint limits and densely sampled paths.
fn check_sent(cal: &Calibration, sent: &[(bool, Joints, Joints)]) -> Result<(), TestCaseError> {
    let robot = cal.robot();
    let envelope = cal.envelope();
    let tcp = |q: &Joints| robot.fk(q) * cal.flange_from_tcp();
    for (i, (linear, from, to)) in sent.iter().enumerate() {
        prop_assert!(robot.limits.contains(to), "command {i} beyond a joint limit: {to:?}");
        prop_assert!(envelope.check_tcp(&tcp(to)).is_ok(), "command {i} ends outside the envelope: {to:?}");
        if *linear {
            let (a, b) = (tcp(from), tcp(to));
            for k in 0..=100 {
                let t = k as f64 / 100.0;
                let p = a.lerp_slerp(&b, t);
                prop_assert!(envelope.check_tcp(&p).is_ok(), "linear command {i} leaves the envelope at t = {t}");
            }
        } else {
            for k in 0..=200 {
                let t = k as f64 / 200.0;
                let q: Joints = std::array::from_fn(|j| from[j] + t * (to[j] - from[j]));
                let e = envelope.check_tcp(&tcp(&q));
                prop_assert!(e.is_ok(), "joint command {i} leaves the envelope at t = {t}: {e:?}");
            }
        }
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 2000, ..ProptestConfig::default() })]

    #[test]
    fn no_command_leaves_the_envelope_or_the_joint_limits(
        cam in (-0.03f64..0.03, -0.03f64..0.03, -0.05f64..0.05, -0.03f64..0.03, -0.03f64..0.03, -0.02f64..0.02),
        boxes in prop::collection::vec((0usize..S, 0usize..S, 4usize..40, 0.0f32..0.12), 0..6),
        invalid_every in 7usize..200,
        seed in any::<u64>(),
        spike in (0usize..8, 0usize..S, 0usize..S),
        start in (0.25f64..0.75, -0.35f64..0.3, 0.15f64..0.5, -PI..PI),
    ) {
        let text = perturbed_calibration(cam.0, cam.1, cam.2, cam.3, cam.4, cam.5);
        let cal = Calibration::from_toml_str(&text).expect("a small perturbation stays a valid calibration");
        let hm = heightmap(&boxes, invalid_every);
        let q = qmaps(&hm, seed, spike);
        let Some(best) = argmax(q.view()) else { return Ok(()) };
        let start = start_joints(&cal, [start.0, start.1, start.2, start.3]);
        let primitive = GraspPrimitiveConfig::standard(HOME, DROPOFF);
        let mut arm = GuardedArm::new(LogArm { joints: start, sent: Vec::new() }, MotionGuard::for_calibration(&cal));
        match plan_action(&cal, &hm, best.action, &start, &primitive) {
            Ok(plan) => {
                let mut gripper = HoldingGripper { closed: false };
                let _ = run_grasp_primitive(&mut arm, &mut gripper, &plan, &primitive, &mut NoObserver);
            }
            Err(_) => {
                // Refused at planning: nothing is sent (checked below: the log is empty).
            }
        }
        check_sent(&cal, &arm.inner_mut().sent)?;
    }
}

#[test]
fn invalid_calibrations_are_refused_when_parsed() {
    let good = sim_calibration_text();
    Calibration::from_toml_str(&good).expect("the sim calibration is valid");
    let cases = [
        ("    [0.0, -1.0, 0.0],", "    [0.0, -0.9, 0.0],"),
        ("translation_m = [0.5, 0.0, 1.0]", "translation_m = [0.5, nan, 1.0]"),
        ("x_m = [0.276, 0.724]", "x_m = [0.724, 0.276]"),
        ("resolution_m = 0.002", "resolution_m = 0.0"),
        ("fx = 600.0", "fx = -600.0"),
    ];
    for (from, to) in cases {
        assert!(good.contains(from), "sim.toml has no {from:?}");
        let bad = good.replacen(from, to, 1);
        assert!(Calibration::from_toml_str(&bad).is_err(), "accepted with {to:?}");
    }
}

/// The property above is only worth something if most cases move: 100 cases drawn from the
/// same ranges, most of which must plan and send the whole primitive (and pass the same
/// checks).
#[test]
fn most_cases_move_the_arm() {
    let mut state = 0x2545_F491_4F6C_DD1Du64;
    let mut next = |lo: f64, hi: f64| {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        lo + (hi - lo) * (state >> 11) as f64 / (1u64 << 53) as f64
    };
    let mut moved = 0;
    for case in 0..100u64 {
        let text = perturbed_calibration(
            next(-0.03, 0.03),
            next(-0.03, 0.03),
            next(-0.05, 0.05),
            next(-0.03, 0.03),
            next(-0.03, 0.03),
            next(-0.02, 0.02),
        );
        let cal = Calibration::from_toml_str(&text).unwrap();
        let boxes: Vec<_> = (0..3)
            .map(|_| {
                (next(0.0, 200.0) as usize, next(0.0, 200.0) as usize, next(4.0, 40.0) as usize, next(0.0, 0.12) as f32)
            })
            .collect();
        let hm = heightmap(&boxes, 50);
        let spike = (next(0.0, 8.0) as usize, next(0.0, S as f64) as usize, next(0.0, S as f64) as usize);
        let q = qmaps(&hm, case, spike);
        let best = argmax(q.view()).unwrap();
        let start = start_joints(&cal, [next(0.25, 0.75), next(-0.35, 0.3), next(0.15, 0.5), next(-PI, PI)]);
        let primitive = GraspPrimitiveConfig::standard(HOME, DROPOFF);
        let mut arm = GuardedArm::new(LogArm { joints: start, sent: Vec::new() }, MotionGuard::for_calibration(&cal));
        if let Ok(plan) = plan_action(&cal, &hm, best.action, &start, &primitive) {
            let mut gripper = HoldingGripper { closed: false };
            let _ = run_grasp_primitive(&mut arm, &mut gripper, &plan, &primitive, &mut NoObserver);
        }
        let sent = &arm.inner_mut().sent;
        check_sent(&cal, sent).unwrap();
        moved += usize::from(sent.len() >= 5);
    }
    assert!(moved >= 60, "only {moved} of 100 cases ran the primitive");
}
