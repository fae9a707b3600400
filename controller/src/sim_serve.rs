//! `hpsg sim serve`: the MuJoCo twin as a device process.
//!
//! Like the real cell, where the camera, the UR controller and the gripper are separate
//! devices, the twin runs apart from the controller:
//!
//! * a **camera thread** renders the top RGB-D camera from the live physics state and
//!   publishes it on iceoryx2 at a fixed rate (it sees the arm move, as a real camera would);
//! * the **device link** (TCP, [`hpsg_hal::link`]) serves the arm and the gripper to one
//!   controller at a time, plus the twin's own requests:
//!   `sim_reset {seed}` → `{objects}`, `sim_begin_attempt {x,y,z,yaw}`,
//!   `sim_end_attempt` → ground truth `{success, collision, scene_changed, objects_remaining}`,
//!   `sim_oracle_grasp` → a scripted grasp from ground-truth poses (or null),
//!   `sim_front_png {path}` → a front-view picture for humans.
//!
//! Fault injection for hardware-in-the-loop tests (`--inject KIND@ATTEMPT`, repeatable):
//! `protective-stop@N` latches a protective stop as the N-th attempt (counted over the
//! process) starts its descent; `gripper-fault@N` makes the gripper report 0x0E
//! (over-current) as the N-th attempt starts closing. Both then behave like the real
//! devices: refusing commands until the stop is cleared / the gripper re-activated.
//!
//! The first line on stdout is `{"listening": "127.0.0.1:PORT", "service": "…"}` so a
//! parent process (`hpsg sim`, the tests) can connect.

use crate::cell::AttemptTruth;
use anyhow::Context;
use hpsg_hal::devices::{GraspCommand, GraspPhase};
use hpsg_hal::link::{DeviceServer, bind, serve_connection};
use hpsg_sim::cell::{SimArm, SimGripper};
use hpsg_sim::env::{EnvConfig, ExternalAttempt, SimEnv};
use std::io::Write;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// Settings of a twin process.
#[derive(Debug, Clone)]
pub struct ServeOptions {
    pub scenario: String,
    pub listen: String,
    pub service: String,
    pub camera_fps: f64,
    /// Serve this many controller connections, then exit (None: until SIGINT/SIGTERM).
    pub connections: Option<u32>,
    /// Fault injection: stop the camera after this many frames.
    pub camera_frames: Option<u64>,
    /// Fault injection: only every k-th frame has valid depth.
    pub valid_depth_every: Option<u64>,
    /// Device faults to inject during given attempts.
    pub inject: Vec<Injection>,
}

/// Which device fault an [`Injection`] raises.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InjectedFault {
    /// The arm latches a protective stop at the start of the descent.
    ProtectiveStop,
    /// The gripper reports over-current (0x0E) at the start of the close.
    GripperFault,
}

/// A device fault raised during the `attempt`-th attempt (1-based, over the twin process).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Injection {
    pub fault: InjectedFault,
    pub attempt: u32,
}

/// The command-line names of the injectable faults (parsed and printed from this table).
const INJECTED_FAULT_NAMES: [(InjectedFault, &str); 2] =
    [(InjectedFault::ProtectiveStop, "protective-stop"), (InjectedFault::GripperFault, "gripper-fault")];

impl std::str::FromStr for Injection {
    type Err = String;
    /// `protective-stop@3`, `gripper-fault@1`.
    fn from_str(s: &str) -> Result<Self, String> {
        let usage = || format!("'{s}': expected KIND@ATTEMPT with KIND protective-stop or gripper-fault");
        let (kind, attempt) = s.split_once('@').ok_or_else(usage)?;
        let fault = INJECTED_FAULT_NAMES.iter().find(|(_, n)| *n == kind).map(|(f, _)| *f).ok_or_else(usage)?;
        let attempt: u32 = attempt.parse().map_err(|_| usage())?;
        if attempt == 0 {
            return Err(format!("'{s}': attempts count from 1"));
        }
        Ok(Self { fault, attempt })
    }
}

