//! # hpsg-calib — geometry between camera pixels and robot commands
//!
//! Owns: the camera model and calibration file, the heightmap projection, pixel to
//! base-frame grasp pose, the safety envelope, and camera-pose calibration.
//! Must not: talk to devices, run models, or depend on the simulator.
//!
//! | module | what |
//! |---|---|
//! | [`config`] | the calibration file (TOML v1): parse + validate into a [`Calibration`] |
//! | [`camera`] | pinhole + Brown-Conrady camera, depth scale, `base_from_camera` |
//! | [`workspace`] | workspace box and its 224 x 224 grid (cell <-> base-frame x, y) |
//! | [`heightmap`] | the heightmap type the policy sees |
//! | [`projection`] | RGB-D frame -> heightmap, precomputed rays, allocation-free |
//! | [`grasp`] | (rotation, row, col) -> grasp target -> TCP/flange pose -> IK, yaw symmetry |
//! | [`safety`] | the envelope every commanded TCP pose is checked against |
//! | [`guard`] | the path check of every motion, and the arm wrapper that enforces it |
//! | [`solve`] | `base_from_camera` + depth scale from point pairs (Umeyama + RANSAC) |
//! | [`synthetic`] | RGB-D frames of boxes on a table rendered through a camera model (tests, benches) |
//!
//! Conventions (frames, units, `a_from_b` naming) are those of [`hpsg_hal::geometry`];
//! kinematics are [`hpsg_hal::kinematics`]. Everything is metres and radians unless a key
//! or field name says otherwise (`_mm`, `_deg`).
//!
//! Typical use in the controller:
//!
//! ```no_run
//! use hpsg_calib::prelude::*;
//! let cal = Calibration::from_file("calib/cells/sim.toml")?;
//! let projector = HeightmapProjector::new(&cal)?;
//! let mut heightmap = projector.new_heightmap(); // allocate once
//! # let frame: hpsg_hal::frame::FrameView<'_> = todo!();
//! let stats = projector.project(&frame, &mut heightmap)?; // per frame, no allocation
//! let action = GraspAction { rotation: 3, row: 100, col: 120 }; // from the policy
//! # let primitive: hpsg_hal::grasp::GraspPrimitiveConfig = todo!();
//! let plan = plan_action(&cal, &heightmap, action, &[0.0, -1.57, 1.57, -1.57, -1.57, 0.0], &primitive)?;
//! println!("yaw {:.1} deg -> grasp joints {:?}", plan.grasp.yaw.to_degrees(), plan.at_grasp);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

pub mod camera;
pub mod config;
pub mod error;
pub mod grasp;
pub mod guard;
pub mod heightmap;
pub mod projection;
pub mod safety;
pub mod solve;
pub mod synthetic;
pub mod workspace;

pub use config::Calibration;
pub use error::CalibError;

use crate::camera::Distortion;
use crate::config::GraspConfig;
use crate::safety::SafetyEnvelope;
use crate::workspace::Workspace;
use hpsg_hal::geometry::{UrPose, tilt_from_down};
use nalgebra::Point3;
use serde::Serialize;
use std::path::Path;

/// The most used items, for `use hpsg_calib::prelude::*`.
pub mod prelude {
    pub use crate::camera::{CameraModel, Distortion, Intrinsics};
    pub use crate::config::{CALIBRATION_FILE_VERSION, Calibration, CalibrationFile};
    pub use crate::error::CalibError;
    pub use crate::grasp::{
        GraspAction, GraspError, GraspPlan, GraspTarget, ROTATIONS, action_of, grasp_target, plan_action, plan_grasp,
        plan_pose,
    };
    pub use crate::guard::{GuardedArm, MotionGuard};
    pub use crate::heightmap::{HEIGHTMAP_SIZE, Heightmap};
    pub use crate::projection::{HeightmapProjector, ProjectionError, ProjectionStats};
    pub use crate::safety::{EnvelopeError, SafetyEnvelope, Violation};
    pub use crate::solve::{CameraPoseSolution, PointPair, SolveError, SolveOptions, solve_camera_pose, solve_file};
    pub use crate::workspace::Workspace;
}

