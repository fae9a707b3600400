//! The safety envelope: where the TCP may ever be commanded.
//!
//! A box in the base frame, a minimum height above the table, and optionally a maximum tilt
//! of the tool from straight down. **Every** commanded TCP pose and every waypoint of a
//! primitive is checked before motion; a violation is an [`EnvelopeError`], never a clamp:
//! a pose that needs clamping comes from a bug upstream (calibration, model, planner), and
//! moving anyway would hide it.
//!
//! The box is convex, so if every waypoint of a *linear* (`movel`) path is inside, the
//! whole path is. A joint-space move (`movej`) between inside poses can bulge out of the box;
//! check intermediate samples of such moves too ([`SafetyEnvelope::check_path`] takes any
//! list of poses).

use crate::error::CalibError;
use hpsg_hal::geometry::tilt_from_down;
use nalgebra::Isometry3;
use serde::Serialize;
use std::fmt;

/// Validated envelope (metres, radians, base frame).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SafetyEnvelope {
    pub x: [f64; 2],
    pub y: [f64; 2],
    pub z: [f64; 2],
    /// Table top in the base frame.
    pub table_z: f64,
    /// TCP must stay at least this far above the table.
    pub min_height_above_table: f64,
    /// Maximum angle between the tool z axis and straight down, if limited.
    pub max_tilt_rad: Option<f64>,
}

/// One way a pose can leave the envelope.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Violation {
    /// The pose has NaN/inf components.
    NotFinite,
    /// Outside the box along `axis`.
    OutsideBox { axis: char, value_m: f64, min_m: f64, max_m: f64 },
    /// Too low above the table.
    BelowTable { z_m: f64, min_z_m: f64 },
    /// Tool tilted too far from straight down.
    Tilt { tilt_deg: f64, max_deg: f64 },
}

/// A rejected pose; `waypoint` is its index when a path was checked.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EnvelopeError {
    pub waypoint: Option<usize>,
    pub violation: Violation,
}

impl fmt::Display for EnvelopeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("safety envelope violated")?;
        if let Some(i) = self.waypoint {
            write!(f, " at waypoint {i}")?;
        }
        match self.violation {
            Violation::NotFinite => f.write_str(": TCP pose is not finite"),
            Violation::OutsideBox { axis, value_m, min_m, max_m } => {
                write!(f, ": TCP {axis} = {value_m:.4} m outside [{min_m:.4}, {max_m:.4}] m")
            }
            Violation::BelowTable { z_m, min_z_m } => {
                write!(f, ": TCP z = {z_m:.4} m below the minimum {min_z_m:.4} m above the table")
            }
            Violation::Tilt { tilt_deg, max_deg } => {
                write!(f, ": tool tilted {tilt_deg:.1} deg from straight down (max {max_deg:.1} deg)")
            }
        }
    }
}

impl std::error::Error for EnvelopeError {}

impl SafetyEnvelope {
    /// Checks the ranges. `max_tilt_deg` in (0, 180] if given.
    pub fn new(
        x: [f64; 2],
        y: [f64; 2],
        z: [f64; 2],
        table_z: f64,
        min_height_above_table: f64,
        max_tilt_deg: Option<f64>,
    ) -> Result<Self, CalibError> {
        for (key, r) in [("safety.x_m", x), ("safety.y_m", y), ("safety.z_m", z)] {
            if r[0] >= r[1] {
                return Err(CalibError::invalid(
                    key,
                    format!("range [{}, {}] is empty: min must be < max", r[0], r[1]),
                ));
            }
        }
        if min_height_above_table < 0.0 {
            return Err(CalibError::invalid(
                "safety.min_height_above_table_m",
                format!("must be >= 0, got {min_height_above_table}"),
            ));
        }
        if table_z + min_height_above_table >= z[1] {
            return Err(CalibError::invalid(
                "safety.z_m",
                format!("max {} m leaves no room above the table minimum {} m", z[1], table_z + min_height_above_table),
            ));
        }
        if let Some(t) = max_tilt_deg
            && !(t > 0.0 && t <= 180.0)
        {
            return Err(CalibError::invalid("safety.max_tilt_deg", format!("must be in (0, 180], got {t}")));
        }
        Ok(Self { x, y, z, table_z, min_height_above_table, max_tilt_rad: max_tilt_deg.map(f64::to_radians) })
    }

    /// Lowest allowed TCP z: the box floor or the table minimum, whichever is higher.
    pub fn min_z(&self) -> f64 {
        self.z[0].max(self.table_z + self.min_height_above_table)
    }

    /// Distance (m) of the TCP position to the nearest face of the allowed region (box
    /// faces and the table minimum): how far inside it is. Only meaningful for poses that
    /// pass [`Self::check_tcp`].
    pub fn clearance_m(&self, base_from_tcp: &Isometry3<f64>) -> f64 {
        let p = base_from_tcp.translation.vector;
        let z_floor = self.min_z();
        [p.x - self.x[0], self.x[1] - p.x, p.y - self.y[0], self.y[1] - p.y, p.z - z_floor, self.z[1] - p.z]
            .into_iter()
            .fold(f64::INFINITY, f64::min)
    }

    /// Checks one commanded TCP pose (`base_from_tcp`).
    pub fn check_tcp(&self, base_from_tcp: &Isometry3<f64>) -> Result<(), EnvelopeError> {
        self.check_violation(base_from_tcp).map_err(|violation| EnvelopeError { waypoint: None, violation })
    }

