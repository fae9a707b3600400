//! SIGINT / SIGTERM on a running cell: the attempt in progress finishes (the arm ends
//! home), no new one starts, the report is written, and the exit code says "interrupted"
//! (130). And the deploy binary `hpsg` does not link MuJoCo or EGL.
//!
//! Every limit on a wait here is a hang guard, not a timing assertion.

use hpsg_e2e::{ChildGuard, hpsg, workspace_bin};
use std::io::{BufRead, BufReader};
use std::time::Duration;

const HANG_GUARD: Duration = Duration::from_secs(600);

fn interrupt_after_first_attempt(signal: &str) {
    let dir = tempfile::tempdir().unwrap();
    let mut child = ChildGuard::spawn(
        hpsg()
            .args(["sim", "--policy", "oracle", "--episodes", "20", "--seed", "5", "--no-pictures", "--out"])
            .arg(dir.path()),
    );
    let stdout = child.0.as_mut().and_then(|c| c.stdout.take()).expect("stdout");
    let (tx, rx) = std::sync::mpsc::channel();
    let reader = std::thread::spawn(move || {
        let mut lines = Vec::new();
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            if line.contains("ep 0 #01") {
                let _ = tx.send(());
            }
            lines.push(line);
        }
        lines
    });
    rx.recv_timeout(HANG_GUARD).expect("the first attempt finished");
    let killed = std::process::Command::new("kill").args([signal, &child.id().to_string()]).status().unwrap();
    assert!(killed.success());
    let out = child.wait_output(HANG_GUARD);
    let lines = reader.join().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(130), "stdout:\n{}\nstderr:\n{stderr}", lines.join("\n"));
    assert!(stderr.contains("interrupted"), "{stderr}");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("report.json")).expect("report written"))
            .unwrap();
    let episodes = report["episodes"].as_array().unwrap();
    assert!(!episodes.is_empty() && episodes.len() < 20, "{report}");
    assert_eq!(episodes.last().unwrap()["end"], "interrupted", "{report}");
    // Every attempt that started ran to its end: each has a device report and ground truth,
    // and the motion side was never cut off mid-primitive.
    let attempts = report["attempts"].as_array().unwrap();
    assert!(!attempts.is_empty());
    for a in attempts {
        assert!(a["report"].is_object() && a["truth"].is_object(), "{a}");
        assert!(a["fault"].is_null(), "an interrupt is no fault: {a}");
    }
    assert!(dir.path().join("report.html").is_file());
}

#[test]
fn sigint_finishes_the_attempt_writes_the_report_and_exits_130() {
    interrupt_after_first_attempt("-INT");
}

#[test]
fn sigterm_does_the_same() {
    interrupt_after_first_attempt("-TERM");
}

#[test]
fn the_deploy_binary_links_no_mujoco_and_no_gl() {
    let out = std::process::Command::new("ldd").arg(workspace_bin("hpsg")).output().expect("ldd runs");
    let libs = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success() && libs.contains("libc.so"), "{libs}");
    for banned in ["libmujoco", "libEGL", "libGL", "libOpenGL", "libGLX"] {
        assert!(!libs.contains(banned), "hpsg links {banned}:\n{libs}");
    }
    // The twin, by contrast, does.
    let twin = std::process::Command::new("ldd").arg(workspace_bin("hpsg-twin")).output().expect("ldd runs");
    assert!(String::from_utf8_lossy(&twin.stdout).contains("libmujoco"), "the twin links MuJoCo");
}
