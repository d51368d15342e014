//! The host side of the rig link: turning motion into step segments, keeping
//! the host and MCU clocks in step, and the protocol of
//! `firmware-protocol/README.md` over a serial device.
//!
//! The hardware boundary is [`MotionLink`]: the session code depends only on
//! it; [`serial::SerialLink`] implements it for a real device (the simulated
//! rig's pty included).

pub mod axes;
pub mod clock;
pub mod events;
pub mod health;
pub mod pace;
pub mod scale;
pub mod serial;
pub mod session;
pub mod steps;

use std::sync::Arc;

use firmware_protocol::message::{HostMessage, McuMessage, MessageError, RefuseReason, ShutdownReason};

/// Why the link or a run over it stopped. The OS's errors are kept as
/// sources (`std::error::Error::source`), shared so the error stays `Clone`.
#[derive(Debug, Clone, thiserror::Error)]
pub enum LinkError {
    /// The device could not be opened.
    #[error("cannot open {device}")]
    Open {
        /// Device path.
        device: String,
        /// The OS's (or serialport's) error.
        #[source]
        source: Arc<serialport::Error>,
    },
    /// The path is not a serial device at all.
    #[error("{device} is not a serial device ({reason}): give the motion controller's port, such as /dev/ttyACM0")]
    NotSerial {
        /// Device path.
        device: String,
        /// What it is instead.
        reason: String,
    },
    /// The device went away or stopped acknowledging; never silently reconnected.
    #[error("rig disconnected: {0}")]
    Disconnected(String),
    /// Reading or writing the device failed: it went away.
    #[error("rig disconnected: {what} failed")]
    Io {
        /// `read` or `write`.
        what: &'static str,
        /// The OS's error.
        #[source]
        source: Arc<std::io::Error>,
    },
    /// A message of ours does not encode; it was not sent.
    #[error("cannot encode {message}")]
    Encode {
        /// The message, as debug text.
        message: String,
        /// Why.
        #[source]
        source: MessageError,
    },
    /// The MCU sent a frame whose payload is not a message.
    #[error("malformed message from the MCU")]
    Malformed(#[source] MessageError),
    /// The MCU answered outside the protocol (version, clock).
    #[error("protocol error: {0}")]
    Protocol(String),
    /// No answer in time.
    #[error("timed out waiting for {0}")]
    Timeout(&'static str),
    /// The MCU shut down.
    #[error("the MCU shut down: {reason:?} at MCU clock {clock}")]
    Shutdown {
        /// Its reason.
        reason: ShutdownReason,
        /// When.
        clock: u64,
    },
    /// The MCU refused a message the run depends on.
    #[error("the MCU refused {command} (frame seq {seq}): {reason:?}")]
    Refused {
        /// The refused message's name.
        command: &'static str,
        /// Its frame's sequence number.
        seq: u8,
        /// Why.
        reason: RefuseReason,
    },
    /// The MCU rebooted during the session.
    #[error("the MCU was reset during the run")]
    Reset,
    /// The host stopped the run: a check failed while it ran.
    #[error("fault: {0}")]
    Fault(String),
    /// The motion does not fit the axis limits; nothing was moved.
    #[error("refused before any motion: {0}")]
    Limits(String),
}

/// Errors compare by what they say (the OS errors they wrap have no equality).
impl PartialEq for LinkError {
    fn eq(&self, other: &Self) -> bool {
        std::mem::discriminant(self) == std::mem::discriminant(other) && self.to_string() == other.to_string()
    }
}

/// A link to the motion firmware: send host messages, receive MCU messages
/// with their arrival time on the session's [`crate::clock::HostClock`].
/// Implemented by the serial device and test doubles.
/// Its futures are `Send`, so a run can stream on any tokio worker.
pub trait MotionLink: Send {
    /// Queues one message for reliable, ordered delivery.
    fn send(&mut self, msg: HostMessage) -> impl std::future::Future<Output = Result<(), LinkError>> + Send;
    /// The next message from the MCU and when it arrived [host s].
    fn recv(&mut self) -> impl std::future::Future<Output = Result<(McuMessage, f64), LinkError>> + Send;
    /// The clock arrivals are stamped on: the session's one clock.
    fn clock(&self) -> crate::clock::Clock;
    /// The wire's health as the link's own thread measures it, for the
    /// operator's view; `None` where there is no wire (a test double).
    fn health(&self) -> Option<Arc<health::LinkHealth>> {
        None
    }
}
