//! From a heightmap pixel and rotation index to a reachable, safe grasp.
//!
//! # The chain (DESIGN §3, step 7)
//!
//! 1. [`GraspAction`] `(rotation, row, col)`: the argmax of the policy's `8 x 224 x 224` Q maps.
//! 2. [`grasp_target`]: the cell centre in the base frame (see [`crate::workspace`]),
//!    `z = z_bottom + max(surface height + grasp.z_offset_m, grasp.min_height_above_table_m)`
//!    and `yaw = rotation x 22.5 deg`. A cell without valid depth is refused: its height is
//!    unknown, and descending to the table there could hit an object the camera did not see.
//! 3. [`GraspTarget::base_from_tcp`]: TCP pointing straight down, tool x (the fingers'
//!    closing direction) at `yaw` counter-clockwise about base +z, seen from above.
//! 4. [`plan_grasp`]: envelope check of the TCP pose, then IK **once** for every waypoint
//!    of the primitive — pre-grasp (nearest the current joints), grasp (nearest the
//!    pre-grasp), lift, drop-off — and the guard's check of every segment the arm will run
//!    ([`crate::guard::MotionGuard`]). The 2F-85 is symmetric, so `yaw` and `yaw + 180 deg`
//!    are the same grasp: both are planned and the valid one nearest the current joints (wrist
//!    3 above all) wins. The result is the [`GraspPlan`] the arm executes as it is.
//!
//! # Rotation index convention (shared with the models crate)
//!
//! Index `r` in `0..8` means tool-x yaw `r * 22.5 deg` in the **base** frame,
//! counter-clockwise seen from above (from +z), so the 8 bins cover 0..180 deg and the 180 deg
//! twin of each is the same grasp. Beware when rotating heightmap *images*: rows grow with
//! +y, so drawn with row 0 at the top the image is mirrored (y points down); a
//! counter-clockwise yaw in the base frame is a clockwise rotation of the drawn image.

use crate::config::Calibration;
use crate::guard::{MotionGuard, PathCheck, PathError};
use crate::heightmap::Heightmap;
use crate::safety::EnvelopeError;
use hpsg_hal::geometry::{wrap_angle, yaw_of};
pub use hpsg_hal::grasp::GraspPlan;
use hpsg_hal::grasp::{GraspCommand, GraspPrimitiveConfig};
use hpsg_hal::kinematics::{Joints, KinematicsError, joint_distance_sq};
use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// Number of grasp rotations (the paper's 8 bins): the one constant for the planner, the
/// models' pre/post-processing and the Q maps.
pub const ROTATIONS: usize = 8;

/// Yaw step between rotation bins: 22.5 deg.
pub const ROTATION_STEP_RAD: f64 = PI / ROTATIONS as f64;

/// Why a grasp cannot be planned.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GraspError {
    #[error("rotation index {0} outside 0..{ROTATIONS}")]
    InvalidRotation(usize),
    #[error("heightmap cell ({row}, {col}) outside the {size}x{size} grid")]
    OutsideHeightmap { row: usize, col: usize, size: usize },
    #[error("heightmap is {got} cells a side, the calibration's grid {expected}")]
    HeightmapSize { expected: usize, got: usize },
    #[error("heightmap cell ({row}, {col}) has no valid depth: its height is unknown")]
    NoDepth { row: usize, col: usize },
    #[error("base-frame point ({x:.4}, {y:.4}) m is outside the workspace grid")]
    OutsideWorkspace { x: f64, y: f64 },
    #[error("{what} is not finite")]
    NotFinite { what: &'static str },
    #[error(transparent)]
    Envelope(#[from] EnvelopeError),
    #[error("grasp at yaw {yaw_deg:.1} deg unreachable: {error}; at yaw + 180 deg: {flipped_error}")]
    Unreachable { yaw_deg: f64, error: Box<WaypointError>, flipped_error: Box<WaypointError> },
}

/// Why one yaw's plan failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WaypointError {
    #[error("{error} at the {waypoint} pose")]
    Ik { waypoint: &'static str, error: KinematicsError },
    #[error("{segment} refused: {error}")]
    Path { segment: &'static str, error: PathError },
}

/// Yaw (rad) of rotation index `rotation`, checked.
pub fn rotation_yaw(rotation: usize) -> Result<f64, GraspError> {
    if rotation >= ROTATIONS {
        return Err(GraspError::InvalidRotation(rotation));
    }
    Ok(bin_yaw_rad(rotation))
}

/// Yaw (rad) of bin `rotation`, modulo [`ROTATIONS`] (the one yaw helper; for indices
/// already known to be in range, e.g. loops over the bins).
pub fn bin_yaw_rad(rotation: usize) -> f64 {
    (rotation % ROTATIONS) as f64 * ROTATION_STEP_RAD
}

/// Nearest rotation index of a tool yaw, modulo 180 deg (the gripper's symmetry).
pub fn yaw_to_rotation(yaw: f64) -> usize {
    let bins = (yaw.rem_euclid(PI) / ROTATION_STEP_RAD).round() as usize;
    bins % ROTATIONS
}

/// A policy action: rotation bin and heightmap cell.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct GraspAction {
    pub rotation: usize,
    pub row: usize,
    pub col: usize,
}

/// Where an action aims: the grasp pose at the bin's yaw, and the surface under it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct GraspTarget {
    /// Grasp point (m) and the bin's yaw (rad); the plan may execute its 180 deg twin.
    pub pose: GraspCommand,
    /// Heightmap height at the cell (m above the table).
    pub surface_height_m: f64,
}

