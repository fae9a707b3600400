//! Shared pose types and helpers: one representation of rigid transforms for the whole cell.
//!
//! # Conventions (read these once, they hold everywhere in the workspace)
//!
//! * **Type.** A rigid transform is an [`Isometry3<f64>`] (re-exported as [`Pose`]). Units are
//!   metres and radians, always.
//! * **Naming by frames.** A transform is named `a_from_b`: it maps coordinates expressed in
//!   frame `b` into frame `a`, so they chain like fractions:
//!   `base_from_tcp = base_from_flange * flange_from_tcp`, and
//!   `point_in_base = base_from_camera * point_in_camera`.
//! * **Frames of the cell.**
//!   - `base`: the UR controller's base frame (the pendant's *Base* feature): z up, origin on
//!     the mounting face. On the real arm and in the MuJoCo twin alike (see
//!     [`crate::kinematics`] for how the robosuite model's base relates to it).
//!   - `flange`: the UR tool flange (`tool0`): z out of the flange face.
//!   - `tcp`: the gripper's tool centre point: z along the approach direction (out of the
//!     fingers), x along the fingers' closing direction.
//!   - `camera`: the optical frame of the colour camera (OpenCV): x right, y down, z forward.
//! * **UR pose format** ([`UrPose`]): `x, y, z` in metres + `rx, ry, rz`, a rotation vector
//!   (axis times angle, radians), exactly as the pendant and URScript (`p[x,y,z,rx,ry,rz]`)
//!   show a pose. A rotation vector is ambiguous at an angle of exactly pi (`v` and `-v` are
//!   the same rotation); [`rotation_vector`] picks a canonical sign there so printed poses are
//!   reproducible. Compare rotations, never rotation vectors.
//! * **Top-down grasps.** [`top_down`] builds a TCP pose with its z axis pointing straight
//!   down (`-z` of base) and its x axis at `yaw` about base `+z`; that is
//!   `R = Rz(yaw) * Rx(pi)`.
//!
//! No panics on bad input: parsing returns [`GeometryError`].

use nalgebra::{Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;
use std::fmt;
use std::str::FromStr;

pub use nalgebra;
pub use nalgebra::Isometry3;

/// A rigid transform in metres and radians; name variables `a_from_b`.
pub type Pose = Isometry3<f64>;

/// Errors from parsing or converting poses.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GeometryError {
    /// A number is NaN or infinite.
    #[error("{what} is not finite: {value}")]
    NotFinite { what: &'static str, value: f64 },
    /// Text could not be parsed as a list of numbers.
    #[error("cannot parse {what} from {input:?}: {reason}")]
    Parse { what: &'static str, input: String, reason: String },
    /// A 3x3 matrix given as a rotation is not orthonormal.
    #[error("rotation matrix is not orthonormal: max |R^T R - I| = {deviation:.3e} (tolerance {tolerance:.0e})")]
    NotOrthonormal { deviation: f64, tolerance: f64 },
    /// A 3x3 orthonormal matrix with determinant -1 (a reflection, e.g. a swapped axis).
    #[error("rotation matrix is a reflection (det = {det:.6}); a rotation has det = +1")]
    Reflection { det: f64 },
}

/// A pose as the UR pendant shows it: position (m) + rotation vector (rad).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct UrPose {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub rx: f64,
    pub ry: f64,
    pub rz: f64,
}

impl UrPose {
    /// From `[x, y, z, rx, ry, rz]`.
    pub const fn from_array(a: [f64; 6]) -> Self {
        Self { x: a[0], y: a[1], z: a[2], rx: a[3], ry: a[4], rz: a[5] }
    }

    /// As `[x, y, z, rx, ry, rz]`.
    pub const fn to_array(&self) -> [f64; 6] {
        [self.x, self.y, self.z, self.rx, self.ry, self.rz]
    }

    /// The UR pose of a transform (rotation vector with the canonical sign at pi).
    pub fn from_isometry(pose: &Isometry3<f64>) -> Self {
        let t = pose.translation.vector;
        let r = rotation_vector(&pose.rotation);
        Self { x: t.x, y: t.y, z: t.z, rx: r.x, ry: r.y, rz: r.z }
    }

    /// The transform this UR pose describes; refuses NaN/inf.
    pub fn to_isometry(&self) -> Result<Isometry3<f64>, GeometryError> {
        const NAMES: [&str; 6] = ["x", "y", "z", "rx", "ry", "rz"];
        for (name, v) in NAMES.iter().zip(self.to_array()) {
            if !v.is_finite() {
                return Err(GeometryError::NotFinite { what: name, value: v });
            }
        }
        Ok(Isometry3::from_parts(
            Translation3::new(self.x, self.y, self.z),
            UnitQuaternion::from_scaled_axis(Vector3::new(self.rx, self.ry, self.rz)),
        ))
    }

    /// URScript pose literal, `p[x,y,z,rx,ry,rz]`, with enough digits to round-trip.
    pub fn to_urscript(&self) -> String {
        format!("p[{:.9},{:.9},{:.9},{:.9},{:.9},{:.9}]", self.x, self.y, self.z, self.rx, self.ry, self.rz)
    }
}

impl fmt::Display for UrPose {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.to_urscript())
    }
}

