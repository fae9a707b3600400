//! `kill -9` anywhere (docs/reliability.md): the controller killed mid-motion, the twin
//! (the camera's publisher and the arm) killed mid-motion, and both at once. In each case
//! no dead iceoryx2 node is left behind (the survivor's iceoryx2 removes its dead peer; when
//! nobody survives, the next start removes both through iceoryx2's dead-node API and names
//! them in its log), the next start works with no manual clean-up, the attempts that
//! finished before the kill are in the run's journal, and the survivor says what happened.
//!
//! Every limit on a wait here is a hang guard, not a timing assertion.

use hpsg_e2e::{ChildGuard, hpsg};
use hpsg_hal::procfs;
use hpsg_hal::transport::{dead_node_pids, iceoryx2_config};
use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

const HANG_GUARD: Duration = Duration::from_secs(600);

/// The two tests kill processes that share the host's iceoryx2 root: one at a time, so
/// each second start's clean-up log is about its own test's kill.
static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

/// Child processes of `parent` named `name` (from /proc).
fn children_named(parent: u32, name: &str) -> Vec<u32> {
    procfs::children(parent).into_iter().filter(|c| c.is_named(name)).map(|c| c.pid).collect()
}

fn alive(pid: u32) -> bool {
    // A zombie (reaped by nobody yet) is dead for our purposes.
    procfs::stat(pid).is_some_and(|s| !s.is_zombie())
}

fn sigkill(pid: u32) {
    let status = Command::new("kill").args(["-KILL", &pid.to_string()]).status().expect("kill");
    assert!(status.success(), "kill -KILL {pid}");
}

/// `hpsg sim` with stdout read line by line: returns once `lines` attempt lines were
/// printed (the run is then in its next attempt), with the twin's pid.
fn start_sim_until_attempts(out: &Path, lines: usize) -> (Child, u32, Vec<String>) {
    let mut child = hpsg()
        .args(["sim", "--episodes", "3", "--max-attempts", "8", "--seed", "11", "--no-pictures", "--out"])
        .arg(out)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start hpsg sim");
    let stdout = child.stdout.take().expect("stdout");
    let mut reader = BufReader::new(stdout);
    let mut seen = Vec::new();
    let start = Instant::now();
    while seen.iter().filter(|l: &&String| l.contains(" #0")).count() < lines {
        assert!(start.elapsed() < HANG_GUARD, "no attempt lines within the hang guard: {seen:?}");
        let mut line = String::new();
        if reader.read_line(&mut line).expect("read stdout") == 0 {
            let _ = child.kill();
            let err = child.wait_with_output().map(|o| String::from_utf8_lossy(&o.stderr).into_owned());
            panic!("hpsg sim ended before {lines} attempts: {seen:?}\nstderr: {err:?}");
        }
        seen.push(line);
    }
    // Keep draining stdout so the controller never blocks on a full pipe.
    std::thread::spawn(move || for _ in reader.lines() {});
    let twin = children_named(child.id(), "hpsg-twin");
    assert_eq!(twin.len(), 1, "one twin process under hpsg sim {}: {twin:?}", child.id());
    (child, twin[0], seen)
}

/// Every journal line parses; returns the attempt and episode counts.
fn journal(dir: &Path) -> (usize, usize) {
    let text = std::fs::read_to_string(dir.join("journal.jsonl")).expect("journal.jsonl written during the run");
    let (mut attempts, mut episodes) = (0, 0);
    for line in text.lines() {
        let v: serde_json::Value =
            serde_json::from_str(line).unwrap_or_else(|e| panic!("torn journal line {line:?}: {e}"));
        match (v.get("attempt"), v.get("episode")) {
            (Some(_), None) => attempts += 1,
            (None, Some(_)) => episodes += 1,
            _ => panic!("journal line is neither an attempt nor an episode: {line}"),
        }
    }
    (attempts, episodes)
}

/// A second start after the kill: it completes. Returns its log.
fn next_start(killed: u32) -> String {
    let dir = tempfile::tempdir().unwrap();
    let out = ChildGuard::spawn(
        hpsg()
            .args(["sim", "--episodes", "1", "--max-attempts", "2", "--seed", "4", "--no-pictures", "--out"])
            .arg(dir.path()),
    )
    .wait_output(HANG_GUARD);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "the next start failed after the kill:\n{stderr}");
    assert!(dir.path().join("report.json").is_file(), "no report after the kill of {killed}");
    stderr.into_owned()
}

