//! The export the reward model reads: winner/loser pairs, flipped copies, a state-level
//! train/validation split, and a manifest.
//!
//! Layout of the output folder:
//!
//! * `train.jsonl`, `val.jsonl`: one [`PairRecord`] per line;
//! * `states/<id>-color.png`, `states/<id>-height.png`: the network input of every
//!   exported state (copies of the store's heightmap pictures);
//! * `manifest.json` ([`Manifest`]): counts, the split rule, and a SHA-256 over the pair
//!   files and pictures in a fixed order. It is written last: a folder without it is an
//!   unfinished export.
//!
//! **Pairs.** Every ranking (one label of one labeler) gives its strict pairs of the
//! C(4,2) = 6, winner first; ties and skips give none. A state labelled by three people
//! gives three rankings' pairs (InstructGPT's recipe keeps them all).
//!
//! **Flip.** Each pair also appears mirrored left-right (`flipped: true`), as the paper
//! doubles its data: the reader mirrors both heightmap pictures' columns, and the actions
//! here are already mirrored: column `c -> S - 1 - c`, rotation `i -> (8 - i) mod 8` (the
//! yaw `theta -> 180 deg - theta`), row unchanged.
//!
//! **Split.** The ranked states are shuffled with the seed and the first `round(n / 10)`
//! go to validation (at least one when there are two or more), so no state has pairs on
//! both sides.

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

use hpsg_calib::grasp::GraspAction;
use hpsg_calib::heightmap::HEIGHTMAP_SIZE;
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::error::{PrefError, PrefResult};
use crate::pictures::Picture;
use crate::record::{LabelerName, StateId, Verdict};
use crate::store::PrefStore;

/// Rotation bins of the policy (mirrored as `(ROTATIONS - i) % ROTATIONS`).
const ROTATIONS: usize = 8;

/// The export's format version (in the manifest).
pub const EXPORT_VERSION: u32 = 1;

/// One pair: in state `state`, `winner` was preferred to `loser` by `labeler`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct PairRecord {
    pub state: StateId,
    /// The state and both actions are mirrored left-right (see the module docs).
    pub flipped: bool,
    pub labeler: LabelerName,
    pub winner: GraspAction,
    pub loser: GraspAction,
}

/// Counts of one side of the split.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct SplitCounts {
    pub states: u64,
    /// Pairs including the flipped copies.
    pub pairs: u64,
}

/// `manifest.json` of an export.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    pub version: u32,
    pub database: PathBuf,
    pub heightmap_size: usize,
    /// States in the database.
    pub states_total: u64,
    /// States with at least one ranking (exported).
    pub states_ranked: u64,
    /// Labels read (rankings and skips).
    pub labels: u64,
    pub rankings: u64,
    pub skips: u64,
    /// Strict pairs before flipping.
    pub pairs_unflipped: u64,
    /// `pairs_unflipped * 2`.
    pub pairs_total: u64,
    pub train: SplitCounts,
    pub val: SplitCounts,
    pub split_seed: u64,
    pub val_fraction: f64,
    pub split_rule: String,
    pub labelers: Vec<LabelerName>,
    /// SHA-256 (hex) of train.jsonl, val.jsonl, then every state picture by state id.
    pub sha256: String,
}

/// Export options.
#[derive(Debug, Clone, PartialEq)]
pub struct ExportOptions {
    pub seed: u64,
    /// Only these labelers' labels (all when empty).
    pub labelers: Vec<LabelerName>,
}

/// The mirror image of `a` (see the module docs).
pub fn flip_action(a: GraspAction) -> GraspAction {
    GraspAction {
        rotation: (ROTATIONS - a.rotation % ROTATIONS) % ROTATIONS,
        row: a.row,
        col: HEIGHTMAP_SIZE - 1 - a.col,
    }
}

