//! The calibration file (TOML, contract version 1) and its validation.
//!
//! One file per cell describes everything geometric the controller needs: the camera
//! (intrinsics, distortion, depth scale, pose in the base frame), the workspace and its
//! heightmap grid, the grasp z rules, the TCP offset of the gripper, the safety envelope and
//! which kinematic model the arm uses. [`Calibration::from_file`] parses it into a
//! [`Calibration`] that is valid by construction ("parse, don't validate"): every field is
//! checked once here, and code downstream never re-checks.
//!
//! # Format
//!
//! See `calib/cells/sim.toml` for a complete, commented example. Units are in the key names
//! (`_m`, `_deg`, `_rad`); unknown keys are errors (a typo must not silently fall back to a
//! default). Rotations are given either as `rotation_matrix` (rows; checked orthonormal to
//! 1e-6 with det +1) or as `rotation_vector_rad` (axis * angle, as the UR pendant shows).
//!
//! # What is checked
//!
//! Syntax, types, unknown keys, `version`; every number finite; image size within the frame
//! contract's capacity; focal lengths > 0; principal point inside the image; distortion
//! invertible along the image border; depth scale within 10 % of 1; camera rotation
//! orthonormal and proper; workspace ranges non-empty, square, exactly 224 cells at the
//! resolution; camera above the workspace and every table-level workspace corner inside
//! the image; grasp z rules consistent with the safety envelope; TCP offset plausible;
//! envelope containing the workspace footprint; joint limits within the UR5e's; and every
//! workspace corner and the centre, at the lowest and the highest grasp height the planner
//! can produce (floor; workspace top + `grasp.z_offset_m`), reachable with a top-down TCP at each of the 8 grasp rotations (or their 180 deg twins).

use crate::camera::{CameraModel, Distortion, Intrinsics};
use crate::error::CalibError;
use crate::grasp::{ROTATIONS, rotation_yaw};
use crate::safety::SafetyEnvelope;
use crate::workspace::Workspace;
use hpsg_hal::frame::{MAX_HEIGHT, MAX_WIDTH};
use hpsg_hal::geometry::{GeometryError, UrPose, rotation_from_matrix, top_down};
use hpsg_hal::kinematics::{JointLimits, ParamSet, UrParams};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;
use std::path::Path;

/// The calibration file contract version this build reads and writes.
pub const CALIBRATION_FILE_VERSION: u32 = 1;

/// Tolerance on `|R^T R - I|` for a rotation matrix written in a file (9 printed digits
/// leave ~1e-9; 1e-6 still catches a hand-edited or transposed-and-mangled matrix).
pub const ROTATION_TOLERANCE: f64 = 1e-6;

/// The file as written: every section, unvalidated. Serialise it to write a file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibrationFile {
    /// Contract version, [`CALIBRATION_FILE_VERSION`].
    pub version: u32,
    /// Cell name for logs and reports.
    #[serde(default)]
    pub name: String,
    pub camera: CameraSection,
    pub workspace: WorkspaceSection,
    pub grasp: GraspSection,
    pub tool: ToolSection,
    pub safety: SafetySection,
    pub robot: RobotSection,
}

/// `[camera]`
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraSection {
    /// Image size in pixels (colour = registered depth).
    pub width: u32,
    pub height: u32,
    /// Focal lengths and principal point, pixels (OpenCV convention: integer = pixel centre).
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    /// Brown-Conrady coefficients; all zero if omitted.
    #[serde(default)]
    pub distortion: Distortion,
    /// Unitless correction on metric depth (true = measured x depth_scale); 1 if omitted.
    #[serde(default = "one")]
    pub depth_scale: f64,
    /// Optical frame (x right, y down, z forward) in the base frame.
    pub base_from_camera: PoseSection,
}

fn one() -> f64 {
    1.0
}

/// A pose in a file: translation + exactly one of the two rotation forms.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoseSection {
    pub translation_m: [f64; 3],
    /// Rotation matrix, rows.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rotation_matrix: Option<[[f64; 3]; 3]>,
    /// Rotation vector (axis * angle), radians.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rotation_vector_rad: Option<[f64; 3]>,
}

/// `[workspace]`: the heightmap volume in the base frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WorkspaceSection {
    pub x_m: [f64; 2],
    pub y_m: [f64; 2],
    /// `[z_bottom, z_top]`: table top and the ceiling of the volume.
    pub z_m: [f64; 2],
    /// Heightmap cell side (0.002 m for the 224-cell, 0.448 m grid).
    pub resolution_m: f64,
}

