//! Agreement between two labelers over the states both ranked: pairwise agreement and
//! Kendall's tau-b, pooled over every candidate pair of every shared state.
//!
//! For each of the C(4,2) = 6 pairs of a state both labelers ranked (skips left out),
//! the pair is *concordant* when both prefer the same candidate, *discordant* when they
//! prefer opposite ones, and tied for one or both otherwise.
//!
//! * **Pairwise agreement** = concordant / (concordant + discordant): of the pairs both
//!   labelers decided, the share they decided alike (what a reward model's pairwise
//!   accuracy is compared with).
//! * **Kendall tau-b** = (C - D) / sqrt(n_a n_b), where `n_a` and `n_b` count the pairs
//!   labeler a and labeler b did not tie ([`PairCounts::kendall_tau_b`]): a tie on one
//!   side shrinks tau, a tie on both sides does not count.

use serde::Serialize;

use crate::record::{CANDIDATES, Ranking};

/// Pair counts of two labelers over shared states.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct PairCounts {
    /// States both ranked.
    pub states: u64,
    pub concordant: u64,
    pub discordant: u64,
    /// Tied by labeler a only.
    pub tied_a: u64,
    /// Tied by labeler b only.
    pub tied_b: u64,
    /// Tied by both.
    pub tied_both: u64,
}

impl PairCounts {
    /// Adds the six pairs of one state both labelers ranked.
    pub fn add(&mut self, a: &Ranking, b: &Ranking) {
        self.states += 1;
        for i in 0..CANDIDATES {
            for j in (i + 1)..CANDIDATES {
                let (x, y) = (a.compare(i, j), b.compare(i, j));
                match (x.is_eq(), y.is_eq()) {
                    (true, true) => self.tied_both += 1,
                    (true, false) => self.tied_a += 1,
                    (false, true) => self.tied_b += 1,
                    (false, false) if x == y => self.concordant += 1,
                    (false, false) => self.discordant += 1,
                }
            }
        }
    }

    /// Share of the pairs both decided that they decided alike, `None` without any.
    pub fn pairwise_agreement(&self) -> Option<f64> {
        let decided = self.concordant + self.discordant;
        (decided > 0).then(|| self.concordant as f64 / decided as f64)
    }

    /// Kendall's tau-b: `(C - D) / sqrt((C + D + tied_b) (C + D + tied_a))`. The first
    /// factor counts the pairs labeler a did not tie, the second those b did not tie.
    /// `None` when either labeler tied every pair.
    pub fn kendall_tau_b(&self) -> Option<f64> {
        let (c, d) = (self.concordant as f64, self.discordant as f64);
        let untied_a = c + d + self.tied_b as f64;
        let untied_b = c + d + self.tied_a as f64;
        (untied_a > 0.0 && untied_b > 0.0).then(|| (c - d) / (untied_a * untied_b).sqrt())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn r(ranks: [u8; 4]) -> Ranking {
        Ranking::new(ranks).unwrap()
    }

    #[test]
    fn identical_strict_rankings_agree_fully() {
        let mut p = PairCounts::default();
        p.add(&r([0, 1, 2, 3]), &r([0, 1, 2, 3]));
        assert_eq!(p.concordant, 6);
        assert_eq!(p.pairwise_agreement(), Some(1.0));
        assert_eq!(p.kendall_tau_b(), Some(1.0));
    }

    #[test]
    fn reversed_rankings_disagree_fully() {
        let mut p = PairCounts::default();
        p.add(&r([0, 1, 2, 3]), &r([3, 2, 1, 0]));
        assert_eq!(p.discordant, 6);
        assert_eq!(p.pairwise_agreement(), Some(0.0));
        assert_eq!(p.kendall_tau_b(), Some(-1.0));
    }

    #[test]
    fn one_adjacent_swap_and_ties_by_hand() {
        // a: 0 < 1 < 2 < 3; b: 1 < 0 < 2 < 3 -> one discordant pair of six.
        let mut p = PairCounts::default();
        p.add(&r([0, 1, 2, 3]), &r([1, 0, 2, 3]));
        assert_eq!((p.concordant, p.discordant), (5, 1));
        assert!((p.kendall_tau_b().unwrap() - 4.0 / 6.0).abs() < 1e-12);
        // a ties 2 and 3, b does not: C = 5, D = 0, tied_a = 1 -> tau_b = 5 / sqrt(5 * 6).
        let mut q = PairCounts::default();
        q.add(&r([0, 1, 2, 2]), &r([0, 1, 2, 3]));
        assert_eq!((q.concordant, q.tied_a), (5, 1));
        assert!((q.kendall_tau_b().unwrap() - 5.0 / (5.0f64 * 6.0).sqrt()).abs() < 1e-12);
        assert_eq!(q.pairwise_agreement(), Some(1.0));
    }

    #[test]
    fn all_ties_have_no_tau() {
        let mut p = PairCounts::default();
        p.add(&r([0, 0, 0, 0]), &r([0, 1, 2, 3]));
        assert_eq!(p.kendall_tau_b(), None);
        assert_eq!(p.pairwise_agreement(), None);
    }
}
