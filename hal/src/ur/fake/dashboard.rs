//! The fake controller's dashboard server (port 29999 on a real controller): a line
//! protocol, greeting `Connected: Universal Robots Dashboard Server`, one reply line per
//! command, with the replies of PolyScope 5:
//!
//! | command | reply |
//! |---|---|
//! | `robotmode` | `Robotmode: RUNNING` |
//! | `safetymode` / `safetystatus` | `Safetymode: NORMAL` / `Safetystatus: NORMAL` |
//! | `power on` / `power off` | `Powering on` / `Powering off` |
//! | `brake release` | `Brake releasing` |
//! | `unlock protective stop` | `Protective stop releasing`, or within the unlock delay `Cannot unlock protective stop until 5s after occurrence. Always inspect cause of protective stop before unlocking` |
//! | `close safety popup` / `close popup` | `closing safety popup` / `closing popup` |
//! | `is in remote control` | `true` / `false` |
//! | `PolyscopeVersion` | `URSoftware 5.11.1.108318 (Mar 22 2021)` (from the configured version) |
//! | `quit` | `Disconnected`, then the server closes |
//! | anything else | `could not understand: '<command>'` |
//!
//! `power on` moves the simulated robot mode from `POWER_OFF` to `IDLE`, `brake release` from
//! `IDLE` to `RUNNING` (immediately; a real arm takes seconds).

use super::Inner;
use crate::ur::dashboard::GREETING;
use crate::ur::modes::RobotMode;
use std::io::{self, BufRead, BufReader, Write};
use std::net::TcpStream;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

/// The reply to one command line, and whether the server closes after it.
fn reply(inner: &Inner, command: &str) -> (String, bool) {
    let now = Instant::now();
    let mut sim = super::lock(&inner.sim);
    sim.update(now);
    let text = match command {
        "robotmode" => format!("Robotmode: {}", sim.robot_mode.name().unwrap_or("UNKNOWN")),
        "safetymode" => format!("Safetymode: {}", sim.safety_mode.name().unwrap_or("UNKNOWN")),
        "safetystatus" => format!("Safetystatus: {}", sim.safety_mode.name().unwrap_or("UNKNOWN")),
        "power on" => {
            if sim.robot_mode == RobotMode::PowerOff {
                sim.robot_mode = RobotMode::Idle;
            }
            "Powering on".into()
        }
        "power off" => {
            sim.robot_mode = RobotMode::PowerOff;
            "Powering off".into()
        }
        "brake release" => {
            if sim.robot_mode == RobotMode::Idle {
                sim.robot_mode = RobotMode::Running;
            }
            "Brake releasing".into()
        }
        "unlock protective stop" => {
            if sim.unlock_protective_stop(now, inner.config.unlock_delay) {
                "Protective stop releasing".into()
            } else {
                "Cannot unlock protective stop until 5s after occurrence. Always inspect cause of protective stop \
                 before unlocking"
                    .into()
            }
        }
        "close safety popup" => "closing safety popup".into(),
        "close popup" => "closing popup".into(),
        "is in remote control" => inner.config.remote_control.to_string(),
        "PolyscopeVersion" => {
            let v = inner.config.version;
            format!("URSoftware {}.{}.{}.{} (Mar 22 2021)", v.major, v.minor, v.bugfix, v.build)
        }
        "quit" => return ("Disconnected".into(), true),
        other => format!("could not understand: '{other}'"),
    };
    (text, false)
}

/// Serves one dashboard connection.
pub(super) fn serve(stream: TcpStream, inner: Arc<Inner>) {
    if let Err(e) = run(stream, &inner) {
        tracing::debug!(error = %e, "fake dashboard connection ended");
    }
}

fn run(mut stream: TcpStream, inner: &Inner) -> io::Result<()> {
    stream.write_all(format!("{GREETING}\n").as_bytes())?;
    stream.set_read_timeout(Some(Duration::from_millis(20)))?;
    let mut reader = BufReader::new(stream.try_clone()?);
    let mut line = String::new();
    loop {
        if inner.stopping.load(Ordering::Acquire) {
            return Ok(());
        }
        match reader.read_line(&mut line) {
            Ok(0) => return Ok(()),
            Ok(_) => {
                let command = line.trim_end_matches(['\r', '\n']).trim().to_owned();
                line.clear();
                super::lock(&inner.dashboard_log).push(command.clone());
                let (text, close) = reply(inner, &command);
                stream.write_all(format!("{text}\n").as_bytes())?;
                if close {
                    return Ok(());
                }
            }
            Err(e) if matches!(e.kind(), io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut) => {}
            Err(e) => return Err(e),
        }
    }
}
