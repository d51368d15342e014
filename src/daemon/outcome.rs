//! How a run ends, as types: [`RunStatus`] and, for an aborted run, its
//! [`AbortReason`], both in `summary.json` (serde) and matched on by the CLI
//! and `reproduce`, never compared as strings.

use std::fmt;

use serde::{Deserialize, Serialize};

use crate::link::LinkError;

/// Where a run is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RunStatus {
    /// Still running (a crash leaves this in `summary.json`).
    #[default]
    Running,
    /// Ran to rest as planned.
    Completed,
    /// Ended early by the operator's controlled stop (Ctrl-C, or the
    /// monitor's stop button): the reel halted, the table ramped down, and
    /// the records are complete up to the stop; the [`AbortReason`] is
    /// [`AbortReason::Operator`].
    Stopped,
    /// Ended early otherwise; see the [`AbortReason`].
    Aborted,
}

impl fmt::Display for RunStatus {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::Running => "running",
            Self::Completed => "completed",
            Self::Stopped => "stopped",
            Self::Aborted => "aborted",
        })
    }
}

/// Why a run was aborted.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum AbortReason {
    /// The operator stopped it (Ctrl-C or the monitor's stop button: a
    /// controlled stop; Ctrl-C twice: an emergency stop).
    Operator {
        /// An emergency stop (a second Ctrl-C) rather than a controlled one.
        emergency: bool,
        /// Where the stop came from.
        #[serde(default)]
        from: StopSource,
    },
    /// The run's endpoints could not be started or opened: the serial
    /// device, the simulated rig or QEMU (not started, exited, or no pty
    /// printed within the start-up allowance). Nothing was sent to an MCU.
    StartUp {
        /// What failed, with its context.
        detail: String,
    },
    /// Refused before any motion: a check, the connection, the camera.
    BeforeMotion {
        /// What was refused, with its context.
        detail: String,
    },
    /// Placing the rig failed: homing the slider or the reel, or driving it
    /// into place (no switch found, a shutdown meanwhile). The table had not turned.
    Placement {
        /// What failed, with its context.
        detail: String,
    },
    /// The link failed: disconnect, no answer, a protocol error, an MCU reboot.
    Link {
        /// The link's error.
        detail: String,
    },
    /// The MCU shut down by itself.
    McuShutdown {
        /// Its reason (`firmware_protocol::message::ShutdownReason`).
        reason: String,
        /// When [MCU ticks].
        clock: u64,
    },
    /// The MCU refused a message the run depends on.
    Refused {
        /// The message.
        command: String,
        /// Why (`RefuseReason`).
        reason: String,
    },
    /// A check of the host failed while the run went on (table rate, clamp release, limits).
    Check {
        /// Which and by how much.
        detail: String,
    },
    /// The camera or the tracking failed.
    Camera {
        /// What happened.
        detail: String,
    },
    /// The logger could not keep up or write.
    Logger {
        /// What happened.
        detail: String,
    },
    /// The host's own software failed where no other reason applies (a task
    /// that panicked, a file that could not be written): the records are as
    /// far as they got.
    Host {
        /// The error, with its context.
        detail: String,
    },
}

/// Where an operator's stop came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StopSource {
    /// Ctrl-C (SIGINT) in the terminal that runs the daemon.
    #[default]
    Terminal,
    /// The stop button of the monitor's page (`--monitor`), with its token.
    Monitor,
}

impl AbortReason {
    /// The reason for a link error during the run.
    pub fn from_link(e: &LinkError) -> Self {
        match e {
            LinkError::Shutdown { reason, clock } => Self::McuShutdown {
                reason: format!("{reason:?}"),
                clock: *clock,
            },
            LinkError::Refused { command, reason, .. } => Self::Refused {
                command: (*command).to_string(),
                reason: format!("{reason:?}"),
            },
            LinkError::Fault(_) | LinkError::Limits(_) => Self::Check { detail: chain(e) },
            _ => Self::Link { detail: chain(e) },
        }
    }
}

/// An error and its sources, `outer: inner: ...` (the OS's reason included).
fn chain(e: &dyn std::error::Error) -> String {
    let mut s = e.to_string();
    let mut next = e.source();
    while let Some(c) = next {
        s.push_str(": ");
        s.push_str(&c.to_string());
        next = c.source();
    }
    s
}

