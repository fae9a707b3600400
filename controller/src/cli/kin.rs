//! `hpsg kin …`: UR5e forward and inverse kinematics, printed as JSON.

use anyhow::Context;
use clap::{Args, Subcommand};
use hpsg_hal::geometry::UrPose;
use hpsg_hal::kinematics::{ParamSet, fk_report, ik_report, parse_joints};
use std::process::ExitCode;

#[derive(Debug, Subcommand)]
pub enum KinCmd {
    /// Flange and TCP pose for joint angles (radians).
    Fk(FkArgs),
    /// All IK solutions for a TCP pose (pendant format x,y,z,rx,ry,rz).
    Ik(IkArgs),
}

#[derive(Debug, Args)]
pub struct Common {
    /// `official` (real UR5e DH) or `sim` (the MuJoCo model's numbers).
    #[arg(long, default_value = "official")]
    pub params: ParamSet,
    /// flange_from_tcp as x,y,z,rx,ry,rz (m, rad); zeros = flange.
    #[arg(long, default_value = "0,0,0,0,0,0", allow_hyphen_values = true)]
    pub tcp: UrPose,
}

#[derive(Debug, Args)]
pub struct FkArgs {
    /// q1,…,q6 in radians.
    #[arg(long, allow_hyphen_values = true)]
    pub joints: String,
    #[command(flatten)]
    pub common: Common,
}

#[derive(Debug, Args)]
pub struct IkArgs {
    /// TCP pose x,y,z,rx,ry,rz (m, rad) in the base frame, or p[...].
    #[arg(long, allow_hyphen_values = true)]
    pub pose: UrPose,
    /// Sort solutions by distance to these joints (q1,…,q6, radians).
    #[arg(long, allow_hyphen_values = true)]
    pub near: Option<String>,
    #[command(flatten)]
    pub common: Common,
}

pub fn run(cmd: KinCmd) -> anyhow::Result<ExitCode> {
    let json = match cmd {
        KinCmd::Fk(a) => {
            let q = parse_joints(&a.joints).context("parsing --joints")?;
            serde_json::to_string_pretty(&fk_report(&q, &a.common.params.params(), &a.common.tcp)?)?
        }
        KinCmd::Ik(a) => {
            let near = a.near.as_deref().map(parse_joints).transpose().context("parsing --near")?;
            let report = ik_report(&a.pose, &a.common.params.params(), &a.common.tcp, near.as_ref())
                .context("inverse kinematics")?;
            serde_json::to_string_pretty(&report)?
        }
    };
    println!("{json}");
    Ok(ExitCode::SUCCESS)
}
