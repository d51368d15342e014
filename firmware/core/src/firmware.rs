//! The firmware state and its clock: frames in, events executed in time
//! order, frames out.

use firmware_protocol::frame::{encode_reset, Decoder, Frame};
use firmware_protocol::link::{Link, Received};
use firmware_protocol::message::{self, Action, Axis as AxisId, FaultFlags, McuMessage, PerAxis, ShutdownReason};
use firmware_protocol::{HOST_RECEIVE_WINDOW, MAX_FRAME};

use crate::actions::{Actions, Scheduled};
use crate::axis::{Axis, HomeEvent};
use crate::config::{FirmwareConfig, MAX_RECEIVE_WINDOW};
use crate::hal::Board;

/// Messages waiting for room in the send window (spec section 3.2: sized
/// with the reservation below so that no message is ever dropped).
const TX_QUEUE: usize = 32;

/// Room a host data frame needs in the send queue before it is taken out of
/// the receive buffer (and so acknowledged): one message now (its reply, an
/// action run at once, or a shutdown) and one report later (the `ActionRan`
/// of an action it scheduled, or the `Homed` of a homing it started).
const PER_FRAME: usize = 2;

/// Buffered host frames handled by one [`Firmware::advance`].
const RX_PER_ADVANCE: usize = 2;

/// Counters for diagnostics and tests.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Stats {
    /// Data frames dropped because the receive buffer was full (a host
    /// ignoring the advertised window); they are not acknowledged.
    pub rx_overruns: u32,
    /// Byte runs dropped by the frame decoder (CRC, COBS, length, too long).
    pub bad_frames: u32,
    /// Messages refused.
    pub refused: u32,
    /// Link resets obeyed.
    pub link_resets: u32,
    /// Messages dropped because the send queue was full: never, by the
    /// reservation (a link reset empties the queue by the spec, uncounted).
    pub tx_dropped: u32,
    /// Times a host data frame waited in the receive buffer, unacknowledged,
    /// for room in the send queue (back-pressure on a host that does not
    /// acknowledge the MCU's frames).
    pub rx_held: u32,
    /// Retransmitted host frames dropped because their first copy was still
    /// buffered (not an overrun: the host kept its window).
    pub rx_held_copies: u32,
    /// The longest time between two intact host frames in a session [ticks]:
    /// how close the host came to the watchdog, measured where it counts.
    pub longest_host_silence_ticks: u64,
}

/// The firmware. See the crate docs for how a board drives it.
#[derive(Debug)]
pub struct Firmware {
    pub(crate) cfg: FirmwareConfig,
    link: Link<{ HOST_RECEIVE_WINDOW as usize }>,
    decoder: Decoder,
    rx: heapless::Deque<Frame, MAX_RECEIVE_WINDOW>,
    tx: heapless::Deque<McuMessage, TX_QUEUE>,
    in_session: bool,
    pub(crate) identified: bool,
    pub(crate) axes: PerAxis<Axis>,
    pub(crate) actions: Actions,
    pub(crate) shutdown: Option<ShutdownReason>,
    last_host_frame: u64,
    dead_reported: bool,
    pub(crate) drivers_on: bool,
    clamp_hold: bool,
    estop: bool,
    limit_switches: u8,
    pub(crate) telemetry_period: u64,
    pub(crate) next_telemetry: u64,
    pub(crate) stats: Stats,
    rate: Rate,
}

/// Ticks to and from microseconds of the link layer by multiply and shift:
/// no 128-bit division on every wake-up (a library call on a Cortex-M).
#[derive(Debug, Clone, Copy)]
struct Rate {
    /// 2^32 µs per tick.
    us_q32: u64,
    /// 2^32 ticks per µs.
    ticks_q32: u64,
}

impl Rate {
    fn new(clock_hz: u32) -> Self {
        let hz = u64::from(clock_hz.max(1));
        Self {
            us_q32: (1_000_000u64 << 32) / hz,
            ticks_q32: (hz << 32).div_ceil(1_000_000),
        }
    }

    fn us(self, ticks: u64) -> u64 {
        ((u128::from(ticks) * u128::from(self.us_q32)) >> 32) as u64
    }

    /// Rounded up: a deadline is never early.
    fn ticks(self, us: u64) -> u64 {
        (((u128::from(us) * u128::from(self.ticks_q32)) >> 32) as u64) + 1
    }
}

