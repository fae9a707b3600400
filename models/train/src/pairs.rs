//! The preference pairs the reward model trains on, read from the folder that
//! `hpsg-train prefs export` writes (`hpsg_prefs::export`), grouped by state.
//!
//! A [`PrefGroup`] is one state (or its mirror image) with the distinct candidate actions
//! its pairs mention and the pairs as (winner, loser) indices into them: the reward model
//! scores each candidate once and every pair of the group reads those scores, instead of
//! scoring a candidate once per pair it is in (a ranking of four gives six pairs over four
//! candidates). Mirrored groups carry the mirrored heightmap: the export's flipped pairs
//! already hold mirrored actions, the pictures do not.
//!
//! The heightmap comes back from the export's two pictures: the colour PNG and the 16-bit
//! height PNG in units of [`HEIGHT_UNIT_M`] (10 µm, so the network sees the collected
//! heights to 5 µm). The validity mask is not stored; every cell is read as valid, which
//! changes nothing the network sees (the pre-processing does not read it).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use hpsg_calib::heightmap::Heightmap;
use hpsg_models::select::GraspAction;
use hpsg_prefs::export::{Manifest, PairRecord, read_pairs};
use hpsg_prefs::pictures::HEIGHT_UNIT_M;
use hpsg_prefs::{LabelerName, StateId};

use crate::error::TrainError;

/// One state (or its mirror image), its candidates and its preference pairs.
#[derive(Debug, Clone)]
pub struct PrefGroup {
    /// The state in the preference database.
    pub state: StateId,
    /// Mirrored left-right.
    pub flipped: bool,
    /// The network input.
    pub heightmap: Arc<Heightmap>,
    /// Distinct candidate actions of the pairs.
    pub actions: Vec<GraspAction>,
    /// `(winner, loser)` indices into `actions`.
    pub pairs: Vec<(usize, usize)>,
}

/// The groups of one side of the split.
#[derive(Debug, Clone, Default)]
pub struct PrefSplit {
    /// Groups in a fixed order (state, then unflipped before flipped).
    pub groups: Vec<PrefGroup>,
}

impl PrefSplit {
    /// Pairs in all groups.
    pub fn pairs(&self) -> usize {
        self.groups.iter().map(|g| g.pairs.len()).sum()
    }

    /// Groups the pairs of `records` by (state, flipped); `heightmap` gives the unflipped
    /// input of a state.
    pub fn from_records(
        records: &[PairRecord],
        mut heightmap: impl FnMut(StateId) -> Result<Arc<Heightmap>, TrainError>,
    ) -> Result<Self, TrainError> {
        let mut by_key: BTreeMap<(i64, bool), PrefGroup> = BTreeMap::new();
        let mut inputs: BTreeMap<i64, Arc<Heightmap>> = BTreeMap::new();
        for r in records {
            let key = (r.state.0, r.flipped);
            let g = match by_key.entry(key) {
                std::collections::btree_map::Entry::Occupied(e) => e.into_mut(),
                std::collections::btree_map::Entry::Vacant(slot) => {
                    let hm = match inputs.get(&r.state.0) {
                        Some(h) => Arc::clone(h),
                        None => {
                            let h = heightmap(r.state)?;
                            inputs.insert(r.state.0, Arc::clone(&h));
                            h
                        }
                    };
                    let hm = if r.flipped { Arc::new(mirrored(&hm)) } else { hm };
                    slot.insert(PrefGroup {
                        state: r.state,
                        flipped: r.flipped,
                        heightmap: hm,
                        actions: Vec::new(),
                        pairs: Vec::new(),
                    })
                }
            };
            let mut index = |a: GraspAction| match g.actions.iter().position(|b| *b == a) {
                Some(i) => i,
                None => {
                    g.actions.push(a);
                    g.actions.len() - 1
                }
            };
            let (w, l) = (index(r.winner), index(r.loser));
            if w == l {
                return Err(TrainError::Config(format!("state {}: a pair compares an action with itself", r.state.0)));
            }
            g.pairs.push((w, l));
        }
        Ok(Self { groups: by_key.into_values().collect() })
    }
}

