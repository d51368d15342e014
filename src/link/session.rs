//! A session with the rig's MCU over any [`MotionLink`]: handshake, clock
//! sync, and streaming a transit (main shaft spin-up, then the reel profile)
//! ahead of time without overflowing the MCU's queues.

use std::time::{Duration, Instant};

use firmware_protocol::message::{Axis, AxisCaps, HostMessage, McuMessage, ShutdownReason, AXES};
use firmware_protocol::PROTOCOL_VERSION;

use super::axes::{check_limits, spin_down_plan, AxisStream, ShaftMotion, STEP_DT_S};
use super::clock::ClockSync;
pub use super::events::{Phase, StreamEnd, StreamEvent, StreamStats, Telemetry};
use super::steps::{segments, step_times, StepPlan};
use super::{LinkError, MotionLink};
use crate::profile::Profile;

/// What the MCU reported in the handshake.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct McuInfo {
    /// MCU clock [Hz].
    pub clock_hz: u32,
    /// Frames it buffers.
    pub receive_window: u8,
    /// Its watchdog [ms].
    pub heartbeat_timeout_ms: u16,
    /// Its axes.
    pub axes: [AxisCaps; AXES],
    /// Firmware build.
    pub firmware_version: u16,
}

/// How to run a transit on the rig.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StreamConfig {
    /// Table rate omega [rad/s].
    pub omega_radps: f64,
    /// Spin-up ramp from rest to omega [s] (constant angular acceleration).
    pub spin_up_s: f64,
    /// Time at omega before the transit starts [s].
    pub settle_s: f64,
    /// Time at omega after the transit [s].
    pub observe_s: f64,
    /// Delay from the start command to the first step [s].
    pub lead_s: f64,
    /// How far ahead segments are sent [s of host time].
    pub lookahead_s: f64,
    /// Release the clamp this long before the transit [s].
    pub release_lead_s: f64,
    /// Telemetry period on the MCU clock [s].
    pub telemetry_period_s: f64,
    /// Largest relative error of the measured table rate at release; `None`: not checked.
    pub steady_tolerance: Option<f64>,
}

impl Default for StreamConfig {
    fn default() -> Self {
        Self {
            omega_radps: std::f64::consts::PI / 3.0,
            spin_up_s: 2.0,
            settle_s: 1.0,
            observe_s: 1.0,
            lead_s: 0.5,
            lookahead_s: 1.0,
            release_lead_s: 0.05,
            telemetry_period_s: 0.02,
            steady_tolerance: Some(0.01),
        }
    }
}

/// What was streamed, in MCU ticks.
#[derive(Debug, Clone, PartialEq)]
pub struct StreamReport {
    /// Main-shaft plan (starts at rest at its `start_clock`).
    pub shaft: StepPlan,
    /// Reel plan; its `start_clock` is the profile's t = 0.
    pub reel: StepPlan,
    /// MCU clock rate.
    pub clock_hz: u32,
    /// The table's planned rotation (times from `shaft.start_clock`).
    pub motion: ShaftMotion,
    /// Transit duration [s].
    pub transit_s: f64,
}

impl StreamReport {
    /// Moves both plans `ticks` later on the MCU clock.
    pub fn shift(&mut self, ticks: u64) {
        for p in [&mut self.shaft, &mut self.reel] {
            p.start_clock += ticks;
            for x in &mut p.ideal {
                x.0 += ticks;
            }
        }
    }

    /// Seconds from the transit start (profile t = 0) of an MCU clock value.
    pub fn run_time_s(&self, clock: f64) -> f64 {
        (clock - self.reel.start_clock as f64) / f64::from(self.clock_hz)
    }
}

/// A connected rig.
#[derive(Debug)]
pub struct Rig<L> {
    link: L,
    /// The MCU's handshake.
    pub info: McuInfo,
    sync: ClockSync,
    epoch: Instant,
}

impl<L: MotionLink> Rig<L> {
    /// Handshake and initial clock sync.
    pub async fn connect(link: L) -> Result<Self, LinkError> {
        Self::connect_at(link, Instant::now()).await
    }

    /// As [`Rig::connect`], with host times counted from `epoch` (shared
    /// with a camera that stamps frames in host time).
    pub async fn connect_at(mut link: L, epoch: Instant) -> Result<Self, LinkError> {
        link.send(HostMessage::Identify {
            protocol_version: PROTOCOL_VERSION,
        })
        .await?;
        let info = loop {
            match recv_timeout(&mut link, Duration::from_secs(2), "the MCU's Identify")
                .await?
                .0
            {
                McuMessage::Identify {
                    clock_hz,
                    receive_window,
                    heartbeat_timeout_ms,
                    axes,
                    firmware_version,
                    ..
                } => {
                    break McuInfo {
                        clock_hz,
                        receive_window,
                        heartbeat_timeout_ms,
                        axes,
                        firmware_version,
                    };
                }
                McuMessage::Refused {
                    reason: ShutdownReason::VersionMismatch,
                } => {
                    return Err(LinkError::Protocol(format!(
                        "the MCU does not speak protocol version {PROTOCOL_VERSION}"
                    )))
                }
                _ => continue,
            }
        };
        link.send(HostMessage::ClearShutdown).await?;
        let mut rig = Self {
            link,
            info,
            sync: ClockSync::new(f64::from(info.clock_hz), 32),
            epoch,
        };
        for _ in 0..8 {
            rig.sync_clock().await?;
        }
        Ok(rig)
    }

