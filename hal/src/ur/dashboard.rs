//! [`DashboardClient`]: the UR dashboard server (TCP 29999), a line protocol: the server
//! greets with `Connected: Universal Robots Dashboard Server`, then answers every command
//! line with one line.
//!
//! Replies are parsed into typed values ([`RobotMode`], [`SafetyMode`], `bool`) or checked
//! against the reply the command must give (`power on` → `Powering on`, `brake release` →
//! `Brake releasing`, `unlock protective stop` → `Protective stop releasing`, `close safety
//! popup` → `closing safety popup`); anything else is a [`DashboardError`] that quotes the
//! command and the reply. [`DashboardClient::check_safety`] maps a safety mode that stops
//! motion to [`UrFault::Safety`].
//!
//! Unlocking a protective stop is an explicit call here; the cell makes it only when its
//! cell file allows it.

use super::fault::UrFault;
use super::modes::{RobotMode, SafetyMode};
use std::io::{self, BufRead, BufReader, Write};
use std::net::{SocketAddr, TcpStream, ToSocketAddrs};
use std::time::Duration;

/// The dashboard port of a UR controller.
pub const DASHBOARD_PORT: u16 = 29999;
/// The greeting every dashboard connection starts with.
pub const GREETING: &str = "Connected: Universal Robots Dashboard Server";

/// Why a dashboard exchange failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DashboardError {
    #[error("cannot resolve dashboard address {addr}: {reason}")]
    Resolve { addr: String, reason: String },
    #[error("cannot connect to the dashboard server at {addr} within {timeout:?}: {reason}")]
    Connect { addr: SocketAddr, timeout: Duration, reason: String },
    #[error("not a UR dashboard server: greeting {0:?}")]
    Greeting(String),
    #[error("no dashboard reply to {command:?} within {timeout:?}")]
    Timeout { command: String, timeout: Duration },
    #[error("dashboard server closed the connection (after {command:?})")]
    Closed { command: String },
    #[error("dashboard I/O error on {command:?}: {reason}")]
    Io { command: String, reason: String },
    #[error("dashboard command {command:?} got the unexpected reply {reply:?}")]
    UnexpectedReply { command: String, reply: String },
    #[error("the controller refused to unlock the protective stop: {0:?}")]
    UnlockRefused(String),
}

/// A connected dashboard client.
pub struct DashboardClient {
    stream: TcpStream,
    reader: BufReader<TcpStream>,
    timeout: Duration,
    line: String,
}

impl DashboardClient {
    /// Connects to `host:port`, waits for the greeting; every reply must come within
    /// `timeout`.
    pub fn connect(host: &str, port: u16, timeout: Duration) -> Result<Self, DashboardError> {
        let addr_text = format!("{host}:{port}");
        let addr = addr_text
            .to_socket_addrs()
            .map_err(|e| DashboardError::Resolve { addr: addr_text.clone(), reason: e.to_string() })?
            .next()
            .ok_or_else(|| DashboardError::Resolve { addr: addr_text.clone(), reason: "no address".into() })?;
        let stream = TcpStream::connect_timeout(&addr, timeout).map_err(|e| DashboardError::Connect {
            addr,
            timeout,
            reason: e.to_string(),
        })?;
        let io = |e: io::Error| DashboardError::Io { command: "<connect>".into(), reason: e.to_string() };
        stream.set_read_timeout(Some(timeout)).map_err(io)?;
        stream.set_write_timeout(Some(timeout)).map_err(io)?;
        stream.set_nodelay(true).map_err(io)?;
        let reader = BufReader::new(stream.try_clone().map_err(io)?);
        let mut client = Self { stream, reader, timeout, line: String::new() };
        let greeting = client.read_line("<greeting>")?;
        if !greeting.starts_with(GREETING) {
            return Err(DashboardError::Greeting(greeting));
        }
        Ok(client)
    }

    fn read_line(&mut self, command: &str) -> Result<String, DashboardError> {
        self.line.clear();
        match self.reader.read_line(&mut self.line) {
            Ok(0) => Err(DashboardError::Closed { command: command.into() }),
            Ok(_) => Ok(self.line.trim_end_matches(['\r', '\n']).to_owned()),
            Err(e) if matches!(e.kind(), io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut) => {
                Err(DashboardError::Timeout { command: command.into(), timeout: self.timeout })
            }
            Err(e) => Err(DashboardError::Io { command: command.into(), reason: e.to_string() }),
        }
    }

    /// Sends one command line and returns the reply line.
    pub fn command(&mut self, command: &str) -> Result<String, DashboardError> {
        self.stream
            .write_all(format!("{command}\n").as_bytes())
            .map_err(|e| DashboardError::Io { command: command.into(), reason: e.to_string() })?;
        self.read_line(command)
    }

    fn expect(&mut self, command: &str, reply: &str) -> Result<(), DashboardError> {
        let got = self.command(command)?;
        if got.starts_with(reply) {
            Ok(())
        } else {
            Err(DashboardError::UnexpectedReply { command: command.into(), reply: got })
        }
    }

    /// `power on` → `Powering on`.
    pub fn power_on(&mut self) -> Result<(), DashboardError> {
        self.expect("power on", "Powering on")
    }
    /// `brake release` → `Brake releasing`.
    pub fn brake_release(&mut self) -> Result<(), DashboardError> {
        self.expect("brake release", "Brake releasing")
    }
    /// `close safety popup` → `closing safety popup`.
    pub fn close_safety_popup(&mut self) -> Result<(), DashboardError> {
        self.expect("close safety popup", "closing safety popup")
    }
    /// `unlock protective stop` → `Protective stop releasing`; the controller's refusal
    /// (within 5 s of the stop) is [`DashboardError::UnlockRefused`].
    pub fn unlock_protective_stop(&mut self) -> Result<(), DashboardError> {
        let reply = self.command("unlock protective stop")?;
        if reply.starts_with("Protective stop releasing") { Ok(()) } else { Err(DashboardError::UnlockRefused(reply)) }
    }

    /// `robotmode` → `Robotmode: RUNNING`.
    pub fn robot_mode(&mut self) -> Result<RobotMode, DashboardError> {
        let reply = self.command("robotmode")?;
        reply
            .strip_prefix("Robotmode: ")
            .and_then(|name| RobotMode::from_name(name.trim()))
            .ok_or(DashboardError::UnexpectedReply { command: "robotmode".into(), reply })
    }

    /// `safetymode` → `Safetymode: NORMAL`.
    pub fn safety_mode(&mut self) -> Result<SafetyMode, DashboardError> {
        let reply = self.command("safetymode")?;
        reply
            .strip_prefix("Safetymode: ")
            .and_then(|name| SafetyMode::from_name(name.trim()))
            .ok_or(DashboardError::UnexpectedReply { command: "safetymode".into(), reply })
    }

    /// The safety mode as a cell fault: `Ok(Err(fault))` when it stops motion.
    pub fn check_safety(&mut self) -> Result<Result<SafetyMode, UrFault>, DashboardError> {
        let mode = self.safety_mode()?;
        Ok(if mode.stops_motion() { Err(UrFault::Safety { mode }) } else { Ok(mode) })
    }

    /// `is in remote control` → `true` / `false` (PolyScope ≥ 5.6).
    pub fn is_in_remote_control(&mut self) -> Result<bool, DashboardError> {
        let reply = self.command("is in remote control")?;
        match reply.trim() {
            "true" => Ok(true),
            "false" => Ok(false),
            _ => Err(DashboardError::UnexpectedReply { command: "is in remote control".into(), reply }),
        }
    }
}
