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
//! 4. [`plan_grasp`]: envelope check of the TCP pose, then `base_from_flange =
//!    base_from_tcp * tcp_from_flange` and IK nearest the current joints. The 2F-85 is
//!    symmetric, so `yaw` and `yaw + 180 deg` are the same grasp: both are solved and the one
//!    whose joints (wrist 3 above all) stay within limits and nearest the current joints wins.
//!
//! # Rotation index convention (shared with the models crate)
//!
//! Index `r` in `0..8` means tool-x yaw `r * 22.5 deg` in the **base** frame,
//! counter-clockwise seen from above (from +z), so the 8 bins cover 0..180 deg and the 180 deg
//! twin of each is the same grasp. Beware when rotating heightmap *images*: rows grow with
//! +y, so drawn with row 0 at the top the image is mirrored (y points down); a
//! counter-clockwise yaw in the base frame is a clockwise rotation of the drawn image.

use crate::config::Calibration;
use crate::heightmap::Heightmap;
use crate::safety::EnvelopeError;
use hpsg_hal::geometry::{UrPose, top_down, wrap_angle, yaw_of};
use hpsg_hal::kinematics::{Joints, KinematicsError, joint_distance_sq};
use nalgebra::{Isometry3, Vector3};
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// Number of grasp rotations (the paper's 8 bins).
pub const NUM_ROTATIONS: usize = 8;

/// Yaw step between rotation bins: 22.5 deg.
pub const ROTATION_STEP_RAD: f64 = PI / NUM_ROTATIONS as f64;

/// Why a grasp cannot be planned.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GraspError {
    #[error("rotation index {0} outside 0..{NUM_ROTATIONS}")]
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
    Unreachable { yaw_deg: f64, error: KinematicsError, flipped_error: KinematicsError },
}

/// Yaw (rad) of rotation index `rotation`.
pub fn rotation_yaw(rotation: usize) -> Result<f64, GraspError> {
    if rotation >= NUM_ROTATIONS {
        return Err(GraspError::InvalidRotation(rotation));
    }
    Ok(rotation as f64 * ROTATION_STEP_RAD)
}

/// Nearest rotation index of a tool yaw, modulo 180 deg (the gripper's symmetry).
pub fn yaw_to_rotation(yaw: f64) -> usize {
    let bins = (yaw.rem_euclid(PI) / ROTATION_STEP_RAD).round() as usize;
    bins % NUM_ROTATIONS
}

/// A policy action: rotation bin and heightmap cell.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct GraspAction {
    pub rotation: usize,
    pub row: usize,
    pub col: usize,
}

/// A grasp in the base frame: TCP position (m) and tool yaw (rad).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct GraspTarget {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub yaw_rad: f64,
    /// Heightmap height at the cell (m above the table).
    pub surface_height_m: f64,
}

