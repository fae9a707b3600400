//! The fake controller's script port (30002 on a real controller): every connection sends
//! one URScript program and closes. A program with a `def`/`sec` header and a final `end`
//! ([`crate::ur::script::Program`]) "runs": the simulated motion script starts executing
//! commands and `runtime_state` becomes PLAYING. Anything else is logged as a compile error
//! and changes nothing, as a controller would refuse it.

use super::Inner;
use crate::ur::script::Program;
use std::io::{self, Read};
use std::net::TcpStream;
use std::sync::Arc;
use std::time::Duration;

/// Reads one program (until the client closes, at most 1 MiB, 2 s) and runs it.
pub(super) fn serve(mut stream: TcpStream, inner: Arc<Inner>) {
    let mut text = Vec::new();
    let result = stream
        .set_read_timeout(Some(Duration::from_secs(2)))
        .and_then(|()| (&mut stream).take(1 << 20).read_to_end(&mut text).map(|_| ()));
    let outcome = match result {
        Err(e) if !matches!(e.kind(), io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut) => Err(e.to_string()),
        _ => Program::new(String::from_utf8_lossy(&text).into_owned()).map_err(|e| e.to_string()),
    };
    match &outcome {
        Ok(program) => {
            super::lock(&inner.sim).start_program();
            tracing::info!(name = program.name(), "fake UR: program started");
        }
        Err(e) => tracing::warn!(error = %e, "fake UR: program refused"),
    }
    super::lock(&inner.programs).push(outcome.map(|p| p.text().to_owned()));
}
