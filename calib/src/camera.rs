//! The camera model: pinhole intrinsics + Brown-Conrady distortion, depth scale, and the
//! camera's pose in the robot base frame.
//!
//! # Conventions
//!
//! * **Optical frame** (OpenCV): x right, y down, z forward (out of the lens). Metres.
//! * **Pixel coordinates** `(u, v) = (column, row)`; integer values are pixel *centres*
//!   (OpenCV). A principal point in the exact middle of a `W x H` image is therefore
//!   `((W - 1) / 2, (H - 1) / 2)`, e.g. (319.5, 239.5) for 640x480 (what a MuJoCo camera
//!   renders).
//! * **Distortion**: OpenCV's 5-parameter Brown-Conrady model `(k1, k2, p1, p2, k3)` on
//!   normalised coordinates `(x, y) = (X/Z, Y/Z)`:
//!   `x_d = x (1 + k1 r^2 + k2 r^4 + k3 r^6) + 2 p1 x y + p2 (r^2 + 2 x^2)`, and the same with
//!   `p1`/`p2` swapped for `y_d`; then `u = fx x_d + cx`, `v = fy y_d + cy`.
//! * **Depth** is the z coordinate in the optical frame (not the range along the ray), the
//!   RealSense / Kinect / MuJoCo convention. Metres = frame units x the frame header's
//!   `depth_scale_m` x this model's unitless [`CameraModel::depth_scale`] correction (the
//!   residual scale error of the sensor, estimated by [`crate::solve`]; 1.0 when perfect).
//! * **Pose**: `base_from_camera` maps optical-frame points into the robot base frame.

use nalgebra::{Isometry3, Point3, Vector2, Vector3};
use serde::{Deserialize, Serialize};

/// Pinhole intrinsics in pixels.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

/// Brown-Conrady coefficients in OpenCV order.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Distortion {
    #[serde(default)]
    pub k1: f64,
    #[serde(default)]
    pub k2: f64,
    #[serde(default)]
    pub p1: f64,
    #[serde(default)]
    pub p2: f64,
    #[serde(default)]
    pub k3: f64,
}

impl Distortion {
    /// True when every coefficient is zero (pure pinhole).
    pub fn is_zero(&self) -> bool {
        self.k1 == 0.0 && self.k2 == 0.0 && self.p1 == 0.0 && self.p2 == 0.0 && self.k3 == 0.0
    }

    /// Distorts normalised coordinates.
    #[inline]
    pub fn apply(&self, x: f64, y: f64) -> (f64, f64) {
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
        let xd = x * radial + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x);
        let yd = y * radial + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y;
        (xd, yd)
    }

    /// Inverts [`apply`](Self::apply) by Newton's method (analytic Jacobian). `None` if it
    /// does not converge to 1e-12, which means the distortion folds over at this point.
    pub fn remove(&self, xd: f64, yd: f64) -> Option<(f64, f64)> {
        if self.is_zero() {
            return Some((xd, yd));
        }
        let (mut x, mut y) = (xd, yd);
        for _ in 0..50 {
            let (fx, fy) = self.apply(x, y);
            let (ex, ey) = (fx - xd, fy - yd);
            if ex.abs() < 1e-13 && ey.abs() < 1e-13 {
                return Some((x, y));
            }
            let r2 = x * x + y * y;
            let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
            // d(radial)/d(r^2)
            let dr = self.k1 + r2 * (2.0 * self.k2 + 3.0 * self.k3 * r2);
            let j00 = radial + 2.0 * x * x * dr + 2.0 * self.p1 * y + 6.0 * self.p2 * x;
            let j01 = 2.0 * x * y * dr + 2.0 * self.p1 * x + 2.0 * self.p2 * y;
            let j10 = 2.0 * x * y * dr + 2.0 * self.p1 * x + 2.0 * self.p2 * y;
            let j11 = radial + 2.0 * y * y * dr + 6.0 * self.p1 * y + 2.0 * self.p2 * x;
            let det = j00 * j11 - j01 * j10;
            // A vanishing Jacobian means the model is not invertible here (folded image).
            if !det.is_finite() || det.abs() < 1e-9 {
                return None;
            }
            x -= (j11 * ex - j01 * ey) / det;
            y -= (-j10 * ex + j00 * ey) / det;
            if !x.is_finite() || !y.is_finite() {
                return None;
            }
        }
        let (fx, fy) = self.apply(x, y);
        ((fx - xd).abs() < 1e-12 && (fy - yd).abs() < 1e-12).then_some((x, y))
    }
}

