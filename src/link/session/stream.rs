//! Streaming a transit: the phases from spin-up to rest, telemetry and clock
//! sync while the segments go out ahead of the MCU clock, and the controlled stop.

use std::time::{Duration, Instant};

use firmware_protocol::message::{Axis, HostMessage, McuMessage};

use super::{shutdown, Phase, Rig, StreamConfig, StreamEnd, StreamEvent, StreamReport, StreamStats, Telemetry};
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
    /// profile, observes, and spins down; every phase change, telemetry sample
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
        // Planning takes a while for a long run, so the start is set only now.
        let start_clock = (self.mcu_now() + cfg.lead_s * hz) as u64;
        report.shift(start_clock);
        on_event(StreamEvent::Planned(report.clone()));
        if let Some(fit) = self.sync.fit() {
            on_event(StreamEvent::ClockFit(fit));
        }
        self.link.send(HostMessage::Clamp { hold: true }).await?;
        let period = ((cfg.telemetry_period_s * hz) as u32).max(1);
        self.link
            .send(HostMessage::ConfigureTelemetry { period_ticks: period })
            .await?;
        self.link.send(HostMessage::EnableDrivers { on: true }).await?;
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
        let release_at = report.reel.start_clock as f64 - cfg.release_lead_s * hz;
        let reel_end = reel.end_clock() as f64;
        let observe_end = report.shaft.start_clock as f64 + report.motion.hold_until_s * hz;
        let mut phase = Phase::SpinUp;
        on_event(StreamEvent::Phase {
            phase,
            clock: start_clock,
        });
        let mut end_kind = StreamEnd::Completed;
        let mut stats = StreamStats::default();
        let mut shaft_log: std::collections::VecDeque<(u64, i32)> = Default::default();
        let mut last_sync = Instant::now();
        let mut clock_request: Option<f64> = None;
        let mut tick = tokio::time::interval(Duration::from_millis(2));
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        loop {
            let now = self.mcu_now();
            let next = match phase {
                Phase::SpinUp if now >= release_at => Some(Phase::Release),
                Phase::Release if now >= report.reel.start_clock as f64 => Some(Phase::Transit),
                Phase::Transit if now >= reel_end => Some(Phase::Observe),
                Phase::Observe if now >= observe_end => Some(Phase::Stop),
                _ => None,
            };
            let mut next = next;
            if next == Some(Phase::Release) {
                if let Some(tol) = cfg.steady_tolerance {
                    let steady_from = report.shaft.start_clock as f64 + report.motion.ramp_s * hz;
                    let spr = f64::from(self.info.axes[1].steps_per_unit);
                    match shaft_rate(&shaft_log, steady_from, hz, spr) {
                        Some(r) if (r / cfg.omega_radps - 1.0).abs() <= tol => {
                            on_event(StreamEvent::Steady { measured_radps: r })
                        }
                        // Telemetry lags (a lossy link): release as soon as it shows the rate, before the transit.
                        None if now < report.reel.start_clock as f64 => next = None,
                        rate => {
                            return Err(LinkError::Fault(format!(
                                "the main shaft is not at a steady {:.4} rad/s before release (measured {})",
                                cfg.omega_radps,
                                rate.map_or("nothing: no telemetry of 0.2 s at speed".into(), |r| format!(
                                    "{r:.4} rad/s"
                                ))
                            )))
                        }
                    }
                }
            }
            if let Some(p) = next {
                if p == Phase::Release {
                    self.link.send(HostMessage::Clamp { hold: false }).await?;
                }
                phase = p;
                on_event(StreamEvent::Phase {
                    phase,
                    clock: now as u64,
                });
            }
            if *stop.borrow_and_update() && end_kind == StreamEnd::Completed {
                end_kind = StreamEnd::Stopped;
                self.link.send(HostMessage::Halt { axis: Axis::Reel }).await?;
                reel.cancel_pending();
                if shaft.cancel_pending() {
                    let t = (shaft.last_sent_end as f64 - report.shaft.start_clock as f64) / hz;
                    let rate = report.motion.rate_radps(t);
                    let decel = cfg.omega_radps / report.motion.ramp_s;
                    let spr = f64::from(self.info.axes[1].steps_per_unit);
                    shaft.append(&spin_down_plan(rate, decel, spr, shaft.last_sent_end, hz));
                }
                phase = Phase::Stop;
                on_event(StreamEvent::Phase {
                    phase,
                    clock: now as u64,
                });
            }
            // The lookahead is host time: on a faster-than-real-time MCU clock it covers more ticks.
            let rate = self.sync.fit().map_or(hz, |f| f.1);
            let (ahead, margin) = (cfg.lookahead_s * rate, 0.05 * rate);
            for a in [&mut shaft, &mut reel] {
                for msg in a.due(now, ahead, margin) {
                    self.link.send(msg).await?;
                    stats.segments_sent += 1;
                }
            }
            let end = shaft.end_clock().max(reel.end_clock());
            if shaft.done() && reel.done() && now > end as f64 + 0.05 * hz {
                break;
            }
            // Clock sync without blocking the stream: the reply is handled when it comes.
            if clock_request.is_none() && last_sync.elapsed() > Duration::from_millis(250) {
                clock_request = Some(self.epoch.elapsed().as_secs_f64());
                self.link.send(HostMessage::GetClock).await?;
                last_sync = Instant::now();
            }
            tokio::select! {
                at = tick.tick() => stats.lateness_s.push(at.elapsed().as_secs_f64()),
                r = self.link.recv() => match r? {
                    (McuMessage::Shutdown { reason, clock }, _) => return Err(shutdown(reason, clock)),
                    (McuMessage::Clock { clock }, at) => {
                        if let Some(sent) = clock_request.take() {
                            self.sync.add(sent, (at - self.epoch).as_secs_f64(), clock);
                            if let Some(fit) = self.sync.fit() {
                                on_event(StreamEvent::ClockFit(fit));
                            }
                        }
                    }
                    (McuMessage::Telemetry { clock, position, queue_depth, faults, clamp_hold, .. }, at) => {
                        shaft_log.push_back((clock, position[1]));
                        while shaft_log.len() > 256 {
                            shaft_log.pop_front();
                        }
                        on_event(StreamEvent::Telemetry(Telemetry {
                            host_s: (at - self.epoch).as_secs_f64(),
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
        self.link
            .send(HostMessage::ConfigureTelemetry { period_ticks: 0 })
            .await?;
        self.link.send(HostMessage::EnableDrivers { on: false }).await?;
        stats.min_lead_s = shaft.min_lead_ticks.min(reel.min_lead_ticks) / hz;
        Ok((report, end_kind, stats))
    }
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
