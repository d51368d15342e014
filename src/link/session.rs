//! A session with the rig's MCU over any [`MotionLink`]: handshake, clock
//! sync, and streaming a transit (main shaft spin-up, then the reel profile)
//! ahead of time without overflowing the MCU's queues.

use std::time::{Duration, Instant};

use firmware_protocol::message::{Axis, AxisCaps, Direction, HostMessage, McuMessage, ShutdownReason, AXES};
use firmware_protocol::PROTOCOL_VERSION;

use super::clock::ClockSync;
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
    /// How far ahead of the MCU clock segments are sent [s].
    pub lookahead_s: f64,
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

/// Sample spacing used to place steps [s].
const STEP_DT_S: f64 = 2e-5;

impl<L: MotionLink> Rig<L> {
    /// Handshake and initial clock sync.
    pub async fn connect(mut link: L) -> Result<Self, LinkError> {
        let epoch = Instant::now();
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
                    ..
                } => {
                    break McuInfo {
                        clock_hz,
                        receive_window,
                        heartbeat_timeout_ms,
                        axes,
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
        let (w, ramp) = (cfg.omega_radps, cfg.spin_up_s.max(1e-3));
        let shaft_n = |t: f64| {
            let angle = if t < ramp {
                0.5 * w * t * t / ramp
            } else {
                w * (t - 0.5 * ramp)
            };
            angle / std::f64::consts::TAU * spr
        };
        let shaft_duration = ramp + cfg.settle_s + tf + cfg.observe_s;
        let reel_start = start_clock + ((ramp + cfg.settle_s) * hz) as u64;
        let report = StreamReport {
            shaft: segments(&step_times(shaft_n, shaft_duration, STEP_DT_S), start_clock, hz),
            reel: segments(&step_times(reel_n, tf, STEP_DT_S), reel_start, hz),
            clock_hz: self.info.clock_hz,
        };
        check_limits("reel", &report.reel, &reel_caps, hz)?;
        check_limits("main shaft", &report.shaft, &shaft_caps, hz)?;
        Ok(report)
    }

    /// Spins the table up, runs the reel profile, keeps spinning for the
    /// observation time. Refuses (before any motion) a profile outside the limits.
    pub async fn stream(&mut self, profile: &dyn Profile, cfg: &StreamConfig) -> Result<StreamReport, LinkError> {
        let hz = f64::from(self.info.clock_hz);
        let start_clock = (self.mcu_now() + cfg.lead_s * hz) as u64;
        let report = self.plan(profile, cfg, start_clock)?;
        self.link.send(HostMessage::Clamp { hold: true }).await?;
        self.link.send(HostMessage::EnableDrivers { on: true }).await?;
        let mut axes = [
            AxisStream::new(Axis::MainShaft, &report.shaft, self.info.axes[1].queue_capacity),
            AxisStream::new(Axis::Reel, &report.reel, self.info.axes[0].queue_capacity),
        ];
        for a in &axes {
            self.link
                .send(HostMessage::ResetStepClock {
                    axis: a.axis,
                    clock: a.plan_start,
                })
                .await?;
        }
        let mut released = false;
        let mut last_sync = Instant::now();
        let mut clock_request: Option<f64> = None;
        let end = axes.iter().map(|a| a.end_clock()).max().unwrap_or(start_clock);
        loop {
            let now = self.mcu_now();
            if !released && now >= report.reel.start_clock as f64 - 0.05 * hz {
                self.link.send(HostMessage::Clamp { hold: false }).await?;
                released = true;
            }
            for a in &mut axes {
                for msg in a.due(now, cfg.lookahead_s * hz) {
                    self.link.send(msg).await?;
                }
            }
            if axes.iter().all(AxisStream::done) && now > end as f64 + 0.05 * hz {
                break;
            }
            // Clock sync without blocking the stream: the reply is handled when it comes.
            if clock_request.is_none() && last_sync.elapsed() > Duration::from_millis(250) {
                clock_request = Some(self.epoch.elapsed().as_secs_f64());
                self.link.send(HostMessage::GetClock).await?;
                last_sync = Instant::now();
            }
            match tokio::time::timeout(Duration::from_millis(5), self.link.recv()).await {
                Ok(Ok((McuMessage::Shutdown { reason, clock }, _))) => return Err(shutdown(reason, clock)),
                Ok(Ok((McuMessage::Clock { clock }, at))) => {
                    if let Some(sent) = clock_request.take() {
                        self.sync.add(sent, (at - self.epoch).as_secs_f64(), clock);
                    }
                }
                Ok(Err(e)) => return Err(e),
                _ => {}
            }
        }
        self.link.send(HostMessage::EnableDrivers { on: false }).await?;
        Ok(report)
    }

    /// Stops everything now (Ctrl-C, faults).
    pub async fn emergency_stop(&mut self) -> Result<(), LinkError> {
        self.link.send(HostMessage::EmergencyStop).await
    }
}

/// One axis's segments and the ones the MCU still holds.
struct AxisStream {
    axis: Axis,
    plan_start: u64,
    pending: std::collections::VecDeque<(HostMessage, u64, u64)>,
    in_mcu: std::collections::VecDeque<u64>,
    capacity: usize,
}

impl AxisStream {
    fn new(axis: Axis, plan: &StepPlan, capacity: u16) -> Self {
        let mut pending = std::collections::VecDeque::new();
        let mut t = plan.start_clock;
        let n = plan.segments.len();
        for (i, s) in plan.segments.iter().enumerate() {
            let begin = t;
            t = (t as i64 + s.duration_ticks()) as u64;
            let dir = if s.dir > 0 {
                Direction::Forward
            } else {
                Direction::Backward
            };
            let msg = HostMessage::QueueStep {
                axis,
                dir,
                interval: s.interval,
                count: s.count,
                add: s.add,
                more: i + 1 < n,
            };
            pending.push_back((msg, begin, t));
        }
        Self {
            axis,
            plan_start: plan.start_clock,
            pending,
            in_mcu: std::collections::VecDeque::new(),
            capacity: usize::from(capacity).saturating_sub(2).max(1),
        }
    }