/// `[grasp]`: how the grasp z follows from the heightmap.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GraspSection {
    /// Added to the surface height at the chosen cell (negative: close the fingers below the
    /// top of the object).
    pub z_offset_m: f64,
    /// Planning floor: grasp TCP z is never planned below table + this. A planning rule
    /// (like VPG's), not the safety check; must be >= `safety.min_height_above_table_m`.
    pub min_height_above_table_m: f64,
}

/// `[tool]`
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ToolSection {
    /// `flange_from_tcp` in the pendant's TCP format `[x, y, z, rx, ry, rz]` (m, rad). Tool x
    /// must be the fingers' closing direction; z the approach direction.
    pub tcp_offset: [f64; 6],
}

/// `[safety]`: the envelope every commanded TCP pose must stay in.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SafetySection {
    pub x_m: [f64; 2],
    pub y_m: [f64; 2],
    pub z_m: [f64; 2],
    /// TCP never below table (`workspace.z_m[0]`) + this.
    pub min_height_above_table_m: f64,
    /// Maximum tilt of the tool z axis from straight down; unlimited if omitted.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_tilt_deg: Option<f64>,
}

/// `[robot]`
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotSection {
    /// `"official"` (real UR5e) or `"sim"` (the MuJoCo twin's model).
    pub kinematics: ParamSet,
    /// Tighter joint limits `[[min, max]; 6]` in degrees (e.g. for cable management); the
    /// UR5e's own if omitted.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub joint_limits_deg: Option<[[f64; 2]; 6]>,
}

/// Grasp z rules, validated.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct GraspConfig {
    pub z_offset_m: f64,
    pub min_height_above_table_m: f64,
}

/// A validated calibration. Only [`Calibration::from_file`], [`Calibration::from_toml_str`]
/// and [`Calibration::from_raw`] make one.
#[derive(Debug, Clone, PartialEq)]
pub struct Calibration {
    name: String,
    camera: CameraModel,
    workspace: Workspace,
    grasp: GraspConfig,
    tcp_offset: UrPose,
    flange_from_tcp: Isometry3<f64>,
    envelope: SafetyEnvelope,
    robot: UrParams,
    raw: CalibrationFile,
}

impl Calibration {
    /// Reads and validates a calibration file.
    pub fn from_file(path: impl AsRef<Path>) -> Result<Self, CalibError> {
        let path = path.as_ref();
        let text = hpsg_hal::text_file::read_bounded(path, hpsg_hal::text_file::MAX_CONFIG_BYTES)
            .map_err(|error| CalibError::Io { path: path.into(), error })?;
        Self::parse(&text, path)
    }

    /// Parses and validates calibration TOML text (`<string>` in messages).
    pub fn from_toml_str(text: &str) -> Result<Self, CalibError> {
        Self::parse(text, Path::new("<string>"))
    }

    fn parse(text: &str, path: &Path) -> Result<Self, CalibError> {
        let raw: CalibrationFile =
            toml::from_str(text).map_err(|e| CalibError::Parse { path: path.into(), message: e.to_string() })?;
        Self::from_raw(raw)
    }

    /// Validates an in-memory file (e.g. one the simulator built from its scene).
    pub fn from_raw(raw: CalibrationFile) -> Result<Self, CalibError> {
        if raw.version != CALIBRATION_FILE_VERSION {
            return Err(CalibError::Version { found: raw.version, supported: CALIBRATION_FILE_VERSION });
        }
        check_finite(&raw)?;
        let camera = camera_from(&raw.camera)?;
        let w = &raw.workspace;
        let workspace = Workspace::new(w.x_m, w.y_m, w.z_m, w.resolution_m)?;
        let s = &raw.safety;
        let envelope =
            SafetyEnvelope::new(s.x_m, s.y_m, s.z_m, workspace.z_bottom, s.min_height_above_table_m, s.max_tilt_deg)?;
        let grasp = grasp_from(&raw.grasp, &workspace, &envelope)?;
        let tcp_offset = UrPose::from_array(raw.tool.tcp_offset);
        let flange_from_tcp = tool_from(&tcp_offset)?;
        let robot = robot_from(&raw.robot)?;
        check_envelope_covers_workspace(&envelope, &workspace)?;
        check_visibility(&camera, &workspace)?;
        let cal = Calibration {
            name: raw.name.clone(),
            camera,
            workspace,
            grasp,
            tcp_offset,
            flange_from_tcp,
            envelope,
            robot,
            raw,
        };
        cal.check_reach()?;
        Ok(cal)
    }

