//! Streaming a transit: the placed plan from spin-up to rest, telemetry and clock
//! sync while the segments go out ahead of the MCU clock, and the controlled stop.

use std::time::Duration;

use firmware_protocol::message::{Action, Axis, HostMessage, McuMessage, RefuseReason};

use super::replace::{replaced_plan, InFlight};
use super::{
    refused, shutdown, Release, Replacement, Replacements, Rig, StreamConfig, StreamEnd, StreamEvent, StreamReport,
    StreamStats, Telemetry,
};
use crate::link::axes::{spin_down_plan, AxisStream};
use crate::link::{LinkError, MotionLink};
use crate::profile::Profile;

impl<L: MotionLink> Rig<L> {
    /// [`Rig::stream_with`] without events or a stop request.
    pub async fn stream(
        &mut self,
        profile: &(dyn Profile + Sync),
        cfg: &StreamConfig,
    ) -> Result<StreamReport, LinkError> {
        let (_keep, stop) = tokio::sync::watch::channel(false);
        self.stream_with(profile, cfg, stop, &mut |_| {}).await.map(|r| r.0)
    }

    /// Spins the table up, checks its rate, releases the clamp, runs the reel
    /// profile, observes, and spins down; the placed plan, every telemetry sample
    /// and clock fit goes to `on_event` (which must not block). Refuses
    /// (before any motion) a profile outside the limits. When `stop` turns
    /// true: the reel halts at once and the shaft ramps down behind its
    /// queued segments (a controlled stop, [`StreamEnd::Stopped`]).
    pub async fn stream_with(
        &mut self,
        profile: &(dyn Profile + Sync),
        cfg: &StreamConfig,
        stop: tokio::sync::watch::Receiver<bool>,
        on_event: &mut (dyn FnMut(StreamEvent) + Send),
    ) -> Result<(StreamReport, StreamEnd, StreamStats), LinkError> {
        let plan = self.plan(profile, cfg, 0)?;
        self.stream_planned(plan, cfg, stop, on_event).await
    }

