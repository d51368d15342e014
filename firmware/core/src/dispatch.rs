//! One host message: what the MCU does with it, and what it refuses
//! (sections 4.1, 5 and 6 of the spec).

use firmware_protocol::message::{
    self, Action, HostMessage, McuMessage, RefuseReason, ShutdownReason, UNPARSED_COMMAND,
};
use firmware_protocol::PROTOCOL_VERSION;

use crate::actions::Scheduled;
use crate::firmware::Firmware;
use crate::hal::Board;

impl Firmware {
    /// Decodes and handles the payload of host frame `seq`, received at `now`.
    pub(crate) fn dispatch<B: Board>(&mut self, payload: &[u8], seq: u8, now: u64, board: &mut B) {
        let outcome = match message::decode::<HostMessage>(payload) {
            Ok(msg) => self.handle(msg, now, board).map_err(|r| (msg.index(), r)),
            Err(_) => Err((UNPARSED_COMMAND, RefuseReason::Malformed)),
        };
        if let Err((command, reason)) = outcome {
            self.stats.refused += 1;
            self.reply(McuMessage::Refused { seq, command, reason });
        }
    }

    fn handle<B: Board>(&mut self, msg: HostMessage, now: u64, board: &mut B) -> Result<(), RefuseReason> {
        let shut = self.shutdown.is_some();
        match msg {
            HostMessage::Identify { protocol_version } => self.identify(protocol_version, board)?,
            HostMessage::GetClock => self.reply(McuMessage::Clock { clock: now }),
            HostMessage::Heartbeat => {}
            _ if !self.identified => return Err(RefuseReason::NotIdentified),
            HostMessage::EmergencyStop => self.shut_down(ShutdownReason::EmergencyStop, now, board),
            HostMessage::ClearShutdown => {
                if board.estop_active() {
                    return Err(RefuseReason::EStopActive);
                }
                if shut {
                    self.shutdown = None;
                    board.cleared();
                }
            }
            HostMessage::ConfigureTelemetry { period_ticks } => {
                self.telemetry_period = u64::from(period_ticks);
                self.next_telemetry = now;
            }
            // Allowed while shut down: a controlled-stop path must not meet errors, and there is nothing to stop.
            HostMessage::Halt { axis } => self.axes[axis].stop(),
            HostMessage::Schedule { clock, action } => self.schedule(clock, action, now, board)?,
            HostMessage::CancelAction { action } => self.actions.cancel(action),
            _ if shut => return Err(RefuseReason::ShutDown),
            _ => self.handle_motion(msg, now, board)?,
        }
        Ok(())
    }

    /// `Identify`: the handshake's answer, or `VersionMismatch` (and not identified).
    fn identify<B: Board>(&mut self, protocol_version: u16, board: &B) -> Result<(), RefuseReason> {
        if protocol_version != PROTOCOL_VERSION {
            self.identified = false;
            return Err(RefuseReason::VersionMismatch);
        }
        self.identified = true;
        let cfg = self.cfg;
        self.reply(McuMessage::Identify {
            protocol_version: PROTOCOL_VERSION,
            firmware_version: cfg.firmware_version,
            clock_hz: cfg.clock_hz,
            receive_window: cfg.window() as u8,
            heartbeat_timeout_ms: cfg.heartbeat_timeout_ms,
            shutdown: self.shutdown,
            outputs: board.output_count(),
            axes: cfg.axes,
        });
        Ok(())
    }

    /// The messages that move an axis, once identified and not shut down.
    fn handle_motion<B: Board>(&mut self, msg: HostMessage, now: u64, board: &mut B) -> Result<(), RefuseReason> {
        match msg {
            HostMessage::ResetStepClock { axis, clock } => {
                let a = &mut self.axes[axis];
                if !self.cfg.axes[axis].present {
                    self.shut_down(ShutdownReason::AxisAbsent, now, board);
                } else if a.is_busy() {
                    return Err(RefuseReason::AxisBusy);
                } else {
                    a.reset_step_clock(clock);
                }
            }
            HostMessage::Home {
                axis,
                dir,
                interval,
                max_steps,
            } => {
                let a = &mut self.axes[axis];
                if a.is_busy() && self.cfg.axes[axis].present {
                    return Err(RefuseReason::AxisBusy);
                }
                if let Err(reason) = a.start_homing(dir, interval, max_steps, now) {
                    self.shut_down(reason, now, board);
                }
            }
            HostMessage::ReplaceAfter { axis, .. } if self.axes[axis].is_homing() => {
                return Err(RefuseReason::AxisBusy)
            }
            HostMessage::ReplaceAfter { axis, clock } => {
                // 1 ms ahead at least: the cut must not fall before this message is acted on.
                if clock < now + u64::from(self.cfg.clock_hz / 1000) {
                    return Err(RefuseReason::TooLate);
                }
                let (last_step_clock, position) = self.axes[axis].truncate_after(clock);
                self.reply(McuMessage::Replaced {
                    axis,
                    last_step_clock,
                    position,
                });
            }
            HostMessage::QueueStep { axis, .. } if self.axes[axis].is_homing() => return Err(RefuseReason::AxisBusy),
            HostMessage::QueueStep {
                axis,
                dir,
                interval,
                count,
                add,
                more,
            } => {
                if let Err(reason) = self.axes[axis].queue(dir, interval, count, add, more, now) {
                    self.shut_down(reason, now, board);
                }
            }
            // Every other message is handled by `handle` before it gets here.
            _ => {}
        }
        Ok(())
    }

    /// A timed action. While shut down, only outputs that move no motor are
    /// accepted: the clamp, general outputs, and drivers off.
    fn schedule<B: Board>(&mut self, clock: u64, action: Action, now: u64, board: &mut B) -> Result<(), RefuseReason> {
        match action {
            Action::EnableDrivers { on: true } if self.shutdown.is_some() => return Err(RefuseReason::ShutDown),
            Action::Output { index, .. } if index >= board.output_count() => return Err(RefuseReason::NoSuchOutput),
            _ => {}
        }
        if clock == 0 {
            self.execute(action, 0, now, board);
        } else if clock < now {
            self.shut_down(ShutdownReason::ActionInPast, now, board);
        } else if self.actions.push(Scheduled { clock, action }).is_err() {
            self.shut_down(ShutdownReason::ActionQueueFull, now, board);
        }
        Ok(())
    }
}