    /// Cell name from the file.
    pub fn name(&self) -> &str {
        &self.name
    }
    /// The camera model (intrinsics, distortion, depth scale, `base_from_camera`).
    pub fn camera(&self) -> &CameraModel {
        &self.camera
    }
    /// The workspace volume and heightmap grid.
    pub fn workspace(&self) -> &Workspace {
        &self.workspace
    }
    /// Grasp z rules.
    pub fn grasp(&self) -> &GraspConfig {
        &self.grasp
    }
    /// `flange_from_tcp` as the pendant shows it.
    pub fn tcp_offset(&self) -> &UrPose {
        &self.tcp_offset
    }
    /// `flange_from_tcp`.
    pub fn flange_from_tcp(&self) -> &Isometry3<f64> {
        &self.flange_from_tcp
    }
    /// The safety envelope.
    pub fn envelope(&self) -> &SafetyEnvelope {
        &self.envelope
    }
    /// Kinematic parameters with the cell's joint limits.
    pub fn robot(&self) -> &UrParams {
        &self.robot
    }
    /// The file as parsed.
    pub fn raw(&self) -> &CalibrationFile {
        &self.raw
    }

    /// The same calibration with another TCP offset (validated again): for tools that try an
    /// offset before writing it to the file.
    pub fn with_tcp_offset(&self, tcp_offset: [f64; 6]) -> Result<Self, CalibError> {
        let mut raw = self.raw.clone();
        raw.tool.tcp_offset = tcp_offset;
        Self::from_raw(raw)
    }

    /// The same calibration with another camera pose and depth scale (validated again), e.g.
    /// from [`crate::solve`].
    pub fn with_camera_pose(&self, base_from_camera: &Isometry3<f64>, depth_scale: f64) -> Result<Self, CalibError> {
        let mut raw = self.raw.clone();
        raw.camera.base_from_camera = PoseSection::from_isometry(base_from_camera);
        raw.camera.depth_scale = depth_scale;
        Self::from_raw(raw)
    }

    /// The file as TOML text.
    pub fn to_toml_string(&self) -> Result<String, CalibError> {
        toml::to_string_pretty(&self.raw)
            .map_err(|e| CalibError::invalid("<serialise>", format!("cannot write the calibration as TOML: {e}")))
    }

    /// Every workspace corner and the centre, at the lowest and the highest grasp height the
    /// planner can produce, must be reachable top-down at each grasp rotation (or its 180 deg twin):
    /// otherwise the policy can choose grasps the arm cannot execute.
    fn check_reach(&self) -> Result<(), CalibError> {
        let w = &self.workspace;
        let z_low = w.z_bottom + self.grasp.min_height_above_table_m;
        let mut points: Vec<(f64, f64)> = w.corners().to_vec();
        points.push(w.center());
        let tcp_from_flange = self.flange_from_tcp.inverse();
        // The highest grasp the planner can produce: surface at the workspace top + offset.
        let z_high = (w.z_top + self.grasp.z_offset_m).max(z_low);
        for z in [z_low, z_high] {
            for &(x, y) in &points {
                for r in 0..ROTATIONS {
                    let yaw = rotation_yaw(r).unwrap_or(0.0);
                    let mut first_err = None;
                    let mut ok = false;
                    for y2 in [yaw, yaw + PI] {
                        let base_from_flange = top_down(Vector3::new(x, y, z), y2) * tcp_from_flange;
                        match self.robot.ik(&base_from_flange) {
                            Ok(_) => {
                                ok = true;
                                break;
                            }
                            Err(e) => {
                                first_err.get_or_insert(e);
                            }
                        }
                    }
                    if !ok && let Some(error) = first_err {
                        return Err(CalibError::Unreachable { x, y, z, yaw_deg: yaw.to_degrees(), error });
                    }
                }
            }
        }
        Ok(())
    }
}

impl PoseSection {
    /// A pose section (rotation matrix form) for writing a file.
    pub fn from_isometry(pose: &Isometry3<f64>) -> Self {
        let t = pose.translation.vector;
        let m = pose.rotation.to_rotation_matrix();
        Self {
            translation_m: [t.x, t.y, t.z],
            rotation_matrix: Some(std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)]))),
            rotation_vector_rad: None,
        }
    }
}

