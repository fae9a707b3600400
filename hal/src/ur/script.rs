//! The URScript side of the link: [`Program`] (a checked URScript program: `def name():` or
//! `sec name():` in column 0, a final `end`), [`motion_program`] (the motion script that
//! reads commands from the RTDE input registers and acknowledges them through the output
//! registers, in the style of ur_rtde's control script), and [`upload`] to the controller's
//! script port (30002, the secondary client interface: a program sent there replaces the
//! running one and starts).
//!
//! The motion script follows [`crate::ur::command`]: a new value in the sequence register is
//! a new command; `movej`/`movel` run in a thread so that a later command (a stop) can kill
//! them; the acknowledged sequence and the status are written to the output registers, so
//! the driver confirms every command from the controller's state, never by sleeping.
//!
//! Checked here: the program's structure and that it uses exactly the recipe's registers
//! (against the fake controller, which runs it as the simulated script). Not checked here:
//! the URScript interpreter of a real controller (the first real-cell run must confirm it).

use super::command::{
    ACCELERATION_REGISTER, ACK_REGISTER, CommandKind, FORCE_LIMIT_REGISTER, KIND_REGISTER, SEQUENCE_REGISTER,
    SPEED_REGISTER, STATUS_REGISTER, ScriptStatus, TARGET_REGISTER,
};
use crate::geometry::UrPose;
use std::io::Write;
use std::net::{Shutdown, SocketAddr, TcpStream, ToSocketAddrs};
use std::time::Duration;

/// The controller's script port (secondary client interface).
pub const SCRIPT_PORT: u16 = 30002;

/// Why a program is not a URScript program, or could not be sent.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ScriptError {
    #[error("URScript program must start with `def <name>():` or `sec <name>():` in column 0, starts with {0:?}")]
    NoHeader(String),
    #[error("URScript program must end with `end` in column 0, ends with {0:?}")]
    NoEnd(String),
    #[error("URScript program is empty")]
    Empty,
    #[error("cannot resolve script address {addr}: {reason}")]
    Resolve { addr: String, reason: String },
    #[error("cannot send the program to {addr}: {reason}")]
    Send { addr: SocketAddr, reason: String },
}

/// A URScript program with a `def`/`sec` header and a final `end`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Program {
    name: String,
    text: String,
}

impl Program {
    /// Checks the structure of `text`.
    pub fn new(text: impl Into<String>) -> Result<Self, ScriptError> {
        let text = text.into();
        let mut lines = text.lines().filter(|l| !l.trim().is_empty());
        let first = lines.next().ok_or(ScriptError::Empty)?;
        let last = lines.next_back().unwrap_or(first);
        let name = ["def ", "sec "]
            .iter()
            .find_map(|kw| first.strip_prefix(kw))
            .and_then(|rest| rest.trim_end().strip_suffix("():"))
            .filter(|n| !n.is_empty() && n.chars().all(|c| c.is_ascii_alphanumeric() || c == '_'))
            .ok_or_else(|| ScriptError::NoHeader(first.chars().take(40).collect()))?
            .to_owned();
        if last.trim_end() != "end" {
            return Err(ScriptError::NoEnd(last.chars().take(40).collect()));
        }
        let text = if text.ends_with('\n') { text } else { format!("{text}\n") };
        Ok(Self { name, text })
    }
    /// The program's name (after `def`).
    pub fn name(&self) -> &str {
        &self.name
    }
    /// The program text (ends with a newline).
    pub fn text(&self) -> &str {
        &self.text
    }
}

