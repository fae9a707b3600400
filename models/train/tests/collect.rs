//! The preference pipeline in the twin, end to end through the binary: `collect` a few
//! states with the shipped policy, `kill -9` a second collection mid-run and resume it to
//! the same rows, `label-oracle`, and `prefs export` with C(4,2) x rankings x 2 pairs; and
//! a collection as two shards of episodes, merged by `prefs merge`, equal to one run.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use hpsg_prefs::export::read_pairs;
use hpsg_prefs::pictures::Picture;
use hpsg_prefs::{PrefStore, Verdict};

const STATES: u64 = 3;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn collect_cmd(db: &Path, states: u64) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_hpsg-train"));
    c.current_dir(repo()).args(["collect", "--model", "models/shipped/hpsg-binary-blocks10.onnx", "--seed", "3"]);
    c.args(["--states", &states.to_string(), "--db"]).arg(db);
    c
}

fn run(mut c: Command) -> String {
    let out = c.output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(out.status.success(), "{c:?}: {text}\n{}", String::from_utf8_lossy(&out.stderr));
    text
}

/// The rows that must not depend on how the run was interrupted.
fn rows(db: &Path) -> Vec<(u32, u32, u64, String)> {
    let store = PrefStore::open(db).unwrap();
    store
        .state_ids()
        .unwrap()
        .into_iter()
        .map(|id| {
            let s = store.state(id).unwrap().state;
            (s.episode, s.step, s.episode_seed, format!("{:?}", s.candidates))
        })
        .collect()
}

fn committed(db: &Path) -> u64 {
    PrefStore::open(db).ok().and_then(|s| s.progress().ok()).map_or(0, |p| p.states)
}

#[test]
fn collect_resume_after_kill_label_and_export() {
    let dir = tempfile::tempdir().unwrap();
    let whole = dir.path().join("whole.sqlite");
    let text = run(collect_cmd(&whole, STATES));
    assert!(text.contains(&format!("{STATES} states ({STATES} new")), "{text}");

    let store = PrefStore::open(&whole).unwrap();
    let ids = store.state_ids().unwrap();
    assert_eq!(ids.len() as u64, STATES);
    for &id in &ids {
        let s = store.state(id).unwrap().state;
        assert_eq!(s.candidates[0].kind, hpsg_prefs::CandidateKind::Argmax);
        assert!(s.candidates[0].q_value >= s.candidates[1].q_value, "the argmax has the highest Q");
        let actions: Vec<_> = s.candidates.iter().map(|c| c.action).collect();
        for i in 0..4 {
            for j in (i + 1)..4 {
                assert_ne!(actions[i], actions[j], "candidates are distinct");
            }
        }
        // Every object in the scene has a displacement row in every candidate.
        for c in &s.candidates {
            assert_eq!(c.outcome.displacements.len() as u32, s.objects_in_scene);
            assert!(c.geometry.surface_slope_rad >= 0.0 && c.geometry.surface_slope_rad <= std::f64::consts::FRAC_PI_2);
        }
        for p in
            [Picture::HeightmapColor, Picture::HeightmapDepth, Picture::Before(2), Picture::After(3), Picture::Front(0)]
        {
            let path = store.picture_path(id, p).unwrap().unwrap();
            let bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            assert_eq!(&bytes[1..4], b"PNG", "{}", path.display());
        }
    }
    drop(store);

    // kill -9 after the first committed state, then resume to the same rows.
    let killed = dir.path().join("killed.sqlite");
    let mut child = collect_cmd(&killed, STATES).spawn().unwrap();
    let t0 = Instant::now();
    while committed(&killed) < 1 {
        assert!(t0.elapsed() < Duration::from_secs(300), "no state committed in 5 min");
        assert!(child.try_wait().unwrap().is_none(), "the collection ended before it was killed");
        std::thread::sleep(Duration::from_millis(50));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    let kept = committed(&killed);
    assert!(kept >= 1);
    let text = run(collect_cmd(&killed, STATES));
    assert!(text.contains(&format!("{} new", STATES - kept)), "{text}");
    assert_eq!(rows(&killed), rows(&whole), "a resumed collection gives the same states");

    // The oracle labels all; the export has C(4,2) pairs per strict ranking, doubled.
    let text = run({
        let mut c = Command::new(env!("CARGO_BIN_EXE_hpsg-train"));
        c.args(["label-oracle", "--db"]).arg(&whole);
        c
    });
    assert!(text.contains(&format!("oracle: {STATES} states labelled")), "{text}");
    let store = PrefStore::open(&whole).unwrap();
    let labels = store.labels().unwrap();
    assert_eq!(labels.len() as u64, STATES);
    let strict_pairs: u64 = labels
        .iter()
        .map(|l| match l.verdict {
            Verdict::Ranked(r) => r.strict_pairs().count() as u64,
            Verdict::Skip => 0,
        })
        .sum();
    let out = dir.path().join("pairs");
    run({
        let mut c = Command::new(env!("CARGO_BIN_EXE_hpsg-train"));
        c.args(["prefs", "export", "--db"]).arg(&whole).arg("--out").arg(&out);
        c
    });
    let manifest: hpsg_prefs::export::Manifest =
        serde_json::from_slice(&std::fs::read(out.join("manifest.json")).unwrap()).unwrap();
    assert_eq!(manifest.pairs_total, 2 * strict_pairs);
    let n = read_pairs(&out.join("train.jsonl")).unwrap().len() + read_pairs(&out.join("val.jsonl")).unwrap().len();
    assert_eq!(n as u64, manifest.pairs_total);
    // Strict rankings (no ties) give exactly C(4,2) = 6 pairs each.
    let strict_rankings =
        labels.iter().filter(|l| matches!(l.verdict, Verdict::Ranked(r) if r.strict_pairs().count() == 6)).count()
            as u64;
    assert!(manifest.pairs_total >= strict_rankings * 6 * 2);
}

fn shard_cmd(db: &Path, first: u32, episodes: u32) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_hpsg-train"));
    c.current_dir(repo()).args(["collect", "--model", "models/shipped/hpsg-binary-blocks10.onnx", "--seed", "5"]);
    c.args(["--scenario", "blocks2", "--first-episode", &first.to_string(), "--episodes", &episodes.to_string()]);
    c.arg("--db").arg(db);
    c
}