impl Firmware {
    /// A freshly booted MCU at clock `now`: shut down (`Reset`), drivers off,
    /// clamp holding, no session until a host resets the link.
    pub fn boot(cfg: FirmwareConfig, now: u64) -> Self {
        Self {
            cfg,
            link: Link::new(),
            decoder: Decoder::new(),
            rx: heapless::Deque::new(),
            tx: heapless::Deque::new(),
            in_session: false,
            identified: false,
            axes: cfg.axes.map(|c| Axis::new(c, cfg.clock_hz)),
            actions: Actions::default(),
            shutdown: Some(ShutdownReason::Reset),
            last_host_frame: now,
            dead_reported: false,
            drivers_on: false,
            clamp_hold: true,
            estop: false,
            limit_switches: 0,
            telemetry_period: 0,
            next_telemetry: 0,
            stats: Stats::default(),
            rate: Rate::new(cfg.clock_hz),
        }
    }

    /// Why the MCU is shut down, if it is.
    pub fn shutdown_reason(&self) -> Option<ShutdownReason> {
        self.shutdown
    }

    /// The clamp holds the subsatellite.
    pub fn clamp_hold(&self) -> bool {
        self.clamp_hold
    }

    /// The drivers are on.
    pub fn drivers_on(&self) -> bool {
        self.drivers_on
    }

    /// Executed position of an axis [steps].
    pub fn position(&self, axis: AxisId) -> i32 {
        self.axes[axis].position()
    }

    /// MCU clock of the last intact host frame.
    pub fn last_host_frame(&self) -> u64 {
        self.last_host_frame
    }

    /// A host has reset the link since boot (spec section 3.1).
    pub fn in_session(&self) -> bool {
        self.in_session
    }

    /// Counters.
    pub fn stats(&self) -> Stats {
        self.stats
    }

    /// The configuration `Identify` reports.
    pub fn config(&self) -> &FirmwareConfig {
        &self.cfg
    }

    /// Bytes from the host at MCU clock `now`. Frames are decoded here (the
    /// receive interrupt's job); data frames wait in the receive buffer for
    /// [`Firmware::advance`], which must follow.
    pub fn receive<B: Board>(&mut self, bytes: &[u8], now: u64, board: &mut B) {
        for &b in bytes {
            match self.decoder.push(b) {
                None => {}
                Some(Err(_)) => self.stats.bad_frames += 1,
                Some(Ok(frame)) => self.frame(frame, now, board),
            }
        }
    }

    /// Runs the MCU up to clock `now`: the buffered host messages, then every
    /// step, timed action, telemetry sample and watchdog deadline due by
    /// `now`, each at its own clock and in time order; then sends what is due.
    pub fn advance<B: Board>(&mut self, now: u64, board: &mut B) {
        // A few host frames per call: a burst of them must not hold up the steps due meanwhile.
        self.process_rx(now, board, RX_PER_ADVANCE, false);
        self.estop = board.estop_active();
        self.limit_switches = board.limit_switches();
        if self.shutdown.is_none() {
            if self.estop {
                self.shut_down(ShutdownReason::EStopInput, now, board);
            } else if self.limit_switches & self.present_mask() & !self.homing_mask() != 0 {
                self.shut_down(ShutdownReason::LimitSwitch, now, board);
            }
        }
        while let Some(t) = self.next_event(now) {
            self.run_event(t, board);
        }
        if self.shutdown.is_none() && now > self.watchdog_deadline() {
            self.shut_down(ShutdownReason::HeartbeatTimeout, self.watchdog_deadline(), board);
        }
        self.flush(now, board);
    }

    /// The clock of the next timed action, if one waits: a board whose
    /// alarm wakes late can wake early for it and wait out the rest.
    pub fn next_action(&self) -> Option<u64> {
        self.actions.next_due()
    }

    /// The next clock at which [`Firmware::advance`] has work (the alarm).
    pub fn next_wake(&self) -> Option<u64> {
        if !self.rx.is_empty() && self.room_for_a_frame() {
            // Host frames still buffered: at once. (Held back, they wait for
            // the host's acknowledgements, which come with bytes: a receive.)
            return Some(0);
        }
        let mut t = self.next_event(u64::MAX);
        let mut at = |c: Option<u64>| {
            if let Some(c) = c {
                t = Some(t.map_or(c, |x: u64| x.min(c)));
            }
        };
        if self.shutdown.is_none() {
            at(Some(self.watchdog_deadline() + 1));
        }
        at(self.link.next_timeout_us().map(|us| self.rate.ticks(us)));
        t
    }

    pub(crate) fn reply(&mut self, msg: McuMessage) {
        if self.tx.push_back(msg).is_err() {
            self.stats.tx_dropped += 1;
        }
    }

