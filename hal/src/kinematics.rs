//! UR5e forward and closed-form inverse kinematics (all up to 8 solutions), joint limits,
//! wrist-singularity handling, and choosing the solution nearest the current joints.
//!
//! # Conventions
//!
//! * **Frames.** Poses are `base_from_flange`: the UR flange (`tool0`, z out of the flange
//!   face) in the UR controller's base frame (the pendant's *Base* feature, z up). The TCP is
//!   a separate, configured `flange_from_tcp` (see [`fk_report`]); the IK itself works on
//!   the flange.
//! * **DH model.** Standard (distal) Denavit-Hartenberg, `T_i = Rz(q_i) Tz(d_i) Tx(a_i)
//!   Rx(alpha_i)`, with the UR structure `alpha = [pi/2, 0, 0, pi/2, -pi/2, 0]` and
//!   `a1 = a4 = a5 = a6 = d2 = d3 = 0`. Only `d1, a2, a3, d4, d5, d6` vary ([`UrDh`]).
//!   In the UR convention `a2` and `a3` are **negative** (the arm at `q = 0` is stretched
//!   along base `-x`).
//! * **Units.** Metres, radians. Joints are `[shoulder_pan, shoulder_lift, elbow, wrist_1,
//!   wrist_2, wrist_3]` ([`JOINT_NAMES`]).
//! * **Two parameter sets** ([`ParamSet`]): [`UrParams::official`] (Universal Robots' UR5e
//!   DH table; use on the real arm) and [`UrParams::sim`] (the robosuite 1.5.2 MJCF model
//!   that the MuJoCo twin uses).
//!
//! # The simulated model vs the UR base frame (verified against MuJoCo 3.17)
//!
//! The robosuite `ur5e/robot.xml` is the ROS `ur_description` chain: link offsets
//! `d1 = 0.163`, `a2 = 0.425`, `a3 = 0.392`, `d4 = 0.138 - 0.131 + 0.127 = 0.134`,
//! `d5 = 0.100`, `d6 = 0.098` are *magnitudes*; in this DH convention they are
//! `a2 = -0.425`, `a3 = -0.392`. The model's joint axes, signs and zeros are the same as the
//! real arm's, but its `base` body is the ROS `base_link` frame, which is the UR base frame
//! turned by 180 deg about z. Measured with `mj_kinematics` for random joints (error < 1e-15):
//!
//! `mjcf_base_from_right_hand(q) = Rz(pi) * base_from_flange(q)` ([`mjcf_base_from_ur_base`]),
//!
//! and the model's `right_hand` body *is* the flange frame (same origin and axes). So: mount
//! the robot body in the MuJoCo world with `quat="0 0 0 1"` (Rz(pi)), or compose with
//! [`mjcf_base_from_ur_base`], and the base frame of this module, of the calibration and of
//! the real cell are one and the same.
//!
//! # Inverse kinematics
//!
//! [`UrParams::ik`] is the closed form for the UR geometry (after K. P. Hawkins, "Analytic
//! inverse kinematics for the Universal Robots UR-5/UR-10 arms", 2013, with the planar
//! elbow step written directly in frame 1): two shoulder branches x two wrist branches x
//! two elbow branches = up to 8 solutions. Every solution is
//! re-checked by forward kinematics (position and rotation within 1e-7) and mapped into the
//! joint limits (UR joints turn +-360 deg, so each angle has several equivalent values; the
//! one nearest the reference joints is taken). Results never allocate.
//!
//! A **wrist singularity** (`sin q5 ~ 0`: wrist 1 and wrist 3 axes aligned) leaves only
//! `q4 + q6` defined, a continuum of solutions; such branches are dropped (counted in
//! [`IkSolutions::singular_branches`]) and if nothing else remains the error is
//! [`KinematicsError::Singular`]. A commanded pose near it would make the wrist spin, so we
//! refuse it rather than pick an arbitrary `q6`. Top-down grasps are far from it
//! (`|sin q5| ~ 1`).
//!
//! # Usage
//!
//! ```
//! use hpsg_hal::kinematics::{UrParams, fk_report};
//! use hpsg_hal::geometry::UrPose;
//! let ur = UrParams::official();
//! let q = [0.1, -1.7, 1.6, -1.5, -1.57, 0.3];
//! let base_from_flange = ur.fk(&q);
//! let nearest = ur.ik_nearest(&base_from_flange, &q).unwrap();
//! assert!(nearest.iter().zip(q).all(|(a, b)| (a - b).abs() < 1e-9));
//! let report = fk_report(&q, &ur, &UrPose::from_array([0.0, 0.0, 0.15, 0.0, 0.0, 0.0])).unwrap();
//! assert!((report.flange.z - report.tcp.z).abs() > 0.0);
//! ```

use crate::geometry::{GeometryError, UrPose, pose_distance, wrap_angle};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use std::f64::consts::{FRAC_PI_2, PI};
use std::fmt;
use std::str::FromStr;

/// Six joint angles in radians, base to wrist 3.
pub type Joints = [f64; 6];

/// Joint names in the order of [`Joints`] (the UR / ROS names).
pub const JOINT_NAMES: [&str; 6] = ["shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3"];

/// The UR twist angles `alpha_i` of the DH table (fixed by the arm's structure).
pub const UR_ALPHA: [f64; 6] = [FRAC_PI_2, 0.0, 0.0, FRAC_PI_2, -FRAC_PI_2, 0.0];

/// Maximum IK branches for the UR geometry.
pub const MAX_IK_SOLUTIONS: usize = 8;

/// An IK solution whose forward kinematics misses the target by more than this (m or rad)
/// is discarded as numerically unreliable (it only happens right at a workspace boundary).
pub const IK_VERIFY_TOLERANCE: f64 = 1e-7;

/// Default wrist-singularity threshold on `|sin q5|` (q5 within ~0.06 deg of 0 or pi).
pub const DEFAULT_WRIST_SINGULARITY_EPS: f64 = 1e-3;