impl GraspTarget {
    /// TCP pose pointing down at the target, tool x at the bin's yaw.
    pub fn base_from_tcp(&self) -> Isometry3<f64> {
        self.pose.base_from_tcp()
    }
}

/// Step 2: the base-frame target of an action on a projected heightmap.
pub fn grasp_target(cal: &Calibration, heightmap: &Heightmap, action: GraspAction) -> Result<GraspTarget, GraspError> {
    let ws = cal.workspace();
    if heightmap.size != ws.size
        || heightmap.height.len() != ws.size * ws.size
        || heightmap.valid.len() != ws.size * ws.size
    {
        return Err(GraspError::HeightmapSize { expected: ws.size, got: heightmap.size });
    }
    let yaw = rotation_yaw(action.rotation)?;
    let (row, col) = (action.row, action.col);
    let (x, y) = ws.cell_center(row, col).ok_or(GraspError::OutsideHeightmap { row, col, size: ws.size })?;
    let idx = heightmap.index(row, col);
    if !heightmap.valid[idx] {
        return Err(GraspError::NoDepth { row, col });
    }
    let surface = heightmap.height[idx] as f64;
    if !surface.is_finite() {
        return Err(GraspError::NotFinite { what: "heightmap height" });
    }
    let g = cal.grasp();
    // VPG's rule: aim below the top surface, never below the planning floor.
    let z = ws.z_bottom + (surface + g.z_offset_m).max(g.min_height_above_table_m);
    Ok(GraspTarget { pose: GraspCommand { x, y, z, yaw }, surface_height_m: surface })
}

/// The inverse of steps 2-3: the action whose cell contains the TCP position and whose
/// rotation bin is nearest the tool yaw (mod 180 deg).
pub fn action_of(cal: &Calibration, base_from_tcp: &Isometry3<f64>) -> Result<GraspAction, GraspError> {
    let p = base_from_tcp.translation.vector;
    if p.iter().any(|v| !v.is_finite()) {
        return Err(GraspError::NotFinite { what: "TCP pose" });
    }
    let (row, col) = cal.workspace().cell_of(p.x, p.y).ok_or(GraspError::OutsideWorkspace { x: p.x, y: p.y })?;
    Ok(GraspAction { rotation: yaw_to_rotation(yaw_of(base_from_tcp)), row, col })
}

/// IK of one waypoint nearest `near`, named in the error.
fn waypoint_ik(
    cal: &Calibration,
    waypoint: &'static str,
    base_from_tcp: Isometry3<f64>,
    near: &Joints,
) -> Result<Joints, WaypointError> {
    cal.robot()
        .ik_nearest(&(base_from_tcp * cal.flange_from_tcp().inverse()), near)
        .map_err(|error| WaypointError::Ik { waypoint, error })
}

/// The pre-grasp joints of one yaw, nearest the current joints: what decides which of
/// the two symmetric yaws is preferred.
fn pre_grasp_of(
    cal: &Calibration,
    at: &GraspCommand,
    current: &Joints,
    primitive: &GraspPrimitiveConfig,
) -> Result<Joints, WaypointError> {
    waypoint_ik(cal, "pre-grasp", at.above(primitive.pre_grasp_height_m), current)
}