fn finite(key: &str, v: f64) -> Result<(), CalibError> {
    if v.is_finite() { Ok(()) } else { Err(CalibError::NotFinite { key: key.to_string(), value: v }) }
}

fn finite_all(key: &str, vs: &[f64]) -> Result<(), CalibError> {
    for (i, &v) in vs.iter().enumerate() {
        finite(&format!("{key}[{i}]"), v)?;
    }
    Ok(())
}

/// TOML accepts `nan` and `inf`; no geometry survives them.
fn check_finite(raw: &CalibrationFile) -> Result<(), CalibError> {
    let c = &raw.camera;
    for (k, v) in [("camera.fx", c.fx), ("camera.fy", c.fy), ("camera.cx", c.cx), ("camera.cy", c.cy)] {
        finite(k, v)?;
    }
    finite("camera.depth_scale", c.depth_scale)?;
    let d = &c.distortion;
    finite_all("camera.distortion (k1, k2, p1, p2, k3)", &[d.k1, d.k2, d.p1, d.p2, d.k3])?;
    let p = &c.base_from_camera;
    finite_all("camera.base_from_camera.translation_m", &p.translation_m)?;
    if let Some(m) = &p.rotation_matrix {
        finite_all("camera.base_from_camera.rotation_matrix", m.as_flattened())?;
    }
    if let Some(v) = &p.rotation_vector_rad {
        finite_all("camera.base_from_camera.rotation_vector_rad", v)?;
    }
    let w = &raw.workspace;
    finite_all("workspace.x_m", &w.x_m)?;
    finite_all("workspace.y_m", &w.y_m)?;
    finite_all("workspace.z_m", &w.z_m)?;
    finite("workspace.resolution_m", w.resolution_m)?;
    finite("grasp.z_offset_m", raw.grasp.z_offset_m)?;
    finite("grasp.min_height_above_table_m", raw.grasp.min_height_above_table_m)?;
    finite_all("tool.tcp_offset", &raw.tool.tcp_offset)?;
    let s = &raw.safety;
    finite_all("safety.x_m", &s.x_m)?;
    finite_all("safety.y_m", &s.y_m)?;
    finite_all("safety.z_m", &s.z_m)?;
    finite("safety.min_height_above_table_m", s.min_height_above_table_m)?;
    if let Some(t) = s.max_tilt_deg {
        finite("safety.max_tilt_deg", t)?;
    }
    if let Some(l) = &raw.robot.joint_limits_deg {
        finite_all("robot.joint_limits_deg", l.as_flattened())?;
    }
    Ok(())
}

fn camera_from(c: &CameraSection) -> Result<CameraModel, CalibError> {
    if c.width == 0 || c.height == 0 || c.width as usize > MAX_WIDTH || c.height as usize > MAX_HEIGHT {
        return Err(CalibError::invalid(
            "camera.width/height",
            format!("{}x{} outside 1x1 .. {MAX_WIDTH}x{MAX_HEIGHT} (the frame contract's capacity)", c.width, c.height),
        ));
    }
    for (key, f) in [("camera.fx", c.fx), ("camera.fy", c.fy)] {
        if f <= 0.0 {
            return Err(CalibError::invalid(key, format!("focal length must be > 0 pixels, got {f}")));
        }
    }
    let (w, h) = (c.width as f64, c.height as f64);
    if !(c.cx > -0.5 && c.cx < w - 0.5 && c.cy > -0.5 && c.cy < h - 0.5) {
        return Err(CalibError::invalid(
            "camera.cx/cy",
            format!("principal point ({}, {}) outside the {}x{} image", c.cx, c.cy, c.width, c.height),
        ));
    }
    if !(0.9..=1.1).contains(&c.depth_scale) {
        return Err(CalibError::invalid(
            "camera.depth_scale",
            format!(
                "{} is more than 10 % from 1: this is a unitless correction of metric depth (the frame header \
                 carries the units); a sensor that far off needs repair, not calibration",
                c.depth_scale
            ),
        ));
    }
    let intrinsics = Intrinsics { width: c.width, height: c.height, fx: c.fx, fy: c.fy, cx: c.cx, cy: c.cy };
    let base_from_camera = pose_from("camera.base_from_camera", &c.base_from_camera)?;
    let camera = CameraModel::new(intrinsics, c.distortion, c.depth_scale, base_from_camera);
    check_distortion(&camera)?;
    Ok(camera)
}