/// Errors of the kinematics: bad input, unreachable, singular, joint limits, bad parameters.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum KinematicsError {
    /// An input number is NaN or infinite.
    #[error("{what} is not finite")]
    NotFinite { what: &'static str },
    /// A pose could not be parsed or converted (boxed: keeps this error, which planners
    /// pass around in pairs, small).
    #[error(transparent)]
    Geometry(Box<GeometryError>),
    /// No joint configuration reaches the pose.
    #[error("pose unreachable: {0}")]
    Unreachable(Unreachable),
    /// Only wrist-singular configurations reach the pose.
    #[error(
        "pose is at a wrist singularity (|sin q5| = {sin_q5:.2e} < {eps:.0e}: wrist 1 and wrist 3 axes aligned, \
         q4 + q6 undetermined); tilt the tool or move the pose"
    )]
    Singular { sin_q5: f64, eps: f64 },
    /// Every geometric solution violates a joint limit.
    #[error(
        "all {solutions} IK solutions violate joint limits; e.g. {joint} = {value_deg:.2} deg has no equivalent \
         within [{lower_deg:.1}, {upper_deg:.1}] deg"
    )]
    JointLimits { solutions: usize, joint: &'static str, value_deg: f64, lower_deg: f64, upper_deg: f64 },
    /// Joints handed to FK/IK outside the limits.
    #[error("{joint} = {value_deg:.2} deg outside the joint limits [{lower_deg:.1}, {upper_deg:.1}] deg")]
    OutOfLimits { joint: &'static str, value_deg: f64, lower_deg: f64, upper_deg: f64 },
    /// Parameter set or limits are inconsistent.
    #[error("invalid kinematic parameters: {0}")]
    InvalidParams(String),
    /// Unknown parameter-set name.
    #[error("unknown kinematic parameter set {0:?}; expected \"official\" or \"sim\"")]
    UnknownParamSet(String),
}

impl From<GeometryError> for KinematicsError {
    fn from(e: GeometryError) -> Self {
        KinematicsError::Geometry(Box::new(e))
    }
}

/// Why a pose is out of reach (geometric stage that failed).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Unreachable {
    /// The wrist centre lies inside the cylinder of radius `|d4|` about the base z axis.
    TooCloseToBaseAxis { radius_m: f64, min_m: f64 },
    /// The tool orientation is incompatible with the wrist for every shoulder branch.
    WristOrientation { cos_q5: f64 },
    /// Shoulder-to-wrist distance outside what upper arm + forearm can span.
    ElbowReach { distance_m: f64, min_m: f64, max_m: f64 },
    /// Solutions existed only at the numerical edge and failed the FK cross-check.
    Numerical,
}

impl fmt::Display for Unreachable {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Unreachable::TooCloseToBaseAxis { radius_m, min_m } => write!(
                f,
                "wrist centre {:.1} mm from the base z axis, inside the {:.1} mm shoulder-offset cylinder",
                radius_m * 1e3,
                min_m * 1e3
            ),
            Unreachable::WristOrientation { cos_q5 } => {
                write!(f, "tool orientation not achievable at this position (cos q5 would be {cos_q5:.3})")
            }
            Unreachable::ElbowReach { distance_m, min_m, max_m } => write!(
                f,
                "shoulder-to-wrist distance {:.1} mm outside the arm's [{:.1}, {:.1}] mm",
                distance_m * 1e3,
                min_m * 1e3,
                max_m * 1e3
            ),
            Unreachable::Numerical => f.write_str("only numerically unreliable solutions at the reach boundary"),
        }
    }
}

/// The six DH lengths that vary between UR arms (metres, UR sign convention).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UrDh {
    pub d1: f64,
    pub a2: f64,
    pub a3: f64,
    pub d4: f64,
    pub d5: f64,
    pub d6: f64,
}

impl UrDh {
    /// Universal Robots' published UR5e DH parameters.
    pub const UR5E_OFFICIAL: UrDh = UrDh { d1: 0.1625, a2: -0.425, a3: -0.3922, d4: 0.1333, d5: 0.0997, d6: 0.0996 };
    /// The robosuite 1.5.2 MJCF model (`robots/ur5e/robot.xml`), in the same convention.
    pub const UR5E_ROBOSUITE: UrDh = UrDh { d1: 0.163, a2: -0.425, a3: -0.392, d4: 0.134, d5: 0.100, d6: 0.098 };

    /// `(a, d)` columns of the full DH table.
    fn table(&self) -> ([f64; 6], [f64; 6]) {
        ([0.0, self.a2, self.a3, 0.0, 0.0, 0.0], [self.d1, 0.0, 0.0, self.d4, self.d5, self.d6])
    }
}

/// Joint limits in radians (inclusive).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct JointLimits {
    pub lower: Joints,
    pub upper: Joints,
}

impl JointLimits {
    /// UR5e (e-Series) working ranges: +-360 deg on every joint except the elbow, +-180 deg
    /// (it would hit the upper arm beyond). The robosuite model uses the same ranges.
    pub const UR5E: JointLimits = JointLimits {
        lower: [-2.0 * PI, -2.0 * PI, -PI, -2.0 * PI, -2.0 * PI, -2.0 * PI],
        upper: [2.0 * PI, 2.0 * PI, PI, 2.0 * PI, 2.0 * PI, 2.0 * PI],
    };

    /// Checked limits: finite, `lower < upper`, and within the UR5e hardware range.
    pub fn new(lower: Joints, upper: Joints) -> Result<Self, KinematicsError> {
        for j in 0..6 {
            let (lo, hi) = (lower[j], upper[j]);
            if !lo.is_finite() || !hi.is_finite() {
                return Err(KinematicsError::NotFinite { what: "joint limit" });
            }
            if lo >= hi {
                return Err(KinematicsError::InvalidParams(format!(
                    "{} limits [{:.2}, {:.2}] deg are empty",
                    JOINT_NAMES[j],
                    lo.to_degrees(),
                    hi.to_degrees()
                )));
            }
            // Wider than the hardware would let the planner pick a wrap the arm cannot turn.
            let (hw_lo, hw_hi) = (Self::UR5E.lower[j], Self::UR5E.upper[j]);
            if lo < hw_lo - 1e-9 || hi > hw_hi + 1e-9 {
                return Err(KinematicsError::InvalidParams(format!(
                    "{} limits [{:.2}, {:.2}] deg exceed the UR5e range [{:.0}, {:.0}] deg",
                    JOINT_NAMES[j],
                    lo.to_degrees(),
                    hi.to_degrees(),
                    hw_lo.to_degrees(),
                    hw_hi.to_degrees()
                )));
            }
        }
        Ok(Self { lower, upper })
    }