    /// Checks every pose of a path; the error names the first offending waypoint.
    pub fn check_path(&self, waypoints: &[Isometry3<f64>]) -> Result<(), EnvelopeError> {
        for (i, w) in waypoints.iter().enumerate() {
            self.check_violation(w).map_err(|violation| EnvelopeError { waypoint: Some(i), violation })?;
        }
        Ok(())
    }

    fn check_violation(&self, base_from_tcp: &Isometry3<f64>) -> Result<(), Violation> {
        let p = base_from_tcp.translation.vector;
        let q = base_from_tcp.rotation.coords;
        if p.iter().chain(q.iter()).any(|v| !v.is_finite()) {
            return Err(Violation::NotFinite);
        }
        for (axis, v, r) in [('x', p.x, self.x), ('y', p.y, self.y), ('z', p.z, self.z)] {
            if v < r[0] || v > r[1] {
                return Err(Violation::OutsideBox { axis, value_m: v, min_m: r[0], max_m: r[1] });
            }
        }
        let min_z = self.table_z + self.min_height_above_table;
        if p.z < min_z {
            return Err(Violation::BelowTable { z_m: p.z, min_z_m: min_z });
        }
        if let Some(max) = self.max_tilt_rad {
            let tilt = tilt_from_down(base_from_tcp);
            if tilt > max {
                return Err(Violation::Tilt { tilt_deg: tilt.to_degrees(), max_deg: max.to_degrees() });
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hpsg_hal::geometry::top_down;
    use nalgebra::{UnitQuaternion, Vector3};

    fn env() -> SafetyEnvelope {
        SafetyEnvelope::new([0.2, 0.8], [-0.3, 0.3], [-0.05, 0.6], 0.0, 0.01, Some(10.0)).unwrap()
    }

    #[test]
    fn inside_passes() {
        let e = env();
        assert!(e.check_tcp(&top_down(Vector3::new(0.5, 0.0, 0.1), 1.0)).is_ok());
        assert!(e.check_tcp(&top_down(Vector3::new(0.2, -0.3, 0.01), 0.0)).is_ok());
        assert_eq!(e.min_z(), 0.01);
        assert!((e.clearance_m(&top_down(Vector3::new(0.5, 0.0, 0.1), 1.0)) - 0.09).abs() < 1e-12);
        assert!((e.clearance_m(&top_down(Vector3::new(0.25, 0.0, 0.3), 1.0)) - 0.05).abs() < 1e-12);
    }

    #[test]
    fn each_violation_is_an_error_with_a_clear_message() {
        let e = env();
        let err = e.check_tcp(&top_down(Vector3::new(0.85, 0.0, 0.1), 0.0)).unwrap_err();
        assert_eq!(err.to_string(), "safety envelope violated: TCP x = 0.8500 m outside [0.2000, 0.8000] m");
        let err = e.check_tcp(&top_down(Vector3::new(0.5, 0.0, 0.005), 0.0)).unwrap_err();
        assert_eq!(
            err.to_string(),
            "safety envelope violated: TCP z = 0.0050 m below the minimum 0.0100 m above the table"
        );
        let err = e.check_tcp(&top_down(Vector3::new(0.5, 0.0, 0.7), 0.0)).unwrap_err();
        assert!(matches!(err.violation, Violation::OutsideBox { axis: 'z', .. }));
        let tilted = top_down(Vector3::new(0.5, 0.0, 0.2), 0.0)
            * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 15f64.to_radians());
        let err = e.check_tcp(&tilted).unwrap_err();
        assert_eq!(err.to_string(), "safety envelope violated: tool tilted 15.0 deg from straight down (max 10.0 deg)");
        let nan = Isometry3::translation(f64::NAN, 0.0, 0.2);
        assert_eq!(e.check_tcp(&nan).unwrap_err().violation, Violation::NotFinite);
    }

    #[test]
    fn path_names_the_first_bad_waypoint() {
        let e = env();
        let path = [
            top_down(Vector3::new(0.5, 0.0, 0.3), 0.0),
            top_down(Vector3::new(0.5, 0.0, 0.05), 0.0),
            top_down(Vector3::new(0.5, 0.0, -0.01), 0.0),
            top_down(Vector3::new(0.5, 0.5, 0.3), 0.0),
        ];
        let err = e.check_path(&path).unwrap_err();
        assert_eq!(err.waypoint, Some(2));
        assert!(err.to_string().starts_with("safety envelope violated at waypoint 2: TCP z"), "{err}");
        assert!(e.check_path(&path[..2]).is_ok());
    }

    #[test]
    fn bad_envelopes_are_refused() {
        let err = SafetyEnvelope::new([0.2, 0.8], [0.3, -0.3], [0.0, 0.6], 0.0, 0.01, None).unwrap_err();
        assert_eq!(err.to_string(), "safety.y_m: range [0.3, -0.3] is empty: min must be < max");
        let err = SafetyEnvelope::new([0.2, 0.8], [-0.3, 0.3], [0.0, 0.6], 0.0, -0.01, None).unwrap_err();
        assert!(err.to_string().contains("must be >= 0"), "{err}");
        let err = SafetyEnvelope::new([0.2, 0.8], [-0.3, 0.3], [0.0, 0.6], 0.0, 0.01, Some(0.0)).unwrap_err();
        assert!(err.to_string().contains("safety.max_tilt_deg"), "{err}");
    }
}