    /// As [`Rig::stream_with`], for a plan made (and checked) beforehand by
    /// [`Rig::plan`] with `start_clock` 0: it is placed on the MCU clock here.
    pub async fn stream_planned(
        &mut self,
        mut report: StreamReport,
        cfg: &StreamConfig,
        mut stop: tokio::sync::watch::Receiver<bool>,
        on_event: &mut (dyn FnMut(StreamEvent) + Send),
    ) -> Result<(StreamReport, StreamEnd, StreamStats), LinkError> {
        let hz = f64::from(self.info.clock_hz);
        // In a lockstep, whatever ends the stream lets the simulated MCU run on.
        let _free_run = FreeRunOnDrop(self.pace.clone());
        if let Some(p) = &self.pace {
            // Everything up to the first step is sent while the MCU waits at the hold.
            if !p.wait_paused(Duration::from_secs(30)).await {
                return Err(LinkError::Timeout("the simulated MCU to reach the lockstep horizon"));
            }
        }
        // Planning takes a while for a long run, so the start is set only now.
        let start_clock = (self.mcu_now() + cfg.lead_s * hz) as u64;
        report.shift(start_clock);
        on_event(StreamEvent::Planned(report.clone()));
        if let Some(fit) = self.fit() {
            on_event(StreamEvent::ClockFit(fit));
        }
        self.link.send(schedule(0, Action::Clamp { hold: true })).await?;
        let period = ((cfg.telemetry_period_s * hz) as u32).max(1);
        self.link
            .send(HostMessage::ConfigureTelemetry { period_ticks: period })
            .await?;
        // The drivers come on at a set clock, shortly before the first step.
        let enable_at = start_clock - (0.1 * cfg.lead_s * hz) as u64;
        self.link
            .send(schedule(enable_at, Action::EnableDrivers { on: true }))
            .await?;
        let mut shaft = AxisStream::new(Axis::MainShaft, &report.shaft, self.info.axes[1].queue_capacity);
        let mut reel = AxisStream::new(Axis::Reel, &report.reel, self.info.axes[0].queue_capacity);
        for a in [&shaft, &reel] {
            self.link
                .send(HostMessage::ResetStepClock {
                    axis: a.axis,
                    clock: a.plan_start,
                })
                .await?;
        }
        let mut end_kind = StreamEnd::Completed;
        let mut stats = StreamStats {
            queue_cover_s: shaft.queue_cover_ticks().min(reel.queue_cover_ticks()) / hz,
            ..StreamStats::default()
        };
        let mut shaft_log: std::collections::VecDeque<(u64, i32)> = Default::default();
        let mut last_sync_s = self.clock.now_s();
        let mut clock_request: Option<f64> = None;
        // Lockstep: a GetClock is out that grants the next horizon when it returns
        // (every host message before it was then handled at the current one).
        let (mut step_pending, mut finishing) = (false, false);
        // The clamp release is a timed action on the MCU clock, scheduled before anything moves.
        let release_at = (report.reel.start_clock as f64 - cfg.release_lead_s * hz) as u64;
        self.link.send(schedule(release_at, RELEASE)).await?;
        let mut release = Release {
            scheduled: release_at,
            clock: None,
        };
        let mut release_pending = true;
        let mut steady = false;
        // Closed loop: the re-plans' source, the one in flight, and the reel's
        // origin (L1 and MCU position at its plan's start, from the first telemetry).
        let mut replacements = self.replacements.take();
        let mut in_flight: Option<InFlight> = None;
        let mut reel_origin: Option<(f64, i32)> = None;
        let mut tick = tokio::time::interval(Duration::from_millis(if self.pace.is_some() { 1 } else { 2 }));
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        loop {
            // Lockstep: act only where the MCU waits for the host, once per horizon.
            let act = self.pace.as_ref().is_none_or(|p| !step_pending && p.paused());
            if act {
                let now = self.mcu_now();
                // MCU ticks per host second (more than clock_hz on a fast simulated rig).
                let rate = self.fit().map_or(hz, |f| f.1);
                // The steady-rate check may confirm after the release (telemetry lags on a busy
                // host); a rate found wrong cancels a release still waiting, or aborts after it.
                if !steady && end_kind == StreamEnd::Completed {
                    match self.steady_rate(cfg, &report, &shaft_log, now) {
                        Ok(Some(measured_radps)) => {
                            on_event(StreamEvent::Steady { measured_radps });
                            steady = true;
                        }
                        Ok(None) if now < report.reel.start_clock as f64 + 0.5 * rate => {}
                        Ok(None) => {
                            return Err(LinkError::Fault(
                                "no telemetry of the main shaft at speed by the transit: its rate was never checked"
                                    .into(),
                            ))
                        }
                        Err(e) => {
                            if release.clock.is_none() {
                                self.link.send(HostMessage::CancelAction { action: RELEASE }).await?;
                            }
                            return Err(e);
                        }
                    }
                }
                if release.clock.is_none() && release_pending && now > release.scheduled as f64 + 0.5 * rate {
                    return Err(LinkError::Fault(format!(
                        "the MCU did not report the clamp release scheduled at MCU clock {}",
                        release.scheduled
                    )));
                }
                if *stop.borrow_and_update() && end_kind == StreamEnd::Completed {
                    end_kind = StreamEnd::Stopped;
                    if release.clock.is_none() {
                        // Not released yet: the subsatellite stays clamped through the stop.
                        self.link.send(HostMessage::CancelAction { action: RELEASE }).await?;
                        release_pending = false;
                    }
                    self.link.send(HostMessage::Halt { axis: Axis::Reel }).await?;
                    reel.cancel_pending();
                    if shaft.cancel_pending() {
                        let t = (shaft.last_sent_end as f64 - report.shaft.start_clock as f64) / hz;
                        let rate = report.motion.rate_radps(t);
                        let decel = cfg.omega_radps / report.motion.ramp_s;
                        let spr = f64::from(self.info.axes[1].steps_per_unit);
                        shaft.append(&spin_down_plan(rate, decel, spr, shaft.last_sent_end, hz));
                    }
                    on_event(StreamEvent::Stopping { clock: now as u64 });
                }
                // The lookahead is host time: on a faster-than-real-time MCU clock it covers more ticks.
                let (ahead, margin) = (cfg.lookahead_s * rate, 0.05 * rate);
                if in_flight
                    .as_ref()
                    .is_some_and(|f| self.clock.now_s() - f.sent_s > REPLACE_ANSWER_S)
                {
                    return Err(LinkError::Timeout("the MCU's answer to a ReplaceAfter"));
                }
                // While a replacement is in flight the reel waits for the MCU's answer.
                let streams: &mut [&mut AxisStream] = if in_flight.is_some() {
                    &mut [&mut shaft]
                } else {
                    &mut [&mut shaft, &mut reel]
                };
                for a in streams.iter_mut() {
                    for msg in a.due(now, ahead, margin) {
                        self.link.send(msg).await?;
                        stats.segments_sent += 1;
                    }
                }
                let end = shaft.end_clock().max(reel.end_clock());
                if shaft.done() && reel.done() && in_flight.is_none() && now > end as f64 + 0.05 * hz {
                    if self.pace.is_none() {
                        break;
                    }
                    // Lockstep: the end is sent at this horizon too, then confirmed.
                    self.finish().await?;
                    finishing = true;
                }
                if self.pace.is_some() {
                    self.link.send(HostMessage::GetClock).await?;
                    step_pending = true;
                } else if clock_request.is_none() && self.clock.now_s() - last_sync_s > 0.25 {
                    // Clock sync without blocking the stream: the reply is handled when it comes.
                    clock_request = Some(self.clock.now_s());
                    self.link.send(HostMessage::GetClock).await?;
                    last_sync_s = self.clock.now_s();
                }
            }
            tokio::select! {
                at = tick.tick() => stats.lateness_s.push(at.elapsed().as_secs_f64()),
                Some(r) = next_replacement(&mut replacements) => {
                    let busy = in_flight.is_some() || reel_origin.is_none() || end_kind != StreamEnd::Completed;
                    in_flight = self.start_replacement(r, &report, busy).await?;
                }
                r = self.link.recv() => match r? {
                    (McuMessage::Shutdown { reason, clock }, _) => return Err(shutdown(reason, clock)),
                    (McuMessage::Refused { command: REPLACE_AFTER, reason: RefuseReason::TooLate, .. }, _)
                        if in_flight.is_some() =>
                    {
                        let f = in_flight.take().expect("checked");
                        let _ = f.reply.send(false);
                        on_event(StreamEvent::ReplaceRefused { cut_clock: f.cut_clock });
                    }
                    (McuMessage::Refused { seq, command, reason }, _) => return Err(refused(seq, command, reason)),
                    (McuMessage::Replaced { axis: Axis::Reel, last_step_clock, position }, _) => {
                        let (Some(f), Some(origin)) = (in_flight.take(), reel_origin) else {
                            return Err(LinkError::Protocol("a Replaced the host did not ask for".into()));
                        };
                        if end_kind == StreamEnd::Completed {
                            let caps = self.info.axes[0];
                            let segments =
                                replaced_plan(&f, last_step_clock, position, origin, &report, &mut reel, &caps)?;
                            let _ = f.reply.send(true);
                            on_event(StreamEvent::Replaced { cut_clock: f.cut_clock, last_step_clock, position, segments });
                        } else {
                            // A stop came while the re-plan was in flight: the reel stays halted.
                            let _ = f.reply.send(false);
                        }
                    }
                    (McuMessage::ActionRan { action, scheduled, clock }, _) => {
                        on_event(StreamEvent::ActionRan { action, scheduled, clock });
                        if action == RELEASE && scheduled > 0 {
                            // Also a release that a late cancel did not catch: it happened.
                            release.clock = Some(clock);
                            stats.release = Some(release);
                            check_release(&release, hz, cfg.release_tolerance_s)?;
                        }
                    }
                    (McuMessage::Clock { clock }, at) => {
                        if step_pending {
                            step_pending = false;
                            if finishing {
                                break;
                            }
                            if let Some(p) = &self.pace {
                                p.step();
                            }
                        } else if let Some(sent) = clock_request.take() {
                            self.sync.add(sent, at, clock);
                            if let Some(fit) = self.sync.fit() {
                                on_event(StreamEvent::ClockFit(fit));
                            }
                        }
                    }
                    (McuMessage::Telemetry { clock, position, queue_depth, faults, clamp_hold, .. }, at) => {
                        if clock < report.reel.start_clock {
                            reel_origin.get_or_insert((report.reel_origin_l1_m, position[0]));
                        }
                        shaft_log.push_back((clock, position[1]));
                        while shaft_log.len() > 256 {
                            shaft_log.pop_front();
                        }
                        on_event(StreamEvent::Telemetry(Telemetry {
                            host_s: at,
                            clock,
                            position,
                            queue_depth,
                            faults,
                            clamp_hold,
                        }));
                    }
                    _ => {}
                },
                _ = stop.changed() => {}
            }
        }
        if let Some(f) = in_flight.take() {
            let _ = f.reply.send(false);
        }
        if !finishing {
            self.finish().await?;
        }
        stats.min_lead_s = shaft.min_lead_ticks.min(reel.min_lead_ticks) / hz;
        stats.min_ahead_s = shaft.min_ahead_ticks.min(reel.min_ahead_ticks) / hz;
        Ok((report, end_kind, stats))
    }

