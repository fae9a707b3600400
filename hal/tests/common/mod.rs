//! What the peer tests of `hal/tests/` share: the venv's Python interpreter, the peer
//! scripts in `tests/python/`, a child process killed on drop, and running a peer that
//! prints one JSON line.

#![allow(dead_code)] // each test binary uses its own part of it

use std::path::PathBuf;
use std::process::{Child, Command};

/// The Python interpreter of the test peers' venv (made by scripts/setup.sh).
pub fn peer_python() -> PathBuf {
    let deps = std::env::var_os("HPSG_DEPS_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../.deps"));
    let py = deps.join("venv/bin/python");
    assert!(py.is_file(), "{} missing: run scripts/setup.sh", py.display());
    py
}

/// A peer script in `hal/tests/python/`.
pub fn script(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/python").join(name)
}

/// Kills the child on drop, so a failing test leaves no process running.
pub struct Kill(pub Child);

impl Drop for Kill {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Runs a peer to its end and parses the one JSON line it prints; `what` names it in the
/// failure message, which carries the peer's stdout and stderr.
pub fn peer_json(cmd: &mut Command, what: &str) -> serde_json::Value {
    let out = cmd.output().expect("run the Python peer");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{what} failed\nstdout:\n{stdout}\nstderr:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_str(stdout.trim()).expect("one JSON line")
}