/// An export read for training: the manifest, the pairs of one labeler grouped by state,
/// and the other labelers' validation pairs (for their agreement with it).
#[derive(Debug, Clone)]
pub struct PrefData {
    /// The export's folder.
    pub dir: PathBuf,
    /// Its manifest.
    pub manifest: Manifest,
    /// The labeler trained on (`None`: every labeler's pairs).
    pub labeler: Option<LabelerName>,
    /// Training groups.
    pub train: PrefSplit,
    /// Validation groups.
    pub val: PrefSplit,
    /// Validation pairs of the labeler trained on, and of every other labeler.
    pub val_records: Vec<PairRecord>,
}

/// Reads the export in `dir`; only `labeler`'s pairs train and validate when given.
pub fn load_export(dir: &Path, labeler: Option<&LabelerName>) -> Result<PrefData, TrainError> {
    let manifest_path = dir.join("manifest.json");
    let text = std::fs::read_to_string(&manifest_path).map_err(|e| {
        TrainError::Config(format!(
            "{} is not a finished preference export (no manifest.json: {e}); run `hpsg-train prefs export`",
            dir.display()
        ))
    })?;
    let manifest: Manifest = serde_json::from_str(&text)
        .map_err(|e| TrainError::Parse { path: manifest_path.clone(), reason: e.to_string() })?;
    if let Some(l) = labeler
        && !manifest.labelers.contains(l)
    {
        let known: Vec<&str> = manifest.labelers.iter().map(LabelerName::as_str).collect();
        return Err(TrainError::Config(format!("the export has no labeler `{l}` (it has {})", known.join(", "))));
    }
    let read = |name: &str| {
        let path = dir.join(name);
        read_pairs(&path).map_err(|e| TrainError::Parse { path: path.clone(), reason: e.to_string() })
    };
    let keep = |r: &PairRecord| labeler.is_none_or(|l| r.labeler == *l);
    let train_records: Vec<PairRecord> = read("train.jsonl")?.into_iter().filter(keep).collect();
    let val_records = read("val.jsonl")?;
    let own_val: Vec<PairRecord> = val_records.iter().filter(|r| keep(r)).cloned().collect();
    let mut cache: BTreeMap<i64, Arc<Heightmap>> = BTreeMap::new();
    let mut heightmap = |s: StateId| -> Result<Arc<Heightmap>, TrainError> {
        if let Some(h) = cache.get(&s.0) {
            return Ok(Arc::clone(h));
        }
        let h = Arc::new(read_state(dir, s, manifest.heightmap_size)?);
        cache.insert(s.0, Arc::clone(&h));
        Ok(h)
    };
    let train = PrefSplit::from_records(&train_records, &mut heightmap)?;
    let val = PrefSplit::from_records(&own_val, &mut heightmap)?;
    Ok(PrefData { dir: dir.to_owned(), manifest, labeler: labeler.cloned(), train, val, val_records })
}

/// The network input of `state` from the export's pictures.
pub fn read_state(dir: &Path, state: StateId, size: usize) -> Result<Heightmap, TrainError> {
    let color_path = dir.join("states").join(format!("{}-color.png", state.0));
    let height_path = dir.join("states").join(format!("{}-height.png", state.0));
    let (cw, ch, color) = read_png(&color_path, png::ColorType::Rgb, png::BitDepth::Eight)?;
    let (hw, hh, height) = read_png(&height_path, png::ColorType::Grayscale, png::BitDepth::Sixteen)?;
    if (cw, ch, hw, hh) != (size, size, size, size) {
        return Err(TrainError::Parse {
            path: color_path,
            reason: format!("state pictures are {cw}x{ch} and {hw}x{hh}, the export's heightmap is {size}x{size}"),
        });
    }
    let mut hm = Heightmap::new(size);
    hm.color.copy_from_slice(&color);
    for (h, b) in hm.height.iter_mut().zip(height.chunks_exact(2)) {
        *h = (f64::from(u16::from_be_bytes([b[0], b[1]])) * HEIGHT_UNIT_M) as f32;
    }
    hm.valid.fill(true);
    Ok(hm)
}