/// The motion script, with the active TCP set to `flange_from_tcp` (so `actual_TCP_pose` and
/// `movel` refer to the gripper's TCP).
pub fn motion_program(flange_from_tcp: &UrPose) -> Program {
    let tcp = flange_from_tcp.to_array().map(|v| format!("{v:.6}")).join(", ");
    let force = FORCE_LIMIT_REGISTER;
    let contact = ScriptStatus::ContactStop.code();
    let seq = SEQUENCE_REGISTER;
    let kind_reg = KIND_REGISTER;
    let (speed, accel) = (SPEED_REGISTER, ACCELERATION_REGISTER);
    let (ack, status) = (ACK_REGISTER, STATUS_REGISTER);
    let target: Vec<String> = (0..6).map(|i| format!("read_input_float_register({})", TARGET_REGISTER + i)).collect();
    let target = target.join(", ");
    let (movej, movel, stopj, stopl) =
        (CommandKind::MoveJ.code(), CommandKind::MoveL.code(), CommandKind::StopJ.code(), CommandKind::StopL.code());
    let idle = CommandKind::Idle.code();
    let (busy, done, refused) = (ScriptStatus::Busy.code(), ScriptStatus::Done.code(), ScriptStatus::Refused.code());
    let text = format!(
        "def hpsg_motion():
  textmsg(\"hpsg_motion: RTDE register contract 1\")
  set_tcp(p[{tcp}])
  global cmd_kind = 0
  global cmd_target = [0, 0, 0, 0, 0, 0]
  global cmd_speed = 0.1
  global cmd_accel = 0.1
  global cmd_force = 0.0
  global moving = False
  global motion_thrd = 0
  thread motion():
    if cmd_kind == {movej}:
      movej(cmd_target, a=cmd_accel, v=cmd_speed)
    else:
      movel(cmd_target, a=cmd_accel, v=cmd_speed)
    end
    enter_critical
    moving = False
    write_output_integer_register({status}, {done})
    exit_critical
  end
  write_output_integer_register({status}, 0)
  write_output_integer_register({ack}, read_input_integer_register({seq}))
  last_seq = read_input_integer_register({seq})
  while True:
    seq = read_input_integer_register({seq})
    if seq != last_seq:
      last_seq = seq
      kind = read_input_integer_register({kind_reg})
      if moving:
        kill motion_thrd
        moving = False
      end
      if kind == {movej} or kind == {movel}:
        cmd_kind = kind
        cmd_target = [{target}]
        cmd_speed = read_input_float_register({speed})
        cmd_accel = read_input_float_register({accel})
        cmd_force = read_input_float_register({force})
        write_output_integer_register({status}, {busy})
        moving = True
        motion_thrd = run motion()
      elif kind == {stopj}:
        stopj(read_input_float_register({accel}))
        write_output_integer_register({status}, {done})
      elif kind == {stopl}:
        stopl(read_input_float_register({accel}))
        write_output_integer_register({status}, {done})
      elif kind != {idle}:
        write_output_integer_register({status}, {refused})
      end
      write_output_integer_register({ack}, seq)
    end
    if moving and cmd_force > 0 and force() > cmd_force:
      kill motion_thrd
      moving = False
      stopl(cmd_accel)
      write_output_integer_register({status}, {contact})
    end
    sync()
  end
end
"
    );
    // Fixed structure: `Program::new` accepts it (tested).
    Program { name: "hpsg_motion".into(), text }
}

/// Sends `program` to the controller's script port and closes the connection.
pub fn upload(host: &str, port: u16, program: &Program, timeout: Duration) -> Result<(), ScriptError> {
    let addr_text = format!("{host}:{port}");
    let addr = addr_text
        .to_socket_addrs()
        .map_err(|e| ScriptError::Resolve { addr: addr_text.clone(), reason: e.to_string() })?
        .next()
        .ok_or_else(|| ScriptError::Resolve { addr: addr_text.clone(), reason: "no address".into() })?;
    let send = |e: std::io::Error| ScriptError::Send { addr, reason: e.to_string() };
    let mut stream = TcpStream::connect_timeout(&addr, timeout).map_err(send)?;
    stream.set_write_timeout(Some(timeout)).map_err(send)?;
    stream.write_all(program.text().as_bytes()).map_err(send)?;
    stream.flush().map_err(send)?;
    stream.shutdown(Shutdown::Write).map_err(send)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn programs_need_a_header_and_an_end_in_column_0() {
        let p = Program::new("def move():\n  movej([0,0,0,0,0,0])\nend").expect("valid");
        assert_eq!(p.name(), "move");
        assert!(p.text().ends_with("end\n"));
        assert!(Program::new("sec s():\n  x = 1\nend\n\n").is_ok());
        assert!(matches!(Program::new("  def move():\nend"), Err(ScriptError::NoHeader(_))));
        assert!(matches!(Program::new("def move:\nend"), Err(ScriptError::NoHeader(_))));
        assert!(matches!(Program::new("def move():\n  x = 1\n"), Err(ScriptError::NoEnd(_))));
        assert_eq!(Program::new("\n \n"), Err(ScriptError::Empty));
    }

    #[test]
    fn the_motion_program_uses_the_recipe_registers() {
        let p = motion_program(&UrPose::from_array([0.0, 0.0, 0.15, 0.0, 0.0, 0.0]));
        assert_eq!(Program::new(p.text()), Ok(p.clone()));
        assert_eq!(p.name(), "hpsg_motion");
        let t = p.text();
        assert!(t.starts_with("def hpsg_motion():\n") && t.ends_with("\nend\n"), "{t}");
        assert!(t.contains("read_input_integer_register(0)") && t.contains("read_input_integer_register(1)"));
        assert!(t.contains("set_tcp(p[0.000000, 0.000000, 0.150000, 0.000000, 0.000000, 0.000000])"), "{t}");
        assert!(t.contains("force() > cmd_force") && t.contains("write_output_integer_register(1, 4)"));
        for i in 0..9 {
            assert!(t.contains(&format!("read_input_float_register({i})")), "register {i}");
        }
        assert!(!t.contains("read_input_float_register(9)"));
        assert!(t.contains("write_output_integer_register(0, seq)"));
        assert!(t.contains("write_output_integer_register(1, 1)") && t.contains("write_output_integer_register(1, 2)"));
        assert!(t.contains("stopj(read_input_float_register(7))") && t.contains("kill motion_thrd"));
        // Every block opened is closed: `def`, `thread`, `while`, `if` against `end`.
        let opens = t
            .lines()
            .map(str::trim_start)
            .filter(|l| ["def ", "thread ", "while ", "if "].iter().any(|k| l.starts_with(k)))
            .count();
        let ends = t.lines().filter(|l| l.trim() == "end").count();
        assert_eq!(opens, ends, "{t}");
    }
}