    /// Whether every joint is within its limits.
    pub fn contains(&self, q: &Joints) -> bool {
        (0..6).all(|j| q[j] >= self.lower[j] && q[j] <= self.upper[j])
    }

    /// `Ok` if within limits, otherwise the first joint outside them.
    pub fn check(&self, q: &Joints) -> Result<(), KinematicsError> {
        for j in 0..6 {
            if !(q[j] >= self.lower[j] && q[j] <= self.upper[j]) {
                return Err(KinematicsError::OutOfLimits {
                    joint: JOINT_NAMES[j],
                    value_deg: q[j].to_degrees(),
                    lower_deg: self.lower[j].to_degrees(),
                    upper_deg: self.upper[j].to_degrees(),
                });
            }
        }
        Ok(())
    }

    /// The value `angle + 2 pi k` within the limits of joint `j` nearest `reference`, if any.
    pub fn nearest_equivalent(&self, j: usize, angle: f64, reference: f64) -> Option<f64> {
        let (lo, hi) = (self.lower[j], self.upper[j]);
        let two_pi = 2.0 * PI;
        // Tiny slack so that an angle of exactly +-pi at a +-pi limit is not lost to rounding.
        let k_min = ((lo - 1e-12 - angle) / two_pi).ceil() as i64;
        let k_max = ((hi + 1e-12 - angle) / two_pi).floor() as i64;
        let mut best: Option<f64> = None;
        for k in k_min..=k_max {
            let v = (angle + two_pi * k as f64).clamp(lo, hi);
            if best.is_none_or(|b| (v - reference).abs() < (b - reference).abs()) {
                best = Some(v);
            }
        }
        best
    }
}

/// Which built-in parameter set.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ParamSet {
    /// Universal Robots' UR5e DH table: the real arm.
    Official,
    /// The robosuite MJCF model used by the MuJoCo twin.
    Sim,
}

impl ParamSet {
    /// The parameters of this set with the default UR5e limits.
    pub fn params(self) -> UrParams {
        match self {
            ParamSet::Official => UrParams::official(),
            ParamSet::Sim => UrParams::sim(),
        }
    }
    /// `"official"` or `"sim"`.
    pub fn name(self) -> &'static str {
        match self {
            ParamSet::Official => "official",
            ParamSet::Sim => "sim",
        }
    }
}

impl FromStr for ParamSet {
    type Err = KinematicsError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.trim().to_ascii_lowercase().as_str() {
            "official" | "real" | "ur5e" => Ok(ParamSet::Official),
            "sim" | "mujoco" | "robosuite" => Ok(ParamSet::Sim),
            _ => Err(KinematicsError::UnknownParamSet(s.to_string())),
        }
    }
}

/// A UR arm: DH lengths, joint limits and the wrist-singularity threshold.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct UrParams {
    /// Name for reports, e.g. `"official"`.
    pub name: &'static str,
    pub dh: UrDh,
    pub limits: JointLimits,
    /// Branches with `|sin q5|` below this are treated as singular.
    pub wrist_singularity_eps: f64,
}

impl UrParams {
    /// The real UR5e (official DH table, hardware joint limits).
    pub const fn official() -> Self {
        Self {
            name: "official",
            dh: UrDh::UR5E_OFFICIAL,
            limits: JointLimits::UR5E,
            wrist_singularity_eps: DEFAULT_WRIST_SINGULARITY_EPS,
        }
    }

    /// The MuJoCo twin (robosuite MJCF geometry, same limits).
    pub const fn sim() -> Self {
        Self {
            name: "sim",
            dh: UrDh::UR5E_ROBOSUITE,
            limits: JointLimits::UR5E,
            wrist_singularity_eps: DEFAULT_WRIST_SINGULARITY_EPS,
        }
    }

    /// Custom parameters, checked for the sign convention the closed-form IK relies on.
    pub fn new(name: &'static str, dh: UrDh, limits: JointLimits) -> Result<Self, KinematicsError> {
        let vals = [dh.d1, dh.a2, dh.a3, dh.d4, dh.d5, dh.d6];
        if vals.iter().any(|v| !v.is_finite()) {
            return Err(KinematicsError::NotFinite { what: "DH parameter" });
        }
        if dh.a2 >= 0.0 || dh.a3 >= 0.0 {
            return Err(KinematicsError::InvalidParams(format!(
                "a2 = {} and a3 = {} must be negative (UR convention: the arm at q = 0 points along base -x; \
                 MJCF/URDF link lengths are magnitudes)",
                dh.a2, dh.a3
            )));
        }
        if dh.d1 <= 0.0 || dh.d4 <= 0.0 || dh.d5 <= 0.0 || dh.d6 <= 0.0 {
            return Err(KinematicsError::InvalidParams("d1, d4, d5, d6 must be positive".into()));
        }
        Ok(Self { name, dh, limits, wrist_singularity_eps: DEFAULT_WRIST_SINGULARITY_EPS })
    }

    /// Same parameters with other joint limits (e.g. a cell's tighter wrist-3 range).
    pub fn with_limits(mut self, limits: JointLimits) -> Self {
        self.limits = limits;
        self
    }

