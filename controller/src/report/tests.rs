//! Tests of the run report: metrics, the summary line, JSON and HTML.

use super::*;
use crate::cell::AttemptTruth;
use crate::telemetry::Stage;
use hpsg_hal::devices::GraspCommand;

fn attempt(episode: u32, attempt: u32) -> AttemptRecord {
    AttemptRecord {
        episode,
        attempt,
        frame_sequence: Some(u64::from(episode * 100 + attempt)),
        action: Some([2.0, 100.0, 120.0, 0.8]),
        selection: Some(crate::cell::GraspSelection::Greedy),
        command: Some(GraspCommand { x: 0.5, y: -0.1, z: 0.02, yaw: std::f64::consts::FRAC_PI_4 }),
        plan: None,
        refused_candidates: 0,
        stage_ms: Some([1.0, 0.1, 2.0, 1.5, 9.0, 2.5, 0.3, 0.05, 17.0 + f64::from(attempt)]),
        report: None,
        device_success: false,
        truth: None,
        fault: None,
        fault_message: None,
        fault_device: None,
        fault_phase: None,
        wall_s: 4.2,
        picture: None,
    }
}

fn truth(success: bool, collision: bool, remaining: usize) -> Option<AttemptTruth> {
    Some(AttemptTruth { success, collision, scene_changed: success, objects_remaining: remaining, objects_lost: 0 })
}

fn unplannable(episode: u32, attempt: u32) -> AttemptRecord {
    AttemptRecord {
        action: None,
        selection: None,
        command: None,
        stage_ms: None,
        fault: Some(CellFault::Unplannable),
        fault_message: Some("IK failed".into()),
        ..self::attempt(episode, attempt)
    }
}

fn episode(episode: u32, end: EpisodeEnd, attempts: u32) -> EpisodeRecord {
    EpisodeRecord {
        episode,
        seed: u64::from(episode) * 7,
        objects_at_start: Some(2),
        end,
        attempts,
        successes: 0,
        collisions: 0,
        objects_lost: 0,
        stop_fault: None,
    }
}

/// Two episodes on the twin. Episode 1 clears its 2 objects in 3 attempts; episode 2
/// hits the attempt limit (2 attempts: one unplannable, one failure). A `no_action`
/// record is left in to check it is not counted.
fn sim_run() -> (Vec<EpisodeRecord>, Vec<AttemptRecord>) {
    let a = vec![
        // truth success, device agrees
        AttemptRecord { device_success: true, truth: truth(true, false, 1), ..attempt(1, 1) },
        // truth failure with a collision, the device believes it succeeded (false positive)
        AttemptRecord { device_success: true, truth: truth(false, true, 1), ..attempt(1, 2) },
        // truth success, clears the table
        AttemptRecord { device_success: true, truth: truth(true, false, 0), ..attempt(1, 3) },
        unplannable(2, 1),
        AttemptRecord { truth: truth(false, false, 2), ..attempt(2, 2) },
        AttemptRecord { fault: Some(CellFault::NoAction), command: None, ..attempt(2, 3) },
    ];
    let episodes = vec![episode(1, EpisodeEnd::Cleared, 3), episode(2, EpisodeEnd::AttemptLimit, 2)];
    (episodes, a)
}

fn close(a: Option<f64>, b: f64) -> bool {
    a.is_some_and(|a| (a - b).abs() < 1e-12)
}

#[test]
fn metrics_from_ground_truth_and_device_view() {
    let (episodes, attempts) = sim_run();
    let s = summarize(&episodes, &attempts);
    assert!(s.ground_truth, "{s:?}");
    assert_eq!((s.episodes, s.attempts, s.attempts_without_motion), (2, 5, 1));
    assert_eq!((s.successes, s.collisions, s.completed_episodes), (Some(2), Some(1), Some(1)));
    assert!(close(s.grasp_success_rate, 2.0 / 5.0), "{s:?}");
    assert!(close(s.collision_rate, 1.0 / 5.0), "{s:?}");
    assert!(close(s.completion_rate, 0.5), "{s:?}");
    assert_eq!(s.device_successes, 3);
    assert!(close(s.device_success_rate, 3.0 / 5.0), "{s:?}");
    assert_eq!(s.device_truth_disagreements, Some(1));
    assert!(close(s.mean_attempts_per_episode, 2.5), "{s:?}");
    // per episode: 2/3 and 0/2 successes, 1/3 and 0/2 collisions
    assert!(close(s.grasp_success_rate_episode_mean, (2.0 / 3.0) / 2.0), "{s:?}");
    assert!(close(s.collision_rate_episode_mean, (1.0 / 3.0) / 2.0), "{s:?}");
    assert_eq!(s.faults, BTreeMap::from([("unplannable", 1)]), "no_action is not an attempt");
    assert_eq!(s.episode_ends, BTreeMap::from([("attempt_limit", 1), ("cleared", 1)]));
    assert!(s.stop_faults.is_empty());
}

