//! The committed sample of the real blocks10 collection (`tests/data/blocks10-sample.sqlite`
//! and its pictures; made by `hpsg-train prefs sample`, see README): it still opens at this
//! build's schema, the oracle still labels it as it did when it was collected, its export
//! counts its pairs, and a sample of it is self-contained.

use hpsg_prefs::export::{ExportOptions, export};
use hpsg_prefs::oracle::{OracleConfig, label};
use hpsg_prefs::pictures::Picture;
use hpsg_prefs::sample::{spread, write_sample};
use hpsg_prefs::schema::SCHEMA_VERSION;
use hpsg_prefs::{CANDIDATES, CandidateKind, LabelerKind, PrefStore, StateId, Verdict};

mod common;
use common::{PICTURES_PER_STATE, copy_of_sample};

#[test]
fn the_committed_sample_opens_at_this_schema_with_every_picture() {
    let dir = tempfile::tempdir().expect("tempdir");
    let store = PrefStore::open(&copy_of_sample(dir.path())).expect("open the sample");
    let version: i64 = rusqlite::Connection::open(store.path())
        .and_then(|c| c.query_row("PRAGMA user_version", [], |r| r.get(0)))
        .expect("user_version");
    assert_eq!(version, SCHEMA_VERSION);
    let ids = store.state_ids().expect("state ids");
    assert!(ids.len() >= 4, "the sample has {} states", ids.len());
    for id in ids {
        let s = store.state(id).expect("read a state").state;
        let argmaxes = s.candidates.iter().filter(|c| c.kind == CandidateKind::Argmax).count();
        assert_eq!(argmaxes, 1, "state {id}: one argmax among the candidates");
        assert!(s.objects_in_scene >= 1 && s.objects_in_scene <= 10, "state {id}: {} objects", s.objects_in_scene);
        let mut pictures = vec![Picture::HeightmapColor, Picture::HeightmapDepth];
        for i in 0..CANDIDATES {
            pictures.extend([Picture::Before(i), Picture::After(i), Picture::Front(i)]);
        }
        for p in pictures {
            let path = store.picture_path(id, p).expect("picture path").expect("a candidate in range");
            let bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            assert!(bytes.starts_with(b"\x89PNG\r\n\x1a\n"), "{} is not a PNG", path.display());
        }
    }
}

#[test]
fn the_oracle_still_labels_the_collected_states_as_it_did() {
    let dir = tempfile::tempdir().expect("tempdir");
    let store = PrefStore::open(&copy_of_sample(dir.path())).expect("open the sample");
    let oracle_labels: Vec<_> = store
        .labels()
        .expect("labels")
        .into_iter()
        .filter(|l| l.labeler_kind == LabelerKind::Oracle && l.labeler.as_str() == "oracle")
        .collect();
    assert_eq!(oracle_labels.len(), store.state_ids().expect("ids").len(), "every sampled state has an oracle label");
    for stored in oracle_labels {
        let state = store.state(stored.state).expect("state").state;
        let now = label(&state.candidates, &OracleConfig::default());
        assert_eq!(now.verdict, stored.verdict, "state {}: the oracle changed its verdict", stored.state);
        if let Verdict::Ranked(_) = now.verdict {
            assert_eq!(Some(now.deciding_rule), stored.deciding_rule, "state {}: deciding rule", stored.state);
        }
    }
}

#[test]
fn the_export_of_the_sample_has_every_strict_pair_twice() {
    let dir = tempfile::tempdir().expect("tempdir");
    let store = PrefStore::open(&copy_of_sample(dir.path())).expect("open the sample");
    let m =
        export(&store, &dir.path().join("pairs"), &ExportOptions { seed: 1, labelers: Vec::new() }).expect("export");
    let strict: u64 = store
        .labels()
        .expect("labels")
        .iter()
        .filter_map(|l| match l.verdict {
            Verdict::Ranked(r) => Some(r),
            Verdict::Skip => None,
        })
        .map(|r| {
            let ranks = r.ranks();
            let mut n = 0u64;
            for a in 0..CANDIDATES {
                for b in a + 1..CANDIDATES {
                    n += u64::from(ranks[a] != ranks[b]);
                }
            }
            n
        })
        .sum();
    assert!(strict > 0);
    assert_eq!(m.pairs_unflipped, strict);
    assert_eq!(m.pairs_total, 2 * strict);
    assert_eq!(m.train.pairs + m.val.pairs, m.pairs_total);
}

#[test]
fn a_sample_of_the_sample_is_self_contained_and_refuses_to_overwrite() {
    let dir = tempfile::tempdir().expect("tempdir");
    let store = PrefStore::open(&copy_of_sample(dir.path())).expect("open the sample");
    let ids = store.state_ids().expect("ids");
    let keep = spread(&ids, 2);
    let out = dir.path().join("small/two.sqlite");
    let summary = write_sample(&store, &keep, &out).expect("write a sample");
    assert_eq!(summary.states, keep);
    assert_eq!(summary.picture_files, 2 * PICTURES_PER_STATE);

    let small = PrefStore::open(&out).expect("open the small sample");
    assert_eq!(small.state_ids().expect("ids"), keep);
    assert!(small.labels().expect("labels").iter().all(|l| keep.contains(&l.state)));
    assert_eq!(summary.labels, small.labels().expect("labels").len() as u64);
    for &id in &keep {
        assert_eq!(small.state(id).expect("state").state, store.state(id).expect("state").state);
        let p = small.picture_path(id, Picture::Front(3)).expect("path").expect("in range");
        assert!(p.starts_with(small.pictures_root()), "{} outside the small sample", p.display());
        assert!(p.is_file(), "{}", p.display());
    }

    assert!(write_sample(&store, &keep, &out).is_err(), "overwrote an existing sample");
    let missing = write_sample(&store, &[StateId(i64::MAX)], &dir.path().join("none.sqlite"));
    assert!(missing.is_err(), "a sample of a state that does not exist");
    assert!(!dir.path().join("none.sqlite").exists(), "a failed sample left a file");
}
