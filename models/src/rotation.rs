//! Geometry of the 8 rotations: what rotation `i` means and which way images turn.
//!
//! # Frames and coordinates
//!
//! * **Heightmap frame** (from `hpsg_calib::heightmap`): `S x S` cells, row index grows
//!   with base-frame **y**, column index with base-frame **x**. Throughout this crate a
//!   point is written `(x, y) = (col, row)` in units of cells, with integer values at cell
//!   centres. Because x = col and y = row, angles measured in `(x, y)` are base-frame
//!   angles about +z (x towards y); on a screen that draws row 0 at the top they look
//!   clockwise.
//! * **Padded frame**: the heightmap placed in the middle of a `P x P` canvas,
//!   `pad = (P - S) / 2` cells on each side; padded `(x, y)` = heightmap `(col + pad,
//!   row + pad)`. Outside the heightmap the canvas holds "nothing": colour 0, height 0.
//! * **Rotated frame `i`**: the `P x P` image the network sees for rotation `i`.
//!
//! The rotation centre is the padded-frame **pixel** `c = (P/2, P/2)` (heightmap cell
//! `(S/2, S/2)` = (112, 112)), not the geometric image centre `(P-1)/2`: rotating about a
//! pixel centre maps that pixel exactly onto itself for every angle, which makes the
//! round trip exact at the centre and costs nothing (P is chosen so that every heightmap
//! cell stays inside the canvas either way).
//!
//! # What rotation `i` means
//!
//! Rotation `i` (0..8) is **gripper yaw `theta_i = i * 22.5 deg`** in the base frame, where
//! yaw is the direction of the gripper's **closing axis** (the line from one finger to the
//! other), measured from base +x towards base +y. A parallel-jaw gripper is symmetric under
//! a half turn, so 8 bins cover all yaws in [0, 180) deg, and yaw distances are taken
//! modulo 180 deg (bins 0 and 7 are 22.5 deg apart).
//!
//! # Which way the image turns
//!
//! As in VPG, the network always grasps "along the image x axis": rotated image `i` is
//! the heightmap rotated by **`-theta_i`** about `c`, so that the closing axis at yaw
//! `theta_i` lines up with the rotated image's +x (column) axis. As sampling maps, with
//! `R(a) = [[cos a, -sin a], [sin a, cos a]]` acting on `(x, y)`:
//!
//! * pre-processing, rotated pixel `q` reads the padded heightmap at
//!   `p = c + R(theta_i) (q - c)` ([`RotationFrame::rotated_to_padded`]). A step along
//!   the rotated image's +x is a step along `(cos theta_i, sin theta_i)` in the
//!   heightmap: the closing axis. (This is exactly VPG's `affine_grid` matrix
//!   `[[cos(-t), sin(-t)], [-sin(-t), cos(-t)]]`.)
//! * post-processing, heightmap cell `p` takes its Q value from the rotated frame at
//!   `q = c + R(-theta_i) (p - c)` ([`RotationFrame::padded_to_rotated`]), the inverse map.
//!
//! `cos`/`sin` are snapped to exact 0/±1 at multiples of 90 deg, so rotations 0 and 4 are
//! exact permutations of pixels.

use crate::contract::{ModelContract, ROTATIONS, min_padded_size};
use crate::error::{ContractViolation, Rule};

/// Gripper yaw of rotation `i`, radians (the planner's helper: one definition of the bins).
pub use hpsg_calib::grasp::bin_yaw_rad as yaw_rad;

/// The padded/rotated frame geometry shared by pre- and post-processing.
#[derive(Debug, Clone, PartialEq)]
pub struct RotationFrame {
    heightmap_size: usize,
    padded_size: usize,
    pad: usize,
    centre: f64,
    cos_sin: [(f64, f64); ROTATIONS],
}

impl RotationFrame {
    /// The frame for a heightmap of side `heightmap_size` padded to `padded_size`.
    /// Refused (rule `geometry`) unless `P >= S*sqrt(2) + 2` and `P`, `P - S` are even.
    pub fn new(heightmap_size: usize, padded_size: usize) -> Result<Self, ContractViolation> {
        let (s, p) = (heightmap_size, padded_size);
        if s == 0 || p < min_padded_size(s) || p % 2 != 0 || (p - s) % 2 != 0 {
            return Err(ContractViolation::new(
                Rule::Geometry,
                format!(
                    "padded size {p} does not fit heightmap size {s}: need P >= {} with P and P - S even",
                    min_padded_size(s)
                ),
            ));
        }
        let mut cos_sin = [(1.0, 0.0); ROTATIONS];
        for (i, cs) in cos_sin.iter_mut().enumerate() {
            let (sin, cos) = yaw_rad(i).sin_cos();
            *cs = (snap(cos), snap(sin));
        }
        Ok(Self { heightmap_size: s, padded_size: p, pad: (p - s) / 2, centre: (p / 2) as f64, cos_sin })
    }

