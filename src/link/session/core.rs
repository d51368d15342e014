//! The stream's core: spin-up, release, transit, observe and stop as a state
//! machine with no I/O, no async and no clock reads, in the shape of the
//! firmware core and of quinn-proto's `Connection`. Time comes in as a
//! [`Tick`]; messages from the MCU and closed-loop re-plans come in as calls;
//! what to send and what happened go out in an [`Outbox`]. The async driver
//! (`stream.rs`) only moves bytes, wakes it, and paces it by the
//! [`crate::link::pace::Pacer`] it was given.
//!
//! States: `Running { steady: false }` → (the table's rate checked)
//! `Running { steady: true }` → (everything sent and run) `Done(Completed)`;
//! a stop request from `Running` → `Stopping` → `Done(Stopped)`. Any check
//! that fails returns its [`LinkError`] and leaves the core `Aborted`.
//!
//! The experiment's [`Phase`] is a view of that state and of the MCU clock
//! the core was last told of: spin-up, release, transit, observe follow the
//! schedule while `Running`, `Stopping` is the stop, and the end is
//! `Finished` (completed) or `Aborted` (stopped, or a check failed). Each
//! change goes out as [`StreamEvent::Phase`].

use std::collections::VecDeque;

use firmware_protocol::message::{Action, Axis, AxisCaps, HostMessage, McuMessage, PerAxis, RefuseReason};

use super::phase::{self, Event as PhaseEvent, Phase, Schedule};
use super::replace::{replaced_plan, InFlight, MIN_CUT_AHEAD_S};
use super::{refused, shutdown, Release, Replacement, StreamConfig, StreamEnd, StreamEvent, StreamReport, StreamStats};
use crate::clock::{ClockFit, McuHz};
use crate::link::axes::{spin_down_plan, AxisStream};
use crate::link::events::Telemetry;
use crate::link::scale::AxisScale;
use crate::link::LinkError;

/// Where the stream is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StreamState {
    /// Streaming the plan; `steady` once the table's rate has been checked.
    Running {
        /// The table's rate was measured (or is not checked).
        steady: bool,
    },
    /// A stop was requested: the reel halted, the shaft ramps down behind its queue.
    Stopping,
    /// Everything sent has run: the stream ends this way.
    Done(StreamEnd),
    /// A check failed; the error was returned.
    Aborted,
}

/// The subsatellite clamp's release, a timed action on the MCU clock.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ClampRelease {
    /// Scheduled, not reported yet.
    Scheduled,
    /// Cancelled by a stop before it ran: the subsatellite stays clamped.
    Cancelled,
    /// The MCU reported it at this clock [ticks].
    Ran(u64),
}

/// The time a tick (or a message) is handled at.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tick {
    /// Estimated MCU clock [ticks] (exact in a lockstep).
    pub mcu: f64,
    /// Host time [s].
    pub host_s: f64,
    /// The clock fit, if known: its rate turns host-time margins into ticks.
    pub fit: Option<ClockFit>,
    /// The operator asked to stop.
    pub stop_requested: bool,
}

/// What the core wants done, in order.
#[derive(Debug, Default)]
pub struct Outbox {
    /// Messages to send, in order.
    pub send: Vec<HostMessage>,
    /// What happened, for the daemon.
    pub events: Vec<StreamEvent>,
}

/// The stream's state machine. See the module documentation.
#[derive(Debug)]
pub struct StreamCore {
    cfg: StreamConfig,
    hz: McuHz,
    axes: PerAxis<AxisCaps>,
    report: StreamReport,
    state: StreamState,
    shaft: AxisStream,
    reel: AxisStream,
    /// The clamp release's scheduled MCU clock [ticks].
    release_at: u64,
    clamp: ClampRelease,
    /// Recent (clock, position) of the shaft, for the rate check.
    shaft_log: VecDeque<(u64, i32)>,
    in_flight: Option<InFlight>,
    /// L1 [m] and MCU position [steps] at the reel plan's start, from the first telemetry.
    reel_origin: Option<(f64, i32)>,
    stats: StreamStats,
    /// The latest wake-up since the last telemetry sample [s] (the live view's jitter).
    late_since_telemetry_s: f64,
    /// Where the motion phases start on the MCU clock.
    schedule: Schedule,
    /// The experiment's phase (see the module documentation).
    phase: Phase,
}