impl fmt::Display for AbortReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Operator {
                emergency: false,
                from: StopSource::Terminal,
            } => f.write_str("stopped by the operator (Ctrl-C): reel halted, table ramped down"),
            Self::Operator {
                emergency: false,
                from: StopSource::Monitor,
            } => f.write_str("stopped by the operator (the monitor's stop button): reel halted, table ramped down"),
            Self::Operator { emergency: true, .. } => f.write_str("emergency stop by the operator (a second Ctrl-C)"),
            Self::StartUp { detail } => write!(f, "the run's endpoints did not start: {detail}"),
            Self::BeforeMotion { detail } => write!(f, "refused before any motion: {detail}"),
            Self::Placement { detail } => write!(f, "placing the rig failed before the table turned: {detail}"),
            Self::Link { detail } => write!(f, "link: {detail}"),
            Self::McuShutdown { reason, clock } => write!(f, "the MCU shut down: {reason} at MCU clock {clock}"),
            Self::Refused { command, reason } => write!(f, "the MCU refused {command}: {reason}"),
            Self::Check { detail } => write!(f, "{detail}"),
            Self::Camera { detail } => write!(f, "camera: {detail}"),
            Self::Logger { detail } => write!(f, "logger: {detail}"),
            Self::Host { detail } => write!(f, "the host failed: {detail}"),
        }
    }
}

/// A request judged infeasible or off limits before anything moved or ran
/// (a profile outside the rig's limits, an infeasible plan): the command
/// line exits with code 3 when an error's chain holds one.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{0}")]
pub struct Refused(pub String);

/// Context marking an error of placing the rig (homing, positioning): the
/// run aborts as [`AbortReason::Placement`], not as refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("placing the rig failed")]
pub struct PlacementFailed;

#[cfg(test)]
mod tests {
    use super::*;
    use firmware_protocol::message::ShutdownReason;

    #[test]
    fn an_mcu_shutdown_keeps_its_reason_and_clock_and_serialises_tagged() {
        let r = AbortReason::from_link(&LinkError::Shutdown {
            reason: ShutdownReason::HeartbeatTimeout,
            clock: 42,
        });
        assert_eq!(
            r,
            AbortReason::McuShutdown {
                reason: "HeartbeatTimeout".into(),
                clock: 42
            }
        );
        let json = serde_json::to_string(&r).expect("json");
        assert_eq!(
            json,
            r#"{"kind":"mcu_shutdown","reason":"HeartbeatTimeout","clock":42}"#
        );
        let back: AbortReason = serde_json::from_str(&json).expect("back");
        // An OS error is kept as the source and reaches the reason's words.
        let io = LinkError::Io {
            what: "read",
            source: std::sync::Arc::new(std::io::Error::from_raw_os_error(5)),
        };
        assert!(std::error::Error::source(&io).is_some());
        let AbortReason::Link { detail } = AbortReason::from_link(&io) else {
            panic!("a link error")
        };
        assert!(
            detail.starts_with("rig disconnected: read failed: ") && detail.len() > 32,
            "{detail}"
        );
        assert_eq!(back, r);
        assert_eq!(serde_json::to_string(&RunStatus::Aborted).expect("json"), "\"aborted\"");
    }

    #[test]
    fn a_message_that_does_not_parse_or_encode_keeps_the_protocol_crates_error() {
        let bad = firmware_protocol::message::decode::<firmware_protocol::message::McuMessage>(&[0xff, 0xff])
            .expect_err("not a message");
        let AbortReason::Link { detail } = AbortReason::from_link(&LinkError::Malformed(bad)) else {
            panic!("a link error")
        };
        assert_eq!(detail, "malformed message from the MCU: not a valid message");
        let e = LinkError::Encode {
            message: "Heartbeat".into(),
            source: firmware_protocol::message::MessageError::TooLong,
        };
        let AbortReason::Link { detail } = AbortReason::from_link(&e) else {
            panic!("a link error")
        };
        assert_eq!(detail, "cannot encode Heartbeat: longer than a frame's payload");
    }
}
