//! The preference store end to end: round trips, refusals, resume keys, the oracle over a
//! stored dataset, the export's pair counts and split, and `kill -9` during writes.

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};

use hpsg_calib::grasp::GraspAction;
use hpsg_hal::grasp::GraspCommand;
use hpsg_prefs::export::{ExportOptions, export, flip_action, read_pairs};
use hpsg_prefs::oracle::{OracleConfig, label};
use hpsg_prefs::pictures::Picture;
use hpsg_prefs::store::CollectionSpec;
use hpsg_prefs::*;

fn candidate(i: usize, success: bool, collision: bool) -> Candidate {
    Candidate {
        kind: if i == 0 { CandidateKind::Argmax } else { CandidateKind::Explore },
        action: GraspAction { rotation: i * 2, row: 30 + 20 * i, col: 40 + 10 * i },
        pose: GraspCommand { x: -0.6 + 0.01 * i as f64, y: 0.1, z: 0.02, yaw: 0.3 * i as f64 },
        q_value: 0.9 - 0.1 * i as f32,
        outcome: Outcome {
            success,
            descent_collision: collision,
            scene_changed: success || collision,
            touched: (success || collision).then(|| format!("obj{i}")),
            displacements: vec![
                Displacement {
                    object: format!("obj{i}"),
                    moved_m: 0.1,
                    rotated_rad: 0.2,
                    fate: if success { ObjectFate::Carried } else { ObjectFate::Stayed },
                },
                Displacement { object: "obj9".into(), moved_m: 0.0, rotated_rad: 0.0, fate: ObjectFate::Stayed },
            ],
        },
        geometry: GraspGeometry {
            target_object: (success || collision).then(|| format!("obj{i}")),
            surface_slope_rad: 0.05 * i as f64,
            axis_angle_rad: (i != 3).then_some(1.2),
            com_distance_m: Some(0.004 * i as f64),
        },
    }
}

fn state(collection: CollectionId, episode: u32, step: u32) -> NewState {
    NewState {
        collection,
        episode,
        step,
        episode_seed: 1000 + u64::from(episode),
        objects_in_scene: 10 - step,
        candidates: [
            candidate(0, true, false),
            candidate(1, false, true),
            candidate(2, false, false),
            candidate(3, true, false),
        ],
    }
}

fn spec(seed: u64) -> CollectionSpec {
    CollectionSpec { model: "m.onnx".into(), model_sha256: "ab".repeat(32), scenario: "blocks10".into(), seed }
}

/// Writes the two heightmap pictures the export copies.
fn write_heightmaps(store: &PrefStore, id: StateId) {
    for p in [Picture::HeightmapColor, Picture::HeightmapDepth] {
        let path = store.picture_path(id, p).unwrap().unwrap();
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(&path, format!("png of {id} {p:?}")).unwrap();
    }
}

#[test]
fn states_round_trip_with_candidates_and_displacements() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("prefs.sqlite");
    let mut store = PrefStore::create(&db).unwrap();
    let c = store.collection(&spec(1)).unwrap();
    assert_eq!(store.collection(&spec(1)).unwrap(), c, "same spec, same collection");
    assert_ne!(store.collection(&spec(2)).unwrap(), c);
    let s = state(c, 0, 0);
    let id = store.insert_state(&s).unwrap();
    let back = store.state(id).unwrap();
    assert_eq!(back.state, s);
    assert_eq!((back.state.episode_seed, back.state.objects_in_scene), (1000, 10));
    assert!(store.has_state(c, 0, 0).unwrap());
    assert!(!store.has_state(c, 0, 1).unwrap());
    // The same (collection, episode, step) twice is refused and leaves one state.
    assert!(store.insert_state(&s).is_err());
    assert_eq!(store.collection_states(c).unwrap(), 1);
    // Reopened: all there, WAL on, schema current.
    drop(store);
    let store = PrefStore::open(&db).unwrap();
    assert_eq!(store.state(id).unwrap(), back);
    assert!(matches!(store.state(StateId(99)), Err(PrefError::NoState(99))));
    let pic = store.picture_path(id, Picture::Front(3)).unwrap().unwrap();
    assert!(pic.starts_with(store.pictures_root()));
    assert!(pic.ends_with("c1/e00000-s000/c3-front.png"), "{}", pic.display());
    assert_eq!(store.picture_path(id, Picture::Front(4)).unwrap(), None);
}