impl std::fmt::Display for Injection {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let kind = INJECTED_FAULT_NAMES.iter().find(|(k, _)| *k == self.fault).map_or("?", |(_, n)| *n);
        write!(f, "{kind}@{}", self.attempt)
    }
}

/// The code an injected protective stop reports (`ProtectiveStopCause::Other`).
pub const INJECTED_STOP_CODE: i32 = 9001;

struct TwinServer {
    env: SimEnv,
    arm: SimArm,
    gripper: SimGripper,
    attempt: Option<ExternalAttempt>,
    /// Attempts begun since the process started (1-based number of the current one).
    attempts_begun: u32,
    inject: Vec<Injection>,
}

impl TwinServer {
    /// Raise the injected fault planned for this attempt and `phase`, once.
    fn maybe_inject(&mut self, phase: GraspPhase) {
        let due = |i: &Injection| {
            i.attempt == self.attempts_begun
                && matches!(
                    (i.fault, phase),
                    (InjectedFault::ProtectiveStop, GraspPhase::Descend)
                        | (InjectedFault::GripperFault, GraspPhase::Close)
                )
        };
        let Some(k) = self.inject.iter().position(due) else { return };
        let injection = self.inject.remove(k);
        tracing::warn!(%injection, "fault injection: raising a device fault");
        match injection.fault {
            InjectedFault::ProtectiveStop => {
                self.env.cell().inject_protective_stop(INJECTED_STOP_CODE);
            }
            InjectedFault::GripperFault => {
                self.env.cell().inject_gripper_fault(hpsg_hal::devices::GripperFault::Overcurrent);
            }
        }
    }
}

impl DeviceServer for TwinServer {
    type Arm = SimArm;
    type Gripper = SimGripper;

    fn name(&self) -> String {
        "mujoco-twin".into()
    }
    fn arm(&mut self) -> &mut SimArm {
        &mut self.arm
    }
    fn gripper(&mut self) -> &mut SimGripper {
        &mut self.gripper
    }
    fn phase(&mut self, phase: GraspPhase) {
        if let Some(a) = self.attempt.as_mut() {
            a.phase(phase);
        }
        self.maybe_inject(phase);
    }
    fn handle_extension(&mut self, name: &str, args: serde_json::Value) -> Result<serde_json::Value, String> {
        match name {
            "sim_reset" => {
                let seed = args["seed"].as_u64().ok_or("sim_reset needs {\"seed\": u64}")?;
                self.attempt = None;
                self.env.reset(seed).map_err(|e| format!("reset failed: {e}"))?;
                Ok(serde_json::json!({ "objects": self.env.objects_remaining() }))
            }
            "sim_begin_attempt" => {
                let command: GraspCommand = serde_json::from_value(args)
                    .map_err(|e| format!("sim_begin_attempt needs a grasp command: {e}"))?;
                let a =
                    self.env.begin_external_attempt(&command).map_err(|e| format!("cannot start the attempt: {e}"))?;
                self.attempt = Some(a);
                self.attempts_begun += 1;
                Ok(serde_json::Value::Null)
            }
            "sim_end_attempt" => {
                let pending = self.attempt.take().ok_or("no attempt in progress (send sim_begin_attempt first)")?;
                let a = self
                    .env
                    .end_external_attempt(pending, None)
                    .map_err(|e| format!("cannot judge the attempt: {e}"))?;
                let truth = AttemptTruth {
                    success: a.record.success,
                    collision: a.record.collision,
                    scene_changed: a.record.scene_changed.unwrap_or(false),
                    objects_remaining: a.objects_remaining,
                };
                serde_json::to_value(truth).map_err(|e| e.to_string())
            }
            "sim_objects_remaining" => Ok(serde_json::json!(self.env.objects_remaining())),
            "sim_oracle_grasp" => serde_json::to_value(self.env.oracle_grasp()).map_err(|e| e.to_string()),
            "sim_front_png" => {
                let path = args["path"].as_str().ok_or("sim_front_png needs {\"path\": string}")?;
                self.env.save_front_png(std::path::Path::new(path)).map_err(|e| format!("front view: {e}"))?;
                Ok(serde_json::Value::Null)
            }
            _ => Err(format!("unknown extension request '{name}'")),
        }
    }
}