impl GraspTarget {
    /// TCP pose pointing down at the target, tool x at `yaw_rad`.
    pub fn base_from_tcp(&self) -> Isometry3<f64> {
        top_down(Vector3::new(self.x, self.y, self.z), self.yaw_rad)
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
    Ok(GraspTarget { x, y, z, yaw_rad: yaw, surface_height_m: surface })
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

/// A grasp ready for the motion side: poses, the executed yaw and the joint target.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GraspPlan {
    pub target: GraspTarget,
    /// The yaw actually executed: `target.yaw_rad` or its 180 deg twin (wrapped to (-pi, pi]).
    pub yaw_rad: f64,
    /// Whether the 180 deg twin was chosen.
    pub flipped: bool,
    pub base_from_tcp: Isometry3<f64>,
    pub base_from_flange: Isometry3<f64>,
    /// IK solution nearest the current joints, within the limits.
    pub joints: Joints,
}

impl GraspPlan {
    /// The TCP pose as the pendant shows it.
    pub fn tcp_pose(&self) -> UrPose {
        UrPose::from_isometry(&self.base_from_tcp)
    }
    /// The flange pose as the pendant shows it (TCP offset zero).
    pub fn flange_pose(&self) -> UrPose {
        UrPose::from_isometry(&self.base_from_flange)
    }
}

/// Step 4: envelope check, IK for both symmetric yaws, the nearer valid one wins.
pub fn plan_grasp(cal: &Calibration, target: &GraspTarget, current: &Joints) -> Result<GraspPlan, GraspError> {
    if current.iter().any(|v| !v.is_finite()) {
        return Err(GraspError::NotFinite { what: "current joints" });
    }
    let base_from_tcp = target.base_from_tcp();
    cal.envelope().check_tcp(&base_from_tcp)?;
    let tcp_from_flange = cal.flange_from_tcp().inverse();
    let robot = cal.robot();
    let solve = |yaw: f64| {
        let tcp = top_down(Vector3::new(target.x, target.y, target.z), yaw);
        let flange = tcp * tcp_from_flange;
        robot.ik_nearest(&flange, current).map(|q| (tcp, flange, q))
    };
    let yaw = wrap_angle(target.yaw_rad);
    let twin = wrap_angle(target.yaw_rad + PI);
    let plan = |(tcp, flange, q): (Isometry3<f64>, Isometry3<f64>, Joints), yaw: f64, flipped: bool| GraspPlan {
        target: *target,
        yaw_rad: yaw,
        flipped,
        base_from_tcp: tcp,
        base_from_flange: flange,
        joints: q,
    };
    match (solve(yaw), solve(twin)) {
        (Ok(a), Ok(b)) => {
            if joint_distance_sq(&b.2, current) < joint_distance_sq(&a.2, current) {
                Ok(plan(b, twin, true))
            } else {
                Ok(plan(a, yaw, false))
            }
        }
        (Ok(a), Err(_)) => Ok(plan(a, yaw, false)),
        (Err(_), Ok(b)) => Ok(plan(b, twin, true)),
        (Err(error), Err(flipped_error)) => {
            Err(GraspError::Unreachable { yaw_deg: target.yaw_rad.to_degrees(), error, flipped_error })
        }
    }
}

/// Steps 2-4 in one call.
pub fn plan_action(
    cal: &Calibration,
    heightmap: &Heightmap,
    action: GraspAction,
    current: &Joints,
) -> Result<GraspPlan, GraspError> {
    let target = grasp_target(cal, heightmap, action)?;
    plan_grasp(cal, &target, current)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::tests::{edited, sim};
    use crate::projection::HeightmapProjector;
    use crate::synthetic::{Scene, SceneBox, render};
    use hpsg_hal::geometry::tilt_from_down;
    use hpsg_hal::kinematics::JointLimits;

    /// A home pose above the workspace: TCP ~0.3 m over its centre pointing down, elbow up.
    /// In the UR base frame the workspace (x > 0) lies where the arm points with the base
    /// turned ~165 deg (at q1 = 0 the arm points along -x).
    const HOME: Joints = [2.871, -1.590, 1.693, -1.672, -1.571, 0.0];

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
        for r in 0..NUM_ROTATIONS {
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
                for rotation in 0..NUM_ROTATIONS {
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
        let t = grasp_target(&cal, &flat(&cal, 0.05), GraspAction { rotation: 2, row: 10, col: 20 }).unwrap();
        assert!((t.z - 0.02).abs() < 1e-7, "{t:?}"); // 0.05 - 0.03
        assert!((t.x - (0.276 + 20.5 * 0.002)).abs() < 1e-12 && (t.y - (-0.224 + 10.5 * 0.002)).abs() < 1e-12);
        assert!((t.yaw_rad - 45f64.to_radians()).abs() < 1e-12);
        let t = grasp_target(&cal, &flat(&cal, 0.0), GraspAction { rotation: 0, row: 10, col: 20 }).unwrap();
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
                for rotation in 0..NUM_ROTATIONS {
                    let plan = plan_action(&cal, &hm, GraspAction { rotation, row, col }, &HOME).unwrap();
                    assert!(robot.limits.contains(&plan.joints));
                    // Nearest HOME: same arm configuration, no base swing.
                    assert!(plan.joints[2] > 0.0 && plan.joints[4] < 0.0, "{:?}", plan.joints);
                    assert!((plan.joints[0] - HOME[0]).abs() < 60f64.to_radians(), "{:?}", plan.joints);
                    assert!((plan.joints[5] - HOME[5]).abs() <= PI / 2.0 + 1e-9, "{:?}", plan.joints);
                    // FK of the joint target, through the TCP offset, lands on the target.
                    let tcp = robot.fk(&plan.joints) * cal.flange_from_tcp();
                    let p = tcp.translation.vector;
                    let t = &plan.target;
                    assert!((p - Vector3::new(t.x, t.y, t.z)).norm() < 1e-9);
                    assert!(tilt_from_down(&tcp) < 1e-9);
                    // Same grasp modulo the gripper's symmetry.
                    let dyaw = wrap_angle(yaw_of(&tcp) - t.yaw_rad);
                    assert!(dyaw.abs() < 1e-9 || (dyaw.abs() - PI).abs() < 1e-9);
                    assert_eq!(plan.flipped, dyaw.abs() > 1.0);
                    flips += plan.flipped as usize;
                    cal.envelope().check_tcp(&plan.base_from_tcp).unwrap();
                }
            }
        }
        // With the twin available wrist 3 never turns more than 90 deg from HOME, so about half
        // of the yaws are executed as their twin.
        assert!(flips > 0);
    }