/// The distortion must be invertible where pixels exist; for a radial model that folds, the
/// fold shows at the image border first, so walking the border every 8 pixels is enough.
fn check_distortion(camera: &CameraModel) -> Result<(), CalibError> {
    if camera.distortion.is_zero() {
        return Ok(());
    }
    let (w, h) = (camera.intrinsics.width as f64 - 1.0, camera.intrinsics.height as f64 - 1.0);
    let mut border = Vec::new();
    let mut t = 0.0;
    while t <= w {
        border.push((t, 0.0));
        border.push((t, h));
        t += 8.0;
    }
    let mut t = 0.0;
    while t <= h {
        border.push((0.0, t));
        border.push((w, t));
        t += 8.0;
    }
    border.extend([(w, 0.0), (0.0, h), (w, h)]);
    for (u, v) in border {
        let ok = camera.ray(u, v).and_then(|r| camera.project(&Point3::from(r))).is_some_and(|p| {
            // The inverse must be the inverse (Newton can converge to a folded branch).
            (p.x - u).abs() < 1e-6 && (p.y - v).abs() < 1e-6
        });
        if !ok {
            return Err(CalibError::invalid(
                "camera.distortion",
                format!("the model cannot be inverted at pixel ({u}, {v}): the coefficients fold the image"),
            ));
        }
    }
    Ok(())
}

fn pose_from(key: &'static str, p: &PoseSection) -> Result<Isometry3<f64>, CalibError> {
    let rotation = match (&p.rotation_matrix, &p.rotation_vector_rad) {
        (Some(m), None) => {
            let r = rotation_from_matrix(m, ROTATION_TOLERANCE).map_err(|error| CalibError::Rotation { key, error })?;
            UnitQuaternion::from_rotation_matrix(&r)
        }
        (None, Some(v)) => UnitQuaternion::from_scaled_axis(Vector3::from(*v)),
        _ => {
            return Err(CalibError::invalid(key, "give exactly one of rotation_matrix or rotation_vector_rad"));
        }
    };
    Ok(Isometry3::from_parts(Translation3::from(Vector3::from(p.translation_m)), rotation))
}

fn grasp_from(g: &GraspSection, w: &Workspace, env: &SafetyEnvelope) -> Result<GraspConfig, CalibError> {
    let height = w.z_top - w.z_bottom;
    if g.z_offset_m.abs() > height {
        return Err(CalibError::invalid(
            "grasp.z_offset_m",
            format!("|{}| m exceeds the workspace height {height} m", g.z_offset_m),
        ));
    }
    if g.min_height_above_table_m < env.min_height_above_table {
        return Err(CalibError::invalid(
            "grasp.min_height_above_table_m",
            format!(
                "{} m is below safety.min_height_above_table_m = {} m: planned grasps would be refused by the \
                 envelope",
                g.min_height_above_table_m, env.min_height_above_table
            ),
        ));
    }
    if w.z_bottom + g.min_height_above_table_m >= w.z_top {
        return Err(CalibError::invalid("grasp.min_height_above_table_m", "is above the workspace top"));
    }
    Ok(GraspConfig { z_offset_m: g.z_offset_m, min_height_above_table_m: g.min_height_above_table_m })
}

fn tool_from(tcp: &UrPose) -> Result<Isometry3<f64>, CalibError> {
    let iso =
        tcp.to_isometry().map_err(|error: GeometryError| CalibError::Rotation { key: "tool.tcp_offset", error })?;
    let len = iso.translation.vector.norm();
    // A 2F-85 with coupling is ~0.15-0.175 m; beyond 0.4 m it is not a gripper but a typo
    // (mm for m) that would drive the flange 0.4 m off the intended point.
    if len > 0.4 {
        return Err(CalibError::invalid(
            "tool.tcp_offset",
            format!("TCP {len:.3} m from the flange is implausible (2F-85: ~0.15 m); units are metres"),
        ));
    }
    Ok(iso)
}

fn robot_from(r: &RobotSection) -> Result<UrParams, CalibError> {
    let params = r.kinematics.params();
    let Some(deg) = r.joint_limits_deg else {
        return Ok(params);
    };
    let limits = JointLimits::new(deg.map(|l| l[0].to_radians()), deg.map(|l| l[1].to_radians()))
        .map_err(|error| CalibError::Robot { key: "robot.joint_limits_deg", error })?;
    Ok(params.with_limits(limits))
}