    /// A telemetry sample at `clock`. Coalesced: when the send window is
    /// full, a newer sample replaces one not yet sent, so a slow link never
    /// queues stale telemetry before replies and reports.
    fn sample<B: Board>(&mut self, clock: u64, board: &mut B) {
        self.send_tx(clock, board);
        let msg = self.telemetry(clock);
        match self.tx.iter_mut().find(|m| matches!(m, McuMessage::Telemetry { .. })) {
            Some(old) => *old = msg,
            None => self.reply(msg),
        }
        self.send_tx(clock, board);
    }

    /// Moves waiting messages into data frames while the window has room.
    fn send_tx<B: Board>(&mut self, now: u64, board: &mut B) {
        if !self.in_session {
            self.tx.clear();
            return;
        }
        if self.tx.is_empty() {
            return;
        }
        let now_us = self.us(now);
        let mut buf = [0u8; MAX_FRAME];
        while self.link.can_send() {
            let Some(msg) = self.tx.pop_front() else { break };
            let Ok(payload) = message::encode(&msg) else { continue };
            if let Ok(n) = self.link.send(&payload, now_us, &mut buf) {
                board.transmit(&buf[..n]);
            }
        }
    }

    /// Reports the send queue must always have room for: the `ActionRan` of
    /// every waiting action, the `Homed` of every homing axis, one `Shutdown`
    /// and one (coalesced) telemetry sample.
    fn reserved(&self) -> usize {
        self.actions.len() + self.axes.iter().filter(|a| a.is_homing()).count() + 2
    }

    /// Whether the next host data frame may be processed: the send queue can
    /// take everything it may cause without breaking the reservation.
    fn room_for_a_frame(&self) -> bool {
        self.tx.len() + self.reserved() + PER_FRAME <= TX_QUEUE
    }

    /// The buffered host data frames, in order, while the send queue has room
    /// for what they cause (`force`: all of them, before a link reset).
    fn process_rx<B: Board>(&mut self, now: u64, board: &mut B, most: usize, force: bool) {
        for _ in 0..most {
            if self.rx.is_empty() {
                break;
            }
            if !force && !self.room_for_a_frame() {
                // Left unacknowledged: the host's window holds it back until the queue drains.
                self.stats.rx_held += 1;
                break;
            }
            let Some(frame) = self.rx.pop_front() else { break };
            if let Received::Data(payload) = self.link.receive(&frame, self.us(now)) {
                let payload: heapless::Vec<u8, { firmware_protocol::MAX_PAYLOAD }> =
                    heapless::Vec::from_slice(payload).unwrap_or_default();
                self.dispatch(&payload, frame.seq, now, board);
            }
        }
    }

    /// Stops all motion, cancels every queue and timed action, drivers off, reports it.
    pub(crate) fn shut_down<B: Board>(&mut self, reason: ShutdownReason, clock: u64, board: &mut B) {
        for a in AxisId::ALL {
            self.axes[a].stop();
        }
        self.actions.clear();
        if self.drivers_on {
            self.drivers_on = false;
            board.set_drivers(false, clock);
        }
        self.shutdown = Some(reason);
        board.shutdown(reason, clock);
        self.reply(McuMessage::Shutdown { reason, clock });
    }

    /// Executes `action` due at `due` (0: now), and reports when it ran.
    pub(crate) fn execute<B: Board>(&mut self, action: Action, scheduled: u64, due: u64, board: &mut B) {
        let clock = match action {
            Action::EnableDrivers { on } => {
                self.drivers_on = on;
                board.set_drivers(on, due)
            }
            Action::Clamp { hold } => {
                self.clamp_hold = hold;
                board.set_clamp(hold, due)
            }
            Action::Output { index, high } => board.set_output(index, high, due),
        };
        self.reply(McuMessage::ActionRan {
            action,
            scheduled,
            clock,
        });
    }

    pub(crate) fn telemetry(&self, clock: u64) -> McuMessage {
        let mut faults = 0;
        if self.shutdown.is_some() {
            faults |= FaultFlags::SHUTDOWN;
        }
        if self.drivers_on {
            faults |= FaultFlags::DRIVERS_ON;
        }
        if self.estop {
            faults |= FaultFlags::ESTOP_INPUT;
        }
        McuMessage::Telemetry {
            clock,
            position: PerAxis::from_fn(|a| self.axes[a].position()),
            queue_depth: PerAxis::from_fn(|a| self.axes[a].queue_depth()),
            faults,
            limit_switches: self.limit_switches,
            clamp_hold: self.clamp_hold,
        }
    }

    pub(crate) fn motion_pending(&self) -> bool {
        self.axes.iter().any(Axis::is_busy)
    }

    fn present_mask(&self) -> u8 {
        AxisId::ALL
            .into_iter()
            .filter(|&a| self.cfg.axes[a].present)
            .fold(0, |m, a| m | a.bit())
    }

