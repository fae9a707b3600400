//! Fuzz target: the device link's messages (newline-delimited JSON between the controller
//! and a device process), through the one decoder each side uses:
//! `decode_request_line` (the device reading a request) and `decode_response_line` (the
//! controller reading an answer).
//!
//! Checked: no panic; whatever decodes re-encodes to a line that decodes to the same value;
//! a decoded motion or gripper command is a valid one (decoding is where it is checked, so
//! no device ever acts on limits or fractions out of range).

#![no_main]

use hpsg_hal::link::{Request, decode_request_line, decode_response_line, encode_request_line, encode_response_line};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(line) = std::str::from_utf8(data) else { return };
    if let Ok((id, request)) = decode_request_line(line) {
        let written = encode_request_line(id, &request).expect("a decoded request encodes");
        let (id2, request2) = decode_request_line(&written).expect("its own encoding decodes");
        assert_eq!((id2, &request2), (id, &request));
        match &request {
            Request::MoveJoints { options, .. } | Request::MoveLinear { options, .. } => {
                options.validate().expect("a decoded motion's options are valid");
            }
            Request::GripperMove { command } => command.validate().expect("a decoded gripper command is valid"),
            _ => {}
        }
    }
    if let Ok((id, result)) = decode_response_line(line) {
        let written = encode_response_line(id, result.clone()).expect("a decoded response encodes");
        let (id2, result2) = decode_response_line(&written).expect("its own encoding decodes");
        assert_eq!(id2, id);
        assert_eq!(result2, result);
    }
});
