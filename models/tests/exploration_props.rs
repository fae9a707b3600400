//! Property tests of action selection against brute-force restatements of the rule in
//! `select.rs`'s module docs, on small random Q maps with ties, masks and NaNs.

use hpsg_models::qmaps::{MASKED, QView};
use hpsg_models::select::{
    ExplorationRule, Explorer, GraspAction, ScoredAction, SelectionMode, argmax, best_distinct, candidates,
    yaw_distance_deg,
};
use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const R: usize = 8;

/// Q maps of side `size`: values quantised to `levels` steps (few levels = many ties),
/// a fraction of cells masked, and an occasional NaN.
fn maps(size: usize, seed: u64, levels: u32, mask_pct: u32) -> Vec<f32> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..R * size * size)
        .map(|_| {
            let roll: u32 = rng.gen_range(0..100);
            if roll < mask_pct {
                MASKED
            } else if roll == 99 && mask_pct > 0 {
                f32::NAN
            } else {
                rng.gen_range(0..levels) as f32 / levels as f32 - 0.5
            }
        })
        .collect()
}

fn at(size: usize, data: &[f32], idx: usize) -> ScoredAction {
    let plane = size * size;
    ScoredAction {
        action: GraspAction { rotation: idx / plane, row: (idx % plane) / size, col: idx % size },
        q: data[idx],
    }
}

/// The rule restated independently: Chebyshev distance >= min_cells, or circular yaw
/// distance >= min_yaw_deg.
fn distinct(rule: &ExplorationRule, a: &GraspAction, b: &GraspAction) -> bool {
    let spatial = a.row.abs_diff(b.row).max(a.col.abs_diff(b.col));
    let bins = (a.rotation as i64 - b.rotation as i64).rem_euclid(R as i64) as usize;
    let yaw = bins.min(R - bins) as f64 * 180.0 / R as f64;
    spatial >= rule.min_cells || yaw >= rule.min_yaw_deg
}

/// Brute force: first (lowest index) cell with the maximum finite value among those
/// distinct from all `refs`.
fn brute_best(size: usize, data: &[f32], refs: &[ScoredAction], rule: &ExplorationRule) -> Option<ScoredAction> {
    let mut best: Option<ScoredAction> = None;
    for idx in 0..data.len() {
        let a = at(size, data, idx);
        if !a.q.is_finite() || !refs.iter().all(|r| distinct(rule, &r.action, &a.action)) {
            continue;
        }
        if best.is_none_or(|b| a.q > b.q) {
            best = Some(a);
        }
    }
    best
}