/// One yaw's plan from its pre-grasp joints: IK of every other waypoint and the guard's
/// check of every segment.
fn plan_yaw(
    cal: &Calibration,
    guard: &MotionGuard,
    at: &GraspCommand,
    current: &Joints,
    primitive: &GraspPrimitiveConfig,
    pre_grasp: Result<Joints, WaypointError>,
) -> Result<GraspPlan, WaypointError> {
    let ik = |waypoint: &'static str, base_from_tcp: Isometry3<f64>, near: &Joints| {
        waypoint_ik(cal, waypoint, base_from_tcp, near)
    };
    let pre_grasp = pre_grasp?;
    let at_grasp = ik("grasp", at.base_from_tcp(), &pre_grasp)?;
    let lift_height = (primitive.lift_z_m - at.z).max(primitive.pre_grasp_height_m);
    let lift = ik("lift", at.above(lift_height), &at_grasp)?;
    // Validated with the primitive config; an invalid pose is refused like an unreachable one.
    let dropoff_pose = primitive.dropoff.to_isometry().map_err(|_| WaypointError::Ik {
        waypoint: "drop-off",
        error: KinematicsError::NotFinite { what: "drop-off pose" },
    })?;
    let dropoff = ik("drop-off", dropoff_pose, &lift)?;
    let mut verdict = PathCheck::EMPTY;
    let segments: [(&'static str, bool, &Joints, &Joints); 6] = [
        ("approach", false, current, &pre_grasp),
        ("descent", true, &pre_grasp, &at_grasp),
        ("lift", true, &at_grasp, &lift),
        ("carry", false, &lift, &dropoff),
        ("return from the drop-off", false, &dropoff, &primitive.home),
        ("return after a miss", false, &lift, &primitive.home),
    ];
    for (segment, linear, from, to) in segments {
        let check = if linear { guard.check_linear_path(from, to) } else { guard.check_joint_path(from, to) };
        verdict.add(check.map_err(|error| WaypointError::Path { segment, error })?);
    }
    Ok(GraspPlan {
        grasp: *at,
        flipped: false,
        start: *current,
        pre_grasp,
        at_grasp,
        lift,
        dropoff,
        verdict: verdict.verdict(),
    })
}

/// Step 4: envelope check of the grasp pose, then the whole primitive planned for the
/// symmetric yaws; the valid one whose pre-grasp is nearest the current joints wins (the
/// bin's own yaw on a tie). The pre-grasp decides the order, so the preferred yaw is planned
/// first and its twin only if the preferred one is invalid: the same plan as planning both,
/// at half the cost when the first is valid.
pub fn plan_grasp(
    cal: &Calibration,
    target: &GraspTarget,
    current: &Joints,
    primitive: &GraspPrimitiveConfig,
) -> Result<GraspPlan, GraspError> {
    if current.iter().any(|v| !v.is_finite()) {
        return Err(GraspError::NotFinite { what: "current joints" });
    }
    target.pose.validate().map_err(|_| GraspError::NotFinite { what: "grasp target" })?;
    cal.envelope().check_tcp(&target.base_from_tcp())?;
    let guard = MotionGuard::for_calibration(cal);
    let yaw = wrap_angle(target.pose.yaw);
    let twin = wrap_angle(target.pose.yaw + PI);
    let at = |yaw: f64| GraspCommand { yaw, ..target.pose };
    let flip = |mut p: GraspPlan| {
        p.flipped = true;
        p
    };
    let (own, other) = (at(yaw), at(twin));
    let (own_pre, other_pre) =
        (pre_grasp_of(cal, &own, current, primitive), pre_grasp_of(cal, &other, current, primitive));
    // The twin goes first only when its pre-grasp is strictly nearer. (Without an own
    // pre-grasp the own plan fails at once and the twin is planned next.)
    let twin_first = match (&own_pre, &other_pre) {
        (Ok(a), Ok(b)) => joint_distance_sq(b, current) < joint_distance_sq(a, current),
        _ => false,
    };
    let plan = |at: &GraspCommand, pre| plan_yaw(cal, &guard, at, current, primitive, pre);
    let (own_plan, other_plan) = if twin_first {
        match plan(&other, other_pre) {
            Ok(b) => return Ok(flip(b)),
            Err(e) => (plan(&own, own_pre), Err(e)),
        }
    } else {
        match plan(&own, own_pre) {
            Ok(a) => return Ok(a),
            Err(e) => (Err(e), plan(&other, other_pre)),
        }
    };
    match (own_plan, other_plan) {
        (Ok(a), _) => Ok(a),
        (_, Ok(b)) => Ok(flip(b)),
        (Err(error), Err(flipped_error)) => Err(GraspError::Unreachable {
            yaw_deg: target.pose.yaw.to_degrees(),
            error: Box::new(error),
            flipped_error: Box::new(flipped_error),
        }),
    }
}