#[test]
fn a_pushed_out_object_clears_the_table_but_is_no_completion() {
    let (episodes, mut attempts) = sim_run();
    // Episode 1's second attempt pushed the other object off the table and the third
    // grasped nothing: the workspace is empty after 1 successful grasp of 2 objects.
    attempts[1].truth = truth(false, true, 0);
    attempts[2].truth = truth(false, false, 0);
    attempts[2].device_success = false;
    let s = summarize(&episodes, &attempts);
    assert_eq!(s.cleared_episodes, Some(1), "{s:?}");
    assert_eq!(s.completed_episodes, Some(0), "{s:?}");
    assert!(close(s.cleared_rate, 0.5) && close(s.completion_rate, 0.0), "{s:?}");
    assert!(summary_line(&s).contains("completion 0.00 % (0/2)"), "{}", summary_line(&s));
}

#[test]
fn fallbacks_and_close_timeouts_are_counted() {
    let (episodes, mut attempts) = sim_run();
    attempts[0].refused_candidates = 2;
    attempts[3].refused_candidates = 4; // unplannable: no motion, not a fallback
    attempts[4].fault = Some(CellFault::DeviceTimeout);
    attempts[4].fault_device = Some(hpsg_hal::devices::Device::Gripper);
    attempts[4].fault_phase = Some(hpsg_hal::devices::GraspPhase::Close);
    let s = summarize(&episodes, &attempts);
    assert_eq!((s.fallback_attempts, s.refused_candidates, s.gripper_close_timeouts), (1, 6, 1));
}

#[test]
fn completion_follows_the_truth_even_when_the_run_stopped_after_clearing() {
    let (mut episodes, attempts) = sim_run();
    episodes[0].end = EpisodeEnd::Stopped;
    episodes[0].stop_fault = Some(CellFault::ProtectiveStop);
    let s = summarize(&episodes, &attempts);
    assert_eq!(s.completed_episodes, Some(1));
    assert_eq!(s.stop_faults, BTreeMap::from([("protective_stop", 1)]));
}

#[test]
fn one_attempt_without_truth_after_motion_makes_the_metrics_unknown() {
    let (episodes, mut attempts) = sim_run();
    attempts[1].truth = None; // the twin did not answer for a grasp that moved the arm
    let s = summarize(&episodes, &attempts);
    assert!(!s.ground_truth);
    assert_eq!((s.grasp_success_rate, s.completion_rate, s.collision_rate), (None, None, None));
    assert_eq!(
        (s.successes, s.collisions, s.completed_episodes, s.device_truth_disagreements),
        (None, None, None, None)
    );
    assert!(close(s.device_success_rate, 3.0 / 5.0), "{s:?}");
    let line = summary_line(&s);
    assert!(line.contains("60.00 % (3/5) [device view; no ground truth]"), "{line}");
    assert!(line.contains("completion n/a"), "{line}");
}

#[test]
fn a_real_cell_has_no_ground_truth_even_when_nothing_moved() {
    let episodes = vec![EpisodeRecord { objects_at_start: None, ..episode(1, EpisodeEnd::Stuck, 2) }];
    let attempts = vec![unplannable(1, 1), unplannable(1, 2)];
    let s = summarize(&episodes, &attempts);
    assert!(!s.ground_truth);
    assert_eq!(s.grasp_success_rate, None);
    assert!(close(s.device_success_rate, 0.0));
    assert_eq!(s.attempts_without_motion, 2);
}