/// Writes the export of `store` into `out` (created; refused if it holds a manifest).
pub fn export(store: &PrefStore, out: &Path, options: &ExportOptions) -> PrefResult<Manifest> {
    let manifest_path = out.join("manifest.json");
    if manifest_path.exists() {
        return Err(PrefError::Io {
            path: manifest_path,
            source: std::io::Error::new(std::io::ErrorKind::AlreadyExists, "an export is already there"),
        });
    }
    let states_dir = out.join("states");
    fs::create_dir_all(&states_dir).map_err(PrefError::io(&states_dir))?;

    let labels = store.labels()?;
    let wanted = |name: &LabelerName| options.labelers.is_empty() || options.labelers.contains(name);
    let labels: Vec<_> = labels.into_iter().filter(|l| wanted(&l.labeler)).collect();
    let mut ranked_states: Vec<StateId> = labels
        .iter()
        .filter(|l| matches!(l.verdict, Verdict::Ranked(r) if r.strict_pairs().next().is_some()))
        .map(|l| l.state)
        .collect();
    ranked_states.sort();
    ranked_states.dedup();

    let mut shuffled = ranked_states.clone();
    shuffled.shuffle(&mut ChaCha8Rng::seed_from_u64(options.seed));
    let n = shuffled.len();
    let n_val = if n >= 2 { ((n as f64) / 10.0).round().max(1.0) as usize } else { 0 };
    let val_states: std::collections::BTreeSet<StateId> = shuffled[..n_val].iter().copied().collect();

    let mut train = Vec::new();
    let mut val = Vec::new();
    let mut pairs_unflipped = 0u64;
    let mut action = std::collections::HashMap::new();
    for l in &labels {
        let Verdict::Ranked(ranking) = l.verdict else { continue };
        let candidates = match action.get(&l.state) {
            Some(c) => c,
            None => {
                let s = store.state(l.state)?;
                action.entry(l.state).or_insert(s.state.candidates.map(|c| c.action))
            }
        };
        let side = if val_states.contains(&l.state) { &mut val } else { &mut train };
        for (w, lo) in ranking.strict_pairs() {
            pairs_unflipped += 1;
            let (winner, loser) = (candidates[w], candidates[lo]);
            side.push(PairRecord { state: l.state, flipped: false, labeler: l.labeler.clone(), winner, loser });
            side.push(PairRecord {
                state: l.state,
                flipped: true,
                labeler: l.labeler.clone(),
                winner: flip_action(winner),
                loser: flip_action(loser),
            });
        }
    }

    let mut hash = Sha256::new();
    for (name, pairs) in [("train.jsonl", &train), ("val.jsonl", &val)] {
        let mut bytes = Vec::new();
        for p in pairs {
            serde_json::to_writer(&mut bytes, p)?;
            bytes.push(b'\n');
        }
        hash.update(&bytes);
        write_file(&out.join(name), &bytes)?;
    }
    for &state in &ranked_states {
        for (picture, suffix) in [(Picture::HeightmapColor, "color"), (Picture::HeightmapDepth, "height")] {
            let from = store.picture_path(state, picture)?.ok_or(PrefError::NoState(state.0))?;
            let bytes = fs::read(&from).map_err(PrefError::io(&from))?;
            hash.update(&bytes);
            write_file(&states_dir.join(format!("{}-{suffix}.png", state.0)), &bytes)?;
        }
    }

    let count = |v: &Vec<PairRecord>, val_side: bool| SplitCounts {
        states: ranked_states.iter().filter(|s| val_states.contains(s) == val_side).count() as u64,
        pairs: v.len() as u64,
    };
    let mut labelers: Vec<LabelerName> = labels.iter().map(|l| l.labeler.clone()).collect();
    labelers.sort();
    labelers.dedup();
    let rankings = labels.iter().filter(|l| matches!(l.verdict, Verdict::Ranked(_))).count() as u64;
    let manifest = Manifest {
        version: EXPORT_VERSION,
        database: store.path().to_owned(),
        heightmap_size: HEIGHTMAP_SIZE,
        states_total: store.progress()?.states,
        states_ranked: ranked_states.len() as u64,
        labels: labels.len() as u64,
        rankings,
        skips: labels.len() as u64 - rankings,
        pairs_unflipped,
        pairs_total: 2 * pairs_unflipped,
        train: count(&train, false),
        val: count(&val, true),
        split_seed: options.seed,
        val_fraction: if n > 0 { n_val as f64 / n as f64 } else { 0.0 },
        split_rule: "ranked states shuffled by ChaCha8(seed); the first round(n/10) (>= 1 when n >= 2) are validation"
            .into(),
        labelers,
        sha256: format!("{:x}", hash.finalize()),
    };
    write_file(&manifest_path, &serde_json::to_vec_pretty(&manifest)?)?;
    Ok(manifest)
}

/// Reads an export's pair file (`train.jsonl` or `val.jsonl`).
pub fn read_pairs(path: &Path) -> PrefResult<Vec<PairRecord>> {
    let text = fs::read_to_string(path).map_err(PrefError::io(path))?;
    text.lines().filter(|l| !l.trim().is_empty()).map(|l| Ok(serde_json::from_str(l)?)).collect()
}

fn write_file(path: &Path, bytes: &[u8]) -> PrefResult<()> {
    let mut f = fs::File::create(path).map_err(PrefError::io(path))?;
    f.write_all(bytes).and_then(|_| f.sync_all()).map_err(PrefError::io(path))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flipping_twice_is_the_identity_and_mirrors_yaw() {
        for rotation in 0..8 {
            for col in [0, 1, 111, 112, 223] {
                let a = GraspAction { rotation, row: 17, col };
                let f = flip_action(a);
                assert_eq!(flip_action(f), a);
                assert_eq!(f.row, 17);
                assert_eq!(f.col, 223 - col);
                // yaw theta -> 180 - theta (mod 180)
                let (t, tf) = (rotation as f64 * 22.5, f.rotation as f64 * 22.5);
                assert_eq!((t + tf) % 180.0, 0.0);
            }
        }
    }
}