    /// Transform of DH link `i` (0-based) at joint angle `q`: `Rz(q) Tz(d) Tx(a) Rx(alpha)`.
    fn link(&self, i: usize, q: f64) -> Isometry3<f64> {
        let (a, d) = self.dh.table();
        let (s, c) = q.sin_cos();
        let rotation = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), q)
            * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), UR_ALPHA[i]);
        Isometry3::from_parts(Translation3::new(a[i] * c, a[i] * s, d[i]), rotation)
    }

    /// Forward kinematics: `base_from_flange` for joints `q` (no limit check; see
    /// [`fk_checked`](Self::fk_checked)).
    pub fn fk(&self, q: &Joints) -> Isometry3<f64> {
        let mut t = self.link(0, q[0]);
        for (i, &qi) in q.iter().enumerate().skip(1) {
            t *= self.link(i, qi);
        }
        t
    }

    /// Forward kinematics of every link frame: `base_from_link_i` for i = 1..6.
    pub fn fk_all(&self, q: &Joints) -> [Isometry3<f64>; 6] {
        let mut out = [Isometry3::identity(); 6];
        let mut t = Isometry3::identity();
        for i in 0..6 {
            t *= self.link(i, q[i]);
            out[i] = t;
        }
        out
    }

    /// FK that refuses non-finite joints and joints outside the limits.
    pub fn fk_checked(&self, q: &Joints) -> Result<Isometry3<f64>, KinematicsError> {
        if q.iter().any(|v| !v.is_finite()) {
            return Err(KinematicsError::NotFinite { what: "joint angle" });
        }
        self.limits.check(q)?;
        Ok(self.fk(q))
    }

    /// All IK solutions for `base_from_flange`, each within the joint limits and expressed
    /// by the equivalent angles nearest zero; sorted by distance to zero.
    pub fn ik(&self, base_from_flange: &Isometry3<f64>) -> Result<IkSolutions, KinematicsError> {
        self.ik_near(base_from_flange, &[0.0; 6])
    }

    /// All IK solutions, each expressed by the equivalent angles (mod 2 pi, within limits)
    /// nearest `reference`, sorted by squared joint distance to `reference` (nearest first).
    pub fn ik_near(
        &self,
        base_from_flange: &Isometry3<f64>,
        reference: &Joints,
    ) -> Result<IkSolutions, KinematicsError> {
        if reference.iter().any(|v| !v.is_finite()) {
            return Err(KinematicsError::NotFinite { what: "reference joint angle" });
        }
        let raw = self.ik_raw(base_from_flange)?;
        let mut out =
            IkSolutions { solutions: [[0.0; 6]; MAX_IK_SOLUTIONS], len: 0, singular_branches: raw.singular_branches };
        let mut first_violation: Option<(usize, f64)> = None;
        for sol in raw.as_slice() {
            let mut mapped = [0.0; 6];
            let mut ok = true;
            for j in 0..6 {
                match self.limits.nearest_equivalent(j, sol[j], reference[j]) {
                    Some(v) => mapped[j] = v,
                    None => {
                        first_violation.get_or_insert((j, sol[j]));
                        ok = false;
                        break;
                    }
                }
            }
            if ok {
                out.push(mapped);
            }
        }
        if out.is_empty() {
            let (j, v) = first_violation.unwrap_or((0, 0.0));
            return Err(KinematicsError::JointLimits {
                solutions: raw.len,
                joint: JOINT_NAMES[j],
                value_deg: v.to_degrees(),
                lower_deg: self.limits.lower[j].to_degrees(),
                upper_deg: self.limits.upper[j].to_degrees(),
            });
        }
        out.sort_by_distance(reference);
        Ok(out)
    }

    /// The IK solution nearest `current` (in joint space, mod 2 pi within limits).
    pub fn ik_nearest(&self, base_from_flange: &Isometry3<f64>, current: &Joints) -> Result<Joints, KinematicsError> {
        Ok(self.ik_near(base_from_flange, current)?.nearest())
    }

    /// Geometric solutions with angles in (-pi, pi], FK-verified, deduplicated; no limits.
    fn ik_raw(&self, base_from_flange: &Isometry3<f64>) -> Result<IkSolutions, KinematicsError> {
        let t = base_from_flange;
        let p = t.translation.vector;
        let r = t.rotation.to_rotation_matrix();
        let m = r.matrix();
        if p.iter().chain(m.iter()).any(|v| !v.is_finite()) {
            return Err(KinematicsError::NotFinite { what: "target pose" });
        }
        let UrDh { a2, a3, d4, d6, .. } = self.dh;
        // Clamp acos/asin arguments that exceed 1 by rounding only; beyond this it is a miss.
        const EDGE: f64 = 1e-10;

        let mut out = IkSolutions { solutions: [[0.0; 6]; MAX_IK_SOLUTIONS], len: 0, singular_branches: 0 };
        let mut reason: Option<Unreachable> = None;
        let mut worst_sin_q5 = 0.0f64;
        let mut rejected_numerically = false;

        // q1: origin of frame 5 (wrist centre) from the flange, back along z6 by d6.
        let p05 = p - d6 * m.column(2);
        let radius = p05.x.hypot(p05.y);
        if radius < d4.abs() * (1.0 - EDGE) || radius == 0.0 {
            return Err(KinematicsError::Unreachable(Unreachable::TooCloseToBaseAxis { radius_m: radius, min_m: d4 }));
        }
        let phi1 = p05.y.atan2(p05.x);
        let phi2 = (d4 / radius).clamp(-1.0, 1.0).acos();
        for q1 in [phi1 + phi2 + FRAC_PI_2, phi1 - phi2 + FRAC_PI_2] {
            let (s1, c1) = q1.sin_cos();
            // q5 from the flange position across the shoulder plane.
            let c5 = (p.x * s1 - p.y * c1 - d4) / d6;
            if c5.abs() > 1.0 + EDGE {
                reason = reason.or(Some(Unreachable::WristOrientation { cos_q5: c5 }));
                continue;
            }
            let q5_abs = c5.clamp(-1.0, 1.0).acos();
            for q5 in [q5_abs, -q5_abs] {
                let s5 = q5.sin();
                if s5.abs() < self.wrist_singularity_eps {
                    out.singular_branches += 1;
                    worst_sin_q5 = worst_sin_q5.max(s5.abs());
                    continue;
                }
                // q6 from the base x and y axes seen in the flange frame (rows of R).
                let q6 = ((-m[(0, 1)] * s1 + m[(1, 1)] * c1) / s5).atan2((m[(0, 0)] * s1 - m[(1, 0)] * c1) / s5);
                // Planar 3R problem (q2, q3, q4) in frame 1.
                let t14 = self.link(0, q1).inverse() * t * self.link(5, q6).inverse() * self.link(4, q5).inverse();
                // Joints 2-4 turn about parallel axes (z1 = z2 = z3): a planar 2-link arm in
                // the x1-y1 plane; d4 only shifts along z1.
                let p14 = t14.translation.vector;
                let dist = p14.x.hypot(p14.y);
                let c3 = (dist * dist - a2 * a2 - a3 * a3) / (2.0 * a2 * a3);
                if c3.abs() > 1.0 + EDGE {
                    let (min_m, max_m) = ((a2.abs() - a3.abs()).abs(), a2.abs() + a3.abs());
                    let miss = |d: f64| (d - max_m).max(min_m - d);
                    // Report the branch that came closest: that is how far the pose is out.
                    let closer = match reason {
                        Some(Unreachable::ElbowReach { distance_m, .. }) => miss(dist) < miss(distance_m),
                        _ => true,
                    };
                    if closer {
                        reason = Some(Unreachable::ElbowReach { distance_m: dist, min_m, max_m });
                    }
                    continue;
                }
                let q3_abs = c3.clamp(-1.0, 1.0).acos();
                for q3 in [q3_abs, -q3_abs] {
                    let q2 = p14.y.atan2(p14.x) - (a3 * q3.sin()).atan2(a2 + a3 * q3.cos());
                    let t13 = self.link(1, q2) * self.link(2, q3);
                    let t34 = t13.inverse() * t14;
                    let x34 = t34.rotation * Vector3::x();
                    let q4 = x34.y.atan2(x34.x);
                    let sol = [q1, q2, q3, q4, q5, q6].map(wrap_angle);
                    // Cross-check: guards the closed form at its numerical edges.
                    let (dp, dr) = pose_distance(&self.fk(&sol), t);
                    if dp > IK_VERIFY_TOLERANCE || dr > IK_VERIFY_TOLERANCE {
                        rejected_numerically = true;
                        continue;
                    }
                    if !out.as_slice().iter().any(|s| same_joints(s, &sol)) {
                        out.push(sol);
                    }
                }
            }
        }
        if out.is_empty() {
            if out.singular_branches > 0 {
                return Err(KinematicsError::Singular { sin_q5: worst_sin_q5, eps: self.wrist_singularity_eps });
            }
            // No geometric miss recorded: every candidate failed the FK cross-check.
            debug_assert!(reason.is_some() || rejected_numerically);
            return Err(KinematicsError::Unreachable(reason.unwrap_or(Unreachable::Numerical)));
        }
        Ok(out)
    }
}

