//! The guideline oracle: the paper's six labelling rules (section III-C.2), applied in
//! their order of priority to the simulator's ground truth.
//!
//! Each rule gives each candidate a *grade* (lower is better):
//!
//! | rule | grade |
//! |---|---|
//! | 1 empty space | 1 when the gripper aims at no object and touches none, else 0 |
//! | 2 collision | 1 on a descent collision, else 0 |
//! | 3 slope | `floor(slope / slope_step)`: flat tops beat edges and curved sides |
//! | 4 orthogonality | `floor(|90 deg - axis angle| / axis_step)`; no principal axis (a cube face) grades 0 |
//! | 5 centre of mass | `floor(distance / com_step)` |
//! | 6 success | 0 on success, 1 on failure |
//!
//! Grades are compared lexicographically, rule 1 first, so a lower rule decides only
//! between candidates that every higher rule calls equal. The steps turn "clearly better"
//! into numbers a person would also see (10 degrees of slope, 15 degrees of alignment,
//! 1 cm): candidates within one step are a tie for that rule. Equal grade vectors are
//! tied places in the ranking. The *deciding rule* of a ranking is the first rule whose
//! grades differ among the four; when all four grade vectors are equal there is no
//! judgement to make and the oracle skips (guideline 6).
//!
//! Candidates without a target object grade worst on rules 4 and 5 (there is nothing to
//! align with) but only rule 1 calls them empty, and only if they touched nothing.
//!
//! Noise ([`OracleNoise`]) swaps adjacent places with probability `p`, walking from the
//! best place down, to simulate labelers who disagree; it is seeded per state so that a
//! re-run labels identically.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::record::{CANDIDATES, Candidate, Ranking, Rule, StateId, Verdict};

/// The oracle's steps: how much better a candidate must be for a rule to prefer it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct OracleConfig {
    pub slope_step_rad: f64,
    pub axis_step_rad: f64,
    pub com_step_m: f64,
}

impl Default for OracleConfig {
    fn default() -> Self {
        Self { slope_step_rad: 10f64.to_radians(), axis_step_rad: 15f64.to_radians(), com_step_m: 0.01 }
    }
}

/// Simulated disagreement: each adjacent pair of places is swapped with `probability`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct OracleNoise {
    pub probability: f64,
    pub seed: u64,
}

/// The oracle's label of one state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct OracleLabel {
    pub verdict: Verdict,
    /// The first rule whose grades differ; [`Rule::Success`] for a skip.
    pub deciding_rule: Rule,
}

/// Grade of a missing measurement on rules 4 and 5: worse than any measured one.
const UNMEASURED: u32 = u32::MAX;

/// A candidate's grades on the six rules, rule 1 first (lower is better).
pub fn grades(c: &Candidate, cfg: &OracleConfig) -> [u32; 6] {
    let step = |value: f64, step: f64| (value.max(0.0) / step).floor().min(f64::from(u32::MAX - 1)) as u32;
    let g = &c.geometry;
    let empty = g.target_object.is_none() && c.outcome.touched.is_none();
    let orthogonality = match (&g.target_object, g.axis_angle_rad) {
        (None, _) => UNMEASURED,
        (Some(_), None) => 0,
        (Some(_), Some(a)) => step((std::f64::consts::FRAC_PI_2 - a).abs(), cfg.axis_step_rad),
    };
    let com = g.com_distance_m.map_or(UNMEASURED, |d| step(d, cfg.com_step_m));
    [
        empty as u32,
        c.outcome.descent_collision as u32,
        step(g.surface_slope_rad, cfg.slope_step_rad),
        orthogonality,
        com,
        !c.outcome.success as u32,
    ]
}

/// Ranks the four candidates by the guidelines (see the module docs).
pub fn label(candidates: &[Candidate; CANDIDATES], cfg: &OracleConfig) -> OracleLabel {
    let g: [[u32; 6]; CANDIDATES] = std::array::from_fn(|i| grades(&candidates[i], cfg));
    let Some(rule) = (0..6).find(|&k| g.iter().any(|v| v[k] != g[0][k])) else {
        return OracleLabel { verdict: Verdict::Skip, deciding_rule: Rule::Success };
    };
    let mut distinct: Vec<[u32; 6]> = g.to_vec();
    distinct.sort();
    distinct.dedup();
    let ranks = g.map(|v| distinct.iter().position(|d| *d == v).unwrap_or(0) as u8);
    // Dense by construction: every place is some candidate's grade vector.
    let ranking = Ranking::new(ranks).unwrap_or_else(|_| unreachable!("places from sorted distinct grades"));
    let deciding_rule = Rule::from_number(rule as u8 + 1).unwrap_or(Rule::Success);
    OracleLabel { verdict: Verdict::Ranked(ranking), deciding_rule }
}