    /// The end of a stream: telemetry off, drivers off.
    async fn finish(&mut self) -> Result<(), LinkError> {
        self.link
            .send(HostMessage::ConfigureTelemetry { period_ticks: 0 })
            .await?;
        self.link.send(schedule(0, Action::EnableDrivers { on: false })).await
    }
}

/// The longest wait for `Replaced` or `Refused` after a `ReplaceAfter` [s of
/// host time]: the link retransmits, so a missing answer is a dead link.
const REPLACE_ANSWER_S: f64 = 1.0;

/// `ReplaceAfter`'s command index (spec section 4.1).
const REPLACE_AFTER: u8 = 12;

/// The next re-plan, or never without a source.
async fn next_replacement(r: &mut Option<Replacements>) -> Option<Replacement> {
    match r {
        Some(rx) => rx.recv().await,
        None => std::future::pending().await,
    }
}

/// Lets a lockstepped MCU run freely once the stream is over, however it ended.
struct FreeRunOnDrop(Option<std::sync::Arc<crate::lockstep::Lockstep>>);

impl Drop for FreeRunOnDrop {
    fn drop(&mut self) {
        if let Some(p) = &self.0 {
            p.free_run();
        }
    }
}

impl<L: MotionLink> Rig<L> {
    /// The table rate measured after the spin-up, if telemetry covers 0.2 s
    /// of it; a rate off by more than the tolerance is a fault. With no
    /// tolerance configured, the rate is taken as planned.
    fn steady_rate(
        &self,
        cfg: &StreamConfig,
        report: &StreamReport,
        log: &std::collections::VecDeque<(u64, i32)>,
        now: f64,
    ) -> Result<Option<f64>, LinkError> {
        let hz = f64::from(self.info.clock_hz);
        let steady_from = report.shaft.start_clock as f64 + report.motion.ramp_s * hz;
        let Some(tol) = cfg.steady_tolerance else {
            return Ok(Some(cfg.omega_radps));
        };
        if now < steady_from {
            return Ok(None);
        }
        let spr = f64::from(self.info.axes[1].steps_per_unit);
        match shaft_rate(log, steady_from, hz, spr) {
            Some(r) if (r / cfg.omega_radps - 1.0).abs() <= tol => Ok(Some(r)),
            Some(r) => Err(LinkError::Fault(format!(
                "the main shaft is not at a steady {:.4} rad/s before release (measured {r:.4} rad/s)",
                cfg.omega_radps
            ))),
            None => Ok(None),
        }
    }
}

/// The daemon's rule: a release more than `tolerance_s` from its schedule aborts the run.
fn check_release(r: &Release, hz: f64, tolerance_s: f64) -> Result<(), LinkError> {
    let error_s = r.error_s(hz).unwrap_or(0.0);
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

/// The subsatellite's release.
const RELEASE: Action = Action::Clamp { hold: false };

fn schedule(clock: u64, action: Action) -> HostMessage {
    HostMessage::Schedule { clock, action }
}

/// Table rate [rad/s] from shaft telemetry after `from_clock` (the end of the
/// spin-up), over at least 0.2 s; `None` if telemetry does not cover that yet.
fn shaft_rate(
    log: &std::collections::VecDeque<(u64, i32)>,
    from_clock: f64,
    hz: f64,
    steps_per_rev: f64,
) -> Option<f64> {
    let &(c1, p1) = log.back()?;
    let &(c0, p0) = log.iter().find(|s| s.0 as f64 >= from_clock)?;
    if ((c1 - c0) as f64) < 0.2 * hz {
        return None;
    }
    Some(f64::from(p1 - p0) / steps_per_rev * std::f64::consts::TAU / ((c1 - c0) as f64 / hz))
}