fn same_joints(a: &Joints, b: &Joints) -> bool {
    (0..6).all(|j| wrap_angle(a[j] - b[j]).abs() < 1e-9)
}

/// Squared joint-space distance (rad^2), the "nearest" metric.
pub fn joint_distance_sq(a: &Joints, b: &Joints) -> f64 {
    (0..6).map(|j| (a[j] - b[j]).powi(2)).sum()
}

/// Up to 8 IK solutions, stored inline (no allocation). On `Ok` there is at least one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkSolutions {
    solutions: [Joints; MAX_IK_SOLUTIONS],
    len: usize,
    /// Branches dropped because they were wrist-singular (see the module docs).
    pub singular_branches: usize,
}

impl IkSolutions {
    fn push(&mut self, q: Joints) {
        if self.len < MAX_IK_SOLUTIONS {
            self.solutions[self.len] = q;
            self.len += 1;
        }
    }

    fn sort_by_distance(&mut self, reference: &Joints) {
        self.solutions[..self.len]
            .sort_by(|a, b| joint_distance_sq(a, reference).total_cmp(&joint_distance_sq(b, reference)));
    }

    /// The solutions, nearest the reference first.
    pub fn as_slice(&self) -> &[Joints] {
        &self.solutions[..self.len]
    }
    /// Number of solutions (1..=8 on success).
    pub fn len(&self) -> usize {
        self.len
    }
    /// True only for an internal empty set (never returned by the IK functions).
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
    /// The solution nearest the reference joints given to the IK.
    pub fn nearest(&self) -> Joints {
        self.solutions[0]
    }
    /// Iterator over the solutions.
    pub fn iter(&self) -> impl Iterator<Item = &Joints> {
        self.as_slice().iter()
    }
}

/// `mjcf_base_from_ur_base`: the robosuite MJCF `base` body frame (ROS `base_link`) is the UR
/// base frame turned by 180 deg about z. `mjcf_base_from_right_hand = this * base_from_flange`.
pub fn mjcf_base_from_ur_base() -> Isometry3<f64> {
    Isometry3::rotation(Vector3::new(0.0, 0.0, PI))
}

/// The MJCF body of the robosuite UR5e whose frame is the flange (`tool0`).
pub const MJCF_FLANGE_BODY: &str = "right_hand";

/// Forward kinematics as the `hpsg kin fk` command prints it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FkReport {
    pub params: &'static str,
    pub joints_rad: Joints,
    pub joints_deg: Joints,
    /// Whether the joints are within the parameter set's limits.
    pub within_limits: bool,
    /// `base_from_flange` as a UR pose.
    pub flange: UrPose,
    /// `base_from_tcp = base_from_flange * flange_from_tcp`, as a UR pose.
    pub tcp: UrPose,
    /// The `flange_from_tcp` that was used.
    pub tcp_offset: UrPose,
    /// `base_from_flange` as a row-major 4x4 matrix.
    pub base_from_flange_matrix: [[f64; 4]; 4],
}

/// `hpsg kin fk`: FK of `joints` with `tcp_offset` (`flange_from_tcp`, pendant TCP format).
pub fn fk_report(joints: &Joints, params: &UrParams, tcp_offset: &UrPose) -> Result<FkReport, KinematicsError> {
    if joints.iter().any(|v| !v.is_finite()) {
        return Err(KinematicsError::NotFinite { what: "joint angle" });
    }
    let flange_from_tcp = tcp_offset.to_isometry()?;
    let base_from_flange = params.fk(joints);
    let h = base_from_flange.to_homogeneous();
    Ok(FkReport {
        params: params.name,
        joints_rad: *joints,
        joints_deg: joints.map(f64::to_degrees),
        within_limits: params.limits.contains(joints),
        flange: UrPose::from_isometry(&base_from_flange),
        tcp: UrPose::from_isometry(&(base_from_flange * flange_from_tcp)),
        tcp_offset: *tcp_offset,
        base_from_flange_matrix: std::array::from_fn(|r| std::array::from_fn(|c| h[(r, c)])),
    })
}

/// One IK solution as reported.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct IkSolutionReport {
    pub joints_rad: Joints,
    pub joints_deg: Joints,
    /// FK cross-check: position error (m) and rotation error (rad) against the target.
    pub position_error_m: f64,
    pub rotation_error_rad: f64,
    /// Squared joint distance to the reference (rad^2).
    pub distance_sq_to_reference: f64,
}

