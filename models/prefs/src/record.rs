//! The preference record's types: one collected state with its four executed candidates,
//! and the labels people (or the oracle) give it.
//!
//! These are the parsed forms of what the store holds: a [`Ranking`] is always dense and
//! has exactly [`CANDIDATES`] entries, a [`LabelerName`] is always a safe identifier, a
//! [`CandidateKind`] is never a free string. The store converts at its edge and nothing
//! downstream re-validates.

use std::cmp::Ordering;
use std::fmt;

use hpsg_calib::grasp::GraspAction;
use hpsg_hal::grasp::GraspCommand;
use serde::{Deserialize, Serialize};

use crate::error::PrefError;

/// Candidates per state: the argmax and three exploratory actions (paper, Fig. 2).
pub const CANDIDATES: usize = 4;

/// Row id of a collection run in the store.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct CollectionId(pub i64);

/// Row id of a state in the store.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct StateId(pub i64);

impl fmt::Display for StateId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.0)
    }
}

/// Row id of a labeler in the store.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct LabelerId(pub i64);

/// How a candidate was chosen.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, strum::Display, strum::EnumString, strum::IntoStaticStr,
)]
#[serde(rename_all = "snake_case")]
#[strum(serialize_all = "snake_case")]
pub enum CandidateKind {
    /// The highest Q value over all rotations and cells.
    Argmax,
    /// The best action that is distinct from every earlier candidate (the paper's
    /// exploration rule: 10 px in x or y, or 45 degrees in yaw).
    Explore,
}

/// What became of an object in one attempt.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, strum::Display, strum::EnumString, strum::IntoStaticStr,
)]
#[serde(rename_all = "snake_case")]
#[strum(serialize_all = "snake_case")]
pub enum ObjectFate {
    /// Still in the workspace (it may have moved).
    Stayed,
    /// Carried to the drop-off.
    Carried,
    /// Left the workspace without being carried (pushed out, fell off).
    Lost,
}

/// One object's movement in one attempt, from the simulator's ground truth.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Displacement {
    pub object: String,
    /// Straight-line distance between the object's positions before and after, metres;
    /// 0 for a carried or lost object (its fate says where it went).
    pub moved_m: f64,
    /// Rotation angle between its orientations before and after, radians (0 when carried
    /// or lost).
    pub rotated_rad: f64,
    pub fate: ObjectFate,
}

/// The ground truth of one executed candidate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Outcome {
    /// An object reached the drop-off.
    pub success: bool,
    /// The gripper hit something during the descent (the paper's collision).
    pub descent_collision: bool,
    /// Any object moved, turned, was carried or was lost.
    pub scene_changed: bool,
    /// The first object the gripper touched in the attempt, if any.
    pub touched: Option<String>,
    /// Every object that was in the scene, with how it moved (stayed objects included).
    pub displacements: Vec<Displacement>,
}

/// What rules 3 to 5 of the guidelines look at, measured from the ground truth under the
/// grasp before it is executed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GraspGeometry {
    /// The object under the grasp point (the topmost surface within the finger footprint),
    /// `None` when the gripper closes on the table or empty space.
    pub target_object: Option<String>,
    /// Slope of the surface under the grasp point, radians from horizontal (0 = flat top).
    pub surface_slope_rad: f64,
    /// Angle between the gripper's closing axis and the target's principal (longest
    /// horizontal) axis, radians in `[0, pi/2]`; `pi/2` is the orthogonal, stable grasp.
    /// `None` without a target or for a target without a principal axis (a cube face).
    pub axis_angle_rad: Option<f64>,
    /// Horizontal distance from the gripper centre to the target's centre of mass, metres.
    pub com_distance_m: Option<f64>,
}

/// One candidate as it was chosen and executed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Candidate {
    pub kind: CandidateKind,
    pub action: GraspAction,
    /// The pose the planner aimed at (base frame, metres and radians).
    pub pose: GraspCommand,
    pub q_value: f32,
    pub outcome: Outcome,
    pub geometry: GraspGeometry,
}

/// A state to store: where it came from and its four candidates. Its pictures are files in
/// [`crate::store::PrefStore::state_dir`], written before the state is inserted.
#[derive(Debug, Clone, PartialEq)]
pub struct NewState {
    pub collection: CollectionId,
    /// Episode index within the collection (0-based).
    pub episode: u32,
    /// Attempt index within the episode (0-based).
    pub step: u32,
    /// Seed the episode was reset with.
    pub episode_seed: u64,
    /// Objects in the workspace when the state was observed.
    pub objects_in_scene: u32,
    pub candidates: [Candidate; CANDIDATES],
}

/// A stored state, read back: its row id and what was stored.
#[derive(Debug, Clone, PartialEq)]
pub struct StateRecord {
    pub id: StateId,
    pub state: NewState,
}

