//! The heightmap: the policy's view of the workspace.
//!
//! A square grid of `size x size` cells (224 x 224 at 0.002 m per cell over the 0.448 m
//! workspace), row-major. Row index grows with base-frame **y**, column index with
//! base-frame **x** (the VPG convention), cell (0, 0) at the workspace's (x_min, y_min)
//! corner.

/// Heightmap side length used throughout the product (the paper's 224 x 224 state).
pub const HEIGHTMAP_SIZE: usize = 224;

/// Colour + height in the workspace grid, plus which cells saw any valid depth.
#[derive(Debug, Clone, PartialEq)]
pub struct Heightmap {
    /// Cells per side.
    pub size: usize,
    /// `size * size * 3` bytes, RGB of the highest point in the cell (0 where empty).
    pub color: Vec<u8>,
    /// `size * size` heights in metres above the workspace bottom, >= 0 (0 where empty).
    pub height: Vec<f32>,
    /// `size * size` flags: true where at least one valid depth pixel landed in the cell.
    pub valid: Vec<bool>,
}

impl Heightmap {
    /// An all-empty heightmap, allocated once and reused for every frame.
    pub fn new(size: usize) -> Self {
        Self { size, color: vec![0; size * size * 3], height: vec![0.0; size * size], valid: vec![false; size * size] }
    }

    /// Flat index of (row, col).
    #[inline]
    pub fn index(&self, row: usize, col: usize) -> usize {
        row * self.size + col
    }
}