/// Inverse kinematics as the `hpsg kin ik` command prints it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct IkReport {
    pub params: &'static str,
    /// The requested TCP pose (`base_from_tcp`).
    pub target_tcp: UrPose,
    /// The flange pose that was solved for (`base_from_tcp * tcp_from_flange`).
    pub target_flange: UrPose,
    pub tcp_offset: UrPose,
    /// Reference joints the solutions are wrapped towards and sorted by.
    pub reference_rad: Joints,
    /// All solutions within the limits, nearest the reference first.
    pub solutions: Vec<IkSolutionReport>,
    /// Index of the nearest solution in `solutions` (always 0, kept for readers of the JSON).
    pub nearest: usize,
    pub singular_branches: usize,
}

/// `hpsg kin ik`: all IK solutions for the TCP pose `base_from_tcp` with `tcp_offset`
/// (`flange_from_tcp`), wrapped towards and sorted by `reference` (zeros if `None`).
pub fn ik_report(
    base_from_tcp: &UrPose,
    params: &UrParams,
    tcp_offset: &UrPose,
    reference: Option<&Joints>,
) -> Result<IkReport, KinematicsError> {
    let target = base_from_tcp.to_isometry()?;
    let flange_from_tcp = tcp_offset.to_isometry()?;
    let base_from_flange = target * flange_from_tcp.inverse();
    let reference = reference.copied().unwrap_or([0.0; 6]);
    let sols = params.ik_near(&base_from_flange, &reference)?;
    let solutions = sols
        .iter()
        .map(|q| {
            let (dp, dr) = pose_distance(&params.fk(q), &base_from_flange);
            IkSolutionReport {
                joints_rad: *q,
                joints_deg: q.map(f64::to_degrees),
                position_error_m: dp,
                rotation_error_rad: dr,
                distance_sq_to_reference: joint_distance_sq(q, &reference),
            }
        })
        .collect();
    Ok(IkReport {
        params: params.name,
        target_tcp: *base_from_tcp,
        target_flange: UrPose::from_isometry(&base_from_flange),
        tcp_offset: *tcp_offset,
        reference_rad: reference,
        solutions,
        nearest: 0,
        singular_branches: sols.singular_branches,
    })
}