impl FromStr for UrPose {
    type Err = GeometryError;
    /// Accepts `x,y,z,rx,ry,rz` or the URScript literal `p[x,y,z,rx,ry,rz]` (spaces allowed).
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let v = parse_floats::<6>("UR pose (x,y,z,rx,ry,rz)", s)?;
        Ok(Self::from_array(v))
    }
}

/// Parses exactly `N` comma-separated finite numbers, optionally wrapped in `[...]` or
/// `p[...]` (URScript); used for poses and joint vectors given on a command line.
/// A pose as the pendant's `[x, y, z, rx, ry, rz]` (m, rotation vector in rad): the form
/// the device link and the command log carry.
pub fn pendant_array(p: &Isometry3<f64>) -> [f64; 6] {
    UrPose::from_isometry(p).to_array()
}

pub fn parse_floats<const N: usize>(what: &'static str, input: &str) -> Result<[f64; N], GeometryError> {
    let err = |reason: String| GeometryError::Parse { what, input: input.to_string(), reason };
    let mut s = input.trim();
    // URScript pose literal `p[...]`, or a plain `[...]` list.
    if let Some(inner) = s.strip_prefix("p[").or_else(|| s.strip_prefix('[')).and_then(|r| r.strip_suffix(']')) {
        s = inner;
    }
    let mut out = [0.0; N];
    let mut count = 0;
    for part in s.split(',') {
        let part = part.trim();
        if count >= N {
            count += 1;
            continue;
        }
        let v: f64 = part.parse().map_err(|_| err(format!("{part:?} is not a number")))?;
        if !v.is_finite() {
            return Err(err(format!("{part:?} is not finite")));
        }
        out[count] = v;
        count += 1;
    }
    if count != N {
        return Err(err(format!("expected {N} comma-separated numbers, got {count}")));
    }
    Ok(out)
}

/// Rotation vector (axis * angle, angle in [0, pi]) of a rotation.
///
/// At an angle of pi, `v` and `-v` describe the same rotation; the sign is chosen so that the
/// first component that is not ~0 is positive. Without this, printed top-down poses (which
/// are rotations by pi) would flip sign on rounding noise.
pub fn rotation_vector(rotation: &UnitQuaternion<f64>) -> Vector3<f64> {
    let v = rotation.scaled_axis();
    let angle = v.norm();
    if (PI - angle).abs() < 1e-9 {
        let first = v.iter().copied().find(|c| c.abs() > 1e-9).unwrap_or(0.0);
        if first < 0.0 {
            return -v;
        }
    }
    v
}

