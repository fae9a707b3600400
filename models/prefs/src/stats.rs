//! Labeler statistics, for the labelling page's stats view: per labeler how many labels
//! they gave, their median time per label and how often each guideline decided; per pair
//! of labelers their agreement over the states both ranked ([`PairCounts`]).
//!
//! Everything here is a pure function of the labelers and labels read from the store
//! ([`crate::PrefStore::stats`] reads them), so it is tested on hand-built labels.

use std::collections::BTreeMap;

use serde::Serialize;
use strum::IntoEnumIterator;

use crate::agreement::PairCounts;
use crate::record::{LabelRecord, LabelerKind, LabelerName, Ranking, Rule, StateId, Verdict};
use crate::store::Labeler;

/// How often one guideline decided a labeler's labels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct RuleCount {
    pub rule: Rule,
    /// The guideline's number, 1 to 6.
    pub number: u8,
    pub count: u64,
}

/// One labeler's totals.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LabelerStats {
    pub name: LabelerName,
    pub kind: LabelerKind,
    /// Labels given, skips included.
    pub labels: u64,
    pub ranked: u64,
    pub skipped: u64,
    /// Median time per label (skips included), milliseconds; `None` without labels. With
    /// an even count, the mean of the two middle times, rounded down.
    pub median_ms: Option<u64>,
    /// Per guideline, rule 1 first, how many of the labels it decided.
    pub rules: Vec<RuleCount>,
    /// Labels that name no deciding rule.
    pub no_rule: u64,
}

/// Agreement of two labelers over the states both ranked (skips left out).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PairAgreement {
    pub a: LabelerName,
    pub b: LabelerName,
    pub counts: PairCounts,
    /// [`PairCounts::pairwise_agreement`], a share in `[0, 1]`.
    pub pairwise_agreement: Option<f64>,
    /// [`PairCounts::kendall_tau_b`], in `[-1, 1]`.
    pub kendall_tau_b: Option<f64>,
}

/// The stats view: every labeler, and every pair of labelers once (`a` before `b` in the
/// labelers' order).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Stats {
    pub labelers: Vec<LabelerStats>,
    pub agreement: Vec<PairAgreement>,
}

impl Stats {
    /// The agreement of `x` and `y`, in either order (both measures are symmetric).
    pub fn between(&self, x: &LabelerName, y: &LabelerName) -> Option<&PairAgreement> {
        self.agreement.iter().find(|p| (&p.a == x && &p.b == y) || (&p.a == y && &p.b == x))
    }
}

/// The median of `values` (see [`LabelerStats::median_ms`]).
pub fn median(values: &mut [u64]) -> Option<u64> {
    values.sort_unstable();
    let n = values.len();
    match n {
        0 => None,
        _ if !n.is_multiple_of(2) => Some(values[n / 2]),
        _ => Some(((u128::from(values[n / 2 - 1]) + u128::from(values[n / 2])) / 2) as u64),
    }
}

/// Computes the stats of `labels`. Every labeler in `labelers` gets a row (zero labels
/// included), in that order; a label by a labeler missing from `labelers` adds one at the
/// end, so no label is ever left out.
pub fn compute(labelers: &[Labeler], labels: &[LabelRecord]) -> Stats {
    let mut who: Vec<(LabelerName, LabelerKind)> = labelers.iter().map(|l| (l.name.clone(), l.kind)).collect();
    for l in labels {
        if !who.iter().any(|(n, _)| n == &l.labeler) {
            who.push((l.labeler.clone(), l.labeler_kind));
        }
    }
    let rows = who.iter().map(|(name, kind)| labeler_stats(name, *kind, labels)).collect();
    let rankings: Vec<BTreeMap<StateId, Ranking>> = who
        .iter()
        .map(|(name, _)| {
            labels
                .iter()
                .filter(|l| &l.labeler == name)
                .filter_map(|l| match l.verdict {
                    Verdict::Ranked(r) => Some((l.state, r)),
                    Verdict::Skip => None,
                })
                .collect()
        })
        .collect();
    let mut agreement = Vec::new();
    for i in 0..who.len() {
        for j in (i + 1)..who.len() {
            let mut counts = PairCounts::default();
            for (state, a) in &rankings[i] {
                if let Some(b) = rankings[j].get(state) {
                    counts.add(a, b);
                }
            }
            agreement.push(PairAgreement {
                a: who[i].0.clone(),
                b: who[j].0.clone(),
                counts,
                pairwise_agreement: counts.pairwise_agreement(),
                kendall_tau_b: counts.kendall_tau_b(),
            });
        }
    }
    Stats { labelers: rows, agreement }
}