    /// Axes homing, bit i = axis i: their own switches do not shut down.
    fn homing_mask(&self) -> u8 {
        AxisId::ALL
            .into_iter()
            .filter(|&a| self.axes[a].is_homing())
            .fold(0, |m, a| m | a.bit())
    }

    fn watchdog_deadline(&self) -> u64 {
        self.last_host_frame + self.cfg.watchdog()
    }

    /// One intact frame from the host (section 3.1 of the spec for resets).
    fn frame<B: Board>(&mut self, frame: Frame, now: u64, board: &mut B) {
        if self.in_session {
            let silence = now.saturating_sub(self.last_host_frame);
            self.stats.longest_host_silence_ticks = self.stats.longest_host_silence_ticks.max(silence);
        }
        self.last_host_frame = now;
        let mut out = [0u8; MAX_FRAME];
        if frame.reset {
            // Everything before the reset in the byte stream is executed first.
            self.process_rx(now, board, usize::MAX, true);
            if self.shutdown.is_none() && self.motion_pending() {
                self.shut_down(ShutdownReason::SessionReset, now, board);
            }
            self.link.reset();
            self.rx.clear();
            self.tx.clear();
            self.in_session = true;
            self.identified = false;
            self.dead_reported = false;
            self.stats.link_resets += 1;
            let n = encode_reset(0, frame.seq, &mut out);
            board.transmit(&out[..n]);
        } else if !self.in_session {
            // No session (after boot): tell the host to reset the link.
            let n = encode_reset(0, 0, &mut out);
            board.transmit(&out[..n]);
        } else if frame.payload.is_empty() {
            let _ = self.link.receive(&frame, self.us(now));
        } else if self.rx.iter().any(|f| f.seq == frame.seq) {
            // A retransmission of a frame still buffered (held back, section 3.2):
            // the first copy will be processed and acknowledged.
            self.stats.rx_held_copies += 1;
        } else if self.rx.len() >= self.cfg.window() || self.rx.push_back(frame).is_err() {
            self.stats.rx_overruns += 1;
        }
    }

    /// The earliest step, action or telemetry sample due by `limit`.
    /// Ties: steps before actions before telemetry.
    fn next_event(&self, limit: u64) -> Option<u64> {
        let steps = self.axes.iter().filter_map(Axis::next_due).min();
        let tel = (self.telemetry_period > 0).then_some(self.next_telemetry);
        [steps, self.actions.next_due(), tel]
            .into_iter()
            .flatten()
            .min()
            .filter(|&t| t <= limit && (self.shutdown.is_some() || t <= self.watchdog_deadline()))
    }

    fn run_event<B: Board>(&mut self, t: u64, board: &mut B) {
        if let Some(axis) = AxisId::ALL.into_iter().find(|&a| self.axes[a].next_due() == Some(t)) {
            if !self.drivers_on {
                return self.shut_down(ShutdownReason::DriversOff, t, board);
            }
            if self.axes[axis].is_homing() {
                let closed = board.limit_switches() & axis.bit() != 0;
                match self.axes[axis].home_event(closed, t) {
                    Some(HomeEvent::Step(forward)) => board.step(axis, forward, t),
                    Some(HomeEvent::Done(found, steps)) => self.reply(McuMessage::Homed {
                        axis,
                        found,
                        steps,
                        clock: t,
                    }),
                    None => {}
                }
                return;
            }
            if let Some(s) = self.axes[axis].step() {
                board.step(axis, s.forward, t);
                if s.underrun {
                    return self.shut_down(ShutdownReason::QueueUnderrun, t, board);
                }
            }
            return;
        }
        if self.actions.next_due() == Some(t) {
            if let Some(Scheduled { clock, action }) = self.actions.pop() {
                self.execute(action, clock, t, board);
            }
            return;
        }
        self.sample(t, board);
        self.next_telemetry = t + self.telemetry_period;
    }

    fn flush<B: Board>(&mut self, now: u64, board: &mut B) {
        self.send_tx(now, board);
        if !self.in_session {
            return;
        }
        let now_us = self.us(now);
        let mut buf = [0u8; MAX_FRAME];
        while let Some(n) = self.link.poll(now_us, &mut buf) {
            board.transmit(&buf[..n]);
        }
        if self.link.dead() && !self.dead_reported {
            // The host stopped acknowledging: stop all motion (it is told once it listens again).
            self.dead_reported = true;
            if self.shutdown.is_none() {
                self.shut_down(ShutdownReason::LinkDead, now, board);
            }
        } else if self.link.retries() == 0 {
            self.dead_reported = false;
        }
    }

    fn us(&self, ticks: u64) -> u64 {
        self.rate.us(ticks)
    }
}