/// The log line that reports removing dead iceoryx2 nodes, if any.
fn removal_line(log: &str) -> Option<&str> {
    log.lines().find(|l| l.contains("dead iceoryx2 node"))
}

/// Whether a node of process `pid` is still registered though the process is gone.
fn left_dead(pid: u32) -> bool {
    let config = iceoryx2_config().expect("iceoryx2 config");
    dead_node_pids(&config).expect("list iceoryx2 nodes").contains(&i64::from(pid))
}

fn wait_until_gone(pid: u32, what: &str) {
    let start = Instant::now();
    while alive(pid) {
        assert!(start.elapsed() < Duration::from_secs(60), "{what} {pid} is still running");
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn a_controller_killed_mid_motion_leaves_its_journal_the_twin_exits_and_the_next_start_cleans_up() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let (mut controller, twin, _) = start_sim_until_attempts(dir.path(), 2);
    // The third attempt is under way: perception, then a motion of about a second.
    std::thread::sleep(Duration::from_millis(400));
    let killed = controller.id();
    sigkill(killed);
    let _ = controller.wait();
    // The twin, its link closed, finishes the motion in hand and exits by itself, and its
    // iceoryx2 has removed the dead subscriber's node on the way.
    wait_until_gone(twin, "the twin outlived its controller:");
    assert!(!left_dead(killed), "the killed controller's iceoryx2 node was left behind");
    // No report (the process never got to write it), but the journal has what finished.
    assert!(!dir.path().join("report.json").exists());
    let (attempts, _) = journal(dir.path());
    assert!(attempts >= 2, "{attempts} attempts in the journal, 2 had finished");
    next_start(killed);
}

#[test]
fn a_twin_killed_mid_motion_ends_the_run_with_a_device_fault_and_the_next_start_cleans_up() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let (controller, twin, _) = start_sim_until_attempts(dir.path(), 2);
    std::thread::sleep(Duration::from_millis(400));
    sigkill(twin);
    let out = ChildGuard(Some(controller)).wait_output(HANG_GUARD);
    let stderr = String::from_utf8_lossy(&out.stderr);
    // The controller says what happened and exits with the fault code; its report is written.
    assert_eq!(out.status.code(), Some(4), "expected the fault exit code:\n{stderr}");
    assert!(stderr.contains("fault"), "{stderr}");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("report.json")).expect("report.json")).unwrap();
    // An attempt under way records the fault as its own (`faults`); a kill that lands between
    // attempts (perception, a scene reset) ends the episode with it (`stop_faults`).
    let mut faults = report["summary"]["faults"].as_object().expect("faults").clone();
    faults.extend(report["summary"]["stop_faults"].as_object().expect("stop_faults").clone());
    assert!(
        faults.keys().any(|k| k == "device_link" || k == "camera_gone" || k == "frame_timeout"),
        "the report names no link or camera fault: {faults:?}"
    );
    let (attempts, _) = journal(dir.path());
    assert_eq!(attempts as u64, report["summary"]["attempts"].as_u64().unwrap(), "journal and report disagree");
    assert!(!left_dead(twin), "the killed twin's iceoryx2 node was left behind");
    next_start(twin);
}

#[test]
fn with_both_processes_killed_mid_motion_the_next_start_removes_their_nodes_and_says_so() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let (mut controller, twin, _) = start_sim_until_attempts(dir.path(), 1);
    std::thread::sleep(Duration::from_millis(400));
    // Nobody survives to clean up (a crashed session, a power cut without the reboot).
    let killed = controller.id();
    sigkill(twin);
    sigkill(killed);
    let _ = controller.wait();
    wait_until_gone(twin, "the killed twin");
    let (attempts, _) = journal(dir.path());
    assert!(attempts >= 1, "{attempts} attempts in the journal, 1 had finished");
    let log = next_start(killed);
    let removal = removal_line(&log).unwrap_or_else(|| panic!("the next start did not remove the dead nodes:\n{log}"));
    for pid in [killed, twin] {
        assert!(removal.contains(&pid.to_string()), "removed nodes do not include pid {pid}: {removal}");
        assert!(!left_dead(pid), "the node of {pid} is still there");
    }
}
