//! `hpsg gripper …`: bring-up of a Robotiq 2F-85 on its serial port (activate, open,
//! close, status), one JSON object on stdout per command, exit code 2 with the driver's
//! message on any failure.
//!
//! Each command is one process: it opens the port, does its one thing and closes it. A
//! 2F-85 faults (`gFLT 0x09`) after a second without traffic, so a command that finds
//! the gripper not ready refuses to move it unless `--activate` is given, which runs the
//! activation (a full stroke of the fingers) first.

use anyhow::Context;
use clap::{Args, Subcommand};
use hpsg_hal::gripper::{Gripper, GripperStatus};
use hpsg_hal::robotiq::{Robotiq2f85, Robotiq2f85Config};
use serde::Serialize;
use std::process::ExitCode;

#[derive(Debug, Subcommand)]
pub enum GripperCmd {
    /// Activate (clear, then set rACT, and wait for gSTA = 3). Idempotent.
    Activate(PortArgs),
    /// Open fully.
    Open(MoveArgs),
    /// Close fully; `object` tells whether something is held.
    Close(MoveArgs),
    /// Read the status registers.
    Status(PortArgs),
}

#[derive(Debug, Args)]
pub struct PortArgs {
    /// Serial port of the gripper (`/dev/ttyUSB0`).
    #[arg(long)]
    pub port: String,
    /// Modbus unit id.
    #[arg(long, default_value_t = hpsg_hal::robotiq::registers::UNIT_ID)]
    pub unit_id: u8,
}

#[derive(Debug, Args)]
pub struct MoveArgs {
    #[command(flatten)]
    pub port: PortArgs,
    /// Finger speed as a fraction of the 2F-85's range (0 = 20 mm/s, 1 = 150 mm/s).
    #[arg(long, default_value_t = 0.5)]
    pub speed: f64,
    /// Grip force as a fraction of the 2F-85's range (0 = 20 N, 1 = 235 N).
    #[arg(long, default_value_t = 0.5)]
    pub force: f64,
    /// Activate first when the gripper is not ready (reset, or a fault such as the
    /// communication timeout). Without it, a gripper that is not ready is not moved.
    #[arg(long)]
    pub activate: bool,
}

/// What every command prints.
#[derive(Debug, Serialize)]
struct StatusJson {
    port: String,
    activated: bool,
    /// The gOBJ meaning (`moving`, `contact_opening`, `contact_closing`, `at_position`).
    object: hpsg_hal::gripper::ObjectDetection,
    object_held: bool,
    /// 0 open .. 1 closed (gPO / 255).
    position: f64,
    /// 0 open .. 1 closed (gPR / 255).
    requested_position: f64,
    /// The gFLT meaning (`none` when there is no fault).
    fault: hpsg_hal::gripper::GripperFault,
    fault_code: u8,
}

impl StatusJson {
    fn new(port: &str, s: &GripperStatus) -> Self {
        Self {
            port: port.to_owned(),
            activated: s.ready(),
            object: s.object,
            object_held: s.object_held(),
            position: s.position,
            requested_position: s.requested_position,
            fault: s.fault,
            fault_code: s.fault.code(),
        }
    }
}

fn open(a: &PortArgs) -> anyhow::Result<Robotiq2f85> {
    let config = Robotiq2f85Config { unit_id: a.unit_id, ..Robotiq2f85Config::new(a.port.clone()) };
    Robotiq2f85::open(config).with_context(|| format!("opening the 2F-85 on {}", a.port))
}

/// Opens the gripper for a motion: ready, or activated first when `--activate` is given.
fn ready_for_motion(a: &MoveArgs) -> anyhow::Result<Robotiq2f85> {
    let mut g = open(&a.port)?;
    let now = g.status().with_context(|| format!("reading the status on {}", a.port.port))?;
    if !now.ready() {
        anyhow::ensure!(
            a.activate,
            "the gripper on {} is not ready (activation {:?}, fault {}); nothing was moved. \
             Run `hpsg gripper activate`, or pass --activate",
            a.port.port,
            now.activation,
            now.fault
        );
        g.activate().with_context(|| format!("activating the 2F-85 on {}", a.port.port))?;
    }
    Ok(g)
}

pub fn run(cmd: GripperCmd) -> anyhow::Result<ExitCode> {
    let (port, status) = match cmd {
        GripperCmd::Activate(a) => {
            let s = open(&a)?.activate().with_context(|| format!("activating the 2F-85 on {}", a.port))?;
            (a.port, s)
        }
        GripperCmd::Status(a) => {
            let s = open(&a)?.status().with_context(|| format!("reading the status on {}", a.port))?;
            (a.port, s)
        }
        GripperCmd::Open(a) => {
            let s = ready_for_motion(&a)?
                .open(a.speed, a.force)
                .with_context(|| format!("opening the fingers on {}", a.port.port))?;
            (a.port.port, s)
        }
        GripperCmd::Close(a) => {
            let s = ready_for_motion(&a)?
                .close(a.speed, a.force)
                .with_context(|| format!("closing the fingers on {}", a.port.port))?;
            (a.port.port, s)
        }
    };
    println!("{}", serde_json::to_string_pretty(&StatusJson::new(&port, &status))?);
    Ok(ExitCode::SUCCESS)
}