fn read_png(path: &Path, color: png::ColorType, depth: png::BitDepth) -> Result<(usize, usize, Vec<u8>), TrainError> {
    let bad = |reason: String| TrainError::Parse { path: path.to_owned(), reason };
    let file = std::fs::File::open(path).map_err(|e| TrainError::io(path, e))?;
    let mut reader = png::Decoder::new(std::io::BufReader::new(file)).read_info().map_err(|e| bad(e.to_string()))?;
    let mut buf = vec![0; reader.output_buffer_size().ok_or_else(|| bad("picture too large".into()))?];
    let info = reader.next_frame(&mut buf).map_err(|e| bad(e.to_string()))?;
    if (info.color_type, info.bit_depth) != (color, depth) {
        return Err(bad(format!(
            "expected {color:?} at {depth:?}, found {:?} at {:?}",
            info.color_type, info.bit_depth
        )));
    }
    buf.truncate(info.buffer_size());
    Ok((info.width as usize, info.height as usize, buf))
}

/// The left-right mirror image of `hm` (column `c -> S - 1 - c`), as the export mirrors
/// the actions.
pub fn mirrored(hm: &Heightmap) -> Heightmap {
    let s = hm.size;
    let mut out = Heightmap::new(s);
    for row in 0..s {
        for col in 0..s {
            let (a, b) = (row * s + col, row * s + (s - 1 - col));
            out.height[b] = hm.height[a];
            out.valid[b] = hm.valid[a];
            out.color[3 * b..3 * b + 3].copy_from_slice(&hm.color[3 * a..3 * a + 3]);
        }
    }
    out
}

/// How often another labeler orders a validation pair as the trained-on one does.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LabelAgreement {
    /// The other labeler.
    pub labeler: String,
    /// Pairs both ordered (unflipped).
    pub pairs: u64,
    /// Of those, ordered the same way.
    pub agreement: f64,
}

/// The agreement of every other labeler in `data.val_records` with `data.labeler`.
pub fn label_agreement(data: &PrefData) -> Vec<LabelAgreement> {
    let Some(me) = &data.labeler else { return Vec::new() };
    let key = |r: &PairRecord| {
        (r.state.0, (r.winner.rotation, r.winner.row, r.winner.col), (r.loser.rotation, r.loser.row, r.loser.col))
    };
    let mine: std::collections::HashSet<_> =
        data.val_records.iter().filter(|r| r.labeler == *me && !r.flipped).map(key).collect();
    let mut by: BTreeMap<String, (u64, u64)> = BTreeMap::new();
    for r in data.val_records.iter().filter(|r| r.labeler != *me && !r.flipped) {
        let (s, w, l) = key(r);
        let same = mine.contains(&(s, w, l));
        let reversed = mine.contains(&(s, l, w));
        if same || reversed {
            let e = by.entry(r.labeler.to_string()).or_default();
            e.0 += 1;
            e.1 += u64::from(same);
        }
    }
    by.into_iter()
        .map(|(labeler, (n, same))| LabelAgreement { labeler, pairs: n, agreement: same as f64 / n.max(1) as f64 })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mirroring_twice_is_the_identity() {
        let mut hm = Heightmap::new(4);
        for (i, h) in hm.height.iter_mut().enumerate() {
            *h = i as f32;
        }
        hm.color[0] = 9;
        let m = mirrored(&hm);
        assert_eq!(m.height[3], 0.0);
        assert_eq!(m.color[9], 9);
        assert_eq!(mirrored(&m).height, hm.height);
    }
}
