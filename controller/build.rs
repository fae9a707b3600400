//! Build-time facts baked into every binary, test and bench of this package:
//!
//! * **An rpath to MuJoCo.** mujoco-rs only emits `rustc-link-search` for
//!   `MUJOCO_DYNAMIC_LINK_DIR`, and Cargo only adds link-search paths inside `target/` to
//!   `LD_LIBRARY_PATH`; `.deps/mujoco/lib` is outside, so without this `cargo test` could
//!   not start (libmujoco.so.3.17.0 not found). A dependency's `rustc-link-arg` never
//!   reaches its dependents: every package with binaries or tests that link mujoco-rs needs
//!   a build script like this one.
//! * **The commit it was built from** (`HPSG_GIT_COMMIT`, "unknown" outside a git checkout),
//!   in `hpsg --version`: two builds of one crate version must not look alike to whoever
//!   compares them (the Ray driver refuses a node whose `hpsg --version` differs).
fn main() {
    println!("cargo::rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    println!("cargo::rerun-if-env-changed=HPSG_DEPS_DIR");
    if let Ok(dir) = std::env::var("MUJOCO_DYNAMIC_LINK_DIR") {
        println!("cargo::rustc-link-arg=-Wl,-rpath,{dir}");
    }
    let git = |args: &[&str]| {
        std::process::Command::new("git")
            .args(args)
            .output()
            .ok()
            .filter(|o| o.status.success())
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
    };
    let commit = git(&["rev-parse", "--short=12", "HEAD"]).unwrap_or_else(|| "unknown".into());
    println!("cargo::rustc-env=HPSG_GIT_COMMIT={commit}");
    // A new commit moves HEAD or the branch it names (loose or packed). Only files that
    // exist are watched: Cargo re-runs a build script on every build for a missing one.
    if let Some(dir) = git(&["rev-parse", "--absolute-git-dir"]) {
        let branch = git(&["symbolic-ref", "-q", "HEAD"]);
        for file in ["HEAD".to_string(), "packed-refs".to_string()].into_iter().chain(branch) {
            let path = std::path::Path::new(&dir).join(file);
            if path.is_file() {
                println!("cargo::rerun-if-changed={}", path.display());
            }
        }
    }
}
