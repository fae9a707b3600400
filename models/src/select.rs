//! Action selection on Q maps: argmax, the paper's exploration rule, and the k
//! candidates of preference collection.
//!
//! # The exploration rule, exactly
//!
//! The paper (III-B): "During exploration, an action is selected only if it is at least
//! 10 pixels away from the highest-valued action in the x or y coordinates or differs by
//! at least 45 degrees in yaw rotation ... the model selects the highest-valued action
//! that satisfies the spatial and rotational constraints." This crate reads that as:
//!
//! * action `b` is **distinct** from action `a` ([`ExplorationRule::distinct`]) iff
//!   `|b.col - a.col| >= 10` **or** `|b.row - a.row| >= 10` **or**
//!   `yaw_distance(a, b) >= 45 deg`, i.e. `b` lies outside the 19 x 19 cell square
//!   centred on `a` (Chebyshev distance >= 10, col = base x, row = base y) or is at least
//!   two 22.5 deg bins away;
//! * `yaw_distance` is circular over 180 deg (the gripper is symmetric under a half turn):
//!   bins 0 and 7 are 22.5 deg apart, bins 0 and 6 are 45 deg apart;
//! * the **exploratory action** is the highest-Q unmasked action distinct from the argmax
//!   — deterministic given the Q maps; the only randomness of ε-greedy is the coin;
//! * **candidates** for preference collection ([`candidates`]): the argmax, then
//!   repeatedly the highest-Q action distinct from *every* candidate chosen so far, until
//!   `k` (the paper uses 4) or no distinct action remains;
//! * ties are broken by the lowest flat index `(rotation, row, col)`; masked (`-inf`)
//!   and NaN cells are never selected.
//!
//! # Determinism
//!
//! [`Explorer`] owns a `ChaCha8Rng` seeded from a `u64`; every [`Explorer::select`] call
//! draws exactly one uniform number whatever ε is, so a run replays identically from its
//! seed even when ε changes over training. Nothing here allocates: the candidate list is
//! a caller-owned `Vec` that is cleared and refilled.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::qmaps::QView;
/// The one action type of the cell: yaw bin and heightmap cell, as the planner takes it.
pub use hpsg_calib::grasp::GraspAction;

/// An action read off the Q maps, with its Q value (serialised flat:
/// `{"rotation", "row", "col", "q"}`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ScoredAction {
    #[serde(flatten)]
    pub action: GraspAction,
    /// Q value of the action.
    pub q: f32,
}

/// The exploration rule's thresholds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ExplorationRule {
    /// Minimum |d row| or |d col| in cells (paper: 10).
    pub min_cells: usize,
    /// Minimum circular yaw difference in degrees (paper: 45).
    pub min_yaw_deg: f64,
}

impl ExplorationRule {
    /// The paper's rule: 10 px, 45 deg.
    pub const PAPER: ExplorationRule = ExplorationRule { min_cells: 10, min_yaw_deg: 45.0 };

    /// Whether `b` counts as a different action from `a` (see the module docs).
    pub fn distinct(&self, a: &GraspAction, b: &GraspAction, rotations: usize) -> bool {
        a.row.abs_diff(b.row) >= self.min_cells
            || a.col.abs_diff(b.col) >= self.min_cells
            || yaw_distance_deg(a.rotation, b.rotation, rotations) >= self.min_yaw_deg - 1e-9
    }
}

impl Default for ExplorationRule {
    fn default() -> Self {
        Self::PAPER
    }
}

/// Circular yaw distance in degrees between bins `a` and `b` of `rotations` bins over 180 deg.
pub fn yaw_distance_deg(a: usize, b: usize, rotations: usize) -> f64 {
    if rotations == 0 {
        return 0.0;
    }
    let d = a.abs_diff(b) % rotations;
    d.min(rotations - d) as f64 * 180.0 / rotations as f64
}

/// The highest-Q unmasked action; `None` if every cell is masked or NaN.
pub fn argmax(q: QView<'_>) -> Option<ScoredAction> {
    best_distinct(q, &[], &ExplorationRule::PAPER)
}

/// The highest-Q unmasked action distinct (under `rule`) from every action in `refs`;
/// `None` if there is none. With empty `refs` this is [`argmax`].
pub fn best_distinct(q: QView<'_>, refs: &[ScoredAction], rule: &ExplorationRule) -> Option<ScoredAction> {
    let (n_rot, s) = (q.rotations(), q.size());
    let plane = s * s;
    let mut best: Option<ScoredAction> = None;
    let mut best_q = f32::NEG_INFINITY;
    for (rotation, values) in q.data().chunks_exact(plane.max(1)).enumerate().take(n_rot) {
        for (idx, &v) in values.iter().enumerate() {
            // Value test first: it rejects almost every cell, so the rule is rarely checked.
            // `>` is false for NaN and for -inf against the initial -inf: never selected.
            if v > best_q {
                let cand = GraspAction { rotation, row: idx / s, col: idx % s };
                if refs.iter().all(|r| rule.distinct(&r.action, &cand, n_rot)) {
                    best_q = v;
                    best = Some(ScoredAction { action: cand, q: v });
                }
            }
        }
    }
    best
}

