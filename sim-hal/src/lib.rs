//! # hpsg-sim — the MuJoCo twin of the cell (work in progress)
