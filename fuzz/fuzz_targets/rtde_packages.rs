//! Fuzz target: the RTDE byte stream from a UR controller (or to one), as `RtdeClient`
//! reads it: the `Framer` cuts packages out of arbitrary reads, `Package::decode` types
//! them, and data packages are read against the cell's output and input recipes.
//!
//! Input: one direction byte, one read-size byte, then the stream.
//! Checked: no panic; every decoded package re-encodes to exactly its bytes; the framer
//! never returns a package longer than what it buffered.

#![no_main]

use hpsg_hal::ur::command::{Command, INPUT_TYPES};
use hpsg_hal::ur::rtde::package::{Direction, Framer, MAX_PACKAGE_LEN, Package};
use hpsg_hal::ur::rtde::recipe::Recipe;
use hpsg_hal::ur::state::{OUTPUT_TYPES, UrState};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let [dir, chunk, stream @ ..] = data else { return };
    let direction = if dir & 1 == 0 { Direction::ControllerToClient } else { Direction::ClientToController };
    let chunk = usize::from(*chunk).max(1);
    let (Ok(output), Ok(input)) = (Recipe::from_types(1, &OUTPUT_TYPES), Recipe::from_types(2, &INPUT_TYPES)) else {
        panic!("the cell's own recipes are valid");
    };
    let mut framer = Framer::new();
    let mut out = vec![0u8; MAX_PACKAGE_LEN];
    let mut rest = stream;
    loop {
        let spare = framer.spare();
        let n = rest.len().min(chunk).min(spare.len());
        spare[..n].copy_from_slice(&rest[..n]);
        framer.filled(n);
        rest = &rest[n..];
        match framer.next() {
            Ok(Some(len)) => {
                assert!(len <= framer.buffered());
                let bytes = framer.package(len).to_vec();
                if let Ok(package) = Package::decode(&bytes, direction) {
                    let written = package.encode(&mut out).expect("a decoded package encodes");
                    assert_eq!(&out[..written], &bytes[..], "{package:?}");
                    if let Package::Data { recipe_id, payload } = package {
                        if let Ok(p) = output.check(recipe_id, payload) {
                            let _ = UrState::decode(&output, p);
                        }
                        if let Ok(p) = input.check(recipe_id, payload) {
                            let _ = Command::decode(&input, p);
                        }
                    }
                }
                framer.consume(len);
            }
            Ok(None) if n == 0 => break,
            Ok(None) => {}
            // A bad header cannot be resynchronised: the client drops the connection.
            Err(e) => {
                assert!(!e.to_string().is_empty());
                break;
            }
        }
    }
});
