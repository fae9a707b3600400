//! Where the robosuite UR5e and Robotiq 2F-85 assets live.
//!
//! `scripts/setup.sh` unpacks them (PyPI `robosuite==1.5.2`, MIT) into
//! `$HPSG_DEPS_DIR/assets/robosuite`. `.cargo/config.toml` sets `HPSG_DEPS_DIR` for every
//! Cargo invocation; the value seen at compile time is baked into the library so binaries
//! started directly from `target/` still find the assets. A run-time `HPSG_DEPS_DIR`
//! overrides the baked value (for installed binaries), and [`crate::SceneConfig::assets_dir`]
//! overrides both.

use crate::error::SimError;
use std::path::{Path, PathBuf};

/// The robosuite asset root relative to the deps dir.
pub const ROBOSUITE_SUBDIR: &str = "assets/robosuite";
/// UR5e model inside the robosuite root.
pub const UR5E_XML: &str = "robots/ur5e/robot.xml";
/// 2F-85 model inside the robosuite root.
pub const GRIPPER_XML: &str = "grippers/robotiq_gripper_85.xml";

/// The deps dir: run-time `HPSG_DEPS_DIR`, else the compile-time one.
pub fn deps_dir() -> Option<PathBuf> {
    std::env::var_os("HPSG_DEPS_DIR").map(PathBuf::from).or_else(|| option_env!("HPSG_DEPS_DIR").map(PathBuf::from))
}

/// The robosuite asset root to use: `explicit`, else `<deps>/assets/robosuite`, checked to
/// contain both models.
pub fn robosuite_dir(explicit: Option<&Path>) -> Result<PathBuf, SimError> {
    let dir = match explicit {
        Some(d) => d.to_path_buf(),
        None => deps_dir()
            .ok_or_else(|| SimError::AssetsMissing {
                path: PathBuf::from("$HPSG_DEPS_DIR"),
                detail: "HPSG_DEPS_DIR was set neither at build time nor at run time".into(),
            })?
            .join(ROBOSUITE_SUBDIR),
    };
    for file in [UR5E_XML, GRIPPER_XML] {
        let p = dir.join(file);
        if !p.is_file() {
            return Err(SimError::AssetsMissing { path: p, detail: "file missing".into() });
        }
    }
    // MuJoCo resolves relative mesh paths against the process CWD when compiling from a
    // string, so everything below must be absolute.
    std::fs::canonicalize(&dir).map_err(|source| SimError::Io { path: dir, source })
}
