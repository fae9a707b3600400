//! [`UrFault`]: why the UR link stopped the cell. Raised by the RTDE receive thread (watchdog,
//! lost connection, protocol error, a safety mode that stops motion) and latched: the first
//! fault stays until the client is dropped (or, for a safety fault only, until
//! [`crate::ur::RtdeClient::clear_safety_fault`] finds the controller back in a mode that
//! allows motion — the cell never unlocks a protective stop on its own).

use super::modes::SafetyMode;

/// A fault of the UR link.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum UrFault {
    #[error("RTDE watchdog: no data package for {silent_s:.4} s (limit {limit_s:.4} s = {periods} periods)")]
    Watchdog { silent_s: f64, limit_s: f64, periods: u32 },
    #[error("RTDE connection lost: {reason}")]
    ConnectionLost { reason: String },
    #[error("RTDE protocol error: {reason}")]
    Protocol { reason: String },
    #[error("controller safety mode {mode:?} stops motion")]
    Safety { mode: SafetyMode },
}

impl UrFault {
    /// Whether the link itself is gone (no more state will arrive).
    pub fn is_link_fault(&self) -> bool {
        !matches!(self, Self::Safety { .. })
    }
}