fn rule_strategy() -> impl Strategy<Value = ExplorationRule> {
    prop_oneof![
        Just(ExplorationRule::PAPER),
        (1usize..12, prop_oneof![Just(22.5), Just(45.0), Just(67.5), Just(90.0)])
            .prop_map(|(min_cells, min_yaw_deg)| ExplorationRule { min_cells, min_yaw_deg }),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 96, ..ProptestConfig::default() })]

    #[test]
    fn argmax_is_the_first_maximum(size in 1usize..24, seed: u64, levels in 1u32..40, mask in 0u32..100) {
        let data = maps(size, seed, levels, mask);
        let q = QView::new(R, size, &data).unwrap();
        prop_assert_eq!(argmax(q), brute_best(size, &data, &[], &ExplorationRule::PAPER));
    }

    #[test]
    fn exploratory_action_is_the_best_distinct_one(
        size in 1usize..28, seed: u64, levels in 1u32..40, mask in 0u32..60, rule in rule_strategy()
    ) {
        let data = maps(size, seed, levels, mask);
        let q = QView::new(R, size, &data).unwrap();
        let Some(greedy) = argmax(q) else { return Ok(()) };
        let explore = best_distinct(q, &[greedy], &rule);
        prop_assert_eq!(explore, brute_best(size, &data, &[greedy], &rule));
        if let Some(e) = explore {
            prop_assert!(distinct(&rule, &greedy.action, &e.action));
            prop_assert!(rule.distinct(&greedy.action, &e.action, R));
            prop_assert!(e.q <= greedy.q);
            prop_assert!(e.q.is_finite());
        }
    }

    #[test]
    fn candidates_are_greedy_then_mutually_distinct(
        size in 1usize..28, seed: u64, levels in 1u32..40, mask in 0u32..60, k in 0usize..7, rule in rule_strategy()
    ) {
        let data = maps(size, seed, levels, mask);
        let q = QView::new(R, size, &data).unwrap();
        let stale = ScoredAction { action: GraspAction { rotation: 9, row: 9, col: 9 }, q: 9.0 };
        let mut out = vec![stale]; // stale content must be cleared
        let n = candidates(q, k, &rule, &mut out);
        prop_assert_eq!(n, out.len());
        prop_assert!(n <= k);
        if n > 0 {
            prop_assert_eq!(Some(out[0]), argmax(q));
        }
        for j in 0..n {
            // Each is the brute-force best among those distinct from all earlier ones.
            prop_assert_eq!(Some(out[j]), brute_best(size, &data, &out[..j], &rule));
            for i in 0..j {
                prop_assert!(distinct(&rule, &out[i].action, &out[j].action), "{:?} vs {:?}", out[i], out[j]);
                prop_assert!(out[j].q <= out[i].q);
            }
        }
        if n < k {
            // Stopped early only because nothing distinct from all of them remains.
            prop_assert_eq!(brute_best(size, &data, &out, &rule), None);
        }
    }

    #[test]
    fn distinctness_is_symmetric_and_yaw_is_circular(
        a in (0usize..8, 0usize..224, 0usize..224), b in (0usize..8, 0usize..224, 0usize..224), rule in rule_strategy()
    ) {
        let x = GraspAction { rotation: a.0, row: a.1, col: a.2 };
        let y = GraspAction { rotation: b.0, row: b.1, col: b.2 };
        prop_assert_eq!(rule.distinct(&x, &y, R), rule.distinct(&y, &x, R));
        prop_assert_eq!(rule.distinct(&x, &y, R), distinct(&rule, &x, &y));
        prop_assert!(!rule.distinct(&x, &x, R));
        let d = yaw_distance_deg(a.0, b.0, R);
        prop_assert!((0.0..=90.0).contains(&d));
        prop_assert_eq!(d, yaw_distance_deg(b.0, a.0, R));
        prop_assert_eq!(d, yaw_distance_deg((a.0 + 4) % 8, (b.0 + 4) % 8, R));
    }

    #[test]
    fn selection_is_deterministic_given_the_seed(
        size in 2usize..20, seed: u64, map_seed: u64, eps in prop::collection::vec(0.0f64..1.0, 1..30)
    ) {
        let data = maps(size, map_seed, 25, 10);
        let q = QView::new(R, size, &data).unwrap();
        let mut a = Explorer::new(seed, ExplorationRule::PAPER);
        let mut b = Explorer::new(seed, ExplorationRule::PAPER);
        for &e in &eps {
            let (x, y) = (a.select(q, e), b.select(q, e));
            prop_assert_eq!(x, y);
            if let Some(s) = x {
                prop_assert_eq!(Some(s.greedy), argmax(q));
                match s.mode {
                    SelectionMode::Greedy | SelectionMode::ExploreFallback => prop_assert_eq!(s.action, s.greedy),
                    SelectionMode::Explore => {
                        prop_assert_eq!(Some(s.action), best_distinct(q, &[s.greedy], &ExplorationRule::PAPER));
                    }
                }
                if s.mode == SelectionMode::ExploreFallback {
                    prop_assert_eq!(best_distinct(q, &[s.greedy], &ExplorationRule::PAPER), None);
                }
            }
        }
    }

    #[test]
    fn epsilon_extremes(size in 2usize..20, seed: u64, map_seed: u64) {
        let data = maps(size, map_seed, 25, 0);
        let q = QView::new(R, size, &data).unwrap();
        let mut ex = Explorer::new(seed, ExplorationRule::PAPER);
        for _ in 0..10 {
            prop_assert_eq!(ex.select(q, 0.0).unwrap().mode, SelectionMode::Greedy);
            prop_assert_ne!(ex.select(q, 1.0).unwrap().mode, SelectionMode::Greedy);
            prop_assert_eq!(ex.select(q, f64::NAN).unwrap().mode, SelectionMode::Greedy);
        }
    }
}

#[test]
fn exploration_rate_matches_epsilon() {
    let size = 16;
    let data = maps(size, 3, 50, 0);
    let q = QView::new(R, size, &data).unwrap();
    let mut ex = Explorer::new(42, ExplorationRule::PAPER);
    let n = 4000;
    for eps in [0.1, 0.5, 0.9] {
        let explored = (0..n).filter(|_| ex.select(q, eps).unwrap().mode != SelectionMode::Greedy).count();
        let rate = explored as f64 / n as f64;
        // 5 standard deviations of a binomial at n = 4000 is < 0.04.
        assert!((rate - eps).abs() < 0.04, "eps {eps}: explored {rate}");
    }
}

#[test]
fn all_masked_maps_select_nothing() {
    let data = vec![MASKED; R * 5 * 5];
    let q = QView::new(R, 5, &data).unwrap();
    assert_eq!(argmax(q), None);
    assert_eq!(Explorer::new(0, ExplorationRule::PAPER).select(q, 0.5), None);
    let mut out = Vec::new();
    assert_eq!(candidates(q, 4, &ExplorationRule::PAPER, &mut out), 0);
    assert!(QView::new(R, 5, &data[1..]).is_none());
}