/// Parses `q1,...,q6` in radians (or `[..]`), for the CLI.
pub fn parse_joints(s: &str) -> Result<Joints, KinematicsError> {
    Ok(crate::geometry::parse_floats::<6>("joints (q1..q6, rad)", s)?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::top_down;
    use proptest::prelude::*;

    type M4 = [[f64; 4]; 4];

    /// Textbook standard DH, written as plain 4x4 matrix products, independent of the
    /// production code (no nalgebra, no shared helpers).
    fn reference_fk(a: [f64; 6], d: [f64; 6], alpha: [f64; 6], q: &[f64; 6]) -> M4 {
        fn mul(x: &M4, y: &M4) -> M4 {
            let mut r = [[0.0; 4]; 4];
            for (i, row) in r.iter_mut().enumerate() {
                for (j, v) in row.iter_mut().enumerate() {
                    *v = (0..4).map(|k| x[i][k] * y[k][j]).sum();
                }
            }
            r
        }
        let mut t: M4 = [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]];
        for i in 0..6 {
            let (ct, st) = (q[i].cos(), q[i].sin());
            let (ca, sa) = (alpha[i].cos(), alpha[i].sin());
            let ai: M4 = [
                [ct, -st * ca, st * sa, a[i] * ct],
                [st, ct * ca, -ct * sa, a[i] * st],
                [0.0, sa, ca, d[i]],
                [0.0, 0.0, 0.0, 1.0],
            ];
            t = mul(&t, &ai);
        }
        t
    }

    fn ur_tables(p: &UrParams) -> ([f64; 6], [f64; 6], [f64; 6]) {
        let h = std::f64::consts::FRAC_PI_2;
        (
            [0.0, p.dh.a2, p.dh.a3, 0.0, 0.0, 0.0],
            [p.dh.d1, 0.0, 0.0, p.dh.d4, p.dh.d5, p.dh.d6],
            [h, 0.0, 0.0, h, -h, 0.0],
        )
    }

    fn max_abs_diff(iso: &Isometry3<f64>, m: &M4) -> f64 {
        let h = iso.to_homogeneous();
        let mut e: f64 = 0.0;
        for (r, row) in m.iter().enumerate() {
            for (c, v) in row.iter().enumerate() {
                e = e.max((h[(r, c)] - v).abs());
            }
        }
        e
    }

    #[test]
    fn fk_zero_pose_matches_ur_documentation() {
        // Official UR5e at q = 0: stretched along -x, flange at (a2 + a3, -(d4 + d6), d1 - d5).
        let t = UrParams::official().fk(&[0.0; 6]);
        let p = t.translation.vector;
        assert!((p - Vector3::new(-0.8172, -0.2329, 0.0628)).norm() < 1e-12, "{p}");
    }

    #[test]
    fn fk_matches_textbook_dh_both_param_sets() {
        let grid = [-6.0, -3.1, -1.2, 0.0, 0.7, 2.5, 5.9];
        for params in [UrParams::official(), UrParams::sim()] {
            let (a, d, al) = ur_tables(&params);
            let mut n = 0;
            for (i, &g0) in grid.iter().enumerate() {
                for (k, &g1) in grid.iter().enumerate() {
                    let q = [g0, g1, grid[(i + k) % 7] * 0.5, grid[(i * 3 + k) % 7], grid[(k * 5 + 1) % 7], g0 - g1];
                    let e = max_abs_diff(&params.fk(&q), &reference_fk(a, d, al, &q));
                    assert!(e < 1e-9, "{}: {q:?} err {e}", params.name);
                    n += 1;
                }
            }
            assert_eq!(n, 49);
        }
    }

    /// Poses of the robosuite MJCF `right_hand` body, computed with MuJoCo 3.17 `mj_kinematics`
    /// on `.deps/assets/robosuite/robots/ur5e/robot.xml` (script in the closing note of
    /// issue 4): (q, position, row-major rotation) in the MJCF base frame.
    /// Poses of the robosuite MJCF `right_hand` body computed by MuJoCo 3.17 `mj_kinematics`
    /// from `.deps/assets/robosuite/robots/ur5e/robot.xml` (an independent reference: the
    /// simulator's own body chain, not a DH table): (q, position, row-major rotation), MJCF
    /// base frame.
    #[rustfmt::skip]
    const MUJOCO_RIGHT_HAND: [([f64; 6], [f64; 3], [f64; 9]); 5] = [
        ([0.0, 0.0, 0.0, 0.0, 0.0, 0.0], [0.8169999999999997, 0.23199999999999993, 0.06300000000000004], [-0.9999999999999998, 0.0, 0.0, 0.0, 0.0, 0.9999999999999998, 0.0, 0.9999999999999998, 0.0]),
        ([0.8218, -1.381, -2.754, -2.901, 1.88, 2.477], [-0.07445457721644352, 0.07291789270427043, 0.24276291349251744], [0.1430240822844393, 0.7034577905537338, 0.6961977081231687, -0.9474031690273752, -0.10617825709571294, 0.30191623513319543, 0.2863063869416471, -0.7027612074021841, 0.6512720922679275]),
        ([0.64, 1.377, 0.262, 2.61, 1.895, -2.984], [0.02128783815456227, 0.14399116608498103, -0.5173362154736968], [0.7844696460044438, 0.6018516073864273, -0.1496062070371258, -0.583068196880957, 0.6335755853031224, -0.5085405150956945, -0.2112790862429384, 0.48616521923537337, 0.8479413466285091]),
        ([-2.2, -1.1, 2.0, -0.7, -1.57, 4.5], [-0.08023419971613252, -0.33805730544631435, 0.1561619099127399], [0.284620782880443, -0.765234718516089, 0.5774139204505935, 0.03282771476647889, 0.6097529455794785, 0.79191141329088, -0.9580779462526696, -0.20643926694006215, 0.1986692678033404]),
        ([3.0, -2.5, -1.0, 1.2, 0.4, -5.0], [0.62019621591272, -0.3149378136412479, 0.3749295843003573], [0.5199941743983723, 0.8446932319353572, 0.12688342095938115, -0.18570326618861166, 0.25678940659952576, -0.9484584849033427, -0.8337387813449944, 0.4696302211111031, 0.2903912875767787]),
    ];

    #[test]
    fn sim_params_match_mujoco_model() {
        let sim = UrParams::sim();
        for (q, pos, rot) in MUJOCO_RIGHT_HAND.iter() {
            let t = mjcf_base_from_ur_base() * sim.fk(q);
            let p = t.translation.vector;
            assert!((p - Vector3::from_row_slice(pos)).norm() < 1e-12, "{q:?}: {p}");
            let m = t.rotation.to_rotation_matrix();
            for r in 0..3 {
                for c in 0..3 {
                    assert!((m[(r, c)] - rot[r * 3 + c]).abs() < 1e-12, "{q:?} R[{r}][{c}]");
                }
            }
        }
    }

    #[test]
    fn ik_finds_the_generating_joints_and_all_verify() {
        for params in [UrParams::official(), UrParams::sim()] {
            let q = [0.3, -1.9, 1.7, -1.4, -1.57, 0.8];
            let sols = params.ik(&params.fk(&q)).unwrap();
            assert_eq!(sols.len(), 8, "{}", params.name);
            for s in sols.iter() {
                assert!(params.limits.contains(s));
                let (dp, dr) = pose_distance(&params.fk(s), &params.fk(&q));
                assert!(dp < 1e-9 && dr < 1e-9);
            }
            let nearest = params.ik_nearest(&params.fk(&q), &q).unwrap();
            assert!(joint_distance_sq(&nearest, &q) < 1e-18, "{nearest:?}");
        }
    }

    #[test]
    fn ik_nearest_unwraps_into_the_current_turn() {
        let ur = UrParams::official();
        // Wrist 3 is most of a turn negative: the nearest solution keeps it there instead of
        // unwinding to the (-pi, pi] value.
        let q = [0.2, -1.5, 1.2, -1.3, -1.6, 0.8 - 2.0 * PI];
        let nearest = ur.ik_nearest(&ur.fk(&q), &q).unwrap();
        assert!(joint_distance_sq(&nearest, &q) < 1e-18, "{nearest:?}");
        // Without a reference (zeros) the same pose is reported at wrist 3 = 0.8.
        let sols = ur.ik(&ur.fk(&q)).unwrap();
        assert!(sols.iter().any(|s| (s[5] - 0.8).abs() < 1e-9));
        // A cell limiting wrist 3 to [0, pi] gets the in-range equivalent.
        let mut lim = JointLimits::UR5E;
        lim.lower[5] = 0.0;
        lim.upper[5] = PI;
        let tight = ur.with_limits(lim);
        let n2 = tight.ik_nearest(&ur.fk(&q), &q).unwrap();
        assert!((n2[5] - 0.8).abs() < 1e-9, "{n2:?}");
    }

    #[test]
    fn unreachable_poses_give_clear_errors() {
        let ur = UrParams::official();
        let far = top_down(Vector3::new(1.5, 0.0, 0.2), 0.0);
        let e = ur.ik(&far).unwrap_err();
        assert!(matches!(e, KinematicsError::Unreachable(Unreachable::ElbowReach { .. })), "{e}");
        assert!(e.to_string().starts_with("pose unreachable: shoulder-to-wrist distance"), "{e}");
        // Straight above the base: wrist centre inside the shoulder cylinder.
        let e = ur.ik(&top_down(Vector3::new(0.0, 0.0, 0.4), 0.0)).unwrap_err();
        assert!(e.to_string().contains("inside the 133.3 mm shoulder-offset cylinder"), "{e}");
        let nan = Isometry3::translation(f64::NAN, 0.0, 0.0);
        assert_eq!(ur.ik(&nan).unwrap_err().to_string(), "target pose is not finite");
    }

    #[test]
    fn wrist_singular_branches_are_dropped() {
        let ur = UrParams::official();
        // q5 = 0 aligns wrist 1 and wrist 3: for this shoulder branch only q4 + q6 matters, so
        // its two wrist branches are dropped; the other shoulder branch is regular.
        let q = [0.4, -1.2, 1.0, -0.5, 0.0, 0.3];
        let sols = ur.ik(&ur.fk(&q)).unwrap();
        assert_eq!(sols.singular_branches, 2);
        assert_eq!(sols.len(), 4);
        for s in sols.iter() {
            assert!(s[4].sin().abs() > ur.wrist_singularity_eps);
            assert!(pose_distance(&ur.fk(s), &ur.fk(&q)).0 < 1e-9);
        }
        // Just outside the threshold the generating branch solves again.
        let q = [0.4, -1.2, 1.0, -0.5, 0.01, 0.3];
        let n = ur.ik_nearest(&ur.fk(&q), &q).unwrap();
        assert!(joint_distance_sq(&n, &q) < 1e-14, "{n:?}");
    }

    #[test]
    fn fully_singular_pose_is_refused() {
        // Upper arm and forearm vertical, wrist centre exactly on the shoulder-offset cylinder
        // (both shoulder branches coincide) and q5 = 0: every branch is wrist-singular.
        let ur = UrParams::official();
        let q = [0.0, -FRAC_PI_2, 0.0, -FRAC_PI_2, 0.0, 0.0];
        let e = ur.ik(&ur.fk(&q)).unwrap_err();
        assert!(matches!(e, KinematicsError::Singular { .. }), "{e}");
        assert!(e.to_string().starts_with("pose is at a wrist singularity (|sin q5| = "), "{e}");
    }

    #[test]
    fn joint_limit_violation_is_reported() {
        // Elbow only allowed positive: poses that need negative elbow on every branch fail.
        let mut lim = JointLimits::UR5E;
        lim.lower[2] = 0.5;
        lim.upper[2] = 1.0;
        let ur = UrParams::official().with_limits(lim);
        let target = UrParams::official().fk(&[0.1, -1.0, 2.5, -1.0, 1.0, 0.0]);
        let e = ur.ik(&target).unwrap_err();
        assert!(matches!(e, KinematicsError::JointLimits { joint: "elbow", .. }), "{e}");
        assert!(e.to_string().contains("violate joint limits"), "{e}");
        let e = UrParams::official().fk_checked(&[0.0, 0.0, 3.5, 0.0, 0.0, 0.0]).unwrap_err();
        assert_eq!(e.to_string(), "elbow = 200.54 deg outside the joint limits [-180.0, 180.0] deg");
    }

    #[test]
    fn params_and_limits_validation() {
        let mut dh = UrDh::UR5E_ROBOSUITE;
        dh.a2 = 0.425;
        let e = UrParams::new("x", dh, JointLimits::UR5E).unwrap_err();
        assert!(e.to_string().contains("must be negative"), "{e}");
        let e = JointLimits::new([0.0; 6], [0.0; 6]).unwrap_err();
        assert!(e.to_string().contains("shoulder_pan limits [0.00, 0.00] deg are empty"), "{e}");
        let mut up = JointLimits::UR5E.upper;
        up[2] = 4.0;
        let e = JointLimits::new(JointLimits::UR5E.lower, up).unwrap_err();
        assert!(e.to_string().contains("exceed the UR5e range"), "{e}");
        assert_eq!("SIM".parse::<ParamSet>().unwrap(), ParamSet::Sim);
        assert!("ur10".parse::<ParamSet>().unwrap_err().to_string().contains("expected \"official\" or \"sim\""));
    }

    #[test]
    fn reports_serialize() {
        let ur = UrParams::sim();
        let tcp = UrPose::from_array([0.0, 0.0, 0.15, 0.0, 0.0, 0.0]);
        let q = [0.0, -1.57, 1.57, -1.57, -1.57, 0.0];
        let fk = fk_report(&q, &ur, &tcp).unwrap();
        // The TCP is 0.15 m along flange z, which points down here.
        assert!((fk.flange.z - fk.tcp.z - 0.15).abs() < 1e-3, "{fk:?}");
        let ik = ik_report(&fk.tcp, &ur, &tcp, Some(&q)).unwrap();
        assert!(joint_distance_sq(&ik.solutions[0].joints_rad, &q) < 1e-16);
        assert!(ik.solutions.iter().all(|s| s.position_error_m < 1e-9));
        let json = serde_json::to_string(&ik).unwrap();
        assert!(json.contains("\"solutions\":[{\"joints_rad\":["), "{json}");
        let json = serde_json::to_string(&fk).unwrap();
        assert!(json.contains("\"tcp\":{\"x\":"), "{json}");
        assert_eq!(parse_joints("0,1,2,3,4,5").unwrap(), [0.0, 1.0, 2.0, 3.0, 4.0, 5.0]);
    }

    fn arb_joints() -> impl Strategy<Value = Joints> {
        (
            -PI..PI,
            -PI..PI,
            -PI..PI,
            -PI..PI,
            // Keep away from the wrist singularity the IK (rightly) refuses.
            prop_oneof![0.01..(PI - 0.01), -(PI - 0.01)..-0.01],
            -PI..PI,
        )
            .prop_map(|(a, b, c, d, e, f)| [a, b, c, d, e, f])
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(512))]

        #[test]
        fn fk_ik_round_trip(q in arb_joints(), sim in any::<bool>()) {
            let params = if sim { UrParams::sim() } else { UrParams::official() };
            let target = params.fk(&q);
            let sols = params.ik_near(&target, &q).unwrap();
            // Every solution within limits and verified by FK.
            for s in sols.iter() {
                prop_assert!(params.limits.contains(s));
                let (dp, dr) = pose_distance(&params.fk(s), &target);
                prop_assert!(dp < 1e-9 && dr < 1e-9, "{:?}: {} m {} rad", s, dp, dr);
            }
            // The generating joints are among them (away from the elbow-stretched edge,
            // where the two elbow branches merge and precision is sqrt(eps)).
            if q[2].sin().abs() > 1e-3 {
                prop_assert!(joint_distance_sq(&sols.nearest(), &q) < 1e-14, "{:?} vs {:?}", sols.nearest(), q);
            }
        }

        #[test]
        fn fk_matches_reference_random(q in prop::array::uniform6(-2.0 * PI..2.0 * PI)) {
            for params in [UrParams::official(), UrParams::sim()] {
                let (a, d, al) = ur_tables(&params);
                prop_assert!(max_abs_diff(&params.fk(&q), &reference_fk(a, d, al, &q)) < 1e-9);
            }
        }
    }
}
