//! The device link: [`Arm`](crate::arm::Arm) and [`Gripper`](crate::gripper::Gripper) of a
//! device process, used from the controller process over TCP.
//!
//! The MuJoCo twin runs in its own process (`hpsg-twin`), like the real cell's devices run
//! on their own controllers. The controller's motion thread drives it through
//! [`RemoteDevices`], which implements the same traits as the real drivers, so the grasp
//! primitive and the cell state machine cannot tell the difference.
//!
//! # Wire protocol (version [`LINK_PROTOCOL_VERSION`])
//!
//! Newline-delimited JSON over **two** TCP connections to the same port, each strictly
//! request → response:
//!
//! * the **command** channel: motions, gripper moves, primitive phases, twin requests;
//! * the **status** channel: arm state, clock, protective stop, gripper status and `stop`,
//!   answered at once even while a 60 s motion runs on the command channel.
//!
//! ```text
//! → {"id":1,"request":{"op":"hello","version":2,"channel":"command"}}
//! ← {"id":1,"ok":{"hello":{"version":2,"device":"mujoco-twin"}}}
//! → {"id":2,"request":{"op":"move_linear","target":[…6 joints…],"options":{…}}}
//! ← {"id":2,"ok":{"move":{…}}}     or     ← {"id":2,"err":{"kind":"protective_stop",…}}
//! ```
//!
//! Every request carries an id and its answer echoes it. Requests are typed ([`Request`],
//! the twin's own in [`TwinRequest`]); nothing is dispatched on strings. Every request has
//! a deadline on the client ([`LinkOptions`]); when it passes, the connection is marked
//! broken and dropped, and the next request opens a new one, so a late answer can never be
//! taken for the answer to the next request.

mod client;
mod server;
mod wire;

#[cfg(test)]
mod tests;

pub use client::{LinkOptions, RemoteArm, RemoteDevices, RemoteGripper, RemotePhaseObserver, RemoteTwin};
pub use server::{
    Accepted, DeviceServer, StatusServer, accept_hello, bind, serve_connection, serve_status, spawn_acceptor,
};
pub use wire::{
    AttemptTruth, Channel, LinkError, Reply, Request, TwinReply, TwinRequest, WireError, WireErrorKind,
    decode_request_line, decode_response_line, encode_request_line, encode_response_line,
};

/// Version of the wire protocol; both ends must agree.
pub const LINK_PROTOCOL_VERSION: u32 = 2;
