//! Fuzz target: a cell file (`CellConfig::parse`, what `hpsg sim` and `hpsg run` load
//! first), with the controller's own config modules compiled in (the controller is a
//! binary crate; these files are its whole cell-file parser, with the telemetry types it
//! names).
//!
//! Checked: no panic, and every refusal says why. Relative paths in the file resolve
//! against `cells/`, so a file that names `../calib/cells/sim.toml` and the shipped model
//! gets as far as a real cell would.

#![no_main]

#[allow(dead_code)]
#[path = "../../controller/src/config/mod.rs"]
mod config;
#[allow(dead_code)]
#[path = "../../controller/src/nan_null.rs"]
mod nan_null;
#[allow(dead_code)]
#[path = "../../controller/src/realtime.rs"]
mod realtime;
#[allow(dead_code)]
#[path = "../../controller/src/telemetry.rs"]
mod telemetry;

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    let path = std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../cells/fuzzed.toml"));
    if let Err(e) = config::CellConfig::parse(text, path) {
        assert!(!format!("{e:#}").is_empty());
    }
});