/// Run the twin until `connections` controllers have come and gone, or a signal.
pub fn serve(opts: &ServeOptions) -> anyhow::Result<()> {
    let scenario = opts.scenario.parse().map_err(|e| anyhow::anyhow!("{e}")).context("--scenario")?;
    let config = EnvConfig { scenario, ..EnvConfig::default() };
    let env = SimEnv::new(config).context("building the MuJoCo cell")?;
    let cell = env.cell().clone();
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&stop)).context("installing signal handler")?;
    }
    let camera = {
        let cell = cell.clone();
        let stop = Arc::clone(&stop);
        let config = hpsg_sim::camera::PublisherConfig {
            service: opts.service.clone(),
            rate_hz: opts.camera_fps,
            max_frames: opts.camera_frames,
            valid_depth_every: opts.valid_depth_every,
            ..Default::default()
        };
        std::thread::Builder::new().name("sim-camera".into()).spawn(move || {
            let r = hpsg_sim::camera::run_camera_publisher(&cell, &config, &stop);
            match &r {
                Err(e) => {
                    tracing::error!("sim camera stopped: {e}");
                    // Without a camera the twin is no twin: stop the whole process.
                    stop.store(true, Ordering::Relaxed);
                }
                Ok(stats) if config.max_frames.is_some() => {
                    tracing::warn!(frames = stats.frames, "sim camera stopped after its frame limit (fault injection)")
                }
                Ok(_) => {}
            }
            r
        })?
    };
    let listener = bind(&opts.listen)?;
    listener.set_nonblocking(true)?;
    let addr = listener.local_addr()?;
    {
        let mut out = std::io::stdout().lock();
        writeln!(out, "{}", serde_json::json!({ "listening": addr.to_string(), "service": opts.service }))?;
        out.flush()?;
    }
    tracing::info!(%addr, service = %opts.service, "MuJoCo twin ready");
    let mut server = TwinServer {
        arm: cell.arm(),
        gripper: cell.gripper(),
        env,
        attempt: None,
        attempts_begun: 0,
        inject: opts.inject.clone(),
    };
    let mut served = 0;
    while !stop.load(Ordering::Relaxed) && opts.connections.is_none_or(|n| served < n) {
        match listener.accept() {
            Ok((stream, peer)) => {
                stream.set_nonblocking(false)?;
                tracing::info!(%peer, "controller connected");
                let stop_flag = Arc::clone(&stop);
                if let Err(e) = serve_connection(&mut server, stream, Duration::from_millis(100), &|| {
                    stop_flag.load(Ordering::Relaxed)
                }) {
                    tracing::warn!("controller link ended: {e}");
                }
                tracing::info!(%peer, "controller disconnected");
                served += 1;
            }
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => std::thread::sleep(Duration::from_millis(20)),
            Err(e) => return Err(e).context("accepting a controller connection"),
        }
    }
    stop.store(true, Ordering::Relaxed);
    match camera.join() {
        Ok(Ok(stats)) => tracing::info!(frames = stats.frames, "camera thread done"),
        Ok(Err(e)) => return Err(anyhow::anyhow!("sim camera failed: {e}")),
        Err(_) => anyhow::bail!("sim camera thread panicked"),
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn injections_parse_print_and_refuse_nonsense() {
        for text in ["protective-stop@3", "gripper-fault@1"] {
            let i: Injection = text.parse().unwrap();
            assert_eq!(i.to_string(), text);
        }
        let i: Injection = "gripper-fault@12".parse().unwrap();
        assert_eq!(i, Injection { fault: InjectedFault::GripperFault, attempt: 12 });
        for bad in ["gripper-fault", "estop@1", "protective-stop@x", "protective-stop@0", "@2"] {
            assert!(bad.parse::<Injection>().is_err(), "{bad}");
        }
    }
}
