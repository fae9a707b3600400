//! What lies under a grasp point, from the simulator's ground truth: the quantities the
//! preference guidelines 3 to 5 look at (paper section III-C.2).
//!
//! * **Target**: a ray straight down through the grasp point (robot geoms skipped) finds
//!   the topmost surface; its geom's object is the target, the table or nothing is none.
//! * **Surface slope**: the angle between that surface's normal (MuJoCo's ray normal,
//!   exact for primitives and meshes alike) and vertical. 0 on a flat top; a lying
//!   cylinder's side grows with the offset from its crest.
//! * **Principal axis**: from the target body's inertia. Its mass-weighted second moments
//!   `Sigma = R diag(s) R^T` with `s_i = (I_j + I_k - I_i) / 2` (principal moments `I`,
//!   inertia frame `R`), restricted to the horizontal plane, give the footprint's major
//!   axis. A footprint whose minor/major second-moment ratio exceeds
//!   [`ROUND_FOOTPRINT_RATIO`] (a cube face, a standing cylinder) has none.
//! * **Axis angle**: between the gripper's closing axis and that major axis, folded into
//!   `[0, pi/2]`; `pi/2` is the orthogonal, stable grasp.
//! * **Centre-of-mass distance**: horizontal, from the grasp point to the body's centre of
//!   mass (`xipos`).

use nalgebra::{Matrix3, Vector3};

use crate::env::SimEnv;

/// A footprint with `minor / major` second moments above this has no principal axis.
pub const ROUND_FOOTPRINT_RATIO: f64 = 0.8;

/// Rays cast down from this height (m), above anything in the cell but the arm.
const RAY_START_Z_M: f64 = 1.5;

/// The ground truth under one grasp point (see the module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct GraspSite {
    /// The object whose surface is topmost under the point.
    pub target: Option<String>,
    /// Slope of that surface (or of the table), radians from horizontal.
    pub surface_slope_rad: f64,
    /// Height of the surface hit, metres (base frame).
    pub surface_z_m: Option<f64>,
    /// Closing axis to the target's principal axis, `[0, pi/2]`; `None` without a target
    /// or for a round or square footprint.
    pub axis_angle_rad: Option<f64>,
    /// Horizontal distance to the target's centre of mass, metres.
    pub com_distance_m: Option<f64>,
}

impl SimEnv {
    /// The ground truth under the grasp point `(x_m, y_m)` with the gripper closing along
    /// yaw `closing_yaw_rad` (see the module docs). Reads the current physics state.
    pub fn grasp_site(&self, x_m: f64, y_m: f64, closing_yaw_rad: f64) -> GraspSite {
        let mut w = self.cell().lock();
        let mut start = [x_m, y_m, RAY_START_Z_M];
        let down = [0.0, 0.0, -1.0];
        let mut hit = None;
        // Skip robot geoms (the arm may hang over the point): re-cast from just below them.
        for _ in 0..16 {
            let mut normal = [0.0; 3];
            let (geom, dist) = w.data.ray(&start, &down, None, true, None, Some(&mut normal));
            let Some(g) = geom.filter(|_| dist >= 0.0) else { break };
            let z = start[2] - dist;
            if w.ids.robot_geom[g] {
                start[2] = z - 1e-4;
                continue;
            }
            hit = Some((g, z, normal));
            break;
        }
        let Some((geom, z, normal)) = hit else {
            return GraspSite {
                target: None,
                surface_slope_rad: 0.0,
                surface_z_m: None,
                axis_angle_rad: None,
                com_distance_m: None,
            };
        };
        let surface_slope_rad = normal[2].abs().clamp(0.0, 1.0).acos();
        let Some(object) = w.ids.geom_object[geom] else {
            return GraspSite {
                target: None,
                surface_slope_rad,
                surface_z_m: Some(z),
                axis_angle_rad: None,
                com_distance_m: None,
            };
        };
        let body = w.ids.objects[object].body;
        let com = w.data.xipos()[body];
        let r = w.data.ximat()[body];
        let inertia = w.model.body_inertia()[body];
        let rotation = Matrix3::new(r[0], r[1], r[2], r[3], r[4], r[5], r[6], r[7], r[8]);
        let axis_angle_rad =
            principal_axis_yaw(&rotation, &inertia).map(|axis| fold_axis_angle(closing_yaw_rad - axis));
        GraspSite {
            target: Some(w.objects[object].name.clone()),
            surface_slope_rad,
            surface_z_m: Some(z),
            axis_angle_rad,
            com_distance_m: Some((x_m - com[0]).hypot(y_m - com[1])),
        }
    }
}

