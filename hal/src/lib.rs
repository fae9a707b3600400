//! # hpsg-hal — the hardware abstraction layer of the HPSG cell
//!
//! What this crate owns:
//! * the **RGB-D frame contract** ([`frame`]) and its **iceoryx2 transport**
//!   ([`transport`]): how a camera process hands frames to the controller through shared
//!   memory, and how bad frames are rejected and counted;
//! * reading and writing frames as PNG files ([`frame_png`]) for replay and inspection.
//!
//! * the device traits [`arm::Arm`] and [`gripper::Gripper`], the grasp primitive that
//!   executes a planned grasp ([`grasp`]), all three under [`devices`];
//! * UR5e kinematics ([`kinematics`]), poses ([`geometry`]) and the device link to a device
//!   process ([`link`]);
//! * the real Robotiq 2F-85 driver over Modbus RTU, and a fake 2F-85 on a pseudo-terminal
//!   ([`robotiq`]);
//! * the UR controller link: RTDE client, dashboard client, and a fake UR controller that
//!   speaks both protocols byte for byte ([`ur`]);
//! * `/proc` readers for watching the cell's processes from outside ([`procfs`]).
//!
//! What it must not do: depend on calibration, models, the simulator or the controller.
//! Everything else in the workspace depends on this crate, never the other way round.
//! No panics on bad input: every external input is parsed into a typed value or a typed
//! error.

pub mod arm;
pub mod devices;
pub mod frame;
pub mod frame_png;
pub mod geometry;
pub mod grasp;
pub mod gripper;
pub mod kinematics;
pub mod link;
pub mod procfs;
pub mod robotiq;
pub mod text_file;
pub mod transport;
pub mod ur;

/// The most used items, for `use hpsg_hal::prelude::*`.
pub mod prelude {
    pub use crate::frame::{
        FrameError, FrameErrorKind, FrameHeader, FrameLimits, FrameStats, FrameValidator, FrameView, RgbdFrame,
        monotonic_now_ns,
    };
    pub use crate::transport::{FramePublisher, FrameSubscriber, TransportError};
}
