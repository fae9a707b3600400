//! [`FakeUr`]: a fake UR controller on loopback for tests (and for running the cell without
//! an arm): an RTDE server ([`rtde`]), a dashboard server ([`dashboard`]) and a script port
//! ([`script`]) over one simulated arm ([`sim`]).
//!
//! Both listen on the configured addresses (ephemeral loopback ports by default; the
//! ur_rtde peer test binds the fixed RTDE port 30004 because ur_rtde's receive interface
//! cannot be pointed elsewhere). Fault injection:
//! * [`FakeUr::protective_stop`]: safety mode `PROTECTIVE_STOP` in RTDE and the dashboard,
//!   motion halts; the dashboard's `unlock protective stop` clears it after
//!   [`FakeUrConfig::unlock_delay`];
//! * [`FakeUr::drop_connections`]: every open RTDE and dashboard connection is shut down;
//! * [`FakeUr::set_stalled`]: RTDE data packages stop (the connection stays open).
//!
//! Each injection marks the command log ([`FakeUr::mark_commands`] does it by hand):
//! [`FakeUr::commands_since_mark`] is what the client sent after the fault, as the
//! controller saw it.

pub mod dashboard;
pub mod rtde;
pub mod script;
pub mod sim;

use crate::kinematics::Joints;
use crate::ur::command::Command;
use crate::ur::modes::RobotMode;
use crate::ur::rtde::package::ControllerVersion;
use crate::ur::state::UrState;
use sim::Sim;
use std::f64::consts::FRAC_PI_2;
use std::io;
use std::net::{Shutdown, SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// The fake's behaviour.
#[derive(Debug, Clone, PartialEq)]
pub struct FakeUrConfig {
    pub rtde_addr: SocketAddr,
    pub dashboard_addr: SocketAddr,
    pub script_addr: SocketAddr,
    /// A program runs from the start (otherwise commands wait for an upload on the script
    /// port).
    pub program_running: bool,
    /// The URControl version it reports (5.x: e-Series, 500 Hz).
    pub version: ControllerVersion,
    pub initial_q: Joints,
    pub robot_mode: RobotMode,
    /// Input registers answered `IN_USE`.
    pub inputs_in_use: Vec<String>,
    /// Output variables answered `NOT_FOUND` although the fake knows them (an older
    /// PolyScope).
    pub missing_outputs: Vec<String>,
    /// How long after a protective stop the dashboard refuses to unlock it (5 s on a real
    /// controller).
    pub unlock_delay: Duration,
    /// The dashboard's `is in remote control`.
    pub remote_control: bool,
}

impl Default for FakeUrConfig {
    fn default() -> Self {
        let loopback = SocketAddr::from(([127, 0, 0, 1], 0));
        Self {
            rtde_addr: loopback,
            dashboard_addr: loopback,
            script_addr: loopback,
            program_running: false,
            version: ControllerVersion { major: 5, minor: 11, bugfix: 1, build: 108318 },
            initial_q: [0.0, -FRAC_PI_2, FRAC_PI_2, -FRAC_PI_2, -FRAC_PI_2, 0.0],
            robot_mode: RobotMode::Running,
            inputs_in_use: Vec::new(),
            missing_outputs: Vec::new(),
            unlock_delay: Duration::from_secs(5),
            remote_control: true,
        }
    }
}

/// What one RTDE connection did (published when it ends).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SessionLog {
    pub protocol_version: Option<u16>,
    pub asked_version: bool,
    pub output_names: Vec<String>,
    pub output_frequency_hz: Option<f64>,
    pub input_names: Vec<String>,
    pub started: bool,
    pub paused: bool,
    pub data_packages_sent: u64,
    pub input_packages: u64,
}

pub(crate) fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

struct Inner {
    config: FakeUrConfig,
    sim: Mutex<Sim>,
    stopping: AtomicBool,
    stalled: AtomicBool,
    connections: Mutex<Vec<TcpStream>>,
    sessions: Mutex<Vec<SessionLog>>,
    commands: Mutex<Vec<Command>>,
    /// Length of `commands` at the last fault injection (or [`FakeUr::mark_commands`]).
    command_mark: Mutex<Option<usize>>,
    dashboard_log: Mutex<Vec<String>>,
    programs: Mutex<Vec<Result<String, String>>>,
}

/// The running fake controller; stops (and closes every connection) on drop.
pub struct FakeUr {
    inner: Arc<Inner>,
    rtde_addr: SocketAddr,
    dashboard_addr: SocketAddr,
    script_addr: SocketAddr,
    threads: Vec<JoinHandle<()>>,
}

#[derive(Clone, Copy, PartialEq, Eq)]
enum Port {
    Rtde,
    Dashboard,
    Script,
}

fn accept_loop(listener: TcpListener, inner: Arc<Inner>, port: Port) {
    let mut workers: Vec<JoinHandle<()>> = Vec::new();
    while !inner.stopping.load(Ordering::Acquire) {
        match listener.accept() {
            Ok((stream, _)) => {
                if stream.set_nonblocking(false).is_err() {
                    continue;
                }
                if let Ok(clone) = stream.try_clone() {
                    lock(&inner.connections).push(clone);
                }
                let inner2 = inner.clone();
                match port {
                    Port::Rtde => {
                        let session = {
                            let mut sessions = lock(&inner.sessions);
                            sessions.push(SessionLog::default());
                            sessions.len() - 1
                        };
                        workers.push(std::thread::spawn(move || rtde::serve(stream, inner2, session)));
                    }
                    Port::Dashboard => workers.push(std::thread::spawn(move || dashboard::serve(stream, inner2))),
                    Port::Script => workers.push(std::thread::spawn(move || script::serve(stream, inner2))),
                }
            }
            Err(e) if e.kind() == io::ErrorKind::WouldBlock => std::thread::sleep(Duration::from_millis(2)),
            Err(e) => {
                tracing::warn!(error = %e, "fake UR accept failed");
                std::thread::sleep(Duration::from_millis(10));
            }
        }
    }
    for w in workers {
        let _ = w.join();
    }
}

