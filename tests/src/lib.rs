//! # hpsg-e2e — end-to-end tests of the HPSG cell
//!
//! The tests in `tests/tests/` run the real binaries as separate processes talking over
//! real iceoryx2 shared memory (and, from the sim issue on, against the MuJoCo cell). This
//! library holds what they share: finding the `hpsg` binary, unique service names, child
//! processes that are killed when a test fails, and the Python peers' interpreter.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

/// Path of a workspace binary built in the same profile as the running test
/// (`target/<profile>/NAME`, found from the test executable's own location).
pub fn workspace_bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    // target/<profile>/deps/<test>-<hash> -> target/<profile>/
    let dir = exe.parent().and_then(Path::parent).expect("target profile dir");
    let bin = dir.join(name);
    assert!(
        bin.is_file(),
        "{} is not built: run the tests with the README's test command (it builds the binaries first), \
         or `cargo build --workspace --bins` before `cargo test`",
        bin.display()
    );
    bin
}

/// The `hpsg` binary.
pub fn hpsg() -> Command {
    Command::new(workspace_bin("hpsg"))
}

/// A service name no other test (or a previous run) uses.
pub fn unique_service(test: &str) -> String {
    let nanos = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_nanos()).unwrap_or(0);
    format!("hpsg-test/{test}/{}-{nanos}", std::process::id())
}

/// Repository root (for scripts and assets).
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("repo root").to_path_buf()
}

/// The Python interpreter of the test peers' venv (made by scripts/setup.sh).
pub fn peer_python() -> PathBuf {
    let deps = std::env::var_os("HPSG_DEPS_DIR").map(PathBuf::from).unwrap_or_else(|| repo_root().join(".deps"));
    let py = deps.join("venv/bin/python");
    assert!(py.is_file(), "{} missing: run scripts/setup.sh", py.display());
    py
}

/// The Python of the Ray driver's venv (`HPSG_SETUP_RAY=1 scripts/setup.sh`; test.sh asks).
pub fn ray_python() -> PathBuf {
    let deps = std::env::var_os("HPSG_DEPS_DIR").map(PathBuf::from).unwrap_or_else(|| repo_root().join(".deps"));
    let py = deps.join("ray-venv/bin/python");
    assert!(py.is_file(), "{} missing: run HPSG_SETUP_RAY=1 scripts/setup.sh (scripts/test.sh does)", py.display());
    py
}

/// A JSON file, or a panic naming it.
pub fn read_json(path: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// A child process killed on drop, so a failing test leaves nothing running.
pub struct ChildGuard(pub Option<Child>);

impl ChildGuard {
    pub fn spawn(cmd: &mut Command) -> Self {
        let child = cmd.stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().expect("spawn child process");
        Self(Some(child))
    }

    pub fn id(&self) -> u32 {
        self.0.as_ref().expect("child").id()
    }

    /// Wait for exit within `limit` (a hang guard, not a timing assertion); kill and
    /// panic with its output if it does not end.
    pub fn wait_output(mut self, limit: Duration) -> Output {
        let mut child = self.0.take().expect("child");
        let start = Instant::now();
        loop {
            if child.try_wait().expect("try_wait").is_some() {
                return child.wait_with_output().expect("child output");
            }
            if start.elapsed() > limit {
                let _ = child.kill();
                let out = child.wait_with_output().expect("child output");
                panic!(
                    "child did not finish within {limit:?}\nstdout:\n{}\nstderr:\n{}",
                    String::from_utf8_lossy(&out.stdout),
                    String::from_utf8_lossy(&out.stderr)
                );
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// SIGKILL the child now (a crash, as far as its peers can tell).
    pub fn kill_hard(&mut self) {
        if let Some(child) = self.0.as_mut() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

impl Drop for ChildGuard {
    fn drop(&mut self) {
        self.kill_hard();
    }
}

/// The last line of `out`'s stdout parsed as JSON (the commands' summary line).
pub fn summary_json(out: &Output) -> serde_json::Value {
    let stdout = String::from_utf8_lossy(&out.stdout);
    let last = stdout.lines().rev().find(|l| l.trim_start().starts_with('{')).unwrap_or_else(|| {
        panic!("no JSON summary on stdout:\n{stdout}\nstderr:\n{}", String::from_utf8_lossy(&out.stderr))
    });
    serde_json::from_str(last).unwrap_or_else(|e| panic!("bad JSON summary {last:?}: {e}"))
}

/// Per attempt of a run report, what a run over the same seed must reproduce: its episode's
/// seed, the attempt number, the chosen action (Q value included), the command, the ground
/// truth and the fault; not timings, frame numbers or picture names.
pub fn attempt_outcomes(report: &serde_json::Value) -> Vec<serde_json::Value> {
    let seeds: Vec<u64> =
        report["episodes"].as_array().expect("episodes").iter().map(|e| e["seed"].as_u64().expect("seed")).collect();
    report["attempts"]
        .as_array()
        .expect("attempts")
        .iter()
        .map(|a| {
            serde_json::json!({
                "seed": seeds[a["episode"].as_u64().expect("episode") as usize], "attempt": a["attempt"],
                "action": a["action"], "command": a["command"], "truth": a["truth"], "fault": a["fault"],
                "device_success": a["device_success"],
            })
        })
        .collect()
}