/// Rotation from a rotation vector (axis * angle).
pub fn rotation_from_vector(v: &Vector3<f64>) -> UnitQuaternion<f64> {
    UnitQuaternion::from_scaled_axis(*v)
}

/// Checks that a 3x3 matrix (rows) is a proper rotation to within `tolerance`
/// (max element of `|R^T R - I|`) and returns it, re-orthonormalised so later products
/// don't accumulate the file's rounding.
pub fn rotation_from_matrix(rows: &[[f64; 3]; 3], tolerance: f64) -> Result<Rotation3<f64>, GeometryError> {
    for row in rows {
        for &v in row {
            if !v.is_finite() {
                return Err(GeometryError::NotFinite { what: "rotation matrix element", value: v });
            }
        }
    }
    let m = Matrix3::from_fn(|r, c| rows[r][c]);
    let deviation = (m.transpose() * m - Matrix3::identity()).abs().max();
    if deviation > tolerance {
        return Err(GeometryError::NotOrthonormal { deviation, tolerance });
    }
    let det = m.determinant();
    if det < 0.0 {
        return Err(GeometryError::Reflection { det });
    }
    // Nearest rotation (polar decomposition, R = U V^T); the matrix is already within
    // `tolerance` of it and det > 0, so no reflection fix is needed.
    let svd = m.svd(true, true);
    match (svd.u, svd.v_t) {
        (Some(u), Some(v_t)) => Ok(Rotation3::from_matrix_unchecked(u * v_t)),
        _ => Err(GeometryError::NotOrthonormal { deviation, tolerance }),
    }
}

/// A TCP pose pointing straight down (tool z = base -z) at `position`, tool x at `yaw` about
/// base +z: `R = Rz(yaw) * Rx(pi)`.
pub fn top_down(position: Vector3<f64>, yaw: f64) -> Isometry3<f64> {
    let rotation = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw)
        * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), PI);
    Isometry3::from_parts(Translation3::from(position), rotation)
}

/// Angle (rad, in [0, pi]) between the tool z axis of `base_from_tool` and straight down.
pub fn tilt_from_down(base_from_tool: &Isometry3<f64>) -> f64 {
    let z = base_from_tool.rotation * Vector3::z();
    // acos is ill-conditioned near 0; atan2 of |cross| and dot is exact there.
    let down = -Vector3::z();
    z.cross(&down).norm().atan2(z.dot(&down))
}

/// Yaw (rad, in (-pi, pi]) of the tool x axis projected onto the base xy plane.
pub fn yaw_of(base_from_tool: &Isometry3<f64>) -> f64 {
    let x = base_from_tool.rotation * Vector3::x();
    x.y.atan2(x.x)
}

/// Wraps an angle into (-pi, pi].
pub fn wrap_angle(a: f64) -> f64 {
    let w = a.rem_euclid(2.0 * PI);
    if w > PI { w - 2.0 * PI } else { w }
}