/// A ranking of the four candidates: `ranks[i]` is candidate `i`'s place, 0 the most
/// preferred. Equal places are ties. Ranks are dense (`{0, ..., k}` with no gap).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(try_from = "[u8; CANDIDATES]", into = "[u8; CANDIDATES]")]
pub struct Ranking([u8; CANDIDATES]);

impl Ranking {
    /// Parses `ranks`, refusing gaps (`[0, 2, 2, 3]`) and out-of-range places.
    pub fn new(ranks: [u8; CANDIDATES]) -> Result<Self, PrefError> {
        let max = *ranks.iter().max().unwrap_or(&0);
        let dense = (0..=max).all(|r| ranks.contains(&r));
        if usize::from(max) >= CANDIDATES || !dense {
            return Err(PrefError::InvalidRanking(format!("{ranks:?} is not a dense ranking of {CANDIDATES} places")));
        }
        Ok(Self(ranks))
    }

    /// A strict ranking from an order of candidate indices, most preferred first
    /// (`[2, 0, 3, 1]`: candidate 2 best). Refuses anything but a permutation of 0..4.
    pub fn from_order(order: [usize; CANDIDATES]) -> Result<Self, PrefError> {
        let mut ranks = [u8::MAX; CANDIDATES];
        for (place, &c) in order.iter().enumerate() {
            if c >= CANDIDATES || ranks[c] != u8::MAX {
                return Err(PrefError::InvalidRanking(format!(
                    "{order:?} is not an order of the {CANDIDATES} candidates"
                )));
            }
            ranks[c] = place as u8;
        }
        Ok(Self(ranks))
    }

    /// Candidate `i`'s place (0 best).
    pub fn rank(&self, candidate: usize) -> u8 {
        self.0[candidate]
    }

    pub fn ranks(&self) -> [u8; CANDIDATES] {
        self.0
    }

    /// `Less` when `a` is preferred to `b`, `Equal` on a tie.
    pub fn compare(&self, a: usize, b: usize) -> Ordering {
        self.0[a].cmp(&self.0[b])
    }

    /// Every strict pair `(winner, loser)` of the C(4,2) pairs, in index order; ties left out.
    pub fn strict_pairs(&self) -> impl Iterator<Item = (usize, usize)> + '_ {
        (0..CANDIDATES).flat_map(move |a| ((a + 1)..CANDIDATES).map(move |b| (a, b))).filter_map(move |(a, b)| {
            match self.compare(a, b) {
                Ordering::Less => Some((a, b)),
                Ordering::Greater => Some((b, a)),
                Ordering::Equal => None,
            }
        })
    }
}

impl TryFrom<[u8; CANDIDATES]> for Ranking {
    type Error = PrefError;
    fn try_from(ranks: [u8; CANDIDATES]) -> Result<Self, PrefError> {
        Self::new(ranks)
    }
}

impl From<Ranking> for [u8; CANDIDATES] {
    fn from(r: Ranking) -> Self {
        r.0
    }
}

/// What a labeler decided for a state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "verdict", content = "ranks")]
pub enum Verdict {
    Ranked(Ranking),
    /// No clear judgement (guideline 6): the state gives no pairs.
    Skip,
}

/// The paper's six labelling guidelines, in their order of priority (section III-C.2).
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Hash,
    PartialOrd,
    Ord,
    Serialize,
    Deserialize,
    strum::Display,
    strum::EnumIter,
    strum::EnumString,
    strum::IntoStaticStr,
)]
#[serde(rename_all = "snake_case")]
#[strum(serialize_all = "snake_case")]
pub enum Rule {
    /// 1. Grasping empty space is the worst: it offers no improvement.
    EmptySpace = 1,
    /// 2. Actions causing collisions are avoided.
    Collision = 2,
    /// 3. Grasping sloped or curved surfaces is avoided (slippage).
    Slope = 3,
    /// 4. The gripper orthogonal to the object's principal axis is preferred.
    Orthogonality = 4,
    /// 5. A small distance between gripper centre and centre of mass is preferred.
    CentreOfMass = 5,
    /// 6. Without a clear judgement: the grasp's success, or skip.
    Success = 6,
}

impl Rule {
    /// The guideline's number, 1 to 6.
    pub fn number(self) -> u8 {
        self as u8
    }

    /// The rule with guideline number `n`.
    pub fn from_number(n: u8) -> Result<Self, PrefError> {
        use strum::IntoEnumIterator;
        Rule::iter().find(|r| r.number() == n).ok_or_else(|| PrefError::Corrupt(format!("no guideline {n}")))
    }