/// A calibrated camera. Built only through [`crate::Calibration`] validation, or
/// [`CameraModel::new`] for tests and tools that have checked values.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraModel {
    pub intrinsics: Intrinsics,
    pub distortion: Distortion,
    /// Unitless correction on metric depth (true = measured x `depth_scale`).
    pub depth_scale: f64,
    /// Optical frame in the robot base frame.
    pub base_from_camera: Isometry3<f64>,
}

impl CameraModel {
    /// A camera model from parts (no validation; see [`crate::config`] for the checks).
    pub fn new(
        intrinsics: Intrinsics,
        distortion: Distortion,
        depth_scale: f64,
        base_from_camera: Isometry3<f64>,
    ) -> Self {
        Self { intrinsics, distortion, depth_scale, base_from_camera }
    }

    /// Image pixel `(u, v)` of a point in the optical frame; `None` behind the camera.
    pub fn project(&self, point_in_camera: &Point3<f64>) -> Option<Vector2<f64>> {
        if point_in_camera.z <= 0.0 {
            return None;
        }
        let (x, y) = (point_in_camera.x / point_in_camera.z, point_in_camera.y / point_in_camera.z);
        let (xd, yd) = self.distortion.apply(x, y);
        let k = &self.intrinsics;
        Some(Vector2::new(k.fx * xd + k.cx, k.fy * yd + k.cy))
    }

    /// Image pixel of a point in the base frame.
    pub fn project_base(&self, point_in_base: &Point3<f64>) -> Option<Vector2<f64>> {
        self.project(&self.base_from_camera.inverse_transform_point(point_in_base))
    }

    /// The viewing ray of pixel `(u, v)` in the optical frame, scaled to `z = 1` (so that
    /// `point = ray * depth`). `None` where the distortion model cannot be inverted.
    pub fn ray(&self, u: f64, v: f64) -> Option<Vector3<f64>> {
        let k = &self.intrinsics;
        let (x, y) = self.distortion.remove((u - k.cx) / k.fx, (v - k.cy) / k.fy)?;
        Some(Vector3::new(x, y, 1.0))
    }

    /// Back-projects pixel `(u, v)` with **raw** metric depth (the frame's units x
    /// `depth_scale_m`), applying this model's depth-scale correction: point in the optical
    /// frame.
    pub fn unproject(&self, u: f64, v: f64, raw_depth_m: f64) -> Option<Point3<f64>> {
        let ray = self.ray(u, v)?;
        Some(Point3::from(ray * (raw_depth_m * self.depth_scale)))
    }

    /// Like [`unproject`](Self::unproject) but into the base frame.
    pub fn unproject_base(&self, u: f64, v: f64, raw_depth_m: f64) -> Option<Point3<f64>> {
        Some(self.base_from_camera * self.unproject(u, v, raw_depth_m)?)
    }

    /// Whether a pixel lies inside the image (pixel-centre convention: [-0.5, W - 0.5)).
    pub fn in_image(&self, pixel: &Vector2<f64>) -> bool {
        let k = &self.intrinsics;
        pixel.x >= -0.5 && pixel.y >= -0.5 && pixel.x < k.width as f64 - 0.5 && pixel.y < k.height as f64 - 0.5
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn camera(d: Distortion) -> CameraModel {
        CameraModel::new(
            Intrinsics { width: 640, height: 480, fx: 600.0, fy: 605.0, cx: 319.5, cy: 239.5 },
            d,
            1.0,
            Isometry3::identity(),
        )
    }

    const STRONG: Distortion = Distortion { k1: -0.12, k2: 0.05, p1: 0.001, p2: -0.0015, k3: -0.01 };

    #[test]
    fn pinhole_projection() {
        let c = camera(Distortion::default());
        let px = c.project(&Point3::new(0.1, -0.05, 1.0)).unwrap();
        assert!((px - Vector2::new(379.5, 209.25)).norm() < 1e-12);
        assert!(c.project(&Point3::new(0.0, 0.0, -1.0)).is_none());
    }

    proptest! {
        #[test]
        fn pixel_ray_pixel_round_trip(u in 0.0..639.0f64, v in 0.0..479.0f64, z in 0.3..2.0f64) {
            let c = camera(STRONG);
            let p = c.unproject(u, v, z).unwrap();
            prop_assert!((p.z - z).abs() < 1e-12);
            let back = c.project(&p).unwrap();
            prop_assert!((back - Vector2::new(u, v)).norm() < 1e-8, "{} vs ({u}, {v})", back);
        }
    }
}