    #[test]
    fn symmetric_twin_keeps_wrist_3_within_tight_limits() {
        // A cell whose wrist 3 may only turn +-95 deg (e.g. a camera cable on the gripper).
        let text = edited(
            "kinematics = \"sim\"",
            "kinematics = \"sim\"\njoint_limits_deg = [[-360, 360], [-360, 360], [-180, 180], [-360, 360], [-360, 360], [-95, 95]]",
        );
        let cal = Calibration::from_toml_str(&text).unwrap();
        let hm = flat(&cal, 0.04);
        let lim = cal.robot().limits;
        let mut flipped = 0;
        for rotation in 0..NUM_ROTATIONS {
            for (row, col) in [(20, 20), (112, 112), (200, 40)] {
                let action = GraspAction { rotation, row, col };
                let plan = plan_action(&cal, &hm, action, &HOME).unwrap();
                assert!(plan.joints[5] >= lim.lower[5] && plan.joints[5] <= lim.upper[5]);
                // The plan keeps HOME's arm configuration (elbow up, wrist 2 negative, base
                // within 45 deg): the twin absorbed the yaw instead of a wrist flip.
                assert!(plan.joints[2] > 0.0 && plan.joints[4] < 0.0, "{:?}", plan.joints);
                assert!((plan.joints[0] - HOME[0]).abs() < 45f64.to_radians(), "{:?}", plan.joints);
                flipped += plan.flipped as usize;
            }
        }
        assert!(flipped > 0, "the twin yaw was never needed");
        assert_ne!(lim, JointLimits::UR5E);
    }

    #[test]
    fn envelope_and_reach_failures_are_errors_not_clamps() {
        let cal = sim();
        let below = GraspTarget { x: 0.5, y: 0.0, z: 0.005, yaw_rad: 0.0, surface_height_m: 0.0 };
        let e = plan_grasp(&cal, &below, &HOME).unwrap_err();
        assert!(matches!(e, GraspError::Envelope(_)), "{e}");
        assert!(e.to_string().contains("below the minimum 0.0100 m above the table"), "{e}");
        // Inside the envelope's box but beyond the arm: reported for both yaws.
        let far = GraspTarget { x: 0.8, y: 0.3, z: 0.55, yaw_rad: 0.3, surface_height_m: 0.0 };
        let e = plan_grasp(&cal, &far, &HOME).unwrap_err();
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
            let plan = plan_action(&cal, &hm, action, &HOME).unwrap();
            let tcp = cal.robot().fk(&plan.joints) * cal.flange_from_tcp();
            let p = tcp.translation.vector;
            let err = ((p.x - mx).powi(2) + (p.y - my).powi(2)).sqrt();
            assert!(err < 2e-3, "TCP {err} m from the marker");
        }
    }
}