#[test]
fn opening_refuses_missing_files_and_newer_schemas() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("prefs.sqlite");
    assert!(matches!(PrefStore::open(&db), Err(PrefError::Missing(_))));
    drop(PrefStore::create(&db).unwrap());
    {
        let conn = rusqlite_connection(&db);
        conn.pragma_update(None, "user_version", hpsg_prefs::schema::SCHEMA_VERSION + 1).unwrap();
    }
    let err = PrefStore::open(&db).err().expect("a newer schema is refused");
    assert!(matches!(err, PrefError::SchemaTooNew { .. }), "{err}");
}

fn rusqlite_connection(db: &std::path::Path) -> rusqlite::Connection {
    rusqlite::Connection::open(db).unwrap()
}

#[test]
fn labels_per_labeler_with_refusals() {
    let dir = tempfile::tempdir().unwrap();
    let mut store = PrefStore::create(&dir.path().join("p.sqlite")).unwrap();
    let c = store.collection(&spec(1)).unwrap();
    let a = store.insert_state(&state(c, 0, 0)).unwrap();
    let b = store.insert_state(&state(c, 0, 1)).unwrap();
    let ana = store.labeler(&LabelerName::parse("ana").unwrap(), LabelerKind::Human).unwrap();
    let bo = store.labeler(&LabelerName::parse("bo").unwrap(), LabelerKind::Human).unwrap();
    assert_eq!(store.labeler(&ana.name, LabelerKind::Human).unwrap(), ana);
    assert!(matches!(store.labeler(&ana.name, LabelerKind::Oracle), Err(PrefError::LabelerKindMismatch { .. })));

    assert_eq!(store.next_unlabelled(ana.id).unwrap(), Some(a));
    let ranking = Ranking::from_order([3, 0, 2, 1]).unwrap();
    let label = NewLabel {
        state: a,
        labeler: ana.id,
        verdict: Verdict::Ranked(ranking),
        deciding_rule: Some(Rule::Collision),
        duration_ms: 4200,
    };
    store.insert_label(&label).unwrap();
    assert!(matches!(store.insert_label(&label), Err(PrefError::AlreadyLabelled { .. })));
    assert!(matches!(
        store.insert_label(&NewLabel { state: StateId(77), ..label.clone() }),
        Err(PrefError::NoState(77))
    ));
    assert_eq!(store.next_unlabelled(ana.id).unwrap(), Some(b));
    assert_eq!(store.next_unlabelled(bo.id).unwrap(), Some(a), "labels are per labeler");
    store
        .insert_label(&NewLabel {
            state: b,
            labeler: ana.id,
            verdict: Verdict::Skip,
            deciding_rule: None,
            duration_ms: 1,
        })
        .unwrap();
    assert_eq!(store.next_unlabelled(ana.id).unwrap(), None);

    let labels = store.labels().unwrap();
    assert_eq!(labels.len(), 2);
    assert_eq!(labels[0].verdict, Verdict::Ranked(ranking));
    assert_eq!(labels[0].deciding_rule, Some(Rule::Collision));
    assert_eq!(labels[0].duration_ms, 4200);
    assert!(labels[0].created_at.ends_with('Z'), "{}", labels[0].created_at);
    assert_eq!(labels[1].verdict, Verdict::Skip);
    let p = store.progress().unwrap();
    assert_eq!((p.states, p.labelled), (2, 2));
    assert_eq!(p.per_labeler.iter().map(|(l, n)| (l.name.as_str(), *n)).collect::<Vec<_>>(), [("ana", 2), ("bo", 0)]);
}

