//! Fuzz target: a calibration file (`Calibration::from_toml_str`), the TOML a cell's
//! `calibration =` names.
//!
//! Checked: no panic; a refusal says why; an accepted calibration writes back to TOML that
//! parses to the same file (so `hpsg calib solve` never writes a file the cell then refuses).

#![no_main]

use hpsg_calib::config::Calibration;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    match Calibration::from_toml_str(text) {
        Ok(cal) => {
            let written = cal.to_toml_string().expect("an accepted calibration serialises");
            let again = Calibration::from_toml_str(&written).expect("its own TOML is accepted");
            assert_eq!(again.raw(), cal.raw());
        }
        Err(e) => assert!(!e.to_string().is_empty()),
    }
});
