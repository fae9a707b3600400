//! `hpsg-train eval --executor ray`: the chunks of an evaluation as shards of `hpsg-ray eval`
//! on a 2-node cluster started for it on this machine (`python -m hpsg_ray.local`), inside
//! a network namespace the test creates (`unshare --net`). Table I and Table II evaluate
//! through the same `eval_in_chunks`.
//!
//! The Ray run must give the same chunk records and the same merged evaluation as the
//! local run of the same chunks; a chunk removed afterwards is run again alone (`--only`)
//! and the evaluation is the same again.

use hpsg_e2e::{ChildGuard, ray_python, read_json, repo_root, workspace_bin};
use std::path::Path;
use std::process::Command;
use std::time::Duration;

const HANG_GUARD: Duration = Duration::from_secs(900);

fn eval_args(c: &mut Command, out: &Path) {
    c.args(["eval", "--scenario", "blocks10", "--episodes", "4", "--seed", "21", "--max-attempts", "3"]);
    c.args(["--chunk", "2", "--model"]).arg(repo_root().join("models/shipped/hpsg-binary-blocks10.onnx"));
    c.arg("--hpsg").arg(workspace_bin("hpsg")).arg("--out").arg(out);
}

fn on_ray(out: &Path) -> ChildGuard {
    let mut c = Command::new("unshare");
    c.args(["--net", "--"]).arg(ray_python()).args([
        "-m",
        "hpsg_ray.local",
        "--nodes",
        "2",
        "--cpus-per-node",
        "2",
        "--",
    ]);
    c.arg(workspace_bin("hpsg-train"));
    eval_args(&mut c, out);
    c.args(["--executor", "ray", "--address", "{address}", "--hpsg-ray"]);
    c.arg(ray_python().with_file_name("hpsg-ray"));
    c.env("PYTHONPATH", repo_root().join("tools/ray")).env("RAY_USAGE_STATS_ENABLED", "0");
    ChildGuard::spawn(&mut c)
}

/// An evaluation's numbers, without where and how long it ran.
fn numbers(e: &serde_json::Value) -> serde_json::Value {
    let mut e = e.clone();
    for k in ["wall_s", "command", "report", "model_sha256"] {
        e.as_object_mut().unwrap().remove(k);
    }
    e
}

fn wait_ok(child: ChildGuard, what: &str) {
    let out = child.wait_output(HANG_GUARD);
    assert!(
        out.status.success(),
        "{what}: {}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn an_evaluation_on_ray_equals_the_local_one_chunk_for_chunk_and_resumes_a_missing_chunk() {
    let dir = tempfile::tempdir().unwrap();
    let (local_out, ray_out) = (dir.path().join("local"), dir.path().join("ray"));
    let mut local = Command::new(workspace_bin("hpsg-train"));
    eval_args(&mut local, &local_out);
    let local = ChildGuard::spawn(&mut local);
    let ray = on_ray(&ray_out);
    wait_ok(local, "local evaluation");
    wait_ok(ray, "evaluation on Ray");

    let want = numbers(&read_json(&local_out.join("eval.json")));
    assert_eq!(numbers(&read_json(&ray_out.join("eval.json"))), want, "the same evaluation");
    for chunk in ["seeds-21-22", "seeds-23-24"] {
        let path = |out: &Path| out.join("chunks").join(chunk).join("eval.json");
        assert_eq!(numbers(&read_json(&path(&ray_out))), numbers(&read_json(&path(&local_out))), "{chunk}");
        let shard = read_json(&ray_out.join("chunks").join(chunk).join("controller/shard.json"));
        assert_eq!(shard["tries"], 1, "{chunk}: {shard}");
    }
    let plan = read_json(&ray_out.join("ray/ray.json"));
    assert_eq!(plan["shards"], 2, "{plan}");

    // A chunk gone (e.g. deleted as suspect): only it runs again.
    std::fs::remove_dir_all(ray_out.join("chunks/seeds-23-24")).unwrap();
    std::fs::remove_dir_all(ray_out.join("ray")).unwrap();
    wait_ok(on_ray(&ray_out), "resumed evaluation on Ray");
    let plan = read_json(&ray_out.join("ray/ray.json"));
    assert_eq!(
        (plan["shards"].as_u64(), plan["only"].clone()),
        (Some(1), serde_json::json!(["seeds-23-24"])),
        "{plan}"
    );
    assert_eq!(numbers(&read_json(&ray_out.join("eval.json"))), want, "the same evaluation again");
}
