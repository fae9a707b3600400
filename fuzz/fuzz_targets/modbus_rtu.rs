//! Fuzz target: Modbus RTU frames of the Robotiq 2F-85 link, both ways: requests as the
//! gripper (and our fake) read them, responses as the driver reads them, with the length
//! prediction the serial reader uses to know when a frame is complete.
//!
//! Checked: no panic; a decoded frame re-encodes to exactly its bytes; a frame the length
//! prediction calls complete has that length.

#![no_main]

use hpsg_hal::robotiq::frame::{ReadFunction, Request, Response};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(request) = Request::decode(data) {
        assert_eq!(&request.encode()[..], data, "{request:?}");
        assert_eq!(Request::frame_len(data).ok().flatten(), Some(data.len()));
    }
    let _ = Request::frame_len(data);
    if let Ok(response) = Response::decode(data) {
        assert_eq!(&response.encode()[..], data, "{response:?}");
        assert_eq!(Response::frame_len(data).ok().flatten(), Some(data.len()));
    }
    // The driver's path: the answer must match what it asked.
    let asked = [
        Request::read(9, ReadFunction::Input, 0x07D0, 3),
        Request::write_multiple(9, 0x03E8, &[0x0900, 0x00FF, 0xFFFF]),
    ];
    for request in asked.into_iter().flatten() {
        if let Ok(response) = Response::decode_for(data, &request) {
            assert!(response.answers(&request).is_ok());
        }
    }
});