    /// The frame of a (validated) contract.
    pub fn from_contract(contract: &ModelContract) -> Result<Self, ContractViolation> {
        Self::new(contract.heightmap_size, contract.padded_size)
    }

    /// Heightmap side S.
    pub fn heightmap_size(&self) -> usize {
        self.heightmap_size
    }

    /// Padded side P.
    pub fn padded_size(&self) -> usize {
        self.padded_size
    }

    /// Padding per side, `(P - S) / 2`.
    pub fn pad(&self) -> usize {
        self.pad
    }

    /// The rotation centre `P/2` (same for x and y), padded-frame pixel coordinates.
    pub fn centre(&self) -> f64 {
        self.centre
    }

    /// `(cos theta_i, sin theta_i)`, snapped at multiples of 90 deg. `rotation` must be < 8.
    pub fn cos_sin(&self, rotation: usize) -> (f64, f64) {
        self.cos_sin[rotation % ROTATIONS]
    }

    /// Pre-processing map: the padded-frame point that rotated-frame `i` pixel `(qx, qy)`
    /// shows, `p = c + R(theta_i)(q - c)`.
    pub fn rotated_to_padded(&self, rotation: usize, qx: f64, qy: f64) -> (f64, f64) {
        let (cos, sin) = self.cos_sin(rotation);
        let (dx, dy) = (qx - self.centre, qy - self.centre);
        (self.centre + cos * dx - sin * dy, self.centre + sin * dx + cos * dy)
    }

    /// Post-processing map: where padded-frame point `(px, py)` appears in rotated frame
    /// `i`, `q = c + R(-theta_i)(p - c)`. The inverse of [`Self::rotated_to_padded`].
    pub fn padded_to_rotated(&self, rotation: usize, px: f64, py: f64) -> (f64, f64) {
        let (cos, sin) = self.cos_sin(rotation);
        let (dx, dy) = (px - self.centre, py - self.centre);
        (self.centre + cos * dx + sin * dy, self.centre - sin * dx + cos * dy)
    }

    /// Heightmap cell `(row, col)` as a padded-frame point `(x, y)`.
    pub fn cell_to_padded(&self, row: usize, col: usize) -> (f64, f64) {
        ((col + self.pad) as f64, (row + self.pad) as f64)
    }
}

/// Rounds values within 1e-12 of 0 or ±1 to exactly that, so quarter turns are exact.
fn snap(v: f64) -> f64 {
    for exact in [0.0, 1.0, -1.0] {
        if (v - exact).abs() < 1e-12 {
            return exact;
        }
    }
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn maps_are_inverse_and_fix_the_centre() {
        let f = RotationFrame::new(224, 320).unwrap();
        assert_eq!(f.pad(), 48);
        assert_eq!(f.centre(), 160.0);
        assert_eq!(f.cell_to_padded(112, 112), (160.0, 160.0));
        for i in 0..ROTATIONS {
            assert_eq!(f.rotated_to_padded(i, 160.0, 160.0), (160.0, 160.0));
            let (qx, qy) = f.padded_to_rotated(i, 37.0, 201.0);
            let (px, py) = f.rotated_to_padded(i, qx, qy);
            assert!((px - 37.0).abs() < 1e-9 && (py - 201.0).abs() < 1e-9);
        }
    }

    #[test]
    fn closing_axis_aligns_with_rotated_x() {
        // One step along rotated +x moves along (cos, sin) of the yaw in the heightmap.
        let f = RotationFrame::new(224, 320).unwrap();
        for i in 0..ROTATIONS {
            let (x0, y0) = f.rotated_to_padded(i, 160.0, 160.0);
            let (x1, y1) = f.rotated_to_padded(i, 161.0, 160.0);
            let t = yaw_rad(i);
            assert!((x1 - x0 - t.cos()).abs() < 1e-12 && (y1 - y0 - t.sin()).abs() < 1e-12);
        }
        // Quarter turn: exact, +x of the rotated image is +y (rows) of the heightmap.
        assert_eq!(f.rotated_to_padded(4, 161.0, 160.0), (160.0, 161.0));
    }

    #[test]
    fn bad_geometry_is_refused() {
        assert!(RotationFrame::new(224, 318).is_err());
        assert!(RotationFrame::new(224, 321).is_err());
        assert!(RotationFrame::new(0, 320).is_err());
    }
}
