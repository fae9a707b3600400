//! The workspace volume and its heightmap grid (base frame).
//!
//! Cells follow the VPG convention (see [`crate::heightmap`]): row index grows with base `y`,
//! column index with base `x`, cell `(0, 0)` at the `(x_min, y_min)` corner, cell `(r, c)`
//! covering `[x_min + c res, x_min + (c + 1) res) x [y_min + r res, y_min + (r + 1) res)`.
//! A cell's position is its **centre** (VPG used the corner, a bias of half a cell).
//!
//! Heights are measured from `z_bottom` (the table top); `z_top` is the ceiling of the
//! volume the heightmap sees (points above it are ignored, like VPG).

use crate::error::CalibError;
use crate::heightmap::HEIGHTMAP_SIZE;
use serde::Serialize;

/// The validated workspace box and grid.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Workspace {
    pub x_min: f64,
    pub x_max: f64,
    pub y_min: f64,
    pub y_max: f64,
    /// Table top in the base frame (height 0 of the heightmap).
    pub z_bottom: f64,
    /// Ceiling of the volume the heightmap covers.
    pub z_top: f64,
    /// Cell side, metres.
    pub resolution: f64,
    /// Cells per side.
    pub size: usize,
}

impl Workspace {
    /// Checks ranges and that the square grid has exactly [`HEIGHTMAP_SIZE`] cells a side.
    pub fn new(x: [f64; 2], y: [f64; 2], z: [f64; 2], resolution: f64) -> Result<Self, CalibError> {
        for (key, r) in [("workspace.x_m", x), ("workspace.y_m", y), ("workspace.z_m", z)] {
            if r[0] >= r[1] {
                return Err(CalibError::invalid(
                    key,
                    format!("range [{}, {}] is empty: min must be < max", r[0], r[1]),
                ));
            }
        }
        if resolution <= 0.0 {
            return Err(CalibError::invalid("workspace.resolution_m", format!("must be > 0, got {resolution}")));
        }
        let (sx, sy) = (x[1] - x[0], y[1] - y[0]);
        if (sx - sy).abs() > 1e-9 {
            return Err(CalibError::invalid(
                "workspace",
                format!("the heightmap is square: x span {sx:.4} m and y span {sy:.4} m must be equal"),
            ));
        }
        let cells = sx / resolution;
        let size = cells.round();
        if (cells - size).abs() > 1e-6 || size as usize != HEIGHTMAP_SIZE {
            return Err(CalibError::invalid(
                "workspace.resolution_m",
                format!(
                    "span {sx:.4} m / resolution {resolution} m = {cells:.3} cells; the policy's heightmap needs \
                     exactly {HEIGHTMAP_SIZE} (e.g. 0.448 m at 0.002 m)"
                ),
            ));
        }
        Ok(Self {
            x_min: x[0],
            x_max: x[1],
            y_min: y[0],
            y_max: y[1],
            z_bottom: z[0],
            z_top: z[1],
            resolution,
            size: size as usize,
        })
    }

    /// Base-frame `(x, y)` of the centre of cell `(row, col)`; `None` outside the grid.
    pub fn cell_center(&self, row: usize, col: usize) -> Option<(f64, f64)> {
        (row < self.size && col < self.size).then_some((
            self.x_min + (col as f64 + 0.5) * self.resolution,
            self.y_min + (row as f64 + 0.5) * self.resolution,
        ))
    }

    /// `(row, col)` of the cell containing base-frame `(x, y)`; `None` outside the grid.
    pub fn cell_of(&self, x: f64, y: f64) -> Option<(usize, usize)> {
        let c = ((x - self.x_min) / self.resolution).floor();
        let r = ((y - self.y_min) / self.resolution).floor();
        // The comparison is false for NaN too.
        let inside = |v: f64| v >= 0.0 && v < self.size as f64;
        (inside(c) && inside(r)).then_some((r as usize, c as usize))
    }

    /// Centre of the workspace in x and y.
    pub fn center(&self) -> (f64, f64) {
        (0.5 * (self.x_min + self.x_max), 0.5 * (self.y_min + self.y_max))
    }

    /// The four `(x, y)` corners.
    pub fn corners(&self) -> [(f64, f64); 4] {
        [(self.x_min, self.y_min), (self.x_max, self.y_min), (self.x_max, self.y_max), (self.x_min, self.y_max)]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ws() -> Workspace {
        Workspace::new([0.276, 0.724], [-0.224, 0.224], [0.0, 0.3], 0.002).unwrap()
    }

    #[test]
    fn grid_mapping_round_trips() {
        let w = ws();
        assert_eq!(w.size, 224);
        for (r, c) in [(0, 0), (0, 223), (223, 0), (111, 57), (223, 223)] {
            let (x, y) = w.cell_center(r, c).unwrap();
            assert_eq!(w.cell_of(x, y), Some((r, c)));
        }
        assert_eq!(w.cell_of(0.276, -0.224), Some((0, 0)));
        assert_eq!(w.cell_of(0.7241, 0.0), None);
        assert_eq!(w.cell_of(0.2759, 0.0), None);
        assert_eq!(w.cell_of(f64::NAN, 0.0), None);
        assert!(w.cell_center(224, 0).is_none());
    }

    #[test]
    fn bad_grids_are_refused() {
        let e = Workspace::new([0.3, 0.2], [-0.224, 0.224], [0.0, 0.3], 0.002).unwrap_err();
        assert_eq!(e.to_string(), "workspace.x_m: range [0.3, 0.2] is empty: min must be < max");
        let e = Workspace::new([0.276, 0.724], [-0.2, 0.2], [0.0, 0.3], 0.002).unwrap_err();
        assert!(e.to_string().contains("must be equal"), "{e}");
        let e = Workspace::new([0.276, 0.724], [-0.224, 0.224], [0.0, 0.3], 0.003).unwrap_err();
        assert!(e.to_string().contains("needs exactly 224"), "{e}");
    }
}
