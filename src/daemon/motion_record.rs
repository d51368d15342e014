//! The executed motion, `motion.csv`: every command that moves an axis, as
//! it went to the MCU, and every report of the MCU that changes what runs
//! (a cut applied, a homing's end, a shutdown, a refusal), in the order the
//! MCU processed them (the link is ordered, and the reel streams nothing
//! between a `ReplaceAfter` and its answer). Segments are Klipper's
//! `(interval, count, add)` from the axis's step clock, so replaying the file
//! gives the clock and the position of every step: L1(t), L̇1(t) and the
//! table angle to the step, whatever the closed loop did.
//!
//! The record is a [`MotionLink`] between the session and the real link, so
//! nothing in the session knows of it; its rows go to the logger on the
//! run's log channel (a full channel is a logger fault, as for telemetry).

use std::sync::Arc;

use firmware_protocol::message::{Axis, HostMessage, McuMessage};
use tokio::sync::mpsc;

use super::capture::Shared;
use super::outcome::AbortReason;
use super::records::LogMsg;
use crate::clock::Clock;
pub use crate::csv_rows::run::MotionRow;
use crate::link::{LinkError, MotionLink};

/// `link`, every motion command and report recorded on `log`.
#[derive(Debug)]
pub struct Recorded<L> {
    link: L,
    /// `None` once the record is closed.
    log: Option<mpsc::Sender<LogMsg>>,
    shared: Arc<Shared>,
    /// The next telemetry sample's positions are recorded: at the start and
    /// after a halt or shutdown, where the file alone cannot tell them.
    anchor: bool,
}

impl<L> Recorded<L> {
    /// Records `link`'s motion on `log`; `shared` takes a logger fault.
    pub fn new(link: L, log: mpsc::Sender<LogMsg>, shared: Arc<Shared>) -> Self {
        Self {
            link,
            log: Some(log),
            shared,
            anchor: true,
        }
    }

    /// Ends the record (the logger ends when every sender has gone); what
    /// the link carries from here on is not recorded.
    pub fn close_record(&mut self) {
        self.log = None;
    }

    fn record(&self, row: MotionRow) {
        let Some(log) = &self.log else { return };
        if let Err(mpsc::error::TrySendError::Full(_)) = log.try_send(LogMsg::Motion(row)) {
            self.shared.raise(AbortReason::Logger {
                detail: "it cannot keep up with the motion record: stopping rather than losing data".into(),
            });
        }
    }
}

impl<L: MotionLink> MotionLink for Recorded<L> {
    async fn send(&mut self, msg: HostMessage) -> Result<(), LinkError> {
        let host_s = self.link.clock().now_s();
        if let Some(row) = sent(&msg, host_s) {
            self.record(row);
        }
        if matches!(msg, HostMessage::Halt { .. } | HostMessage::EmergencyStop) {
            self.anchor = true;
        }
        self.link.send(msg).await
    }

    async fn recv(&mut self) -> Result<(McuMessage, f64), LinkError> {
        let (msg, host_s) = self.link.recv().await?;
        match &msg {
            McuMessage::Telemetry { clock, position, .. } if self.anchor => {
                self.anchor = false;
                for axis in Axis::ALL {
                    self.record(MotionRow {
                        position: Some(position[axis]),
                        ..MotionRow::at(host_s, "position", Some(axis), Some(*clock))
                    });
                }
            }
            McuMessage::Shutdown { .. } | McuMessage::Homed { found: false, .. } => self.anchor = true,
            _ => {}
        }
        if let Some(row) = received(&msg, host_s) {
            self.record(row);
        }
        Ok((msg, host_s))
    }

    fn clock(&self) -> Clock {
        self.link.clock()
    }

    fn health(&self) -> Option<Arc<crate::link::health::LinkHealth>> {
        self.link.health()
    }
}

/// The row of a host message that moves an axis or sets its step clock.
fn sent(msg: &HostMessage, host_s: f64) -> Option<MotionRow> {
    Some(match *msg {
        HostMessage::ResetStepClock { axis, clock } => {
            MotionRow::at(host_s, "reset_step_clock", Some(axis), Some(clock))
        }
        HostMessage::QueueStep {
            axis,
            dir,
            interval,
            count,
            add,
            ..
        } => MotionRow {
            dir: Some(MotionRow::dir_name(dir)),
            interval: Some(interval),
            count: Some(count),
            add: Some(add),
            ..MotionRow::at(host_s, "segment", Some(axis), None)
        },
        HostMessage::ReplaceAfter { axis, clock } => MotionRow::at(host_s, "replace_after", Some(axis), Some(clock)),
        HostMessage::Halt { axis } => MotionRow::at(host_s, "halt", Some(axis), None),
        HostMessage::Home { axis, .. } => MotionRow::at(host_s, "home", Some(axis), None),
        HostMessage::EmergencyStop => MotionRow::at(host_s, "emergency_stop", None, None),
        _ => return None,
    })
}

/// The row of an MCU report that changes what runs.
fn received(msg: &McuMessage, host_s: f64) -> Option<MotionRow> {
    Some(match *msg {
        McuMessage::Replaced {
            axis,
            last_step_clock,
            position,
        } => MotionRow {
            position: Some(position),
            ..MotionRow::at(host_s, "replaced", Some(axis), Some(last_step_clock))
        },
        McuMessage::Homed { axis, found, clock, .. } => MotionRow {
            position: found.then_some(0),
            ..MotionRow::at(host_s, "homed", Some(axis), Some(clock))
        },
        McuMessage::Shutdown { clock, .. } => MotionRow::at(host_s, "shutdown", None, Some(clock)),
        McuMessage::Refused { command, .. } => MotionRow {
            detail: Some(HostMessage::name_of(command)),
            ..MotionRow::at(host_s, "refused", None, None)
        },
        _ => return None,
    })
}