/// Yaw of the horizontal major axis of a body with principal moments `inertia` in frame
/// `rotation` (world from inertia frame), or `None` for a round or square footprint.
pub fn principal_axis_yaw(rotation: &Matrix3<f64>, inertia: &[f64; 3]) -> Option<f64> {
    let [a, b, c] = *inertia;
    let second = Vector3::new((b + c - a) / 2.0, (a + c - b) / 2.0, (a + b - c) / 2.0).map(|v| v.max(0.0));
    let sigma = rotation * Matrix3::from_diagonal(&second) * rotation.transpose();
    let (xx, xy, yy) = (sigma[(0, 0)], sigma[(0, 1)], sigma[(1, 1)]);
    let mean = (xx + yy) / 2.0;
    let spread = (((xx - yy) / 2.0).powi(2) + xy * xy).sqrt();
    let (major, minor) = (mean + spread, mean - spread);
    if major.is_nan() || major <= 0.0 || minor / major > ROUND_FOOTPRINT_RATIO {
        return None;
    }
    Some(0.5 * (2.0 * xy).atan2(xx - yy))
}

/// The angle between two undirected horizontal lines `difference_rad` apart, in `[0, pi/2]`.
pub fn fold_axis_angle(difference_rad: f64) -> f64 {
    let a = difference_rad.rem_euclid(std::f64::consts::PI);
    a.min(std::f64::consts::PI - a)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Rotation3;
    use std::f64::consts::{FRAC_PI_2, FRAC_PI_4, PI};

    /// Principal moments of a solid box with full side lengths `d` (unit mass).
    fn box_inertia(d: [f64; 3]) -> [f64; 3] {
        let [x, y, z] = d.map(|v| v * v);
        [(y + z) / 12.0, (x + z) / 12.0, (x + y) / 12.0]
    }

    #[test]
    fn a_brick_lying_flat_points_along_its_long_side() {
        let i = box_inertia([0.06, 0.03, 0.02]);
        let yaw = principal_axis_yaw(&Matrix3::identity(), &i).unwrap();
        assert!(yaw.abs() < 1e-9, "{yaw}");
        let turned = Rotation3::from_axis_angle(&Vector3::z_axis(), 0.7).into_inner();
        let yaw = principal_axis_yaw(&turned, &i).unwrap();
        assert!((yaw - 0.7).abs() < 1e-9, "{yaw}");
    }

    #[test]
    fn a_brick_standing_on_end_shows_its_cross_section() {
        // 2 x 4 cm cross-section, 8 cm tall, standing: the major horizontal axis is the 4 cm side (y).
        let i = box_inertia([0.02, 0.04, 0.08]);
        let yaw = principal_axis_yaw(&Matrix3::identity(), &i).unwrap();
        assert!((fold_axis_angle(yaw - FRAC_PI_2)).abs() < 1e-9, "{yaw}");
    }

    #[test]
    fn cubes_and_standing_cylinders_have_no_principal_axis() {
        assert_eq!(principal_axis_yaw(&Matrix3::identity(), &box_inertia([0.04; 3])), None);
        let (r, h) = (0.02f64, 0.05f64);
        let cyl = [(3.0 * r * r + h * h) / 12.0, (3.0 * r * r + h * h) / 12.0, r * r / 2.0];
        assert_eq!(principal_axis_yaw(&Matrix3::identity(), &cyl), None);
        // The same cylinder lying on its side (axis along x) has one: along x.
        let lying = Rotation3::from_axis_angle(&Vector3::y_axis(), FRAC_PI_2).into_inner();
        let yaw = principal_axis_yaw(&lying, &cyl).unwrap();
        assert!(fold_axis_angle(yaw) < 1e-9, "{yaw}");
    }

    #[test]
    fn folded_angles() {
        assert!((fold_axis_angle(0.0)).abs() < 1e-12);
        assert!((fold_axis_angle(PI) - 0.0).abs() < 1e-12);
        assert!((fold_axis_angle(FRAC_PI_2) - FRAC_PI_2).abs() < 1e-12);
        assert!((fold_axis_angle(-FRAC_PI_4) - FRAC_PI_4).abs() < 1e-12);
        assert!((fold_axis_angle(3.0 * FRAC_PI_4) - FRAC_PI_4).abs() < 1e-12);
    }
}