/// The longest wait for `Replaced` or `Refused` after a `ReplaceAfter` [s of
/// host time]: the link retransmits, so a missing answer is a dead link.
pub const REPLACE_ANSWER_S: f64 = 1.0;

/// The longest wait for the clamp release's `ActionRan` after its schedule [s
/// of MCU time]. The report is never lost (spec section 3.2), but a link
/// that must retransmit delivers it late: under 1 % byte corruption a report
/// behind a window of telemetry was seen 0.5 s late. The link itself delivers
/// it or declares itself dead within 8 expiries of at most 200 ms (1.6 s);
/// past this bound the release was not run. Whether it ran on time is
/// checked from the report's own clock, however late it comes.
pub const RELEASE_REPORT_S: f64 = 2.0;

/// `ReplaceAfter`'s command index (spec section 4.1).
const REPLACE_AFTER: u8 = 12;

/// The subsatellite's release.
const RELEASE: Action = Action::Clamp { hold: false };

/// Shaft samples kept for the rate check.
const SHAFT_LOG: usize = 256;

impl StreamCore {
    /// Places `report` (planned with start clock 0) on the MCU clock, `lead_s`
    /// after `now`, and queues what goes out before anything moves: clamp
    /// hold, telemetry, drivers on, both step clocks, the timed release.
    pub fn start(mut report: StreamReport, cfg: &StreamConfig, axes: PerAxis<AxisCaps>, now: Tick) -> (Self, Outbox) {
        let hz = McuHz::of(report.clock_hz);
        let start_clock = (now.mcu + hz.ticks_f(cfg.lead_s)).round().max(0.0) as u64;
        report.shift(start_clock);
        let mut out = Outbox::default();
        out.events.push(StreamEvent::Planned(report.clone()));
        if let Some(fit) = now.fit {
            out.events.push(StreamEvent::ClockFit(fit));
        }
        // The spin-up is the phase of a placed plan, its start still ahead.
        let phases = Schedule::of(&report, cfg.release_lead_s);
        out.events.push(StreamEvent::Phase {
            phase: Phase::SpinUp,
            start_clock: Some(phases.spin_up),
        });
        out.send.push(schedule(0, Action::Clamp { hold: true }));
        let period_ticks = u32::try_from(hz.ticks(cfg.telemetry_period_s))
            .unwrap_or(u32::MAX)
            .max(1);
        out.send.push(HostMessage::ConfigureTelemetry { period_ticks });
        // The drivers come on at a set clock, shortly before the first step.
        let enable_at = start_clock.saturating_sub(hz.ticks(0.1 * cfg.lead_s));
        out.send.push(schedule(enable_at, Action::EnableDrivers { on: true }));
        let shaft = AxisStream::new(
            Axis::MainShaft,
            &report.shaft,
            caps(&axes, Axis::MainShaft).queue_capacity,
        );
        let reel = AxisStream::new(Axis::Reel, &report.reel, caps(&axes, Axis::Reel).queue_capacity);
        for a in [&shaft, &reel] {
            out.send.push(HostMessage::ResetStepClock {
                axis: a.axis,
                clock: a.plan_start,
            });
        }
        // The clamp release is a timed action on the MCU clock, scheduled before anything moves.
        let release_at = report.reel.start_clock.saturating_sub(hz.ticks(cfg.release_lead_s));
        out.send.push(schedule(release_at, RELEASE));
        let stats = StreamStats {
            queue_cover_s: hz.secs(shaft.queue_cover_ticks().min(reel.queue_cover_ticks())),
            ..StreamStats::default()
        };
        let core = Self {
            cfg: *cfg,
            hz,
            axes,
            report,
            state: StreamState::Running { steady: false },
            shaft,
            reel,
            release_at,
            clamp: ClampRelease::Scheduled,
            shaft_log: VecDeque::new(),
            in_flight: None,
            reel_origin: None,
            stats,
            late_since_telemetry_s: 0.0,
            schedule: phases,
            phase: Phase::SpinUp,
        };
        (core, out)
    }