/// `label` with `noise` applied for `state` (deterministic per seed and state).
pub fn noisy_label(
    candidates: &[Candidate; CANDIDATES],
    cfg: &OracleConfig,
    noise: Option<&OracleNoise>,
    state: StateId,
) -> OracleLabel {
    let clean = label(candidates, cfg);
    let (Some(noise), Verdict::Ranked(ranking)) = (noise, clean.verdict) else { return clean };
    let mut rng = ChaCha8Rng::seed_from_u64(noise.seed ^ (state.0 as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
    OracleLabel { verdict: Verdict::Ranked(swap_adjacent(ranking, noise.probability, &mut rng)), ..clean }
}

/// Walks the places from best to worst and swaps places `k` and `k + 1` with probability
/// `p` (a swapped place can move on down, as in one bubble pass).
pub fn swap_adjacent(ranking: Ranking, p: f64, rng: &mut impl Rng) -> Ranking {
    let mut ranks = ranking.ranks();
    let places = ranks.iter().max().copied().unwrap_or(0);
    for k in 0..places {
        if rng.gen_bool(p.clamp(0.0, 1.0)) {
            for r in &mut ranks {
                *r = if *r == k {
                    k + 1
                } else if *r == k + 1 {
                    k
                } else {
                    *r
                };
            }
        }
    }
    Ranking::new(ranks).unwrap_or(ranking)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::record::{CandidateKind, GraspGeometry, Outcome};
    use hpsg_calib::grasp::GraspAction;
    use hpsg_hal::grasp::GraspCommand;

    /// A good grasp: on a flat top, orthogonal, centred, successful, no collision.
    fn good() -> Candidate {
        Candidate {
            kind: CandidateKind::Explore,
            action: GraspAction { rotation: 0, row: 100, col: 100 },
            pose: GraspCommand { x: 0.0, y: 0.0, z: 0.02, yaw: 0.0 },
            q_value: 0.5,
            outcome: Outcome {
                success: true,
                descent_collision: false,
                scene_changed: true,
                touched: Some("block_0".into()),
                displacements: vec![],
            },
            geometry: GraspGeometry {
                target_object: Some("block_0".into()),
                surface_slope_rad: 0.0,
                axis_angle_rad: Some(std::f64::consts::FRAC_PI_2),
                com_distance_m: Some(0.002),
            },
        }
    }

    fn with(f: impl FnOnce(&mut Candidate)) -> Candidate {
        let mut c = good();
        f(&mut c);
        c
    }

    fn ranked(l: OracleLabel) -> [u8; 4] {
        match l.verdict {
            Verdict::Ranked(r) => r.ranks(),
            Verdict::Skip => panic!("skipped"),
        }
    }

    fn empty() -> Candidate {
        with(|c| {
            c.geometry.target_object = None;
            c.outcome.touched = None;
            c.outcome.success = false;
            c.geometry.axis_angle_rad = None;
            c.geometry.com_distance_m = None;
        })
    }

    #[test]
    fn rule_1_empty_space_is_worst_even_against_a_collision() {
        let collided = with(|c| c.outcome.descent_collision = true);
        let l = label(&[empty(), collided, good(), good()], &OracleConfig::default());
        assert_eq!(l.deciding_rule, Rule::EmptySpace);
        assert_eq!(ranked(l), [2, 1, 0, 0]);
    }

    #[test]
    fn rule_1_touching_an_object_is_not_empty() {
        let brushed = with(|c| {
            c.geometry.target_object = None;
            c.outcome.success = false;
        });
        let g = grades(&brushed, &OracleConfig::default());
        assert_eq!(g[0], 0);
        assert_eq!(g[3], UNMEASURED);
    }

    #[test]
    fn rule_2_collision_beats_slope_alignment_and_success() {
        // The collided grasp succeeded on a flat top; the other failed on a slope.
        let collided = with(|c| c.outcome.descent_collision = true);
        let sloped_failure = with(|c| {
            c.geometry.surface_slope_rad = 0.6;
            c.outcome.success = false;
        });
        let l = label(&[collided, sloped_failure, good(), good()], &OracleConfig::default());
        assert_eq!(l.deciding_rule, Rule::Collision);
        assert_eq!(ranked(l), [2, 1, 0, 0]);
    }

    #[test]
    fn rule_3_slope_within_one_step_is_a_tie() {
        let cfg = OracleConfig::default();
        let slight = with(|c| c.geometry.surface_slope_rad = 5f64.to_radians());
        let steep = with(|c| c.geometry.surface_slope_rad = 35f64.to_radians());
        let l = label(&[steep, slight, good(), good()], &cfg);
        assert_eq!(l.deciding_rule, Rule::Slope);
        assert_eq!(ranked(l), [1, 0, 0, 0]);
    }

    #[test]
    fn rule_4_orthogonal_beats_parallel_and_decides_before_com() {
        let parallel = with(|c| {
            c.geometry.axis_angle_rad = Some(0.1);
            c.geometry.com_distance_m = Some(0.0);
        });
        let off_centre = with(|c| c.geometry.com_distance_m = Some(0.025));
        let l = label(&[parallel, off_centre, good(), good()], &OracleConfig::default());
        assert_eq!(l.deciding_rule, Rule::Orthogonality);
        // parallel is worst (rule 4); off-centre is next (rule 5), the two good ones tie.
        assert_eq!(ranked(l), [2, 1, 0, 0]);
    }

    #[test]
    fn rule_4_a_cube_face_has_no_principal_axis_and_is_not_penalised() {
        let cube = with(|c| c.geometry.axis_angle_rad = None);
        assert_eq!(grades(&cube, &OracleConfig::default())[3], 0);
    }

    #[test]
    fn rule_5_nearer_the_centre_of_mass_wins() {
        let far = with(|c| c.geometry.com_distance_m = Some(0.031));
        let near = with(|c| c.geometry.com_distance_m = Some(0.012));
        let l = label(&[far, near, good(), good()], &OracleConfig::default());
        assert_eq!(l.deciding_rule, Rule::CentreOfMass);
        assert_eq!(ranked(l), [2, 1, 0, 0]);
    }

    #[test]
    fn rule_6_success_decides_only_when_nothing_else_does() {
        let failed = with(|c| c.outcome.success = false);
        let l = label(&[failed, good(), good(), good()], &OracleConfig::default());
        assert_eq!(l.deciding_rule, Rule::Success);
        assert_eq!(ranked(l), [1, 0, 0, 0]);
    }

    #[test]
    fn four_equal_candidates_are_skipped() {
        let l = label(&[good(), good(), good(), good()], &OracleConfig::default());
        assert_eq!(l.verdict, Verdict::Skip);
        assert_eq!(l.deciding_rule, Rule::Success);
    }

    #[test]
    fn a_full_strict_ranking() {
        let l = label(
            &[empty(), with(|c| c.outcome.descent_collision = true), with(|c| c.outcome.success = false), good()],
            &OracleConfig::default(),
        );
        assert_eq!(ranked(l), [3, 2, 1, 0]);
        assert_eq!(l.deciding_rule, Rule::EmptySpace);
    }

    #[test]
    fn noise_is_seeded_and_p_zero_or_one_is_exact() {
        let cands =
            [empty(), with(|c| c.outcome.descent_collision = true), with(|c| c.outcome.success = false), good()];
        let cfg = OracleConfig::default();
        let clean = label(&cands, &cfg);
        let none = OracleNoise { probability: 0.0, seed: 3 };
        assert_eq!(noisy_label(&cands, &cfg, Some(&none), StateId(7)), clean);
        // p = 1: one bubble pass moves the best place to the bottom: [3,2,1,0] -> every
        // place k swapped with k+1 in turn.
        let all = OracleNoise { probability: 1.0, seed: 3 };
        assert_eq!(ranked(noisy_label(&cands, &cfg, Some(&all), StateId(7))), [2, 1, 0, 3]);
        let half = OracleNoise { probability: 0.5, seed: 3 };
        let a = noisy_label(&cands, &cfg, Some(&half), StateId(9));
        assert_eq!(a, noisy_label(&cands, &cfg, Some(&half), StateId(9)));
        // Over many states, p = 0.5 changes some rankings and keeps others.
        let changed = (0..200).filter(|&s| noisy_label(&cands, &cfg, Some(&half), StateId(s)) != clean).count();
        assert!((100..200).contains(&changed), "{changed}");
    }
}
