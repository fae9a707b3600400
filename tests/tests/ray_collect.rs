//! `hpsg-ray collect` against a 2-node `ray.cluster_utils.Cluster` on this machine, inside a
//! network namespace the test creates (`unshare --net`).
//!
//! The cluster half is `tools/ray/tests/collect_check.py`: it collects episodes 0..4 as 4
//! shards of one episode while it SIGKILLs one shard's `hpsg-train collect` once that has
//! started its database, then runs the same command again. This test runs one local
//! `hpsg-train collect` of the same episodes at the same time and checks that the merged
//! database holds the same states with the same pictures (under their own state ids),
//! that the killed shard took a second try and says why, and that the second run reused
//! every shard and added nothing.

use hpsg_e2e::{ChildGuard, ray_python, read_json, repo_root, workspace_bin};
use hpsg_prefs::PrefStore;
use std::path::Path;
use std::process::Command;
use std::time::Duration;

const HANG_GUARD: Duration = Duration::from_secs(900);
const EPISODES: u32 = 4;
const KILLED: u32 = 2;

/// A state by key (episode, step): its seed, its candidates, and its pictures (name, bytes).
type KeyedState = ((u32, u32), u64, String, Vec<(String, Vec<u8>)>);

/// Every state of the database at `db`, by key.
fn states(db: &Path) -> Vec<KeyedState> {
    let store = PrefStore::open(db).unwrap();
    let mut out: Vec<_> = store
        .state_ids()
        .unwrap()
        .into_iter()
        .map(|id| {
            let s = store.state(id).unwrap().state;
            let dir = store.state_picture_dir(id).unwrap();
            let mut pictures: Vec<_> = std::fs::read_dir(&dir)
                .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
                .map(|e| {
                    let p = e.unwrap().path();
                    (p.file_name().unwrap().to_string_lossy().into_owned(), std::fs::read(&p).unwrap())
                })
                .collect();
            pictures.sort();
            ((s.episode, s.step), s.episode_seed, format!("{:?}", s.candidates), pictures)
        })
        .collect();
    out.sort_by_key(|s| s.0);
    out
}

#[test]
fn a_collection_in_shards_on_a_two_node_cluster_merges_into_the_local_collection_even_when_one_is_killed() {
    let dir = tempfile::tempdir().unwrap();
    let model = repo_root().join("models/shipped/hpsg-binary-blocks10.onnx");
    let calibration = repo_root().join("calib/cells/sim.toml");
    let common = |c: &mut Command| {
        c.arg("--model").arg(&model).arg("--calibration").arg(&calibration);
        c.args(["--scenario", "blocks2", "--seed", "5"]);
    };
    let local_db = dir.path().join("local/prefs.sqlite");
    let mut local = Command::new(workspace_bin("hpsg-train"));
    local.arg("collect");
    common(&mut local);
    local.args(["--episodes", &EPISODES.to_string(), "--db"]).arg(&local_db);
    let local = ChildGuard::spawn(&mut local);

    let mut cluster = Command::new("unshare");
    cluster.args(["--net", "--"]).arg(ray_python()).arg(repo_root().join("tools/ray/tests/collect_check.py"));
    cluster.arg("--hpsg-train").arg(workspace_bin("hpsg-train"));
    common(&mut cluster);
    cluster.args(["--episodes", &EPISODES.to_string(), "--kill-episode", &KILLED.to_string(), "--out"]).arg(dir.path());
    cluster.env("PYTHONPATH", repo_root().join("tools/ray")).env("RAY_USAGE_STATS_ENABLED", "0");
    let cluster = ChildGuard::spawn(&mut cluster);

    let out = local.wait_output(HANG_GUARD);
    assert!(out.status.success(), "local collection: {}", String::from_utf8_lossy(&out.stderr));
    let out = cluster.wait_output(HANG_GUARD);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "collect check: {stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    let check = read_json(&dir.path().join("check.json"));
    assert_eq!(check["interfaces"], serde_json::json!(["lo"]), "the namespace has only loopback");
    assert_eq!(check["nodes"], 2, "{check}");
    assert_eq!(check["collect_rc"], 0, "{stdout}");
    assert_eq!(check["again_rc"], 0, "{stdout}");
    assert!(check["kill"]["killed_pid"].as_u64().is_some(), "a shard was killed mid-run: {check}");

    let merged = dir.path().join("collect/prefs.sqlite");
    let want = states(&local_db);
    assert!(want.len() as u32 >= EPISODES, "{} states", want.len());
    assert_eq!(states(&merged), want, "the same states and pictures, nothing lost or twice");

    let ray = read_json(&dir.path().join("collect/ray.json"));
    assert_eq!((ray["shards"].as_u64(), ray["reused"].as_u64()), (Some(4), Some(4)), "the second run reused all");
    for e in 0..EPISODES {
        let log = read_json(&dir.path().join(format!("collect/shards/episodes-{e}-{e}/shard.json")));
        if e == KILLED {
            assert_eq!(log["tries"], 2, "the killed shard took a second try: {log}");
            let why = log["failures"][0].as_str().unwrap();
            assert!(why.contains("killed by SIGKILL"), "{why}");
        } else {
            assert_eq!(log["tries"], 1, "episode {e}: {log}");
        }
    }
    // The second run merged every shard again and added nothing.
    let second = stdout.rsplit("node(s) run").next().unwrap();
    assert_eq!(second.matches(" 0 added,").count(), EPISODES as usize, "{second}");
}
