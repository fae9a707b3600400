//! CI's miniature of the whole HPSG chain in the twin, through the binary: collect a few
//! states with the shipped policy → oracle → export → reward model from the pre-trained
//! checkpoint → WSR fine-tuning in the MuJoCo cell → export → evaluation through the
//! controller (`hpsg sim`); and `table1` with a tiny budget: a row trained, evaluated in
//! chunks, reused by the next call, the other rows listed as missing.

use std::path::{Path, PathBuf};
use std::process::Command;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn train_cmd(args: &[&str]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_hpsg-train"));
    c.current_dir(repo()).args(args);
    c
}

fn run(mut c: Command) -> String {
    let out = c.output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(out.status.success(), "{c:?}: {text}\n{}", String::from_utf8_lossy(&out.stderr));
    text
}

const PRETRAINED: &str = "docs/training/binary-20k-session5/checkpoints/step-00019000";

#[test]
fn collect_label_export_reward_model_finetune_and_evaluate_in_the_twin() {
    let dir = tempfile::tempdir().unwrap();
    let p = |name: &str| dir.path().join(name).to_string_lossy().into_owned();
    run(train_cmd(&[
        "collect",
        "--model",
        "models/shipped/hpsg-binary-blocks10.onnx",
        "--seed",
        "5",
        "--states",
        "3",
        "--db",
        &p("prefs.sqlite"),
    ]));
    run(train_cmd(&["label-oracle", "--db", &p("prefs.sqlite")]));
    run(train_cmd(&["prefs", "export", "--db", &p("prefs.sqlite"), "--out", &p("pairs")]));

    let text =
        run(train_cmd(&["reward", "--pairs", &p("pairs"), "--init", PRETRAINED, "--out", &p("rm"), "--epochs", "1"]));
    assert!(text.contains("validation pairwise accuracy"), "{text}");
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("rm/report.json")).unwrap()).unwrap();
    assert_eq!(report["epochs"].as_array().unwrap().len(), 1);
    assert!(report["ort_val"]["accuracy"].as_f64().is_some());
    assert!(dir.path().join("rm/curves.png").is_file());
    // A second run into the same folder is refused without --resume, and --resume of a
    // finished run changes nothing but re-exports.
    let again =
        train_cmd(&["reward", "--pairs", &p("pairs"), "--init", PRETRAINED, "--out", &p("rm"), "--epochs", "1"])
            .output()
            .unwrap();
    assert!(!again.status.success());
    assert!(String::from_utf8_lossy(&again.stderr).contains("--resume"));

    run(train_cmd(&[
        "finetune",
        "--reward",
        "wsr",
        "--rm",
        &p("rm/reward-model.onnx"),
        "--init",
        PRETRAINED,
        "--steps",
        "2",
        "--checkpoint-every",
        "2",
        "--out",
        &p("wsr"),
    ]));
    let metrics = std::fs::read_to_string(dir.path().join("wsr/metrics.jsonl")).unwrap();
    let lines: Vec<serde_json::Value> = metrics.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(lines.len(), 2);
    for m in &lines {
        let score = m["rm_score"].as_f64().expect("scored by the reward model");
        let reward = m["reward"].as_f64().unwrap();
        assert_eq!(reward, if m["success"].as_bool().unwrap() { score } else { 0.0 }, "{m}");
    }
    run(train_cmd(&["export", &p("wsr/checkpoints/step-00000002"), "--out", &p("wsr.onnx")]));
    let text =
        run(train_cmd(&["eval", "--model", &p("wsr.onnx"), "--episodes", "1", "--seed", "1000", "--out", &p("eval")]));
    assert!(text.contains("this model"), "{text}");
    let eval: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("eval/eval.json")).unwrap()).unwrap();
    assert_eq!(eval["episodes"].as_u64(), Some(1));
    assert!(eval["attempts"].as_u64().unwrap() >= 1);
}

#[test]
fn table1_trains_evaluates_and_reuses_a_row() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("table1").to_string_lossy().into_owned();
    let args = [
        "table1",
        "--init",
        PRETRAINED,
        "--rm",
        "models/shipped/hpsg-reward-blocks10.onnx",
        "--steps",
        "2",
        "--checkpoint-every",
        "2",
        "--episodes",
        "1",
        "--out",
        &out,
        "--row",
        "wsr",
    ];
    let text = run(train_cmd(&args));
    assert!(text.contains("| WSR |"), "{text}");
    assert!(text.contains("Not finished yet: Binary, Binary + Collision, Binary + Push, Distance, RM-only"), "{text}");
    let row = dir.path().join("table1/wsr");
    assert!(row.join("model.onnx").is_file() && row.join("eval/chunks/seeds-1000-1000/eval.json").is_file());
    for f in ["table1.md", "table1.html", "table1.json", "curves.png"] {
        assert!(dir.path().join("table1").join(f).is_file(), "{f}");
    }
    let table: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("table1/table1.json")).unwrap()).unwrap();
    assert_eq!(table["rows"][0]["reward"], "wsr");
    assert_eq!(table["rows"][0]["eval"]["episodes"], 1);
    // The replay ring is not needed once a row is trained: a row restored from its
    // committed files is reused as it is.
    std::fs::remove_file(row.join("train/replay.ring")).unwrap();
    let before = std::fs::metadata(row.join("eval/eval.json")).unwrap().modified().unwrap();
    run(train_cmd(&args));
    assert_eq!(
        std::fs::metadata(row.join("eval/eval.json")).unwrap().modified().unwrap(),
        before,
        "the finished row was reused"
    );
    // Another plan in the same folder is refused.
    let mut other = args.to_vec();
    other[6] = "3";
    let refused = train_cmd(&other).output().unwrap();
    assert!(!refused.status.success() && String::from_utf8_lossy(&refused.stderr).contains("another plan"));
}