#[test]
fn zero_episodes_and_attempts_give_no_rates() {
    let s = summarize(&[], &[]);
    assert_eq!((s.episodes, s.attempts, s.device_successes), (0, 0, 0));
    assert_eq!(s.grasp_success_rate, None);
    assert_eq!(s.completion_rate, None);
    assert_eq!(s.collision_rate, None);
    assert_eq!(s.device_success_rate, None);
    assert_eq!(s.mean_attempts_per_episode, None);
    assert_eq!(s.grasp_success_rate_episode_mean, None);
    let line = summary_line(&s);
    assert!(line.starts_with("0 episodes, 0 attempts: "), "{line}");
    assert!(line.contains("n/a"), "{line}");
    assert!(!line.contains("NaN"), "{line}");
}

#[test]
fn episodes_without_attempts_complete_nothing() {
    let episodes = vec![episode(1, EpisodeEnd::NothingGraspable, 0)];
    let attempts = vec![AttemptRecord { fault: Some(CellFault::NoAction), command: None, ..attempt(1, 1) }];
    let s = summarize(&episodes, &attempts);
    assert!(s.ground_truth, "the twin reported the scene: {s:?}");
    assert_eq!(s.attempts, 0);
    assert!(close(s.completion_rate, 0.0));
    assert_eq!(s.grasp_success_rate, None);
    assert!(close(s.mean_attempts_per_episode, 0.0));
    assert_eq!(s.grasp_success_rate_episode_mean, None);
}

#[test]
fn summary_line_reads_well() {
    let (episodes, attempts) = sim_run();
    let line = summary_line(&summarize(&episodes, &attempts));
    assert_eq!(
        line,
        "2 episodes, 5 attempts (2.5/episode): grasp success 40.00 % (2/5), completion 50.00 % (1/2), \
         collision 20.00 % (1/5) [ground truth; cleared 50.00 % (1/2)]; device view 60.00 % (3/5) (1 disagree with the truth); \
         faults: unplannable 1"
    );
}

#[test]
fn names_match_the_records_json() {
    use CellFault::*;
    for f in [
        FrameTimeout,
        CameraGone,
        ModelRuntime,
        NoAction,
        Unplannable,
        GripperFault,
        ProtectiveStop,
        DeviceLink,
        MotionTimeout,
    ] {
        assert_eq!(serde_json::to_value(f).unwrap(), f.name(), "{f:?}");
    }
    use EpisodeEnd::*;
    for e in [Cleared, AttemptLimit, Stuck, NothingGraspable, Stopped] {
        assert_eq!(serde_json::to_value(e).unwrap(), e.name(), "{e:?}");
    }
}

#[test]
fn escaping() {
    assert_eq!(
        html_escape("<script>alert('x') & \"y\"</script>").to_string(),
        "&lt;script&gt;alert(&#39;x&#39;) &amp; &quot;y&quot;&lt;/script&gt;"
    );
    assert_eq!(html_escape("plain ü text").to_string(), "plain ü text");
    assert_eq!(html_escape("").to_string(), "");
    assert_eq!(url_path("attempts/e01 a#2.png"), "attempts/e01%20a%232.png");
    assert_eq!(url_path("javascript:x\"y"), "javascript%3Ax%22y");
    assert_eq!(url_path("ü.png"), "%C3%BC.png");
}

#[test]
fn scales_and_ticks() {
    assert_eq!(nice_step(0.0), 1.0);
    assert_eq!(nice_step(f64::NAN), 1.0);
    assert!((nice_step(3.1) - 5.0).abs() < 1e-12);
    assert!((nice_step(0.013) - 0.02).abs() < 1e-12);
    let lin = Scale::for_range(2.0, 37.0);
    assert_eq!(lin, Scale::Linear { hi: 40.0, step: 10.0 });
    assert_eq!(lin.ticks().last().map(|t| t.1.as_str()), Some("40"));
    let log = Scale::for_range(0.004, 250.0);
    assert_eq!(log, Scale::Log { lo_exp: -3, hi_exp: 3 });
    assert_eq!(log.ticks().first().map(|t| t.1.as_str()), Some("0.001"));
    assert!((log.frac(1.0) - 0.5).abs() < 1e-12);
    assert_eq!(log.frac(0.0), 0.0);
    assert_eq!(log.frac(f64::NAN), 0.0);
    assert_eq!(lin.frac(1e9), 1.0);
}