fn check_envelope_covers_workspace(env: &SafetyEnvelope, w: &Workspace) -> Result<(), CalibError> {
    let inside = env.x[0] <= w.x_min && env.x[1] >= w.x_max && env.y[0] <= w.y_min && env.y[1] >= w.y_max;
    if !inside {
        return Err(CalibError::invalid(
            "safety",
            format!(
                "the envelope x {:?} y {:?} must contain the workspace x [{}, {}] y [{}, {}], or grasps the policy \
                 may choose would be refused",
                env.x, env.y, w.x_min, w.x_max, w.y_min, w.y_max
            ),
        ));
    }
    if env.z[1] < w.z_top {
        return Err(CalibError::invalid(
            "safety.z_m",
            format!("max {} m is below the workspace top {} m", env.z[1], w.z_top),
        ));
    }
    Ok(())
}

fn check_visibility(camera: &CameraModel, w: &Workspace) -> Result<(), CalibError> {
    let cam_z = camera.base_from_camera.translation.vector.z;
    if cam_z <= w.z_top {
        return Err(CalibError::invalid(
            "camera.base_from_camera.translation_m",
            format!("camera at z = {cam_z} m is not above the workspace top z = {} m", w.z_top),
        ));
    }
    let k = &camera.intrinsics;
    for (x, y) in w.corners() {
        let z = w.z_bottom;
        let pixel = camera.project_base(&Point3::new(x, y, z));
        let visible = pixel.is_some_and(|p| camera.in_image(&p));
        if !visible {
            let pixel = match pixel {
                Some(p) => format!("({:.1}, {:.1})", p.x, p.y),
                None => "(behind the camera)".to_string(),
            };
            return Err(CalibError::NotVisible { x, y, z, pixel, width: k.width, height: k.height });
        }
    }
    Ok(())
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// The sample sim cell, shipped in `calib/cells/sim.toml`.
    pub(crate) const SIM_TOML: &str = include_str!("../cells/sim.toml");

    pub(crate) fn sim() -> Calibration {
        Calibration::from_toml_str(SIM_TOML).unwrap()
    }

    /// The sample with `from` (which must occur exactly once) replaced by `to`.
    pub(crate) fn edited(from: &str, to: &str) -> String {
        assert_eq!(SIM_TOML.matches(from).count(), 1, "{from:?} must occur once in sim.toml");
        SIM_TOML.replace(from, to)
    }

    fn err(from: &str, to: &str) -> String {
        Calibration::from_toml_str(&edited(from, to)).unwrap_err().to_string()
    }

    #[test]
    fn sample_sim_cell_is_valid() {
        let cal = sim();
        assert_eq!(cal.name(), "sim");
        assert_eq!(cal.workspace().size, 224);
        assert_eq!(cal.robot().name, "sim");
        assert!((cal.flange_from_tcp().translation.vector.z - 0.145).abs() < 1e-12);
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("cells/sim.toml");
        let summary = crate::check_file(&path).unwrap();
        assert!((summary.camera_height_above_table_m - 1.0).abs() < 1e-12);
        assert!(summary.camera_tilt_deg.abs() < 1e-9);
        assert!((summary.workspace_center_pixel[0] - 319.5).abs() < 1e-9);
        // 1.0 m / 600 px: 1.67 mm per pixel, finer than the 2 mm cells.
        assert!((summary.table_mm_per_pixel - 1.0 / 600.0 * 1e3).abs() < 1e-9);
        let json = serde_json::to_string(&summary).unwrap();
        assert!(json.contains("\"kinematics\":\"sim\""), "{json}");
    }

    #[test]
    fn file_round_trips_through_toml() {
        let cal = sim();
        let text = cal.to_toml_string().unwrap();
        let again = Calibration::from_toml_str(&text).unwrap();
        assert_eq!(again.raw(), cal.raw());
    }

    #[test]
    fn io_and_syntax_errors() {
        let e = Calibration::from_file("/nonexistent/cell.toml").unwrap_err().to_string();
        assert!(e.starts_with("cannot read calibration file /nonexistent/cell.toml:"), "{e}");
        let e = Calibration::from_toml_str("version = ").unwrap_err().to_string();
        assert!(e.starts_with("<string>: TOML parse error at line 1"), "{e}");
    }

    #[test]
    fn unknown_keys_are_errors() {
        let e = err("fx = 600.0", "fx = 600.0\nfocal = 600.0");
        assert!(e.contains("unknown field `focal`"), "{e}");
        let e = err("version = 1", "version = 1\ncomment = \"x\"");
        assert!(e.contains("unknown field `comment`"), "{e}");
        let e = err("k3 = 0.0 }", "k3 = 0.0, k4 = 0.1 }");
        assert!(e.contains("unknown field `k4`"), "{e}");
        // A typo in a unit suffix is caught, not defaulted.
        let e = err("max_tilt_deg = 5.0", "max_tilt_rad = 0.1");
        assert!(e.contains("unknown field `max_tilt_rad`"), "{e}");
    }

    #[test]
    fn missing_sections_and_version() {
        let e = err("[robot]\nkinematics = \"sim\"\n", "");
        assert!(e.contains("missing field `robot`"), "{e}");
        let e = err("version = 1", "version = 2");
        assert_eq!(e, "unsupported calibration file version 2; this build reads version 1");
        let e = err("kinematics = \"sim\"", "kinematics = \"ur10\"");
        assert!(e.contains("unknown variant `ur10`, expected `official` or `sim`"), "{e}");
    }

    #[test]
    fn non_finite_numbers() {
        let e = err("fy = 600.0", "fy = nan");
        assert_eq!(e, "camera.fy = NaN is not finite");
        let e = err("z_m = [0.0, 0.3]", "z_m = [0.0, inf]");
        assert_eq!(e, "workspace.z_m[1] = inf is not finite");
    }

    #[test]
    fn camera_intrinsics_errors() {
        let e = err("fx = 600.0", "fx = -600.0");
        assert_eq!(e, "camera.fx: focal length must be > 0 pixels, got -600");
        let e = err("cy = 239.5", "cy = 480.0");
        assert_eq!(e, "camera.cx/cy: principal point (319.5, 480) outside the 640x480 image");
        let e = err("width = 640", "width = 2000");
        assert!(e.contains("2000x480 outside 1x1 .. 1280x720"), "{e}");
        let e = err("depth_scale = 1.0", "depth_scale = 0.001");
        assert!(e.starts_with("camera.depth_scale: 0.001 is more than 10 % from 1"), "{e}");
        // Strong barrel distortion folds the image over before its corners.
        let e = err("k1 = 0.0,", "k1 = -1.5,");
        assert!(e.starts_with("camera.distortion: the model cannot be inverted at pixel"), "{e}");
    }

    #[test]
    fn rotation_errors() {
        let e = err("[0.0, -1.0, 0.0],", "[0.0, -1.0, 0.01],");
        assert!(
            e.starts_with("camera.base_from_camera: rotation matrix is not orthonormal: max |R^T R - I| = 1.000e-2"),
            "{e}"
        );
        // The whole chain, as `{:#}` of anyhow prints it, states the cause once.
        let error = Calibration::from_toml_str(&edited("[0.0, -1.0, 0.0],", "[0.0, -1.0, 0.01],")).unwrap_err();
        let mut chain = error.to_string();
        let mut source = std::error::Error::source(&error);
        while let Some(s) = source {
            chain.push_str(&format!(": {s}"));
            source = s.source();
        }
        assert_eq!(chain.matches("not orthonormal").count(), 1, "{chain}");
        let e = err("[0.0, -1.0, 0.0],", "[0.0, 1.0, 0.0],");
        assert_eq!(
            e,
            "camera.base_from_camera: rotation matrix is a reflection (det = -1.000000); a rotation has det = +1"
        );
        let e = err(
            "translation_m = [0.5, 0.0, 1.0]",
            "translation_m = [0.5, 0.0, 1.0]\nrotation_vector_rad = [3.14159, 0, 0]",
        );
        assert_eq!(e, "camera.base_from_camera: give exactly one of rotation_matrix or rotation_vector_rad");
        // The rotation-vector form is accepted on its own.
        let text = edited(
            "rotation_matrix = [\n    [1.0, 0.0, 0.0],\n    [0.0, -1.0, 0.0],\n    [0.0, 0.0, -1.0],\n]",
            "rotation_vector_rad = [3.141592653589793, 0.0, 0.0]",
        );
        let cal = Calibration::from_toml_str(&text).unwrap();
        let m = cal.camera().base_from_camera.rotation.to_rotation_matrix();
        assert!((m[(1, 1)] + 1.0).abs() < 1e-12 && (m[(2, 2)] + 1.0).abs() < 1e-12);
    }

    #[test]
    fn workspace_errors() {
        let e = err("x_m = [0.276, 0.724]", "x_m = [0.276, 0.700]");
        assert!(e.contains("x span 0.4240 m and y span 0.4480 m must be equal"), "{e}");
        let e = err("resolution_m = 0.002", "resolution_m = 0.004");
        assert!(e.contains("= 112.000 cells; the policy's heightmap needs exactly 224"), "{e}");
        let e = err("z_m = [0.0, 0.3]", "z_m = [0.3, 0.0]");
        assert_eq!(e, "workspace.z_m: range [0.3, 0] is empty: min must be < max");
    }

    #[test]
    fn camera_placement_errors() {
        let e = err("translation_m = [0.5, 0.0, 1.0]", "translation_m = [0.5, 0.0, 0.25]");
        assert_eq!(
            e,
            "camera.base_from_camera.translation_m: camera at z = 0.25 m is not above the workspace top z = 0.3 m"
        );
        // A long lens does not see the corners of the workspace.
        let e = Calibration::from_toml_str(&edited("fx = 600.0", "fx = 1600.0").replace("fy = 600.0", "fy = 1600.0"))
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("workspace corner (0.276, -0.224, 0.000) m is not visible: it projects to pixel"), "{e}");
        assert!(e.ends_with("outside the 640x480 image"), "{e}");
    }

    #[test]
    fn workspace_outside_reach_is_an_error() {
        // Shift the whole cell 0.4 m further out: the far corners leave the UR5e's reach.
        let text = SIM_TOML
            .replace("x_m = [0.276, 0.724]", "x_m = [0.676, 1.124]")
            .replace("x_m = [0.15, 0.85]", "x_m = [0.55, 1.25]")
            .replace("translation_m = [0.5, 0.0, 1.0]", "translation_m = [0.9, 0.0, 1.0]");
        let e = Calibration::from_toml_str(&text).unwrap_err();
        assert!(matches!(e, CalibError::Unreachable { .. }), "{e}");
        let e = e.to_string();
        assert!(e.starts_with("workspace point (1.124, -0.224, 0.015) m is outside the arm's reach"), "{e}");
        assert!(e.contains("pose unreachable: shoulder-to-wrist distance"), "{e}");
    }

    #[test]
    fn grasp_tool_and_envelope_errors() {
        let e = err("min_height_above_table_m = 0.015", "min_height_above_table_m = 0.005");
        assert!(
            e.starts_with("grasp.min_height_above_table_m: 0.005 m is below safety.min_height_above_table_m"),
            "{e}"
        );
        let e = err(
            "tcp_offset = [0.0, 0.0, 0.145, 0.0, 0.0, 1.5707963267948966]",
            "tcp_offset = [0.0, 0.0, 145.0, 0.0, 0.0, 1.5707963267948966]",
        );
        assert!(e.starts_with("tool.tcp_offset: TCP 145.000 m from the flange is implausible"), "{e}");
        let e = err("y_m = [-0.65, 0.40]", "y_m = [-0.2, 0.40]");
        assert!(e.starts_with("safety: the envelope x [0.15, 0.85] y [-0.2, 0.4] must contain the workspace"), "{e}");
        let e = err("z_m = [0.0, 0.70]", "z_m = [0.0, 0.25]");
        assert_eq!(e, "safety.z_m: max 0.25 m is below the workspace top 0.3 m");
    }

    #[test]
    fn joint_limit_errors_and_overrides() {
        let text = edited(
            "kinematics = \"sim\"",
            "kinematics = \"sim\"\njoint_limits_deg = [[-360, 360], [-360, 360], [-200, 200], [-360, 360], [-360, 360], [-360, 360]]",
        );
        let e = Calibration::from_toml_str(&text).unwrap_err().to_string();
        assert!(e.starts_with("robot.joint_limits_deg: invalid kinematic parameters: elbow limits"), "{e}");
        let text = edited(
            "kinematics = \"sim\"",
            "kinematics = \"sim\"\njoint_limits_deg = [[-360, 360], [-360, 360], [-180, 180], [-360, 360], [-360, 360], [-95, 95]]",
        );
        let cal = Calibration::from_toml_str(&text).unwrap();
        assert!((cal.robot().limits.upper[5] - 95f64.to_radians()).abs() < 1e-12);
    }
}
