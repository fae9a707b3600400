//! A small, self-contained copy of a preference database: some of its states with their
//! candidates, labels and pictures, for tests and for sharing an example without the whole
//! collection (a thousand states are about 230 MB of pictures).
//!
//! The copy is made by SQLite itself (`VACUUM INTO`), so every table, the schema version
//! and the collections come along untouched; the states that are not kept are then deleted
//! with their rows, and only the kept states' picture folders are copied.

use std::path::{Path, PathBuf};

use crate::error::{PrefError, PrefResult};
use crate::pictures::{copy_state_pictures, pictures_root};
use crate::record::StateId;
use crate::store::PrefStore;

/// What [`write_sample`] wrote.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SampleSummary {
    pub db: PathBuf,
    pub states: Vec<StateId>,
    pub labels: u64,
    pub picture_files: u64,
}

/// `count` states spread evenly over `ids` (sorted), first and last included when
/// `count >= 2`; all of them when there are no more than `count`.
pub fn spread(ids: &[StateId], count: usize) -> Vec<StateId> {
    if ids.len() <= count {
        return ids.to_vec();
    }
    match count {
        0 => Vec::new(),
        1 => vec![ids[0]],
        _ => (0..count).map(|k| ids[k * (ids.len() - 1) / (count - 1)]).collect(),
    }
}

/// Writes the states `keep` of `store` (with everything that refers to them) to a new
/// database at `out`, and their pictures beside it. `out` must not exist yet, nor its
/// pictures folder.
pub fn write_sample(store: &PrefStore, keep: &[StateId], out: &Path) -> PrefResult<SampleSummary> {
    let out_pictures = pictures_root(out);
    for path in [out, out_pictures.as_path()] {
        if path.exists() {
            return Err(PrefError::Io {
                path: path.to_owned(),
                source: std::io::Error::new(std::io::ErrorKind::AlreadyExists, "the sample would overwrite it"),
            });
        }
    }
    for &id in keep {
        // Every kept state must exist: a typo in a state list is an error, not a smaller sample.
        store.state(id)?;
    }
    if let Some(parent) = out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).map_err(PrefError::io(parent))?;
    }
    let target = out.to_str().ok_or_else(|| PrefError::Corrupt(format!("{}: not UTF-8", out.display())))?;
    store.connection().execute("VACUUM INTO ?1", [target])?;

    let mut sample = PrefStore::open(out)?;
    let ids: Vec<i64> = keep.iter().map(|s| s.0).collect();
    let keep_json = serde_json::to_string(&ids)?;
    {
        let tx = sample.connection_mut().transaction()?;
        tx.execute("CREATE TEMP TABLE kept AS SELECT value AS id FROM json_each(?1)", [&keep_json])?;
        // Children first: the foreign keys are enforced.
        tx.execute_batch(
            "DELETE FROM labels WHERE state_id NOT IN (SELECT id FROM kept);
             DELETE FROM displacements WHERE state_id NOT IN (SELECT id FROM kept);
             DELETE FROM candidates WHERE state_id NOT IN (SELECT id FROM kept);
             DELETE FROM states WHERE id NOT IN (SELECT id FROM kept);
             DROP TABLE kept;",
        )?;
        tx.commit()?;
    }
    sample.connection().execute_batch("VACUUM")?;
    let labels: u64 = sample.connection().query_row("SELECT count(*) FROM labels", [], |r| r.get::<_, i64>(0))? as u64;

    let mut picture_files = 0u64;
    for &id in keep {
        picture_files += copy_state_pictures(&store.state_picture_dir(id)?, &sample.state_picture_dir(id)?)?;
    }
    Ok(SampleSummary { db: out.to_owned(), states: keep.to_vec(), labels, picture_files })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ids(n: i64) -> Vec<StateId> {
        (1..=n).map(StateId).collect()
    }

    #[test]
    fn spread_keeps_first_and_last_and_is_even() {
        assert_eq!(spread(&ids(10), 4), vec![StateId(1), StateId(4), StateId(7), StateId(10)]);
        assert_eq!(spread(&ids(3), 5), ids(3));
        assert_eq!(spread(&ids(9), 1), vec![StateId(1)]);
        assert!(spread(&ids(9), 0).is_empty());
        let s = spread(&ids(1000), 8);
        assert_eq!(s.len(), 8);
        assert!(s.windows(2).all(|w| w[0] < w[1]), "{s:?}");
    }
}
