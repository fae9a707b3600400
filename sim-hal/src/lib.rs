//! # hpsg-sim — the MuJoCo twin of the HPSG grasping cell
//!
//! A UR5e with a Robotiq 2F-85 over a table, a fixed top-down RGB-D camera, toy blocks, and
//! a drop-off bin, simulated in MuJoCo 3.17 (through `mujoco-rs`). It is three things:
//!
//! 1. **The hal devices, simulated.** [`SimArm`] and [`SimGripper`] implement
//!    `hpsg_hal::devices::{Arm, Gripper}`, the traits the real UR5e and 2F-85 drivers
//!    implement. The arm is driven by joint position servos with ramped set-points, through
//!    hal's own UR5e IK (`sim` DH set); the gripper by its one actuator with the 2F-85's
//!    speed/force ranges and `gOBJ` object flag. So the controller's grasp primitive,
//!    `hpsg_hal::devices::run_grasp_primitive`, runs unchanged against the twin.
//! 2. **A camera.** [`SimCamera`] renders registered RGB-D frames into the frame contract
//!    (`hpsg_hal::frame::RgbdFrame`, depth in 0.1 mm units) and a front view for humans;
//!    [`run_camera_publisher`] publishes them on iceoryx2 exactly like a camera process.
//! 3. **The training environment.** [`SimEnv`]: `reset(seed)`, `observe(&mut frame)`,
//!    `execute_grasp(&plan, &guard)` (a planner's `GraspPlan` behind the cell's safety
//!    layer) → [`SimAttempt`] (success, collision during descent, scene change, per-phase
//!    timings), episode rules, snapshot/restore — all in-process.
//! 4. **The device process** `hpsg-twin` ([`twin`]): the camera on iceoryx2 and the arm and
//!    gripper on the device link, for a controller in another process.
//!
//! ## Quick start
//!
//! ```no_run
//! use hpsg_sim::prelude::*;
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let mut env = SimEnv::new(EnvConfig::default())?;   // blocks10
//! env.reset(42)?;
//! let mut frame = RgbdFrame::new_boxed();
//! env.observe(&mut frame)?;                            // 640x480 RGB-D
//! let target = env.cell().objects()[0].position;      // ground truth, for a scripted policy
//! let cal = hpsg_calib::Calibration::from_file("calib/cells/sim.toml")?;
//! // Planned from home through the cell's planner, run behind its guard.
//! let attempt = env.execute_pose(&GraspCommand::new(target[0], target[1], target[2], 0.0)?, &cal)?;
//! println!("success {} collision {}", attempt.record.success, attempt.record.collision);
//! # Ok(()) }
//! ```
//!
//! ## Two drive modes
//!
//! [`DriveMode::Arm`] (default) simulates the UR5e's links and servos: what the controller
//! meets on the real cell, and what hardware-in-the-loop tests use. [`DriveMode::Mocap`]
//! drops the arm links and welds the gripper to a mocap body that follows the forward
//! kinematics of the very same joint set-points — same primitive, same trajectories, same
//! timing — for bulk training. It is ~1.3x faster per attempt in `blocks10` and agrees with
//! the arm mode on most outcomes; the `sim_mocap_agreement` example measures both (the
//! differences: arm links can hit things in `Arm` only, and the TCP follows the set-point
//! through a weld instead of the joint servos).
//!
//! ## Two ways to run an attempt
//!
//! [`AttemptExecution::Full`] (default) runs the whole primitive; [`AttemptExecution::Training`]
//! (`EnvConfig::execution`) skips the transit moves that decide nothing the learner uses
//! (approach, most of the carry, release, return) and gives the same ground truth in half
//! the simulated time (97 % of attempts agree on success, collision and scene change, about
//! the noise floor of the full primitive itself; see [`mod@env`] and the
//! `fast_primitive_agreement` example).
//!
//! ## Frames and numbers (keep `calib/cells/sim.toml` consistent with these)
//!
//! * Base frame = MuJoCo world frame = the UR base frame; table top at z = 0.
//! * Workspace x in [0.276, 0.724] m, y in [-0.224, 0.224] m.
//! * Top camera: 640x480, fx = fy = 600 px, cx = 319.5, cy = 239.5 (OpenCV, pixel centres),
//!   at (0.5, 0, 1.0) m looking straight down; `base_from_camera` rotation diag(1, -1, -1)
//!   (image right = base +x, image down = base -y). No distortion.
//! * Depth: planar metres x 10 000 (`depth_scale_m` = 0.0001), 0 = invalid.
//! * TCP: `flange_from_tcp` = [0, 0, 0.145, 0, 0, pi/2] (pendant format): 0.145 m out of the
//!   flange, tool x along the fingers' closing direction.
//!
//! ## Where the assets come from
//!
//! `scripts/setup.sh` fetches robosuite 1.5.2 (MIT) from PyPI into `.deps/`; the scene is
//! generated from it at start-up ([`scene`]). See [`assets`] for how the path is found.
//!
//! ## Modules
//!
//! [`scene`] builds the MJCF, [`objects`] the scenarios, [`motion`] the set-point ramps,
//! [`cell`] the devices, [`camera`] rendering and publishing, [`mod@env`] the training API.

pub mod assets;
pub mod camera;
pub mod cell;
pub mod convex;
pub mod domains;
pub mod env;
pub mod error;
pub mod inspect;
pub mod mesh;
pub mod mesh_io;
pub mod mesh_object;
pub mod mesh_repair;
pub mod motion;
pub mod object_set;
pub mod objects;
pub mod scene;
pub mod twin;
mod world;
mod xml;

pub use camera::{
    CameraOptions, DEFAULT_DEPTH_SCALE_M, PublisherConfig, PublisherStats, SimCamera, run_camera_publisher,
};
pub use cell::{CellConfig, HOME_JOINTS, ObjectState, Pacing, SimArm, SimCell, SimGripper, Snapshot};
pub use env::{
    AttemptExecution, EnvConfig, EnvSnapshot, Episode, EpisodeRules, EpisodeStatus, SimAttempt, SimEnv,
    default_primitive, pin_malloc_mmap_threshold,
};
pub use error::{MeshError, SimError, SimResult};
pub use objects::{BlockShape, ObjectShape, ObjectSource, ObjectSpec, Scenario};
pub use scene::{DriveMode, SceneConfig, TopCamera, flange_from_tcp};
pub use world::ContactEvent;

/// The most used items: `use hpsg_sim::prelude::*`.
pub mod prelude {
    pub use crate::{
        AttemptExecution, CameraOptions, CellConfig, EnvConfig, EpisodeStatus, Pacing, Scenario, SimArm, SimAttempt,
        SimCamera, SimCell, SimEnv, SimError, SimGripper,
    };
    pub use hpsg_hal::devices::{Arm, GraspCommand, GraspPlan, Gripper, MotionLimits, MoveOptions};
    pub use hpsg_hal::frame::RgbdFrame;
}