    /// Where the stream is.
    pub fn state(&self) -> StreamState {
        self.state
    }

    /// The experiment's phase, a view of the state (see the module documentation).
    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// The clamp release.
    pub fn clamp(&self) -> ClampRelease {
        self.clamp
    }

    /// The placed plan.
    pub fn report(&self) -> &StreamReport {
        &self.report
    }

    /// Time passes: checks the rate and the release, acts on a stop, sends
    /// the segments now due. `Ok(true)` once the stream is done.
    pub fn on_tick(&mut self, now: Tick, out: &mut Outbox) -> Result<bool, LinkError> {
        let r = self.tick(now, out);
        self.abort_on_error(r, out)
    }

    /// A message from the MCU (a `Clock` reply belongs to the pacer, not here).
    pub fn on_message(&mut self, msg: McuMessage, at_s: f64, out: &mut Outbox) -> Result<(), LinkError> {
        let r = self.message(msg, at_s, out);
        self.abort_on_error(r, out)
    }

    /// A closed-loop re-plan: `ReplaceAfter` at its cut, or refused at once
    /// (told to its sender) when the reel's origin is not known yet, another
    /// is in flight, the stream is stopping, or the cut is too close.
    pub fn on_replacement(&mut self, r: Replacement, now: Tick, out: &mut Outbox) {
        let busy = self.in_flight.is_some() || self.reel_origin.is_none() || !self.running();
        let cut_clock = self.report.reel.start_clock + self.hz.ticks(r.cut_s.max(0.0));
        let rate = rate_of(now, self.hz);
        let too_close = (cut_clock as f64) < now.mcu + MIN_CUT_AHEAD_S * rate;
        if busy || r.cut_s <= 0.0 || too_close {
            if too_close && !busy {
                tracing::warn!(
                    cut_s = r.cut_s,
                    "a re-plan came too close to its cut to be handed over safely: the plan runs on"
                );
            }
            let _ = r.reply.send(false);
            return;
        }
        out.send.push(HostMessage::ReplaceAfter {
            axis: Axis::Reel,
            clock: cut_clock,
        });
        self.in_flight = Some(InFlight {
            cut_clock,
            sent_s: now.host_s,
            profile: r.profile,
            reply: r.reply,
        });
    }

    /// Records one wake-up's lateness [s].
    pub fn record_lateness(&mut self, late_s: f64) {
        self.stats.lateness_s.push(late_s);
        self.late_since_telemetry_s = self.late_since_telemetry_s.max(late_s);
    }

    /// What closes a stream on the MCU: telemetry off, drivers off.
    pub fn finish(out: &mut Outbox) {
        out.send.push(HostMessage::ConfigureTelemetry { period_ticks: 0 });
        out.send.push(schedule(0, Action::EnableDrivers { on: false }));
    }

    /// The stream's outcome: the placed plan, how it ended, its health. A
    /// re-plan still in flight is told it did not take.
    pub fn into_outcome(mut self) -> (StreamReport, StreamEnd, StreamStats) {
        if let Some(f) = self.in_flight.take() {
            let _ = f.reply.send(false);
        }
        let end = match self.state {
            StreamState::Stopping | StreamState::Done(StreamEnd::Stopped) => StreamEnd::Stopped,
            _ => StreamEnd::Completed,
        };
        self.stats.min_lead_s = self.hz.secs(self.shaft.min_lead_ticks.min(self.reel.min_lead_ticks));
        self.stats.min_ahead_s = self.hz.secs(self.shaft.min_ahead_ticks.min(self.reel.min_ahead_ticks));
        (self.report, end, self.stats)
    }