fn stages() -> Vec<StageSummary> {
    Stage::ALL
        .iter()
        .enumerate()
        .map(|(i, &stage)| (i, stage, stage.name()))
        .map(|(i, stage, name)| StageSummary {
            stage,
            count: if name == "wait" { 0 } else { 100 },
            p50_ms: 0.01 * (i + 1) as f64 * 10f64.powi(i as i32 % 4),
            p99_ms: 0.02 * (i + 1) as f64 * 10f64.powi(i as i32 % 4),
            p999_ms: 0.03 * (i + 1) as f64 * 10f64.powi(i as i32 % 4),
            max_ms: if name == "pose" { f64::NAN } else { 0.05 * (i + 1) as f64 * 10f64.powi(i as i32 % 4) },
            mean_ms: 0.012,
            budget_misses: u64::from(name == "infer"),
        })
        .collect()
}

fn report<'a>(e: &'a [EpisodeRecord], a: &'a [AttemptRecord], s: &'a [StageSummary]) -> RunReport<'a> {
    RunReport {
        title: "hpsg sim <test> & co".into(),
        model: "reference.onnx".into(),
        cell: "cells/sim.toml".into(),
        scene: "blocks10".into(),
        devices: "the MuJoCo twin <link> & co".into(),
        started_utc: "2025-01-01T00:00:00Z".into(),
        wall_s: 12.5,
        episodes: e,
        attempts: a,
        stages: s,
        frames_accepted: 40,
        frames_rejected: [("stale".to_string(), 2), ("corrupt".to_string(), 0)].into(),
        envelope_refusals: 0,
        commands_checked: 4,
        merge: None,
    }
}

#[test]
fn json_report_holds_the_metrics_and_the_records() {
    let (episodes, attempts) = sim_run();
    let stages = stages();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("run");
    let (json_path, html_path) = write_report(&dir, &report(&episodes, &attempts, &stages)).unwrap();
    assert_eq!(json_path, dir.join(JSON_FILE));
    assert!(html_path.is_file());
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&json_path).unwrap()).unwrap();
    assert_eq!(v["format"], REPORT_FORMAT);
    assert_eq!(v["version"], REPORT_VERSION);
    let s = &v["summary"];
    assert_eq!(s["ground_truth"], true);
    assert!((s["grasp_success_rate"].as_f64().unwrap() - 0.4).abs() < 1e-12);
    assert!((s["completion_rate"].as_f64().unwrap() - 0.5).abs() < 1e-12);
    assert!((s["collision_rate"].as_f64().unwrap() - 0.2).abs() < 1e-12);
    assert!((s["device_success_rate"].as_f64().unwrap() - 0.6).abs() < 1e-12);
    assert_eq!(s["faults"]["unplannable"], 1);
    assert_eq!(v["attempts"].as_array().unwrap().len(), attempts.len());
    assert_eq!(v["episodes"].as_array().unwrap().len(), 2);
    assert_eq!(v["stages"].as_array().unwrap().len(), Stage::ALL.len());
    assert_eq!(v["stages"][7]["max_ms"], serde_json::Value::Null, "NaN is written as null");
    assert_eq!(v["frames"]["rejected"]["stale"], 2);
    assert_eq!(v["safety"]["envelope_refusals"], 0);
    // no temporary files left behind
    let names: Vec<_> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(names.len(), 2, "{names:?}");
}

#[test]
fn json_rates_are_null_without_attempts() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("run");
    let (json_path, html_path) = write_report(&dir, &report(&[], &[], &[])).unwrap();
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&json_path).unwrap()).unwrap();
    for key in ["grasp_success_rate", "completion_rate", "collision_rate", "device_success_rate"] {
        assert_eq!(v["summary"][key], serde_json::Value::Null, "{key}");
    }
    let html = std::fs::read_to_string(&html_path).unwrap();
    assert!(html.contains("No attempts.") && html.contains("No episodes."), "{html}");
    assert!(!html.contains("NaN"));
}

fn count(haystack: &str, needle: &str) -> usize {
    haystack.matches(needle).count()
}