/// Position (m) and rotation (rad) distance between two transforms.
pub fn pose_distance(a: &Isometry3<f64>, b: &Isometry3<f64>) -> (f64, f64) {
    let dp = (a.translation.vector - b.translation.vector).norm();
    let dr = a.rotation.angle_to(&b.rotation);
    (dp, dr)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn ur_pose_round_trip_and_parse() {
        let p = UrPose::from_array([0.4, -0.1, 0.3, 0.1, -2.0, 0.5]);
        let iso = p.to_isometry().unwrap();
        let back = UrPose::from_isometry(&iso);
        for (a, b) in p.to_array().iter().zip(back.to_array()) {
            assert!((a - b).abs() < 1e-12);
        }
        let parsed: UrPose = "p[0.4, -0.1, 0.3, 0.1, -2.0, 0.5]".parse().unwrap();
        assert_eq!(parsed, p);
        let parsed: UrPose = p.to_urscript().parse().unwrap();
        assert!((parsed.ry - p.ry).abs() < 1e-9);
    }

    #[test]
    fn parse_errors_are_clear() {
        let e = "1,2,3".parse::<UrPose>().unwrap_err().to_string();
        assert!(e.contains("expected 6 comma-separated numbers, got 3"), "{e}");
        let e = "1,2,3,4,5,x".parse::<UrPose>().unwrap_err().to_string();
        assert!(e.contains("\"x\" is not a number"), "{e}");
        let e = "1,2,3,4,5,6,7".parse::<UrPose>().unwrap_err().to_string();
        assert!(e.contains("got 7"), "{e}");
        let e = "1,2,3,4,5,NaN".parse::<UrPose>().unwrap_err().to_string();
        assert!(e.contains("not finite"), "{e}");
        let e = UrPose { x: f64::NAN, ..Default::default() }.to_isometry().unwrap_err().to_string();
        assert_eq!(e, "x is not finite: NaN");
    }

    #[test]
    fn top_down_points_down_with_yaw() {
        for yaw in [-3.0, -1.0, 0.0, 0.3, 1.5, 3.1] {
            let p = top_down(Vector3::new(0.5, 0.0, 0.1), yaw);
            assert!(tilt_from_down(&p) < 1e-12);
            assert!((wrap_angle(yaw_of(&p) - yaw)).abs() < 1e-12);
        }
        // Rz(0) * Rx(pi): rotation vector (pi, 0, 0) with the canonical (positive) sign.
        let v = rotation_vector(&top_down(Vector3::zeros(), 0.0).rotation);
        assert!((v - Vector3::new(PI, 0.0, 0.0)).norm() < 1e-12, "{v}");
        let v = rotation_vector(&top_down(Vector3::zeros(), PI).rotation);
        assert!((v - Vector3::new(0.0, PI, 0.0)).norm() < 1e-9, "{v}");
    }

    #[test]
    fn rotation_matrix_checks() {
        let ok = [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]];
        assert!(rotation_from_matrix(&ok, 1e-6).is_ok());
        let skew = [[1.0, 0.01, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]];
        let e = rotation_from_matrix(&skew, 1e-6).unwrap_err();
        assert!(matches!(e, GeometryError::NotOrthonormal { .. }), "{e}");
        // Proper rotations come back unchanged, including half turns.
        for v in [Vector3::new(PI, 0.0, 0.0), Vector3::new(0.0, 0.0, PI), Vector3::new(0.3, -1.2, 2.0)] {
            let r = UnitQuaternion::from_scaled_axis(v).to_rotation_matrix();
            let rows = std::array::from_fn(|i| std::array::from_fn(|j| r[(i, j)]));
            let back = rotation_from_matrix(&rows, 1e-6).unwrap();
            assert!((back.matrix() - r.matrix()).abs().max() < 1e-12);
        }
        let mirror = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]];
        let e = rotation_from_matrix(&mirror, 1e-6).unwrap_err();
        assert_eq!(e.to_string(), "rotation matrix is a reflection (det = -1.000000); a rotation has det = +1");
    }

    proptest! {
        #[test]
        fn rotation_vector_round_trips(rx in -3.0..3.0f64, ry in -3.0..3.0f64, rz in -3.0..3.0f64) {
            let q = UnitQuaternion::from_scaled_axis(Vector3::new(rx, ry, rz));
            let back = rotation_from_vector(&rotation_vector(&q));
            prop_assert!(q.angle_to(&back) < 1e-12);
        }

        #[test]
        fn wrap_angle_range(a in -100.0..100.0f64) {
            let w = wrap_angle(a);
            prop_assert!(w > -PI && w <= PI);
            prop_assert!(((a - w) / (2.0 * PI)).fract().abs() < 1e-9 || ((a - w) / (2.0 * PI)).fract().abs() > 1.0 - 1e-9);
        }
    }
}