/// Steps 2-4 in one call.
pub fn plan_action(
    cal: &Calibration,
    heightmap: &Heightmap,
    action: GraspAction,
    current: &Joints,
    primitive: &GraspPrimitiveConfig,
) -> Result<GraspPlan, GraspError> {
    let target = grasp_target(cal, heightmap, action)?;
    plan_grasp(cal, &target, current, primitive)
}

/// A grasp pose from elsewhere (a scripted policy, a person) planned like an action: the
/// pose's yaw or its twin, every waypoint solved and checked.
pub fn plan_pose(
    cal: &Calibration,
    pose: &GraspCommand,
    current: &Joints,
    primitive: &GraspPrimitiveConfig,
) -> Result<GraspPlan, GraspError> {
    plan_grasp(cal, &GraspTarget { pose: *pose, surface_height_m: f64::NAN }, current, primitive)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::tests::{edited, sim};
    use crate::projection::HeightmapProjector;
    use crate::synthetic::{Scene, SceneBox, render};
    use hpsg_hal::geometry::{tilt_from_down, top_down};
    use hpsg_hal::kinematics::JointLimits;
    use nalgebra::Vector3;

    use hpsg_hal::geometry::UrPose;

    /// The sim cell's home (cells/sim.toml `[motion]`), out of the camera's view.
    const HOME: Joints = [-0.6560, -1.5557, -1.4450, -1.7117, PI / 2.0, 2.4856];

    /// The sim cell's primitive (cells/sim.toml `[motion]`).
    pub(crate) fn primitive() -> GraspPrimitiveConfig {
        GraspPrimitiveConfig::standard(HOME, UrPose::from_array([0.45, -0.53, 0.22, PI, 0.0, 0.0]))
    }

    /// Same arm configuration as HOME (shoulder/elbow/wrist signs): no flip of the arm.
    fn same_configuration(q: &Joints) -> bool {
        q[2].signum() == HOME[2].signum() && q[4].signum() == HOME[4].signum()
    }

    fn flat(cal: &Calibration, height: f32) -> Heightmap {
        let mut hm = Heightmap::new(cal.workspace().size);
        hm.height.fill(height);
        hm.valid.fill(true);
        hm
    }

    #[test]
    fn rotation_bins() {
        assert_eq!(rotation_yaw(0).unwrap(), 0.0);
        assert!((rotation_yaw(7).unwrap() - 157.5f64.to_radians()).abs() < 1e-12);
        assert_eq!(rotation_yaw(8).unwrap_err().to_string(), "rotation index 8 outside 0..8");
        for r in 0..ROTATIONS {
            let yaw = rotation_yaw(r).unwrap();
            assert_eq!(yaw_to_rotation(yaw), r);
            // The 180 deg twin is the same bin (symmetric gripper).
            assert_eq!(yaw_to_rotation(yaw + PI), r);
            assert_eq!(yaw_to_rotation(yaw - PI + 0.01), r);
        }
    }

    #[test]
    fn pixel_to_pose_to_pixel_round_trip_every_cell_and_rotation() {
        let cal = sim();
        let hm = flat(&cal, 0.05);
        let n = cal.workspace().size;
        for row in 0..n {
            for col in 0..n {
                for rotation in 0..ROTATIONS {
                    let action = GraspAction { rotation, row, col };
                    let target = grasp_target(&cal, &hm, action).unwrap();
                    assert_eq!(action_of(&cal, &target.base_from_tcp()).unwrap(), action);
                }
            }
        }
    }

    #[test]
    fn grasp_z_follows_surface_offset_and_floor() {
        let cal = sim();
        let t = grasp_target(&cal, &flat(&cal, 0.05), GraspAction { rotation: 2, row: 10, col: 20 }).unwrap().pose;
        assert!((t.z - 0.02).abs() < 1e-7, "{t:?}"); // 0.05 - 0.03
        assert!((t.x - (0.276 + 20.5 * 0.002)).abs() < 1e-12 && (t.y - (-0.224 + 10.5 * 0.002)).abs() < 1e-12);
        assert!((t.yaw - 45f64.to_radians()).abs() < 1e-12);
        let t = grasp_target(&cal, &flat(&cal, 0.0), GraspAction { rotation: 0, row: 10, col: 20 }).unwrap().pose;
        assert!((t.z - 0.015).abs() < 1e-12, "floor: {t:?}");
        let p = t.base_from_tcp();
        assert!(tilt_from_down(&p) < 1e-12);
    }

    #[test]
    fn bad_actions_are_errors() {
        let cal = sim();
        let mut hm = flat(&cal, 0.0);
        let e = grasp_target(&cal, &hm, GraspAction { rotation: 0, row: 224, col: 0 }).unwrap_err();
        assert_eq!(e.to_string(), "heightmap cell (224, 0) outside the 224x224 grid");
        let i = hm.index(5, 6);
        hm.valid[i] = false;
        let e = grasp_target(&cal, &hm, GraspAction { rotation: 0, row: 5, col: 6 }).unwrap_err();
        assert_eq!(e.to_string(), "heightmap cell (5, 6) has no valid depth: its height is unknown");
        let e = grasp_target(&cal, &Heightmap::new(10), GraspAction { rotation: 0, row: 0, col: 0 }).unwrap_err();
        assert!(matches!(e, GraspError::HeightmapSize { expected: 224, got: 10 }));
        // The right side but a short buffer (a hand-built heightmap): refused, not indexed.
        let action = GraspAction { rotation: 0, row: 223, col: 223 };
        let shorten: [fn(&mut Heightmap); 2] =
            [|h| h.height.truncate(h.height.len() - 1), |h| h.valid.truncate(h.valid.len() - 1)];
        for short in shorten {
            let mut bad = flat(&cal, 0.0);
            short(&mut bad);
            let e = grasp_target(&cal, &bad, action).unwrap_err();
            assert!(matches!(e, GraspError::HeightmapSize { expected: 224, got: 224 }), "{e}");
        }
        let e = action_of(&cal, &top_down(Vector3::new(0.9, 0.0, 0.1), 0.0)).unwrap_err();
        assert!(matches!(e, GraspError::OutsideWorkspace { .. }));
    }

    #[test]
    fn planned_grasps_reach_the_target_exactly_and_stay_in_limits() {
        let cal = sim();
        let hm = flat(&cal, 0.04);
        let robot = cal.robot();
        let mut flips = 0;
        for row in (0..224).step_by(37).chain([223]) {
            for col in (0..224).step_by(37).chain([223]) {
                for rotation in 0..ROTATIONS {
                    let action = GraspAction { rotation, row, col };
                    let target = grasp_target(&cal, &hm, action).unwrap();
                    let plan = plan_action(&cal, &hm, action, &HOME, &primitive()).unwrap();
                    for q in plan.targets() {
                        assert!(robot.limits.contains(&q));
                        assert!(same_configuration(&q), "{q:?}");
                    }
                    assert_eq!(plan.start, HOME);
                    // FK of the grasp joints, through the TCP offset, lands on the target with
                    // exactly the plan's yaw (the yaw the arm will execute).
                    let tcp = robot.fk(&plan.at_grasp) * cal.flange_from_tcp();
                    let p = tcp.translation.vector;
                    let t = &plan.grasp;
                    assert!((p - Vector3::new(t.x, t.y, t.z)).norm() < 1e-9);
                    assert!(tilt_from_down(&tcp) < 1e-9);
                    assert!(wrap_angle(yaw_of(&tcp) - t.yaw).abs() < 1e-9);
                    // The same grasp as the action's bin, modulo the gripper's symmetry.
                    let dyaw = wrap_angle(t.yaw - target.pose.yaw);
                    assert!(dyaw.abs() < 1e-9 || (dyaw.abs() - PI).abs() < 1e-9);
                    assert_eq!(plan.flipped, dyaw.abs() > 1.0);
                    // Pre-grasp straight above, lift higher still, same yaw.
                    let pre = robot.fk(&plan.pre_grasp) * cal.flange_from_tcp();
                    assert!((pre.translation.z - t.z - 0.12).abs() < 1e-9);
                    assert!(wrap_angle(yaw_of(&pre) - t.yaw).abs() < 1e-9);
                    let lift = robot.fk(&plan.lift) * cal.flange_from_tcp();
                    // Lift to the primitive's lift height, or the pre-grasp height above a
                    // grasp that is already higher.
                    assert!((lift.translation.z - 0.25f64.max(t.z + 0.12)).abs() < 1e-9, "{}", lift.translation.z);
                    assert!(plan.verdict.samples_checked > 100 && plan.verdict.min_clearance_m >= 0.0);
                    flips += plan.flipped as usize;
                    cal.envelope().check_tcp(&tcp).unwrap();
                }
            }
        }
        // With the twin available the wrist takes the shorter way, so some yaws are executed
        // as their twin.
        assert!(flips > 0);
    }

    /// The rule as it reads: plan both yaws, keep the valid one whose pre-grasp is nearest
    /// (the bin's own yaw on a tie). `plan_grasp` plans the twin only when needed; it must
    /// give the same plan or the same errors, on the open cell and on a cell whose wrist 3
    /// range forces the twin or makes both fail.
    #[test]
    fn planning_the_preferred_yaw_first_equals_planning_both() {
        let tight = edited(
            "kinematics = \"sim\"",
            "kinematics = \"sim\"\njoint_limits_deg = [[-360, 360], [-360, 360], [-180, 180], [-360, 360], [-360, 360], [47, 237]]",
        );
        let (mut compared, mut flipped, mut failed) = (0, 0, 0);
        // A drop-off beyond the arm's reach: both yaws fail, at the same waypoint.
        let mut unreachable_dropoff = primitive();
        unreachable_dropoff.dropoff = UrPose::from_array([2.0, 0.0, 0.22, PI, 0.0, 0.0]);
        let cells = [
            (sim(), primitive()),
            (Calibration::from_toml_str(&tight).unwrap(), primitive()),
            (sim(), unreachable_dropoff),
        ];
        for (cal, primitive) in cells {
            let primitive = || primitive;
            let guard = MotionGuard::for_calibration(&cal);
            let hm = flat(&cal, 0.04);
            for rotation in 0..ROTATIONS {
                for (row, col) in [(0, 0), (20, 20), (112, 112), (200, 40), (223, 223), (5, 210)] {
                    let target = grasp_target(&cal, &hm, GraspAction { rotation, row, col }).unwrap();
                    let both = |yaw: f64| {
                        let at = GraspCommand { yaw: wrap_angle(yaw), ..target.pose };
                        plan_yaw(&cal, &guard, &at, &HOME, &primitive(), pre_grasp_of(&cal, &at, &HOME, &primitive()))
                    };
                    let want = match (both(target.pose.yaw), both(target.pose.yaw + PI)) {
                        (Ok(a), Ok(b))
                            if joint_distance_sq(&b.pre_grasp, &HOME) < joint_distance_sq(&a.pre_grasp, &HOME) =>
                        {
                            Ok(GraspPlan { flipped: true, ..b })
                        }
                        (Ok(a), _) => Ok(a),
                        (Err(_), Ok(b)) => Ok(GraspPlan { flipped: true, ..b }),
                        (Err(a), Err(b)) => Err((a.to_string(), b.to_string())),
                    };
                    let got = plan_grasp(&cal, &target, &HOME, &primitive());
                    match (got, want) {
                        (Ok(g), Ok(w)) => {
                            assert_eq!(g, w, "rotation {rotation} cell ({row}, {col})");
                            flipped += g.flipped as usize;
                        }
                        (Err(GraspError::Unreachable { error, flipped_error, .. }), Err((a, b))) => {
                            assert_eq!((error.to_string(), flipped_error.to_string()), (a, b));
                            failed += 1;
                        }
                        (g, w) => panic!("rotation {rotation} cell ({row}, {col}): {g:?} vs {w:?}"),
                    }
                    compared += 1;
                }
            }
        }
        assert_eq!(compared, 3 * ROTATIONS * 6);
        assert!(flipped > 0, "the twin was never chosen");
        assert_eq!(failed, ROTATIONS * 6, "only the unreachable drop-off fails, every time");
        eprintln!("{compared} targets, {flipped} flipped, {failed} unreachable both ways");
    }

    #[test]
    fn symmetric_twin_keeps_wrist_3_within_tight_limits() {
        // A cell whose wrist 3 may only turn +-95 deg around home (e.g. a camera cable on the gripper).
        let text = edited(
            "kinematics = \"sim\"",
            "kinematics = \"sim\"\njoint_limits_deg = [[-360, 360], [-360, 360], [-180, 180], [-360, 360], [-360, 360], [47, 237]]",
        );
        let cal = Calibration::from_toml_str(&text).unwrap();
        let hm = flat(&cal, 0.04);
        let lim = cal.robot().limits;
        let mut flipped = 0;
        for rotation in 0..ROTATIONS {
            for (row, col) in [(20, 20), (112, 112), (200, 40)] {
                let action = GraspAction { rotation, row, col };
                let plan = plan_action(&cal, &hm, action, &HOME, &primitive()).unwrap();
                for q in plan.targets() {
                    assert!(q[5] >= lim.lower[5] && q[5] <= lim.upper[5]);
                    // The plan keeps HOME's arm configuration: the twin absorbed the yaw
                    // instead of a wrist flip.
                    assert!(same_configuration(&q), "{q:?}");
                }
                flipped += plan.flipped as usize;
            }
        }
        assert!(flipped > 0, "the twin yaw was never needed");
        assert_ne!(lim, JointLimits::UR5E);
    }

    #[test]
    fn envelope_and_reach_failures_are_errors_not_clamps() {
        let cal = sim();
        let below = GraspTarget { pose: GraspCommand { x: 0.5, y: 0.0, z: 0.005, yaw: 0.0 }, surface_height_m: 0.0 };
        let e = plan_grasp(&cal, &below, &HOME, &primitive()).unwrap_err();
        assert!(matches!(e, GraspError::Envelope(_)), "{e}");
        assert!(e.to_string().contains("below the minimum 0.0100 m above the table"), "{e}");
        // Inside the envelope's box but beyond the arm: reported for both yaws.
        let far = GraspTarget { pose: GraspCommand { x: 0.8, y: 0.3, z: 0.55, yaw: 0.3 }, surface_height_m: 0.0 };
        let e = plan_grasp(&cal, &far, &HOME, &primitive()).unwrap_err();
        assert!(matches!(e, GraspError::Unreachable { .. }), "{e}");
        assert!(e.to_string().starts_with("grasp at yaw 17.2 deg unreachable: pose unreachable"), "{e}");
    }

    #[test]
    fn rendered_marker_round_trip_lands_within_2_mm() {
        // Pixel -> pose -> IK -> FK against synthetic data: a 4 mm square, 1 cm tall marker at
        // known points on the table; the cell the policy would pick (the one holding the
        // marker's centre) must see the marker, and the executed TCP lands within 2 mm of it.
        let cal = sim();
        let projector = HeightmapProjector::new(&cal).unwrap();
        let mut hm = projector.new_heightmap();
        for (mx, my) in [(0.5, 0.0), (0.3012, -0.2043), (0.7107, 0.1999), (0.4421, 0.1313), (0.6633, -0.0871)] {
            let half = 0.002;
            let marker =
                SceneBox { min: [mx - half, my - half, 0.0], max: [mx + half, my + half, 0.01], color: [255, 0, 0] };
            let scene = Scene { table_z: 0.0, table_color: [50, 50, 50], boxes: vec![marker] };
            let frame = render(cal.camera(), &scene, 0.0001);
            projector.project(&frame.view(), &mut hm).unwrap();
            let target = top_down(Vector3::new(mx, my, 0.05), 0.0);
            let action = action_of(&cal, &target).unwrap();
            let i = hm.index(action.row, action.col);
            assert!((hm.height[i] - 0.01).abs() < 1e-3, "marker not seen at its cell: {}", hm.height[i]);
            let plan = plan_action(&cal, &hm, action, &HOME, &primitive()).unwrap();
            let tcp = cal.robot().fk(&plan.at_grasp) * cal.flange_from_tcp();
            let p = tcp.translation.vector;
            let err = ((p.x - mx).powi(2) + (p.y - my).powi(2)).sqrt();
            assert!(err < 2e-3, "TCP {err} m from the marker");
        }
    }
}