#[test]
fn html_report_is_well_formed_and_escaped() {
    let (episodes, mut attempts) = sim_run();
    attempts[1].fault = Some(CellFault::GripperFault);
    attempts[1].fault_message = Some("<script>alert(1)</script> during close".into());
    attempts[0].picture = Some("attempts/e1 a1.png".into());
    attempts[2].picture = Some("attempts/e1_a3.png".into());
    let stages = stages();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("run");
    std::fs::create_dir_all(dir.join("attempts")).unwrap();
    std::fs::write(dir.join("attempts/e1 a1.png"), b"\x89PNG").unwrap();
    let (_, html_path) = write_report(&dir, &report(&episodes, &attempts, &stages)).unwrap();
    let html = std::fs::read_to_string(&html_path).unwrap();

    assert!(html.starts_with("<!DOCTYPE html>"));
    assert!(html.trim_end().ends_with("</html>"));
    assert!(!html.contains("<script"), "no script element, not even the injected one");
    assert!(html.contains("&lt;script&gt;alert(1)&lt;/script&gt; during close"));
    assert!(html.contains("<title>hpsg sim &lt;test&gt; &amp; co</title>"));
    for tag in ["table", "thead", "tbody", "tr", "svg", "section", "title", "a", "small", "span"] {
        assert_eq!(
            count(&html, &format!("<{tag}>")) + count(&html, &format!("<{tag} ")),
            count(&html, &format!("</{tag}>")),
            "<{tag}>"
        );
    }
    assert_eq!(count(&html, "<svg "), 2, "stage bars and frame-to-grasp plot");
    assert!(html.contains("log scale"), "stage values span decades");
    for name in Stage::ALL.map(Stage::name) {
        assert!(html.contains(&format!(">{name}</text>")), "{name} labels the bar chart");
    }
    assert!(html.contains("<polyline"));
    assert_eq!(count(&html, "<circle "), 4, "the planned attempts (not the unplannable one)");
    assert!(html.contains("40.00 % (2/5)") && html.contains("50.00 % (1/2)") && html.contains("20.00 % (1/5)"));
    assert!(html.contains("<img class=\"thumb\" src=\"attempts/e1%20a1.png\""));
    assert!(html.contains(">missing</span>"), "e1_a3.png does not exist");
    assert!(html.contains("(not an attempt)"), "the no_action record is shown but marked");
    assert!(html.contains("class=\"disagree\""));
    assert!(html.contains("no samples"), "wait has no samples");
    assert!(!html.contains("NaN") && !html.contains(">inf<"));
}

#[test]
fn html_handles_odd_inputs() {
    let attempts = vec![AttemptRecord { stage_ms: Some([f64::NAN; 9]), wall_s: f64::INFINITY, ..attempt(1, 1) }];
    let episodes = vec![episode(1, EpisodeEnd::Stopped, 1)];
    let mut r = report(&episodes, &attempts, &[]);
    r.frames_rejected = [("stale".to_string(), 3)].into();
    r.envelope_refusals = 1;
    r.title = String::new();
    let s = summarize(r.episodes, r.attempts);
    let html = render_html(&r, &s, &|_| false).unwrap();
    assert!(html.contains("No stage latencies recorded."));
    assert!(html.contains("devices <b>the MuJoCo twin &lt;link&gt; &amp; co</b>"), "devices are escaped");
    assert!(html.contains("scene <b>blocks10</b>"), "the scene is named");
    r.started_utc.clear();
    r.devices.clear();
    r.scene.clear();
    r.wall_s = f64::NAN;
    let html = render_html(&r, &s, &|_| false).unwrap();
    assert!(html.contains("cell <b>cells/sim.toml</b></p>"), "wall time is not finite, started and scene are empty");
    assert!(html.contains("nothing to plot"));
    assert!(html.contains("Rejected: 3."));
    assert!(html.contains("<span class=\"bad\">1</span> of 4 commands checked"));
    r.frames_rejected.clear();
    let html = render_html(&r, &s, &|_| false).unwrap();
    assert!(html.contains("Rejected: 0.</p>") && !html.contains("rejected, by kind"));
}