    fn abort_on_error<T>(&mut self, r: Result<T, LinkError>, out: &mut Outbox) -> Result<T, LinkError> {
        if r.is_err() {
            self.state = StreamState::Aborted;
            self.advance(PhaseEvent::Ended { completed: false }, out);
        }
        r
    }

    /// Moves the phase on by `ev`, reporting a change (at its scheduled start
    /// when the clock moved it).
    fn advance(&mut self, ev: PhaseEvent, out: &mut Outbox) {
        let q = phase::next(self.phase, &self.schedule, ev);
        if q == self.phase {
            return;
        }
        self.phase = q;
        let start_clock = match ev {
            PhaseEvent::Clock(now) => Some(self.schedule.start_of(q).unwrap_or(now)),
            _ => None,
        };
        out.events.push(StreamEvent::Phase { phase: q, start_clock });
    }

    /// The MCU reported the clamp release.
    fn released(&self) -> bool {
        matches!(self.clamp, ClampRelease::Ran(_))
    }

    fn running(&self) -> bool {
        matches!(self.state, StreamState::Running { .. })
    }

    fn tick(&mut self, now: Tick, out: &mut Outbox) -> Result<bool, LinkError> {
        if let StreamState::Done(_) = self.state {
            return Ok(true);
        }
        let rate = rate_of(now, self.hz);
        if self.state == (StreamState::Running { steady: false }) {
            self.check_steady(now.mcu, rate, out)?;
        }
        if self.clamp == ClampRelease::Scheduled && now.mcu > self.release_at as f64 + RELEASE_REPORT_S * rate {
            return Err(LinkError::Fault(format!(
                "the MCU did not report the clamp release scheduled at MCU clock {}",
                self.release_at
            )));
        }
        if now.stop_requested && self.running() {
            self.stop(now.mcu, out);
        }
        if self
            .in_flight
            .as_ref()
            .is_some_and(|f| now.host_s - f.sent_s > REPLACE_ANSWER_S)
        {
            return Err(LinkError::Timeout("the MCU's answer to a ReplaceAfter"));
        }
        self.send_due(now.mcu, rate, out);
        let end = self.shaft.end_clock().max(self.reel.end_clock());
        let all_sent = self.shaft.done() && self.reel.done() && self.in_flight.is_none();
        // A run is not complete while its release is unreported: the report
        // comes, or the bound above aborts the run.
        let reported = self.clamp != ClampRelease::Scheduled;
        if all_sent && reported && now.mcu > end as f64 + self.hz.ticks_f(0.05) {
            let how = if self.running() {
                StreamEnd::Completed
            } else {
                StreamEnd::Stopped
            };
            self.state = StreamState::Done(how);
            let completed = how == StreamEnd::Completed;
            self.advance(PhaseEvent::Ended { completed }, out);
            return Ok(true);
        }
        Ok(false)
    }

    /// The steady-rate check may confirm after the release (telemetry lags on a
    /// busy host); a rate found wrong cancels a release still waiting, or aborts after it.
    fn check_steady(&mut self, now: f64, rate: f64, out: &mut Outbox) -> Result<(), LinkError> {
        match self.steady_rate(now) {
            Ok(Some(measured_radps)) => {
                out.events.push(StreamEvent::Steady { measured_radps });
                self.state = StreamState::Running { steady: true };
                Ok(())
            }
            Ok(None) if now < self.report.reel.start_clock as f64 + 0.5 * rate => Ok(()),
            Ok(None) => Err(LinkError::Fault(
                "no telemetry of the main shaft at speed by the transit: its rate was never checked".into(),
            )),
            Err(e) => {
                if !self.released() {
                    out.send.push(HostMessage::CancelAction { action: RELEASE });
                }
                Err(e)
            }
        }
    }