/// What `hpsg calib check FILE` prints for a valid file.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CalibSummary {
    pub path: String,
    pub name: String,
    pub version: u32,
    /// Kinematic parameter set (`official` or `sim`).
    pub kinematics: &'static str,
    pub image: [u32; 2],
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub distortion: Distortion,
    pub depth_scale: f64,
    /// `base_from_camera` in UR pose format.
    pub base_from_camera: UrPose,
    /// Optical centre above the table (m).
    pub camera_height_above_table_m: f64,
    /// Angle between the optical axis and straight down (deg).
    pub camera_tilt_deg: f64,
    /// Size of one pixel on the table at the workspace centre (mm); the heightmap cell is
    /// `workspace.resolution`: a pixel larger than a cell leaves cells empty.
    pub table_mm_per_pixel: f64,
    /// Image pixel of the workspace centre on the table.
    pub workspace_center_pixel: [f64; 2],
    pub workspace: Workspace,
    pub grasp: GraspConfig,
    /// `flange_from_tcp`.
    pub tcp_offset: UrPose,
    pub envelope: SafetyEnvelope,
    pub joint_limits_deg: [[f64; 2]; 6],
    /// The checks that passed.
    pub checks: Vec<&'static str>,
}

/// Checks a calibration file and summarises it (`hpsg calib check FILE`).
pub fn check_file(path: impl AsRef<Path>) -> Result<CalibSummary, CalibError> {
    let path = path.as_ref();
    let cal = Calibration::from_file(path)?;
    Ok(summarize(&cal, &path.display().to_string()))
}

/// The summary of a validated calibration.
pub fn summarize(cal: &Calibration, path: &str) -> CalibSummary {
    let cam = cal.camera();
    let k = cam.intrinsics;
    let ws = cal.workspace();
    let base_from_camera = cam.base_from_camera;
    // The optical frame looks along its +z; tilt_from_down measures the tool z axis.
    let tilt = tilt_from_down(&base_from_camera);
    let (cx_ws, cy_ws) = ws.center();
    let centre = Point3::new(cx_ws, cy_ws, ws.z_bottom);
    let centre_in_camera = base_from_camera.inverse_transform_point(&centre);
    let pixel = cam.project(&centre_in_camera).map(|p| [p.x, p.y]).unwrap_or([f64::NAN; 2]);
    let robot = cal.robot();
    let limits = std::array::from_fn(|j| [robot.limits.lower[j].to_degrees(), robot.limits.upper[j].to_degrees()]);
    CalibSummary {
        path: path.to_string(),
        name: cal.name().to_string(),
        version: cal.raw().version,
        kinematics: robot.name,
        image: [k.width, k.height],
        fx: k.fx,
        fy: k.fy,
        cx: k.cx,
        cy: k.cy,
        distortion: cam.distortion,
        depth_scale: cam.depth_scale,
        base_from_camera: UrPose::from_isometry(&base_from_camera),
        camera_height_above_table_m: base_from_camera.translation.vector.z - ws.z_bottom,
        camera_tilt_deg: tilt.to_degrees(),
        table_mm_per_pixel: centre_in_camera.z / k.fx * 1e3,
        workspace_center_pixel: pixel,
        workspace: *ws,
        grasp: *cal.grasp(),
        tcp_offset: *cal.tcp_offset(),
        envelope: *cal.envelope(),
        joint_limits_deg: limits,
        checks: vec![
            "syntax, types and unknown keys",
            "version",
            "all numbers finite",
            "image size, focal lengths, principal point",
            "distortion invertible over the image border",
            "depth scale within 10 % of 1",
            "camera rotation orthonormal and proper",
            "workspace square with 224 cells",
            "camera above the workspace, table corners visible",
            "grasp floor consistent with the envelope",
            "TCP offset plausible",
            "envelope contains the workspace",
            "joint limits within the UR5e range",
            "workspace corners and centre reachable top-down at all 8 rotations",
        ],
    }
}