/// A run split in two shards (written as real reports, read back) merges into the single
/// run's report: the same records renumbered, the same summary from the counts, summed
/// frames; a retried shard is listed, and the HTML shows the shards.
#[test]
fn shards_merge_into_the_single_runs_report() {
    let ep = |i: u32, seed: u64, end| EpisodeRecord { seed, ..episode(i, end, 2) };
    let whole_e =
        vec![ep(0, 10, EpisodeEnd::Cleared), ep(1, 11, EpisodeEnd::AttemptLimit), ep(2, 12, EpisodeEnd::Cleared)];
    let mk = |e: u32, n: u32, success: bool| AttemptRecord {
        truth: truth(success, !success, 1),
        picture: Some(format!("frame-{e}{n}.png")),
        ..attempt(e, n)
    };
    let whole_a =
        vec![mk(0, 1, true), mk(0, 2, true), mk(1, 1, false), mk(1, 2, false), mk(2, 1, true), mk(2, 2, false)];
    let stages = stages();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("merged");
    // Shard b holds seeds 10 and 11 (episodes 0, 1); shard a holds seed 12 as its episode 0.
    let (b_e, b_a) = (whole_e[..2].to_vec(), whole_a[..4].to_vec());
    let a_e = vec![EpisodeRecord { episode: 0, ..whole_e[2].clone() }];
    let a_a: Vec<_> = whole_a[4..].iter().map(|a| AttemptRecord { episode: 0, ..a.clone() }).collect();
    let shard_a = out.join("shards/a");
    let shard_b = dir.path().join("b");
    write_report(&shard_a, &report(&a_e, &a_a, &stages)).unwrap();
    write_report(&shard_b, &report(&b_e, &b_a, &stages)).unwrap();
    std::fs::write(shard_a.join(SHARD_LOG_FILE), r#"{"tries": 2, "node": "n1", "failures": ["killed by signal 9"]}"#)
        .unwrap();
    let shards = vec![Shard::read(&shard_a).unwrap(), Shard::read(&shard_b).unwrap()];
    let merged = merge(shards, &out).unwrap();
    let seeds: Vec<u64> = merged.episodes.iter().map(|e| e.seed).collect();
    assert_eq!(seeds, [10, 11, 12], "ordered by first seed");
    assert_eq!(merged.episodes.iter().map(|e| e.episode).collect::<Vec<_>>(), [0, 1, 2], "renumbered");
    let episodes_of: Vec<u32> = merged.attempts.iter().map(|a| a.episode).collect();
    assert_eq!(episodes_of, [0, 0, 1, 1, 2, 2], "attempts follow their episodes");
    assert_eq!(merged.attempts[4].picture.as_deref(), Some("shards/a/frame-21.png"), "re-linked inside out");
    assert!(merged.attempts[0].picture.as_deref().unwrap().starts_with(dir.path().to_str().unwrap()));
    let one = summarize(&whole_e, &whole_a);
    let pooled = summarize(&merged.episodes, &merged.attempts);
    assert_eq!(serde_json::to_value(&pooled).unwrap(), serde_json::to_value(&one).unwrap());
    assert_eq!(merged.frames.accepted, 80);
    assert_eq!(merged.frames.rejected["stale"], 4);
    assert_eq!(merged.merge.as_ref().unwrap().retries(), 1);
    let infer = merged.stages.iter().find(|s| s.stage == Stage::Infer).unwrap();
    assert_eq!((infer.count, infer.budget_misses), (200, 2));
    write_report(&out, &merged.run_report()).unwrap();
    let html = std::fs::read_to_string(out.join(HTML_FILE)).unwrap();
    assert!(html.contains("Merged from 2 shards (1 retried tries") && html.contains("killed by signal 9"), "{html}");
    let json: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join(JSON_FILE)).unwrap()).unwrap();
    assert_eq!(json["merge"]["shards"][1]["tries"], 2);
    // A merged report is not a shard; the same seed twice is refused.
    assert!(matches!(Shard::read(&out), Err(MergeError::AlreadyMerged { .. })));
    let twice = vec![Shard::read(&shard_b).unwrap(), Shard::read(&shard_b).unwrap()];
    assert!(matches!(merge(twice, &out), Err(MergeError::DuplicateSeed { seed: 10, .. })));
    let mut other = Shard::read(&shard_a).unwrap();
    other.report.model = "other.onnx".into();
    assert!(matches!(
        merge(vec![Shard::read(&shard_b).unwrap(), other], &out),
        Err(MergeError::Mismatch { field: "model", .. })
    ));
}