    /// The guideline's text as the labelling page shows it.
    pub fn text(self) -> &'static str {
        match self {
            Rule::EmptySpace => "Grasping empty space is the worst: it offers no improvement.",
            Rule::Collision => "Avoid actions that cause collisions: they damage hardware and make grasps fail.",
            Rule::Slope => "Avoid grasping sloped or curved surfaces: they slip.",
            Rule::Orthogonality => "Prefer the gripper orthogonal to the object's principal axis.",
            Rule::CentreOfMass => "Prefer a small distance between the gripper centre and the object's centre of mass.",
            Rule::Success => "If no clear judgement can be made, consider whether the grasp succeeded, or skip.",
        }
    }
}

/// Who labels: a person at the page, or the guideline oracle.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, strum::Display, strum::EnumString, strum::IntoStaticStr,
)]
#[serde(rename_all = "snake_case")]
#[strum(serialize_all = "snake_case")]
pub enum LabelerKind {
    Human,
    Oracle,
}

/// A labeler's name: 1 to 32 characters of ASCII letters, digits, `_`, `-` and `.`,
/// starting with a letter or digit. Safe in a URL, a file name and an HTML page.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct LabelerName(String);

impl LabelerName {
    pub const MAX_LEN: usize = 32;

    pub fn parse(name: &str) -> Result<Self, PrefError> {
        let ok_char = |c: char| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.');
        let first_ok = name.chars().next().is_some_and(|c| c.is_ascii_alphanumeric());
        if name.len() > Self::MAX_LEN || !first_ok || !name.chars().all(ok_char) {
            return Err(PrefError::InvalidLabelerName(name.chars().take(64).collect()));
        }
        Ok(Self(name.to_owned()))
    }

    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl fmt::Display for LabelerName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl TryFrom<String> for LabelerName {
    type Error = PrefError;
    fn try_from(s: String) -> Result<Self, PrefError> {
        Self::parse(&s)
    }
}

impl From<LabelerName> for String {
    fn from(n: LabelerName) -> Self {
        n.0
    }
}

/// A label to store.
#[derive(Debug, Clone, PartialEq)]
pub struct NewLabel {
    pub state: StateId,
    pub labeler: LabelerId,
    pub verdict: Verdict,
    /// The guideline that decided (for a skip: usually [`Rule::Success`]); `None` when the
    /// labeler did not say.
    pub deciding_rule: Option<Rule>,
    /// Time from showing the state to submitting, milliseconds.
    pub duration_ms: u64,
}

/// A stored label, read back.
#[derive(Debug, Clone, PartialEq)]
pub struct LabelRecord {
    pub id: i64,
    pub state: StateId,
    pub labeler: LabelerName,
    pub labeler_kind: LabelerKind,
    pub verdict: Verdict,
    pub deciding_rule: Option<Rule>,
    pub duration_ms: u64,
    /// When the label was committed, UTC, ISO 8601 (SQLite's clock).
    pub created_at: String,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rankings_must_be_dense_and_in_range() {
        assert!(Ranking::new([0, 1, 2, 3]).is_ok());
        assert!(Ranking::new([0, 0, 1, 1]).is_ok());
        assert!(Ranking::new([0, 0, 0, 0]).is_ok());
        assert!(Ranking::new([0, 2, 2, 3]).is_err());
        assert!(Ranking::new([1, 1, 2, 3]).is_err());
        assert!(Ranking::new([0, 1, 2, 4]).is_err());
    }

    #[test]
    fn order_and_pairs() {
        let r = Ranking::from_order([2, 0, 3, 1]).unwrap();
        assert_eq!(r.ranks(), [1, 3, 0, 2]);
        let pairs: Vec<_> = r.strict_pairs().collect();
        assert_eq!(pairs, vec![(0, 1), (2, 0), (0, 3), (2, 1), (3, 1), (2, 3)]);
        assert!(Ranking::from_order([0, 0, 1, 2]).is_err());
        assert!(Ranking::from_order([0, 1, 2, 4]).is_err());
        let tied = Ranking::new([0, 0, 1, 1]).unwrap();
        assert_eq!(tied.strict_pairs().count(), 4);
    }

    #[test]
    fn labeler_names_are_safe_identifiers() {
        for ok in ["ana", "oracle-p0.1", "B_2", "x"] {
            assert!(LabelerName::parse(ok).is_ok(), "{ok}");
        }
        for bad in ["", ".hidden", "../etc", "a b", "<script>", "é", &"a".repeat(33), "-x"] {
            assert!(LabelerName::parse(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn rules_round_trip_their_numbers() {
        use strum::IntoEnumIterator;
        for (i, r) in Rule::iter().enumerate() {
            assert_eq!(r.number() as usize, i + 1);
            assert_eq!(Rule::from_number(r.number()).unwrap(), r);
        }
        assert!(Rule::from_number(0).is_err());
        assert!(Rule::from_number(7).is_err());
    }
}
