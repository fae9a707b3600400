//! The short soak of CI: `hpsg bench soak` on two episodes of the simulated cell. What it
//! checks is the soak itself (both processes sampled, the journal's latencies read, the
//! report and picture written) and the criteria a short run can judge: no file
//! descriptor or shared-memory growth after a 2 s warm-up, and no segment left after the
//! exit. Memory slope needs minutes (the long run in docs/reliability.md); budget misses
//! are not judged here (a debug build on a loaded CI machine says nothing about them).
//!
//! Every limit on a wait here is a hang guard, not a timing assertion.

use hpsg_e2e::{ChildGuard, hpsg};
use std::time::Duration;

#[test]
fn a_short_soak_samples_both_processes_and_finds_no_descriptor_or_segment_growth() {
    let dir = tempfile::tempdir().unwrap();
    let out = ChildGuard::spawn(
        hpsg()
            .args(["bench", "soak", "--episodes", "2", "--max-attempts", "3", "--sample-ms", "200"])
            .args(["--warm-up-s", "2", "--max-budget-miss-rate", "1", "--out"])
            .arg(dir.path()),
    )
    .wait_output(Duration::from_secs(600));
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "soak failed\nstdout:\n{stdout}\nstderr:\n{stderr}");
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("soak.json")).expect("soak.json")).unwrap();
    let samples = r["samples"].as_array().expect("samples");
    assert!(samples.len() >= 5, "{} samples", samples.len());
    for key in ["controller_rss_kib", "controller_fds", "twin_rss_kib", "twin_fds"] {
        assert!(samples.iter().any(|s| s[key].as_u64().is_some_and(|v| v > 0)), "{key} never sampled");
    }
    assert!(r["attempts"].as_u64().unwrap() >= 2, "{}", r["attempts"]);
    let criteria = r["criteria"].as_array().expect("criteria");
    for name in ["file descriptors growth", "segments (host-wide) growth", "segments left after the run"] {
        let judged: Vec<_> = criteria.iter().filter(|c| c["name"].as_str().unwrap().contains(name)).collect();
        assert!(!judged.is_empty(), "no criterion {name:?}");
        for c in judged {
            assert_eq!(c["pass"], true, "{c}");
        }
    }
    assert_eq!(r["pass"], true);
    assert!(dir.path().join("soak.png").is_file() && dir.path().join("soak.md").is_file());
}