    /// A controlled stop: a release not run yet is cancelled, the reel halts,
    /// and the shaft's pending segments give way to a ramp down from its last sent step.
    fn stop(&mut self, now: f64, out: &mut Outbox) {
        self.state = StreamState::Stopping;
        self.advance(PhaseEvent::Clock(now), out);
        self.advance(PhaseEvent::OperatorStop, out);
        if !self.released() {
            out.send.push(HostMessage::CancelAction { action: RELEASE });
            self.clamp = ClampRelease::Cancelled;
        }
        out.send.push(HostMessage::Halt { axis: Axis::Reel });
        self.reel.cancel_pending();
        if self.shaft.cancel_pending() {
            let hz = self.hz;
            let t = hz.secs(self.shaft.last_sent_end as f64 - self.report.shaft.start_clock as f64);
            let rate = self.report.motion.rate_radps(t);
            let decel = self.cfg.omega_radps / self.report.motion.ramp_s;
            let last = self.shaft.last_sent_end;
            self.shaft
                .append(&spin_down_plan(rate, decel, &self.shaft_scale(), last, hz.0));
        }
        out.events.push(StreamEvent::Stopping { clock: now as u64 });
    }

    /// Segments due within the lookahead (host time: on a faster-than-real-time
    /// MCU clock it covers more ticks). While a replacement is in flight the
    /// reel waits for the MCU's answer.
    fn send_due(&mut self, now: f64, rate: f64, out: &mut Outbox) {
        let (ahead, margin) = (self.cfg.lookahead_s * rate, 0.05 * rate);
        let mut sent = self.shaft.due(now, ahead, margin);
        if self.in_flight.is_none() {
            sent.extend(self.reel.due(now, ahead, margin));
        }
        self.stats.segments_sent += sent.len() as u64;
        out.send.extend(sent);
    }

    fn message(&mut self, msg: McuMessage, at_s: f64, out: &mut Outbox) -> Result<(), LinkError> {
        match msg {
            McuMessage::Shutdown { reason, clock } => return Err(shutdown(reason, clock)),
            McuMessage::Refused {
                command: REPLACE_AFTER,
                reason: RefuseReason::TooLate,
                ..
            } if self.in_flight.is_some() => {
                if let Some(f) = self.in_flight.take() {
                    let _ = f.reply.send(false);
                    out.events.push(StreamEvent::ReplaceRefused { cut_clock: f.cut_clock });
                }
            }
            McuMessage::Refused { seq, command, reason } => return Err(refused(seq, command, reason)),
            McuMessage::Replaced {
                axis: Axis::Reel,
                last_step_clock,
                position,
            } => self.replaced(last_step_clock, position, out)?,
            McuMessage::ActionRan {
                action,
                scheduled,
                clock,
            } => {
                self.advance(PhaseEvent::Clock(clock as f64), out);
                out.events.push(StreamEvent::ActionRan {
                    action,
                    scheduled,
                    clock,
                });
                if action == RELEASE && scheduled > 0 {
                    // Also a release that a late cancel did not catch: it happened.
                    self.clamp = ClampRelease::Ran(clock);
                    let release = Release {
                        scheduled: self.release_at,
                        clock: Some(clock),
                    };
                    self.stats.release = Some(release);
                    check_release(&release, self.hz, self.cfg.release_tolerance_s)?;
                }
            }
            McuMessage::Telemetry {
                clock,
                position,
                queue_depth,
                faults,
                clamp_hold,
                ..
            } => {
                if clock < self.report.reel.start_clock {
                    let reel = position[Axis::Reel];
                    self.reel_origin.get_or_insert((self.report.reel_origin_l1_m, reel));
                }
                self.shaft_log.push_back((clock, position[Axis::MainShaft]));
                while self.shaft_log.len() > SHAFT_LOG {
                    self.shaft_log.pop_front();
                }
                self.advance(PhaseEvent::Clock(clock as f64), out);
                out.events.push(StreamEvent::Jitter {
                    late_max_s: std::mem::take(&mut self.late_since_telemetry_s),
                });
                out.events.push(StreamEvent::Telemetry(Telemetry {
                    host_s: at_s,
                    clock,
                    position,
                    queue_depth,
                    faults,
                    clamp_hold,
                }));
            }
            _ => {}
        }
        Ok(())
    }

