//! `hpsg-twin`: the MuJoCo twin as a device process (its own binary, so the deploy binary
//! `hpsg` never links MuJoCo or EGL; `hpsg sim` starts it as a child process).
//!
//! Like the real cell, where the camera, the UR controller and the gripper are separate
//! devices, the twin runs apart from the controller:
//!
//! * a **camera thread** renders the top RGB-D camera from the live physics state and
//!   publishes it on iceoryx2 at a fixed rate (it sees the arm move, as a real camera would);
//! * the **device link** (TCP, [`hpsg_hal::link`]) serves the arm and the gripper to one
//!   controller at a time (command channel in the main thread, status channels on their own
//!   threads), plus the twin's own typed requests ([`TwinRequest`]): reset, begin/end an
//!   attempt (ground truth), objects remaining, a scripted grasp, a front-view picture.
//!
//! Fault injection for hardware-in-the-loop tests (`--inject KIND@ATTEMPT`, repeatable):
//! `protective-stop@N` latches a protective stop as the N-th attempt (counted over the
//! process) starts its descent; `gripper-fault@N` makes the gripper report 0x0E
//! (over-current) as the N-th attempt starts closing. Both then behave like the real
//! devices: refusing commands until the stop is cleared / the gripper re-activated.
//!
//! The first line on stdout is `{"listening": "127.0.0.1:PORT", "service": "…"}` so a
//! parent process (`hpsg sim`, the tests) can connect.

use crate::cell::{SimArm, SimGripper};
use crate::env::{EnvConfig, ExternalAttempt, SimEnv};
use anyhow::Context;
use hpsg_hal::devices::GraspPhase;
use hpsg_hal::link::{AttemptTruth, DeviceServer, TwinReply, TwinRequest, bind, serve_connection, spawn_acceptor};
use std::io::Write;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// Settings of a twin process.
#[derive(Debug, Clone)]
pub struct ServeOptions {
    pub scenario: String,
    /// Objects per episode of an `objects:DIR` scenario.
    pub objects: Option<u32>,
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
    /// The episode's attempt limit and stuck rule: the controller's (its cell file's
    /// `[episode]`), passed down so the twin never ends an episode the controller goes on
    /// with (a blocks30 episode may take 90 attempts; the twin's own default is 30).
    pub rules: crate::env::EpisodeRules,
}

/// Which device fault an [`Injection`] raises.
#[derive(Debug, Clone, Copy, PartialEq, Eq, strum::EnumString, strum::Display)]
#[strum(serialize_all = "kebab-case")]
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

impl std::str::FromStr for Injection {
    type Err = String;
    /// `protective-stop@3`, `gripper-fault@1`.
    fn from_str(s: &str) -> Result<Self, String> {
        let usage = || format!("'{s}': expected KIND@ATTEMPT with KIND protective-stop or gripper-fault");
        let (kind, attempt) = s.split_once('@').ok_or_else(usage)?;
        let fault: InjectedFault = kind.parse().map_err(|_| usage())?;
        let attempt: u32 = attempt.parse().map_err(|_| usage())?;
        if attempt == 0 {
            return Err(format!("'{s}': attempts count from 1"));
        }
        Ok(Self { fault, attempt })
    }
}

impl std::fmt::Display for Injection {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}@{}", self.fault, self.attempt)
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

/// The name the twin gives in the link's handshake.
pub const DEVICE_NAME: &str = "mujoco-twin";

impl DeviceServer for TwinServer {
    type Arm = SimArm;
    type Gripper = SimGripper;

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
    fn twin(&mut self, request: TwinRequest) -> Result<TwinReply, String> {
        match request {
            TwinRequest::Reset { seed } => {
                self.attempt = None;
                self.env.reset(seed).map_err(|e| format!("reset failed: {e}"))?;
                Ok(TwinReply::Reset { objects: self.env.objects_remaining() })
            }
            TwinRequest::BeginAttempt { command } => {
                let a =
                    self.env.begin_external_attempt(&command).map_err(|e| format!("cannot start the attempt: {e}"))?;
                self.attempt = Some(a);
                self.attempts_begun += 1;
                Ok(TwinReply::Done)
            }
            TwinRequest::EndAttempt => {
                let pending = self.attempt.take().ok_or("no attempt in progress (begin one first)")?;
                let a = self
                    .env
                    .end_external_attempt(pending, None)
                    .map_err(|e| format!("cannot judge the attempt: {e}"))?;
                Ok(TwinReply::Truth(AttemptTruth {
                    success: a.record.success,
                    collision: a.record.collision,
                    scene_changed: a.record.scene_changed.unwrap_or(false),
                    objects_remaining: a.objects_remaining,
                    objects_lost: a.lost.len(),
                }))
            }
            TwinRequest::ObjectsRemaining => Ok(TwinReply::Objects(self.env.objects_remaining())),
            TwinRequest::OracleGrasp => Ok(TwinReply::Oracle(self.env.oracle_grasp())),
            TwinRequest::FrontPng { path } => {
                self.env.save_front_png(&path).map_err(|e| format!("front view: {e}"))?;
                Ok(TwinReply::Done)
            }
        }
    }
}

/// Run the twin until `connections` controllers have come and gone, or a signal.
pub fn serve(opts: &ServeOptions) -> anyhow::Result<()> {
    let mut scenario: crate::Scenario =
        opts.scenario.parse().map_err(|e| anyhow::anyhow!("{e}")).context("--scenario")?;
    if let Some(n) = opts.objects {
        scenario = scenario.with_object_count(n).map_err(|e| anyhow::anyhow!("{e}"))?;
    }
    let config = EnvConfig { scenario, rules: opts.rules, ..EnvConfig::default() };
    let env = SimEnv::new(config).context("building the MuJoCo cell")?;
    let cell = env.cell().clone();
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&stop)).context("installing signal handler")?;
    }
    let camera = {
        let cell = cell.clone();
        let stop = Arc::clone(&stop);
        let config = crate::camera::PublisherConfig {
            service: opts.service.clone(),
            rate_hz: opts.camera_fps,
            max_frames: opts.camera_frames,
            valid_depth_every: opts.valid_depth_every,
            ..Default::default()
        };
        std::thread::Builder::new().name("sim-camera".into()).spawn(move || {
            let r = crate::camera::run_camera_publisher(&cell, &config, &stop);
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
    let addr = listener.local_addr()?;
    let (conn_tx, conn_rx) = std::sync::mpsc::channel();
    let status_cell = cell.clone();
    let acceptor = spawn_acceptor(
        listener,
        DEVICE_NAME.into(),
        Arc::clone(&stop),
        move || Box::new((status_cell.arm(), status_cell.gripper())),
        conn_tx,
    )
    .context("starting the device link's acceptor")?;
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
        match conn_rx.recv_timeout(Duration::from_millis(50)) {
            Ok(conn) => {
                tracing::info!("controller connected (command channel)");
                let stop_flag = Arc::clone(&stop);
                if let Err(e) = serve_connection(&mut server, conn, Duration::from_millis(100), &|| {
                    stop_flag.load(Ordering::Relaxed)
                }) {
                    tracing::warn!("controller link ended: {e}");
                }
                tracing::info!("controller disconnected");
                served += 1;
            }
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {}
            Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => anyhow::bail!("the device link's acceptor stopped"),
        }
    }
    stop.store(true, Ordering::Relaxed);
    if acceptor.join().is_err() {
        tracing::error!("the device link's acceptor panicked");
    }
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