impl FakeUr {
    /// Binds the three servers and starts them.
    pub fn spawn(config: FakeUrConfig) -> io::Result<Self> {
        let rtde = TcpListener::bind(config.rtde_addr)?;
        let dash = TcpListener::bind(config.dashboard_addr)?;
        let script = TcpListener::bind(config.script_addr)?;
        for l in [&rtde, &dash, &script] {
            l.set_nonblocking(true)?;
        }
        let (rtde_addr, dashboard_addr, script_addr) = (rtde.local_addr()?, dash.local_addr()?, script.local_addr()?);
        let inner = Arc::new(Inner {
            sim: Mutex::new(Sim::new(config.initial_q, config.robot_mode, config.program_running)),
            config,
            stopping: AtomicBool::new(false),
            stalled: AtomicBool::new(false),
            connections: Mutex::new(Vec::new()),
            sessions: Mutex::new(Vec::new()),
            commands: Mutex::new(Vec::new()),
            command_mark: Mutex::new(None),
            dashboard_log: Mutex::new(Vec::new()),
            programs: Mutex::new(Vec::new()),
        });
        let threads = [(rtde, Port::Rtde), (dash, Port::Dashboard), (script, Port::Script)]
            .into_iter()
            .map(|(listener, port)| {
                let inner = inner.clone();
                std::thread::spawn(move || accept_loop(listener, inner, port))
            })
            .collect();
        Ok(Self { inner, rtde_addr, dashboard_addr, script_addr, threads })
    }

    /// The RTDE server's address.
    pub fn rtde_addr(&self) -> SocketAddr {
        self.rtde_addr
    }
    /// The dashboard server's address.
    pub fn dashboard_addr(&self) -> SocketAddr {
        self.dashboard_addr
    }
    /// The script port's address.
    pub fn script_addr(&self) -> SocketAddr {
        self.script_addr
    }

    /// Every program received on the script port: its text, or why it was refused.
    pub fn programs(&self) -> Vec<Result<String, String>> {
        lock(&self.inner.programs).clone()
    }

    /// The state the fake would send now.
    pub fn state(&self) -> UrState {
        let now = Instant::now();
        let mut sim = lock(&self.inner.sim);
        sim.update(now);
        sim.state(now)
    }

    /// Injects a protective stop (and marks the command log).
    pub fn protective_stop(&self) {
        lock(&self.inner.sim).protective_stop(Instant::now());
        self.mark_commands();
    }

    /// Sets the external force on the TCP (N): a contact for the motion script's guard.
    pub fn set_external_force(&self, force_n: f64) {
        lock(&self.inner.sim).external_force_n = force_n;
    }

    /// Sets the simulated robot mode.
    pub fn set_robot_mode(&self, mode: RobotMode) {
        lock(&self.inner.sim).robot_mode = mode;
    }

    /// Stops (or resumes) the RTDE data packages of every connection (stopping them marks
    /// the command log).
    pub fn set_stalled(&self, stalled: bool) {
        self.inner.stalled.store(stalled, Ordering::Release);
        if stalled {
            self.mark_commands();
        }
    }

    /// Shuts down every open RTDE and dashboard connection (and marks the command log).
    pub fn drop_connections(&self) {
        self.mark_commands();
        self.close_connections();
    }

    fn close_connections(&self) {
        for c in lock(&self.inner.connections).drain(..) {
            let _ = c.shutdown(Shutdown::Both);
        }
    }

    /// Marks the command log: [`FakeUr::commands_since_mark`] starts here.
    pub fn mark_commands(&self) {
        let n = lock(&self.inner.commands).len();
        *lock(&self.inner.command_mark) = Some(n);
    }

    /// The commands received since the last mark (a fault injection); `None` before any.
    pub fn commands_since_mark(&self) -> Option<Vec<Command>> {
        let mark = (*lock(&self.inner.command_mark))?;
        Some(lock(&self.inner.commands).get(mark..).map(<[Command]>::to_vec).unwrap_or_default())
    }

    /// The commands the simulated motion script received, in order.
    pub fn commands(&self) -> Vec<Command> {
        lock(&self.inner.commands).clone()
    }

    /// What each RTDE connection did so far.
    pub fn sessions(&self) -> Vec<SessionLog> {
        lock(&self.inner.sessions).clone()
    }

    /// Waits until the log of the `index`-th RTDE connection satisfies `done` (logs update
    /// after every control package and when the connection ends).
    pub fn wait_session(
        &self,
        index: usize,
        timeout: Duration,
        done: impl Fn(&SessionLog) -> bool,
    ) -> Option<SessionLog> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(s) = self.sessions().get(index)
                && done(s)
            {
                return Some(s.clone());
            }
            if Instant::now() >= deadline {
                return None;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// The dashboard command lines received, in order.
    pub fn dashboard_commands(&self) -> Vec<String> {
        lock(&self.inner.dashboard_log).clone()
    }
}

impl Drop for FakeUr {
    fn drop(&mut self) {
        self.inner.stopping.store(true, Ordering::Release);
        self.close_connections();
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}