/// A state's rows (see [`rows`]) and its pictures' bytes: what a merge must reproduce.
type StateWithPictures = ((u32, u32, u64, String), Vec<Vec<u8>>);

fn rows_and_pictures(db: &Path) -> Vec<StateWithPictures> {
    let store = PrefStore::open(db).unwrap();
    let pictures = store
        .state_ids()
        .unwrap()
        .into_iter()
        .map(|id| {
            let dir = store.state_picture_dir(id).unwrap();
            let mut files: Vec<_> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().path()).collect();
            files.sort();
            files.iter().map(|f| std::fs::read(f).unwrap()).collect()
        })
        .collect::<Vec<_>>();
    rows(db).into_iter().zip(pictures).collect()
}

#[test]
fn shards_of_episodes_merged_equal_one_collection_of_those_episodes() {
    let dir = tempfile::tempdir().unwrap();
    let whole = dir.path().join("whole.sqlite");
    let text = run(shard_cmd(&whole, 0, 3));
    assert!(text.contains("over 3 episodes"), "{text}");
    // Two shards, merged in the other order (the merged state ids are not the whole's).
    let (a, b) = (dir.path().join("a/prefs.sqlite"), dir.path().join("b/prefs.sqlite"));
    run(shard_cmd(&a, 0, 1));
    run(shard_cmd(&b, 1, 2));
    let merged = dir.path().join("merged.sqlite");
    let text = run({
        let mut c = Command::new(env!("CARGO_BIN_EXE_hpsg-train"));
        c.args(["prefs", "merge", "--into"]).arg(&merged).arg(&b).arg(&a);
        c
    });
    assert!(text.contains("0 already there"), "{text}");
    let mut got = rows_and_pictures(&merged);
    got.sort_by_key(|(r, _)| (r.0, r.1));
    let want = rows_and_pictures(&whole);
    assert!(want.len() >= 3, "{} states", want.len());
    assert_eq!(got, want, "the same states and pictures, nothing lost or twice");
    // A shard merged again adds nothing.
    let text = run({
        let mut c = Command::new(env!("CARGO_BIN_EXE_hpsg-train"));
        c.args(["prefs", "merge", "--into"]).arg(&merged).arg(&a);
        c
    });
    assert!(text.contains(" 0 added"), "{text}");
    assert_eq!(PrefStore::open(&merged).unwrap().state_ids().unwrap().len(), want.len());
}
