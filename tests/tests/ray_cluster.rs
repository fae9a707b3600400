//! The Ray driver (`tools/ray/`) against a 2-node `ray.cluster_utils.Cluster` on this
//! machine, inside a network namespace the test creates (`unshare --net`: only loopback
//! exists there, so nothing Ray or the twin opens listens beyond it).
//!
//! The cluster half is `tools/ray/tests/cluster_check.py`: it runs the driver over seeds
//! 21..24 as 4 shards of one episode, then again while it SIGKILLs one shard's `hpsg sim`
//! mid-run, then refuses a third node whose `hpsg --version` differs. This test runs the
//! same seeds as one `hpsg sim` process at the same time, and checks that both merged
//! reports equal it: the same attempts with the same outcomes, the same metrics.

use hpsg_e2e::{ChildGuard, attempt_outcomes, hpsg, ray_python, read_json, repo_root, workspace_bin};
use std::process::Command;
use std::time::Duration;

const HANG_GUARD: Duration = Duration::from_secs(900);
const SIM_ARGS: [&str; 3] = ["--max-attempts", "3", "--no-pictures"];

/// Episode records without their index and wall-clock facts.
fn episodes(r: &serde_json::Value) -> Vec<serde_json::Value> {
    r["episodes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| {
            let mut e = e.clone();
            e.as_object_mut().unwrap().remove("episode");
            e
        })
        .collect()
}

#[test]
fn shards_on_a_two_node_ray_cluster_merge_into_the_single_runs_report_even_when_one_is_killed() {
    let dir = tempfile::tempdir().unwrap();
    let model = repo_root().join("models/shipped/hpsg-binary-blocks10.onnx");
    let single_dir = dir.path().join("single");
    let single = ChildGuard::spawn(
        hpsg()
            .arg("sim")
            .args(["--episodes", "4", "--seed", "21", "--model"])
            .arg(&model)
            .args(SIM_ARGS)
            .arg("--out")
            .arg(&single_dir),
    );
    let cluster = ChildGuard::spawn(
        Command::new("unshare")
            .args(["--net", "--"])
            .arg(ray_python())
            .arg(repo_root().join("tools/ray/tests/cluster_check.py"))
            .arg("--hpsg")
            .arg(workspace_bin("hpsg"))
            .arg("--model")
            .arg(&model)
            .arg("--out")
            .arg(dir.path())
            .args(["--episodes", "4", "--seed", "21", "--kill-seed", "23", "--"])
            .args(SIM_ARGS)
            .env("PYTHONPATH", repo_root().join("tools/ray"))
            .env("RAY_USAGE_STATS_ENABLED", "0"),
    );
    let out = single.wait_output(HANG_GUARD);
    assert!(out.status.success(), "single run: {}", String::from_utf8_lossy(&out.stderr));
    let out = cluster.wait_output(HANG_GUARD);
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "cluster check: {log}");
    let check = read_json(&dir.path().join("check.json"));
    assert_eq!(check["interfaces"], serde_json::json!(["lo"]), "the namespace has only loopback");
    assert_eq!(check["nodes"], 2, "{check}");
    assert_eq!(check["split_rc"], 0, "{log}");
    assert_eq!(check["killed_rc"], 0, "{log}");
    assert!(check["kill"]["killed_pid"].as_u64().is_some(), "a shard was killed mid-run: {check}");

    let single = read_json(&single_dir.join("report.json"));
    for run in ["split", "killed"] {
        let merged = read_json(&dir.path().join(run).join("report.json"));
        assert_eq!(merged["summary"], single["summary"], "{run}: the same metrics");
        assert_eq!(attempt_outcomes(&merged), attempt_outcomes(&single), "{run}: the same attempts and outcomes");
        assert_eq!(episodes(&merged), episodes(&single), "{run}: the same episodes");
        let shards = merged["merge"]["shards"].as_array().unwrap();
        assert_eq!(shards.len(), 4, "{run}");
        let seeds: Vec<_> = shards.iter().map(|s| s["seeds"].clone()).collect();
        assert_eq!(seeds, (21..=24).map(|s| serde_json::json!([s])).collect::<Vec<_>>(), "{run}");
        let tries: Vec<u64> = shards.iter().map(|s| s["tries"].as_u64().unwrap()).collect();
        if run == "split" {
            assert_eq!(tries, [1, 1, 1, 1]);
        } else {
            assert_eq!(tries, [1, 1, 2, 1], "the killed shard (seed 23) took a second try");
            let why = shards[2]["failures"][0].as_str().unwrap();
            assert!(why.contains("killed by SIGKILL"), "{why}");
            let html = std::fs::read_to_string(dir.path().join(run).join("report.html")).unwrap();
            assert!(html.contains("1 retried tries"), "the HTML states the retry");
        }
    }
    assert_eq!(check["refused_rc"], 2, "{check}");
    let refused = check["refused_message"].as_str().unwrap();
    assert!(refused.contains("1 of 3 nodes differ") && refused.contains("hpsg 0.0.0 (other)"), "{refused}");
    assert!(!dir.path().join("refused/report.json").exists(), "nothing ran on a refused cluster");
}