/// Fills `out` with up to `k` candidates: the argmax, then each next best action distinct
/// from all earlier ones (see the module docs). Returns how many were found. `out` is
/// cleared first; reserve capacity `k` once to keep this allocation-free.
pub fn candidates(q: QView<'_>, k: usize, rule: &ExplorationRule, out: &mut Vec<ScoredAction>) -> usize {
    out.clear();
    while out.len() < k {
        match best_distinct(q, out, rule) {
            Some(a) => out.push(a),
            None => break,
        }
    }
    out.len()
}

/// How an ε-greedy selection came about.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, strum::IntoStaticStr)]
#[serde(rename_all = "snake_case")]
#[strum(serialize_all = "snake_case")]
pub enum SelectionMode {
    /// The coin said exploit: the argmax.
    Greedy,
    /// The coin said explore: the best action distinct from the argmax.
    Explore,
    /// The coin said explore but no distinct action exists: the argmax.
    ExploreFallback,
}

/// Result of [`Explorer::select`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Selection {
    /// The action to execute.
    pub action: ScoredAction,
    /// The argmax (equal to `action` unless exploring).
    pub greedy: ScoredAction,
    /// Why `action` was chosen.
    pub mode: SelectionMode,
}

impl Selection {
    /// The coin said exploit: the argmax itself.
    pub fn greedy(greedy: ScoredAction) -> Self {
        Self { action: greedy, greedy, mode: SelectionMode::Greedy }
    }
}

/// Seeded ε-greedy selection with the paper's exploration rule.
#[derive(Debug, Clone)]
pub struct Explorer {
    rng: ChaCha8Rng,
    rule: ExplorationRule,
}

impl Explorer {
    /// A selector whose coin flips are determined by `seed`.
    pub fn new(seed: u64, rule: ExplorationRule) -> Self {
        Self { rng: ChaCha8Rng::seed_from_u64(seed), rule }
    }

    /// The rule in force.
    pub fn rule(&self) -> &ExplorationRule {
        &self.rule
    }

    /// With probability `epsilon` (clamped to [0, 1]) the exploratory action, otherwise
    /// the argmax. Draws exactly one random number per call. `None` only if every cell is
    /// masked.
    pub fn select(&mut self, q: QView<'_>, epsilon: f64) -> Option<Selection> {
        let explore = self.coin(epsilon);
        let greedy = argmax(q)?;
        Some(if explore { self.explore(q, greedy) } else { Selection::greedy(greedy) })
    }

    /// The coin of [`Self::select`] on its own, for a caller that has the argmax without
    /// the maps ([`crate::Pipeline::infer_best_timed`]) and builds them only to explore:
    /// `true` = explore. Draws exactly one random number, as `select` does, so both
    /// ways replay identically from the seed.
    pub fn coin(&mut self, epsilon: f64) -> bool {
        let coin: f64 = self.rng.r#gen();
        // NaN epsilon means "never explore" rather than an arbitrary outcome.
        let eps = if epsilon.is_nan() { 0.0 } else { epsilon.clamp(0.0, 1.0) };
        coin < eps
    }

    /// The exploratory selection once the coin said explore: the best action distinct
    /// from `greedy` (the argmax of `q`), or `greedy` itself if none is.
    pub fn explore(&self, q: QView<'_>, greedy: ScoredAction) -> Selection {
        match best_distinct(q, &[greedy], &self.rule) {
            Some(action) => Selection { action, greedy, mode: SelectionMode::Explore },
            None => Selection { action: greedy, greedy, mode: SelectionMode::ExploreFallback },
        }
    }

    /// [`candidates`] with this selector's rule (no randomness involved).
    pub fn candidates(&self, q: QView<'_>, k: usize, out: &mut Vec<ScoredAction>) -> usize {
        candidates(q, k, &self.rule, out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::qmaps::MASKED;

    #[test]
    fn argmax_tie_breaks_low_and_skips_masked_and_nan() {
        let mut d = vec![MASKED; 8 * 4 * 4];
        assert_eq!(argmax(QView::new(8, 4, &d).unwrap()), None);
        d[3] = f32::NAN;
        d[20] = 1.0;
        d[40] = 1.0;
        let a = argmax(QView::new(8, 4, &d).unwrap()).unwrap();
        assert_eq!((a.action, a.q), (GraspAction { rotation: 1, row: 1, col: 0 }, 1.0));
    }

    #[test]
    fn selection_mode_names_are_their_json_names() {
        for m in [SelectionMode::Greedy, SelectionMode::Explore, SelectionMode::ExploreFallback] {
            let name: &'static str = m.into();
            assert_eq!(serde_json::to_value(m).unwrap(), name);
        }
    }

    #[test]
    fn distinctness_follows_the_paper() {
        let r = ExplorationRule::PAPER;
        let a = GraspAction { rotation: 0, row: 50, col: 50 };
        let at = |rotation, row, col| GraspAction { rotation, row, col };
        assert!(!r.distinct(&a, &at(0, 59, 59), 8));
        assert!(r.distinct(&a, &at(0, 60, 50), 8));
        assert!(r.distinct(&a, &at(0, 50, 40), 8));
        assert!(!r.distinct(&a, &at(1, 50, 50), 8));
        assert!(!r.distinct(&a, &at(7, 50, 50), 8)); // 22.5 deg across the wrap
        assert!(r.distinct(&a, &at(2, 50, 50), 8));
        assert!(r.distinct(&a, &at(6, 50, 50), 8)); // 45 deg across the wrap
    }
}