fn labeler_stats(name: &LabelerName, kind: LabelerKind, labels: &[LabelRecord]) -> LabelerStats {
    let mine: Vec<&LabelRecord> = labels.iter().filter(|l| &l.labeler == name).collect();
    let skipped = mine.iter().filter(|l| l.verdict == Verdict::Skip).count() as u64;
    let mut durations: Vec<u64> = mine.iter().map(|l| l.duration_ms).collect();
    let rules = Rule::iter()
        .map(|rule| RuleCount {
            rule,
            number: rule.number(),
            count: mine.iter().filter(|l| l.deciding_rule == Some(rule)).count() as u64,
        })
        .collect();
    LabelerStats {
        name: name.clone(),
        kind,
        labels: mine.len() as u64,
        ranked: mine.len() as u64 - skipped,
        skipped,
        median_ms: median(&mut durations),
        rules,
        no_rule: mine.iter().filter(|l| l.deciding_rule.is_none()).count() as u64,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::record::LabelerId;

    fn name(s: &str) -> LabelerName {
        LabelerName::parse(s).unwrap()
    }

    fn labeler(id: i64, s: &str, kind: LabelerKind) -> Labeler {
        Labeler { id: LabelerId(id), name: name(s), kind }
    }

    fn label(
        state: i64,
        who: &str,
        kind: LabelerKind,
        ranks: Option<[u8; 4]>,
        rule: Option<Rule>,
        ms: u64,
    ) -> LabelRecord {
        LabelRecord {
            id: 0,
            state: StateId(state),
            labeler: name(who),
            labeler_kind: kind,
            verdict: ranks.map_or(Verdict::Skip, |r| Verdict::Ranked(Ranking::new(r).unwrap())),
            deciding_rule: rule,
            duration_ms: ms,
            created_at: String::new(),
        }
    }

    #[test]
    fn medians() {
        assert_eq!(median(&mut []), None);
        assert_eq!(median(&mut [7]), Some(7));
        assert_eq!(median(&mut [9, 1, 5]), Some(5));
        assert_eq!(median(&mut [4, 1, 3, 2]), Some(2)); // (2 + 3) / 2 rounded down
        assert_eq!(median(&mut [u64::MAX, u64::MAX]), Some(u64::MAX));
    }

    #[test]
    fn counts_medians_and_rules_per_labeler() {
        use LabelerKind::*;
        let who = [labeler(1, "ana", Human), labeler(2, "bo", Human), labeler(3, "oracle", Oracle)];
        let labels = [
            label(1, "ana", Human, Some([0, 1, 2, 3]), Some(Rule::Collision), 3000),
            label(2, "ana", Human, None, Some(Rule::Success), 1000),
            label(3, "ana", Human, Some([0, 0, 1, 2]), None, 2000),
            label(1, "oracle", Oracle, Some([0, 1, 2, 3]), Some(Rule::Collision), 0),
        ];
        let s = compute(&who, &labels);
        let names: Vec<&str> = s.labelers.iter().map(|l| l.name.as_str()).collect();
        assert_eq!(names, ["ana", "bo", "oracle"]);
        let ana = &s.labelers[0];
        assert_eq!((ana.labels, ana.ranked, ana.skipped, ana.no_rule), (3, 2, 1, 1));
        assert_eq!(ana.median_ms, Some(2000));
        let counts: Vec<u64> = ana.rules.iter().map(|r| r.count).collect();
        assert_eq!(counts, [0, 1, 0, 0, 0, 1]);
        assert_eq!(ana.rules[1].number, 2);
        let bo = &s.labelers[1];
        assert_eq!((bo.labels, bo.median_ms), (0, None));
        assert_eq!(s.labelers[2].kind, Oracle);
    }

    #[test]
    fn agreement_over_states_both_ranked_only() {
        use LabelerKind::*;
        let who = [labeler(1, "ana", Human), labeler(2, "bo", Human), labeler(3, "oracle", Oracle)];
        let labels = [
            // state 1: identical strict rankings (6 concordant pairs)
            label(1, "ana", Human, Some([0, 1, 2, 3]), None, 1),
            label(1, "bo", Human, Some([0, 1, 2, 3]), None, 1),
            // state 2: one adjacent swap (5 concordant, 1 discordant)
            label(2, "ana", Human, Some([0, 1, 2, 3]), None, 1),
            label(2, "bo", Human, Some([1, 0, 2, 3]), None, 1),
            // state 3: bo skipped, so it does not count
            label(3, "ana", Human, Some([3, 2, 1, 0]), None, 1),
            label(3, "bo", Human, None, Some(Rule::Success), 1),
            // state 4: only ana and the oracle, fully reversed
            label(4, "ana", Human, Some([0, 1, 2, 3]), None, 1),
            label(4, "oracle", Oracle, Some([3, 2, 1, 0]), None, 0),
        ];
        let s = compute(&who, &labels);
        assert_eq!(s.agreement.len(), 3);
        let ab = s.between(&name("bo"), &name("ana")).unwrap();
        assert_eq!((ab.counts.states, ab.counts.concordant, ab.counts.discordant), (2, 11, 1));
        assert!((ab.pairwise_agreement.unwrap() - 11.0 / 12.0).abs() < 1e-12);
        assert!((ab.kendall_tau_b.unwrap() - 10.0 / 12.0).abs() < 1e-12);
        let ao = s.between(&name("ana"), &name("oracle")).unwrap();
        assert_eq!(ao.counts.states, 1);
        assert_eq!(ao.pairwise_agreement, Some(0.0));
        assert_eq!(ao.kendall_tau_b, Some(-1.0));
        let bo = s.between(&name("bo"), &name("oracle")).unwrap();
        assert_eq!(bo.counts.states, 0);
        assert_eq!((bo.pairwise_agreement, bo.kendall_tau_b), (None, None));
    }

    #[test]
    fn labels_of_an_unlisted_labeler_still_count() {
        let labels = [label(1, "zed", LabelerKind::Human, Some([0, 1, 2, 3]), None, 5)];
        let s = compute(&[], &labels);
        assert_eq!(s.labelers.len(), 1);
        assert_eq!((s.labelers[0].name.as_str(), s.labelers[0].labels), ("zed", 1));
        assert!(s.agreement.is_empty());
    }
}