#[test]
fn oracle_labels_export_to_c42_pairs_times_rankings_times_two() {
    let dir = tempfile::tempdir().unwrap();
    let mut store = PrefStore::create(&dir.path().join("p.sqlite")).unwrap();
    let c = store.collection(&spec(1)).unwrap();
    let oracle = store.labeler(&LabelerName::parse("oracle").unwrap(), LabelerKind::Oracle).unwrap();
    let mut strict = 0;
    for step in 0..20 {
        let id = store.insert_state(&state(c, step / 5, step % 5)).unwrap();
        write_heightmaps(&store, id);
        let s = store.state(id).unwrap();
        let l = label(&s.state.candidates, &OracleConfig::default());
        if let Verdict::Ranked(r) = l.verdict {
            strict += r.strict_pairs().count();
        }
        store
            .insert_label(&NewLabel {
                state: id,
                labeler: oracle.id,
                verdict: l.verdict,
                deciding_rule: Some(l.deciding_rule),
                duration_ms: 0,
            })
            .unwrap();
    }
    // These candidates rank strictly: empty (2) < collision (1) < ... -> all 6 pairs each.
    assert_eq!(strict, 6 * 20);
    let out = dir.path().join("pairs");
    let m = export(&store, &out, &ExportOptions { seed: 5, labelers: vec![] }).unwrap();
    assert_eq!(m.rankings, 20);
    assert_eq!(m.pairs_unflipped, 6 * 20);
    assert_eq!(m.pairs_total, 6 * 20 * 2);
    assert_eq!(m.train.pairs + m.val.pairs, m.pairs_total);
    assert_eq!((m.train.states, m.val.states), (18, 2));
    let train = read_pairs(&out.join("train.jsonl")).unwrap();
    let val = read_pairs(&out.join("val.jsonl")).unwrap();
    assert_eq!(train.len() as u64 + val.len() as u64, m.pairs_total);
    let train_states: std::collections::BTreeSet<_> = train.iter().map(|p| p.state).collect();
    assert!(val.iter().all(|p| !train_states.contains(&p.state)), "a state on both sides of the split");
    // Every pair has its mirror image.
    for p in &train {
        let mirrored = |q: &&hpsg_prefs::export::PairRecord| {
            q.state == p.state
                && q.flipped != p.flipped
                && q.winner == flip_action(p.winner)
                && q.loser == flip_action(p.loser)
        };
        assert_eq!(train.iter().filter(mirrored).count(), 1, "{p:?}");
    }
    assert!(out.join(format!("states/{}-height.png", train[0].state.0)).is_file());
    // Same data, same hash; a second export into the same folder is refused.
    let again = export(&store, &dir.path().join("pairs2"), &ExportOptions { seed: 5, labelers: vec![] }).unwrap();
    assert_eq!(again.sha256, m.sha256);
    assert!(export(&store, &out, &ExportOptions { seed: 5, labelers: vec![] }).is_err());
}

/// The child of [`kill_9_loses_no_committed_state_or_label`]: writes states and labels
/// in a loop and prints each id after its commit.
#[test]
fn kill_child() {
    let Ok(db) = std::env::var("HPSG_PREFS_KILL_CHILD_DB") else { return };
    let mut store = PrefStore::create(std::path::Path::new(&db)).unwrap();
    let c = store.collection(&spec(9)).unwrap();
    let who = store.labeler(&LabelerName::parse("killed").unwrap(), LabelerKind::Human).unwrap();
    for step in 0.. {
        let id = store.insert_state(&state(c, step / 10, step % 10)).unwrap();
        let l = NewLabel {
            state: id,
            labeler: who.id,
            verdict: Verdict::Ranked(Ranking::from_order([0, 1, 2, 3]).unwrap()),
            deciding_rule: Some(Rule::Success),
            duration_ms: u64::from(step),
        };
        let label_id = store.insert_label(&l).unwrap();
        println!("committed {} {label_id}", id.0);
    }
}

#[test]
fn kill_9_loses_no_committed_state_or_label() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("killed.sqlite");
    let mut child = Command::new(std::env::current_exe().unwrap())
        .args(["--exact", "kill_child", "--nocapture", "--test-threads", "1"])
        .env("HPSG_PREFS_KILL_CHILD_DB", &db)
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut committed = Vec::new();
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    while committed.len() < 40 {
        let line = lines.next().expect("the child ended early").unwrap();
        if let Some(rest) = line.strip_prefix("committed ") {
            let mut it = rest.split(' ').map(|v| v.parse::<i64>().unwrap());
            committed.push((it.next().unwrap(), it.next().unwrap()));
        }
    }
    // SIGKILL (std's kill on Unix), mid-write: the child never stops between commits.
    child.kill().unwrap();
    child.wait().unwrap();
    let store = PrefStore::open(&db).unwrap();
    let labels = store.labels().unwrap();
    for (state, label) in &committed {
        let s = store.state(StateId(*state)).expect("a committed state is there");
        assert_eq!(s.state.candidates.len(), 4);
        assert_eq!(s.state.candidates[1].outcome.displacements.len(), 2);
        assert!(labels.iter().any(|l| l.id == *label && l.state.0 == *state), "label {label} lost");
    }
    // Nothing half-written: every state has all its candidates (state() checks it).
    for id in store.state_ids().unwrap() {
        store.state(id).unwrap();
    }
    let conn = rusqlite_connection(&db);
    let check: String = conn.query_row("PRAGMA integrity_check", [], |r| r.get(0)).unwrap();
    assert_eq!(check, "ok");
}
