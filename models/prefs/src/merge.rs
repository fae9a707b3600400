//! Merging preference databases into one: the shards of a collection that ran on several
//! machines (`hpsg-ray collect`, each shard a range of episodes in its own database), or
//! any other databases of this schema.
//!
//! A state is known by its key: its collection's spec (model hash, scenario, seed), its
//! episode and its step, never by its row id, which is only unique within one file.
//!
//! * A key the target lacks is imported: a new state id, the same candidates, outcomes,
//!   geometry and commit time, and its picture folder copied to the target's name for it.
//! * A key the target has must hold the same state, and is then left alone, so merging a
//!   source twice, or two overlapping sources, adds nothing twice. A different state under
//!   the same key is a conflict ([`PrefError::StateConflict`]).
//! * Labels follow their states; labelers are matched by name (and must be of the same
//!   kind). A label the target already has must be the same verdict, rule and duration
//!   ([`PrefError::LabelConflict`]).
//!
//! One source is one transaction: a conflict or a killed process leaves the target as it
//! was. Pictures are copied before the commit (as the collector writes them before the
//! row), so at most the folders of uncommitted states are left, which the next merge
//! replaces.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::error::{PrefError, PrefResult};
use crate::pictures::copy_state_pictures;
use crate::record::{CollectionId, LabelRecord, NewLabel, StateId};
use crate::store::{PrefStore, collection_id, insert_label_row, insert_state_rows, labeler_row};

/// What merging one source did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MergeSummary {
    pub from_db: PathBuf,
    /// States in the source.
    pub states: u64,
    /// Of those, imported with a new id.
    pub added: u64,
    /// Of those, already in the target (the same state): left alone.
    pub present: u64,
    pub labels_added: u64,
    pub labels_present: u64,
    pub picture_files: u64,
}

/// Merges `from` into `into` (see the module docs).
pub fn merge_into(into: &mut PrefStore, from: &PrefStore) -> PrefResult<MergeSummary> {
    let canonical = |p: &Path| std::fs::canonicalize(p).map_err(PrefError::io(p));
    if canonical(into.path())? == canonical(from.path())? {
        return Err(PrefError::MergeIntoItself(from.path().to_owned()));
    }
    let mut summary = MergeSummary {
        from_db: from.path().to_owned(),
        states: 0,
        added: 0,
        present: 0,
        labels_added: 0,
        labels_present: 0,
        picture_files: 0,
    };
    let tx = into.begin()?;
    let mut collections = BTreeMap::new();
    for (id, spec) in from.collections()? {
        collections.insert(id, collection_id(&tx, &spec)?);
    }
    let conflict_state = |c: CollectionId, episode: u32, step: u32| PrefError::StateConflict {
        from_db: from.path().to_owned(),
        into_db: into.path().to_owned(),
        collection: c.0,
        episode,
        step,
    };
    // The target's id of every source state, for its labels.
    let mut ids: BTreeMap<StateId, StateId> = BTreeMap::new();
    for old in from.state_ids()? {
        summary.states += 1;
        let mut record = from.state(old)?;
        let s = &mut record.state;
        let target_collection = *collections
            .get(&s.collection)
            .ok_or_else(|| PrefError::Corrupt(format!("state {old}: collection {} is not listed", s.collection.0)))?;
        s.collection = target_collection;
        if let Some(existing) = into.state_at(target_collection, s.episode, s.step)? {
            if into.state(existing)?.state != *s {
                return Err(conflict_state(target_collection, s.episode, s.step));
            }
            ids.insert(old, existing);
            summary.present += 1;
            continue;
        }
        let to_dir = into.state_dir(target_collection, s.episode, s.step);
        summary.picture_files += copy_state_pictures(&from.state_picture_dir(old)?, &to_dir)?;
        let created_at = from.state_created_at(old)?;
        ids.insert(old, insert_state_rows(&tx, s, Some(&created_at))?);
        summary.added += 1;
    }
    for label in from.labels()? {
        let state = *ids.get(&label.state).ok_or(PrefError::NoState(label.state.0))?;
        let labeler = labeler_row(&tx, &label.labeler, label.labeler_kind)?;
        let new = NewLabel {
            state,
            labeler: labeler.id,
            verdict: label.verdict,
            deciding_rule: label.deciding_rule,
            duration_ms: label.duration_ms,
        };
        match into.label_of(state, labeler.id)? {
            Some(have) if same_label(&have, &label) => summary.labels_present += 1,
            Some(_) => {
                let s = into.state(state)?.state;
                return Err(PrefError::LabelConflict {
                    from_db: from.path().to_owned(),
                    into_db: into.path().to_owned(),
                    labeler: label.labeler.to_string(),
                    episode: s.episode,
                    step: s.step,
                });
            }
            None => {
                insert_label_row(&tx, &new, Some(&label.created_at))?;
                summary.labels_added += 1;
            }
        }
    }
    tx.commit()?;
    Ok(summary)
}

/// The same judgement: verdict, deciding rule, time taken (the ids and the commit time may
/// differ, e.g. after a merge).
fn same_label(a: &LabelRecord, b: &LabelRecord) -> bool {
    a.verdict == b.verdict && a.deciding_rule == b.deciding_rule && a.duration_ms == b.duration_ms
}