    fn end_clock(&self) -> u64 {
        self.pending.back().map_or(self.plan_start, |p| p.2)
    }

    fn done(&self) -> bool {
        self.pending.is_empty()
    }

    /// Segments to send now: starting within the lookahead, never more than the queue holds.
    fn due(&mut self, now: f64, lookahead: f64) -> Vec<HostMessage> {
        while self.in_mcu.front().is_some_and(|&end| (end as f64) < now) {
            self.in_mcu.pop_front();
        }
        let mut out = Vec::new();
        while self.in_mcu.len() < self.capacity {
            match self.pending.front() {
                Some(&(msg, begin, end)) if (begin as f64) < now + lookahead => {
                    out.push(msg);
                    self.in_mcu.push_back(end);
                    self.pending.pop_front();
                }
                _ => break,
            }
        }
        out
    }
}

fn check_limits(name: &str, plan: &StepPlan, caps: &AxisCaps, hz: f64) -> Result<(), LinkError> {
    if plan.segments.is_empty() {
        return Ok(());
    }
    if !caps.present {
        return Err(LinkError::Limits(format!("the {name} axis is not fitted")));
    }
    let (lo, hi) = plan
        .ideal
        .iter()
        .fold((0i64, 0i64), |(a, b), &(_, p)| (a.min(p), b.max(p)));
    if lo < i64::from(caps.min_position) || hi > i64::from(caps.max_position) {
        return Err(LinkError::Limits(format!(
            "{name} would move to {lo}..{hi} steps, outside its range {}..{}",
            caps.min_position, caps.max_position
        )));
    }
    let min_interval = hz / f64::from(caps.max_step_rate_hz.max(1));
    for s in &plan.segments {
        let last = i64::from(s.interval) + i64::from(s.add) * (i64::from(s.count) - 1);
        if (i64::from(s.interval).min(last) as f64) < min_interval {
            return Err(LinkError::Limits(format!(
                "{name} would step at {:.0} steps/s, above its limit {}",
                hz / (i64::from(s.interval).min(last).max(1) as f64),
                caps.max_step_rate_hz
            )));
        }
    }
    Ok(())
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