    /// One GetClock round trip into the regression.
    pub async fn sync_clock(&mut self) -> Result<(), LinkError> {
        let sent = self.epoch.elapsed().as_secs_f64();
        self.link.send(HostMessage::GetClock).await?;
        loop {
            let (msg, at) = recv_timeout(&mut self.link, Duration::from_secs(3), "a clock reply").await?;
            match msg {
                McuMessage::Clock { clock } => {
                    self.sync.add(sent, (at - self.epoch).as_secs_f64(), clock);
                    return Ok(());
                }
                McuMessage::Shutdown { reason, clock } => return Err(shutdown(reason, clock)),
                _ => {}
            }
        }
    }

    /// Estimated MCU clock now.
    pub fn mcu_now(&self) -> f64 {
        self.sync.mcu_at(self.epoch.elapsed().as_secs_f64()).unwrap_or(0.0)
    }

    /// Host seconds since the link was opened (the run's host clock).
    pub fn host_s(&self) -> f64 {
        self.epoch.elapsed().as_secs_f64()
    }

    /// The host clock's origin.
    pub fn epoch(&self) -> Instant {
        self.epoch
    }

    /// The current clock fit `mcu = a + b host_s`.
    pub fn clock_fit(&self) -> Option<(f64, f64)> {
        self.sync.fit()
    }

    /// Converts both motions to step plans and checks them against the MCU's
    /// limits, without sending anything.
    pub fn plan(&self, profile: &dyn Profile, cfg: &StreamConfig, start_clock: u64) -> Result<StreamReport, LinkError> {
        let hz = f64::from(self.info.clock_hz);
        let [reel_caps, shaft_caps, _] = self.info.axes;
        let tf = profile.duration_s();
        let l0 = profile.at(0.0).l1_m;
        let spm = f64::from(reel_caps.steps_per_unit);
        let reel_n = |t: f64| (profile.at(t.clamp(0.0, tf)).l1_m - l0) * spm;
        let spr = f64::from(shaft_caps.steps_per_unit);
        let shaft = shaft_motion(cfg, tf);
        let shaft_n = |t: f64| shaft.angle_rad(t) / std::f64::consts::TAU * spr;
        let reel_start = start_clock + ((shaft.ramp_s + cfg.settle_s) * hz) as u64;
        let report = StreamReport {
            shaft: segments(&step_times(shaft_n, shaft.duration_s(), STEP_DT_S), start_clock, hz),
            reel: segments(&step_times(reel_n, tf, STEP_DT_S), reel_start, hz),
            clock_hz: self.info.clock_hz,
            motion: shaft,
            transit_s: tf,
        };
        check_limits("reel", &report.reel, &reel_caps, hz)?;
        check_limits("main shaft", &report.shaft, &shaft_caps, hz)?;
        Ok(report)
    }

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
        mut stop: tokio::sync::watch::Receiver<bool>,
        on_event: &mut (dyn FnMut(StreamEvent) + Send),
    ) -> Result<(StreamReport, StreamEnd, StreamStats), LinkError> {
        let hz = f64::from(self.info.clock_hz);
        // Plan first (it takes a while for a long run), then place it on the MCU clock.
        let mut report = self.plan(profile, cfg, 0)?;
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
            if let Some(p) = next {
                if p == Phase::Release {
                    if let Some(tol) = cfg.steady_tolerance {
                        let rate = shaft_rate(&shaft_log, hz, f64::from(self.info.axes[1].steps_per_unit));
                        match rate {
                            Some(r) if (r / cfg.omega_radps - 1.0).abs() <= tol => {
                                on_event(StreamEvent::Steady { measured_radps: r })
                            }
                            _ => {
                                return Err(LinkError::Fault(format!(
                                    "the main shaft is not at a steady {:.4} rad/s before release (measured {})",
                                    cfg.omega_radps,
                                    rate.map_or("nothing: no telemetry".into(), |r| format!("{r:.4} rad/s"))
                                )))
                            }
                        }
                    }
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

    /// Stops everything now (faults).
    pub async fn emergency_stop(&mut self) -> Result<(), LinkError> {
        self.link.send(HostMessage::EmergencyStop).await
    }
}

/// The shaft motion for `cfg` around a transit of `tf_s`.
pub fn shaft_motion(cfg: &StreamConfig, tf_s: f64) -> ShaftMotion {
    let ramp = cfg.spin_up_s.max(1e-3);
    ShaftMotion {
        omega_radps: cfg.omega_radps,
        ramp_s: ramp,
        hold_until_s: ramp + cfg.settle_s + tf_s + cfg.observe_s,
    }
}

/// Table rate [rad/s] over the last >= 0.25 s of shaft telemetry.
fn shaft_rate(log: &std::collections::VecDeque<(u64, i32)>, hz: f64, steps_per_rev: f64) -> Option<f64> {
    let &(c1, p1) = log.back()?;
    let &(c0, p0) = log.iter().rev().find(|s| (c1 - s.0) as f64 >= 0.25 * hz)?;
    Some(f64::from(p1 - p0) / steps_per_rev * std::f64::consts::TAU / ((c1 - c0) as f64 / hz))
}

fn shutdown(reason: ShutdownReason, clock: u64) -> LinkError {
    if reason == ShutdownReason::Reset {
        LinkError::Reset
    } else {
        LinkError::Shutdown { reason, clock }
    }
}

async fn recv_timeout<L: MotionLink>(
    link: &mut L,
    wait: Duration,
    what: &'static str,
) -> Result<(McuMessage, Instant), LinkError> {
    tokio::time::timeout(wait, link.recv())
        .await
        .map_err(|_| LinkError::Timeout(what))?
}
