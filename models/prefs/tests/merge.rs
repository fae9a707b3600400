//! Merging databases by state key, on shards cut from the committed sample of the real
//! blocks10 collection: two overlapping shards merged into an empty database give back the
//! sample (states, labels with their times, pictures byte for byte) under new state ids; a
//! second merge adds nothing; a state or a label that differs under the same key is refused
//! and leaves the target as it was.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use hpsg_prefs::merge::{MergeSummary, merge_into};
use hpsg_prefs::pictures::pictures_root;
use hpsg_prefs::sample::write_sample;
use hpsg_prefs::{NewState, PrefError, PrefStore, StateId};

mod common;
use common::{copy_of_sample, walk};

/// A state by its key: (episode, step) -> the state without its collection id, its
/// commit time, and its pictures (file name -> bytes).
type Keyed = BTreeMap<(u32, u32), (NewState, String, BTreeMap<String, Vec<u8>>)>;

fn keyed(store: &PrefStore) -> Keyed {
    let mut out = BTreeMap::new();
    for id in store.state_ids().unwrap() {
        let mut s = store.state(id).unwrap().state;
        s.collection = hpsg_prefs::CollectionId(0);
        let pictures = walk(&store.state_picture_dir(id).unwrap())
            .into_iter()
            .map(|p| (p.file_name().unwrap().to_string_lossy().into_owned(), std::fs::read(&p).unwrap()))
            .collect();
        out.insert((s.episode, s.step), (s.clone(), store.state_created_at(id).unwrap(), pictures));
    }
    out
}

/// Labels by (episode, step, labeler): verdict, rule, duration and commit time.
fn labels(store: &PrefStore) -> BTreeMap<(u32, u32, String), String> {
    store
        .labels()
        .unwrap()
        .into_iter()
        .map(|l| {
            let s = store.state(l.state).unwrap().state;
            let what = format!("{:?} {:?} {} {}", l.verdict, l.deciding_rule, l.duration_ms, l.created_at);
            ((s.episode, s.step, l.labeler.to_string()), what)
        })
        .collect()
}

struct Shards {
    _dir: tempfile::TempDir,
    sample: PathBuf,
    /// States `..=k` and `k..` of the sample: one state in both.
    first: PathBuf,
    second: PathBuf,
    overlap: StateId,
    target: PathBuf,
}

fn shards() -> Shards {
    let dir = tempfile::tempdir().unwrap();
    let sample = copy_of_sample(dir.path());
    let store = PrefStore::open(&sample).unwrap();
    let ids = store.state_ids().unwrap();
    assert!(ids.len() >= 4, "the sample has {} states", ids.len());
    let k = ids.len() / 2;
    let (first, second) = (dir.path().join("first.sqlite"), dir.path().join("second.sqlite"));
    write_sample(&store, &ids[..=k], &first).unwrap();
    write_sample(&store, &ids[k..], &second).unwrap();
    let target = dir.path().join("merged/prefs.sqlite");
    Shards { sample, first, second, overlap: ids[k], target, _dir: dir }
}

fn merge(target: &Path, from: &Path) -> Result<MergeSummary, PrefError> {
    let mut into = PrefStore::create(target).unwrap();
    merge_into(&mut into, &PrefStore::open(from).unwrap())
}

#[test]
fn two_overlapping_shards_merge_back_into_the_sample_and_a_second_merge_adds_nothing() {
    let s = shards();
    let sample = PrefStore::open(&s.sample).unwrap();
    let n = sample.state_ids().unwrap().len() as u64;
    // The second shard first, so the target's ids are not the sample's.
    let b = merge(&s.target, &s.second).unwrap();
    let a = merge(&s.target, &s.first).unwrap();
    assert_eq!((b.added, b.present), (b.states, 0), "{b:?}");
    assert_eq!((a.added, a.present), (a.states - 1, 1), "the overlapping state is already there: {a:?}");
    assert_eq!(a.added + b.added, n);
    let merged = PrefStore::open(&s.target).unwrap();
    let ids = merged.state_ids().unwrap();
    assert_eq!(ids.len() as u64, n, "nothing lost, nothing twice");
    assert_ne!(
        ids.iter().map(|&id| merged.state(id).unwrap().state.episode).collect::<Vec<_>>(),
        sample.state_ids().unwrap().iter().map(|&id| sample.state(id).unwrap().state.episode).collect::<Vec<_>>(),
        "new ids, in merge order"
    );
    assert_eq!(keyed(&merged), keyed(&sample), "the same states, times and pictures by key");
    assert_eq!(labels(&merged), labels(&sample), "the same labels by key and labeler");
    assert_eq!(a.picture_files + b.picture_files, walk(&pictures_root(&s.sample)).len() as u64);
    assert!(b.labels_added >= 1 && a.labels_present >= 1, "the overlap's labels are in both: {a:?} {b:?}");
    assert_eq!(merged.collections().unwrap().len(), sample.collections().unwrap().len());

    let again = merge(&s.target, &s.first).unwrap();
    assert_eq!((again.added, again.present, again.labels_added), (0, again.states, 0), "{again:?}");
    assert_eq!(PrefStore::open(&s.target).unwrap().state_ids().unwrap().len() as u64, n);
}

fn sql(db: &Path, statement: &str, id: StateId) {
    let conn = rusqlite::Connection::open(db).unwrap();
    assert!(conn.execute(statement, [id.0]).unwrap() >= 1, "{statement}");
}

#[test]
fn a_state_that_differs_under_the_same_key_is_refused_and_nothing_of_its_shard_is_merged() {
    let s = shards();
    merge(&s.target, &s.first).unwrap();
    let before = keyed(&PrefStore::open(&s.target).unwrap());
    sql(&s.second, "UPDATE candidates SET q_value = q_value + 0.5 WHERE state_id = ?1 AND idx = 2", s.overlap);
    match merge(&s.target, &s.second) {
        Err(PrefError::StateConflict { episode, step, .. }) => {
            let o = PrefStore::open(&s.sample).unwrap().state(s.overlap).unwrap().state;
            assert_eq!((episode, step), (o.episode, o.step));
        }
        other => panic!("expected a state conflict, got {other:?}"),
    }
    assert_eq!(keyed(&PrefStore::open(&s.target).unwrap()), before, "the target is as it was");
}

#[test]
fn a_label_that_differs_is_refused_and_rolls_back_the_shards_states() {
    let s = shards();
    merge(&s.target, &s.first).unwrap();
    let before = (keyed(&PrefStore::open(&s.target).unwrap()), labels(&PrefStore::open(&s.target).unwrap()));
    sql(&s.second, "UPDATE labels SET duration_ms = duration_ms + 1 WHERE state_id = ?1", s.overlap);
    let err = merge(&s.target, &s.second).unwrap_err();
    assert!(matches!(err, PrefError::LabelConflict { .. }), "{err}");
    assert!(err.to_string().contains("nothing of"), "{err}");
    let target = PrefStore::open(&s.target).unwrap();
    assert_eq!((keyed(&target), labels(&target)), before, "the shard's new states were rolled back too");
}

#[test]
fn a_database_is_not_merged_into_itself() {
    let s = shards();
    let err = merge(&s.first, &s.first).unwrap_err();
    assert!(matches!(err, PrefError::MergeIntoItself(_)), "{err}");
}
