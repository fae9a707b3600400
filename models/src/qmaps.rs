//! The network's answer in the heightmap frame: 8 Q maps of `S x S` (8 x 224 x 224).
//!
//! `QMaps::get(i, row, col)` is the value of grasping at heightmap cell `(row, col)`
//! with gripper yaw `i * 22.5 deg` (conventions in [`crate::rotation`]). Cells that must
//! never be chosen (outside the workspace mask, no valid depth) hold [`MASKED`].

use crate::contract::ROTATIONS;

/// Value of a masked cell: `-inf`, so it loses every comparison and `argmax` never
/// picks it. (NaN would poison comparisons; a large negative finite value could be
/// mistaken for a real Q value.)
pub const MASKED: f32 = f32::NEG_INFINITY;

/// Owned, preallocated Q maps, `[ROTATIONS][size][size]` row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct QMaps {
    size: usize,
    data: Vec<f32>,
}

impl QMaps {
    /// All-masked maps of side `size` (allocated once, reused for every frame).
    pub fn new(size: usize) -> Self {
        Self { size, data: vec![MASKED; ROTATIONS * size * size] }
    }

    /// Side length S.
    pub fn size(&self) -> usize {
        self.size
    }

    /// Q of rotation `i` at `(row, col)`; `None` outside the maps.
    pub fn get(&self, rotation: usize, row: usize, col: usize) -> Option<f32> {
        if rotation >= ROTATIONS || row >= self.size || col >= self.size {
            return None;
        }
        Some(self.data[(rotation * self.size + row) * self.size + col])
    }

    /// The `S x S` map of rotation `i`, row-major. Panics if `rotation >= 8`.
    pub fn rotation(&self, rotation: usize) -> &[f32] {
        let n = self.size * self.size;
        &self.data[rotation * n..(rotation + 1) * n]
    }

    /// All values, `[8][S][S]` row-major.
    pub fn as_slice(&self) -> &[f32] {
        &self.data
    }

    /// All values, mutable (post-processing writes here).
    pub fn as_mut_slice(&mut self) -> &mut [f32] {
        &mut self.data
    }

    /// A borrowed view for action selection.
    pub fn view(&self) -> QView<'_> {
        QView { rotations: ROTATIONS, size: self.size, data: &self.data }
    }
}

/// A borrowed `[rotations][size][size]` block of Q values. Action selection works on
/// views so that it can be tested on small maps; in the cell it is always 8 x 224 x 224.
#[derive(Debug, Clone, Copy)]
pub struct QView<'a> {
    rotations: usize,
    size: usize,
    data: &'a [f32],
}

impl<'a> QView<'a> {
    /// A view over `data`; `None` unless `data.len() == rotations * size * size`.
    pub fn new(rotations: usize, size: usize, data: &'a [f32]) -> Option<Self> {
        (data.len() == rotations * size * size).then_some(Self { rotations, size, data })
    }

    /// Number of rotations.
    pub fn rotations(&self) -> usize {
        self.rotations
    }

    /// Side length.
    pub fn size(&self) -> usize {
        self.size
    }

    /// The values, `[rotations][size][size]` row-major.
    pub fn data(&self) -> &'a [f32] {
        self.data
    }
}
