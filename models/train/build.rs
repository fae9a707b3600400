//! Bakes an rpath to MuJoCo into every binary, test and bench of this package.
//!
//! mujoco-rs only emits `rustc-link-search` for `MUJOCO_DYNAMIC_LINK_DIR`, and Cargo only
//! adds link-search paths inside `target/` to `LD_LIBRARY_PATH`; `.deps/mujoco/lib` is
//! outside, so without this `cargo test` could not start (libmujoco.so.3.17.0 not found).
//! A dependency's `rustc-link-arg` never reaches its dependents: every package with
//! binaries or tests that link mujoco-rs needs a build script like this one.
fn main() {
    println!("cargo::rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    println!("cargo::rerun-if-env-changed=HPSG_DEPS_DIR");
    if let Ok(dir) = std::env::var("MUJOCO_DYNAMIC_LINK_DIR") {
        println!("cargo::rustc-link-arg=-Wl,-rpath,{dir}");
    }
}