    /// The MCU cut the reel's queue: stream the re-plan from the last kept
    /// step, unless a stop came while it was in flight (the reel stays halted).
    fn replaced(&mut self, last_step_clock: u64, position: i32, out: &mut Outbox) -> Result<(), LinkError> {
        let (Some(f), Some(origin)) = (self.in_flight.take(), self.reel_origin) else {
            return Err(LinkError::Protocol("a Replaced the host did not ask for".into()));
        };
        if !self.running() {
            let _ = f.reply.send(false);
            return Ok(());
        }
        let caps = *caps(&self.axes, Axis::Reel);
        let segments = replaced_plan(
            &f,
            last_step_clock,
            position,
            origin,
            &self.report,
            &mut self.reel,
            &caps,
        )?;
        let _ = f.reply.send(true);
        out.events.push(StreamEvent::Replaced {
            cut_clock: f.cut_clock,
            last_step_clock,
            position,
            segments,
        });
        Ok(())
    }

    /// The table rate measured after the spin-up, if telemetry covers 0.2 s
    /// of it; a rate off by more than the tolerance is a fault. With no
    /// tolerance configured, the rate is taken as planned.
    fn steady_rate(&self, now: f64) -> Result<Option<f64>, LinkError> {
        let steady_from = self.report.shaft.start_clock as f64 + self.hz.ticks_f(self.report.motion.ramp_s);
        let Some(tol) = self.cfg.steady_tolerance else {
            return Ok(Some(self.cfg.omega_radps));
        };
        if now < steady_from {
            return Ok(None);
        }
        match shaft_rate(&self.shaft_log, steady_from, self.hz, &self.shaft_scale()) {
            Some(r) if (r / self.cfg.omega_radps - 1.0).abs() <= tol => Ok(Some(r)),
            Some(r) => Err(LinkError::Fault(format!(
                "the main shaft is not at a steady {:.4} rad/s before release (measured {r:.4} rad/s)",
                self.cfg.omega_radps
            ))),
            None => Ok(None),
        }
    }
}

impl StreamCore {
    /// The table angle of the shaft's position.
    fn shaft_scale(&self) -> AxisScale {
        AxisScale::of(Axis::MainShaft, caps(&self.axes, Axis::MainShaft), 0.0)
    }
}

/// The capabilities of `axis`.
fn caps(axes: &PerAxis<AxisCaps>, axis: Axis) -> &AxisCaps {
    &axes[axis]
}

/// MCU ticks per host second: the fit's, or the declared rate before one.
fn rate_of(now: Tick, hz: McuHz) -> f64 {
    now.fit.map_or(hz.0, |f| f.ticks_per_s)
}

/// The daemon's rule: a release more than `tolerance_s` from its schedule aborts the run.
fn check_release(r: &Release, hz: McuHz, tolerance_s: f64) -> Result<(), LinkError> {
    let error_s = r.error_s(hz.0).unwrap_or(0.0);
    if error_s.abs() <= tolerance_s {
        return Ok(());
    }
    Err(LinkError::Fault(format!(
        "the clamp released {:.3} ms from its schedule (MCU clock {}, scheduled {}); limit {:.3} ms",
        error_s * 1e3,
        r.clock.unwrap_or(0),
        r.scheduled,
        tolerance_s * 1e3
    )))
}

fn schedule(clock: u64, action: Action) -> HostMessage {
    HostMessage::Schedule { clock, action }
}

/// Table rate [rad/s] from shaft telemetry after `from_clock` (the end of the
/// spin-up), over at least 0.2 s; `None` if telemetry does not cover that yet.
fn shaft_rate(log: &VecDeque<(u64, i32)>, from_clock: f64, hz: McuHz, shaft: &AxisScale) -> Option<f64> {
    let &(c1, p1) = log.back()?;
    let &(c0, p0) = log.iter().find(|s| s.0 as f64 >= from_clock)?;
    if ((c1 - c0) as f64) < hz.ticks_f(0.2) {
        return None;
    }
    Some(shaft.units_of(f64::from(p1 - p0)) / hz.secs((c1 - c0) as f64))
}

#[cfg(test)]
#[path = "core_tests.rs"]
mod tests;
