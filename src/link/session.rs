//! A session with the rig's MCU over any [`MotionLink`]: handshake, clock
//! sync, and streaming a transit (main shaft spin-up, then the reel profile)
//! ahead of time without overflowing the MCU's queues.

use std::sync::Arc;
use std::time::Duration;

use firmware_protocol::message::{Axis, AxisCaps, HostMessage, McuMessage, PerAxis, RefuseReason, ShutdownReason};
use firmware_protocol::PROTOCOL_VERSION;

use super::axes::{check_limits, AxisStream, ShaftMotion, STEP_DT_S};
pub use super::events::{Release, StreamEnd, StreamEvent, StreamStats, Telemetry};
#[cfg(doc)]
use super::pace::WallPacer;
use super::pace::{pacer, Pacer};
use super::scale::AxisScale;
use super::steps::{segments, step_times, StepPlan};
use super::{LinkError, MotionLink};
use crate::clock::{Clock, ClockFit, McuHz};
use crate::lockstep::Lockstep;
use crate::profile::Profile;

mod core;
mod homing;
mod phase;
mod replace;
mod stream;

pub use self::core::{ClampRelease, Outbox, StreamCore, StreamState, Tick};

pub use homing::Homed;
pub use phase::{Phase, Schedule};
pub use replace::{Replacement, Replacements};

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
    pub axes: PerAxis<AxisCaps>,
    /// Firmware build.
    pub firmware_version: u16,
    /// Why it was shut down when the host connected (`Reset` after boot).
    pub shutdown_at_connect: Option<ShutdownReason>,
    /// General-purpose outputs.
    pub outputs: u8,
}

impl McuInfo {
    /// The handshake's fields of an `Identify` reply; `None` for any other message.
    pub fn of(m: &McuMessage) -> Option<Self> {
        match *m {
            McuMessage::Identify {
                clock_hz,
                receive_window,
                heartbeat_timeout_ms,
                axes,
                firmware_version,
                shutdown,
                outputs,
                ..
            } => Some(Self {
                clock_hz,
                receive_window,
                heartbeat_timeout_ms,
                axes,
                firmware_version,
                shutdown_at_connect: shutdown,
                outputs,
            }),
            _ => None,
        }
    }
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
    /// Largest error of the clamp release's executed MCU clock against its schedule [s].
    pub release_tolerance_s: f64,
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
            release_tolerance_s: 1e-3,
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
    /// L1 at the reel plan's start (its position 0) [m].
    pub reel_origin_l1_m: f64,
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
        crate::clock::run_s(clock, self.reel.start_clock as f64, f64::from(self.clock_hz))
    }
}

/// A connected rig.
#[derive(Debug)]
pub struct Rig<L> {
    link: L,
    /// The MCU's handshake.
    pub info: McuInfo,
    clock: Clock,
    /// Wall-clock pacing with a fitted clock, or a lockstep's exact one.
    pacer: Box<dyn Pacer>,
    /// Closed-loop re-plans of the reel for the next stream.
    replacements: Option<Replacements>,
}

impl<L: MotionLink> Rig<L> {
    /// Handshake and initial clock sync.
    pub async fn connect(link: L) -> Result<Self, LinkError> {
        Self::connect_with(link, None).await
    }

    /// As [`Rig::connect`]. The session's clock is the link's (a host-stamped
    /// camera uses the same one). With `pace`, the MCU is a simulated one in
    /// lockstep ([`Lockstep`]): its clock is known exactly, and the stream
    /// acts only at the horizons it grants.
    pub async fn connect_with(link: L, pace: Option<Arc<Lockstep>>) -> Result<Self, LinkError> {
        Self::connect_paced(link, move |clock, hz| {
            if let Some(p) = &pace {
                if (p.clock_hz() - hz).abs() > 0.5 {
                    return Err(LinkError::Protocol(format!(
                        "the lockstep assumes a {} Hz MCU clock but the MCU runs at {hz} Hz",
                        p.clock_hz()
                    )));
                }
            }
            Ok(pacer(pace, clock, hz))
        })
        .await
    }

    /// As [`Rig::connect`], paced by what `pacer` makes of the session's
    /// clock and the MCU's declared rate [Hz] (an injected pacer: a test's
    /// [`WallPacer::manual`]).
    pub async fn connect_paced(
        mut link: L,
        pacer: impl FnOnce(Clock, f64) -> Result<Box<dyn Pacer>, LinkError>,
    ) -> Result<Self, LinkError> {
        let clock = link.clock();
        link.send(HostMessage::Identify {
            protocol_version: PROTOCOL_VERSION,
        })
        .await?;
        let info = loop {
            let (m, _) = recv_timeout(&mut link, Duration::from_secs(2), "the MCU's Identify").await?;
            if let Some(info) = McuInfo::of(&m) {
                break info;
            }
            match m {
                McuMessage::Refused {
                    reason: RefuseReason::VersionMismatch,
                    ..
                } => {
                    return Err(LinkError::Protocol(format!(
                        "the MCU does not speak protocol version {PROTOCOL_VERSION}"
                    )))
                }
                _ => continue,
            }
        };
        let pacer = pacer(clock.clone(), f64::from(info.clock_hz))?;
        if let Some(reason) = info.shutdown_at_connect {
            tracing::info!(?reason, "the MCU was shut down at connect: clearing it");
            link.send(HostMessage::ClearShutdown).await?;
        }
        let mut rig = Self {
            link,
            info,
            pacer,
            clock,
            replacements: None,
        };
        // Spread the first samples over 0.2 s: a slope fitted over a few
        // milliseconds would put the MCU clock estimate off by many ms a second later.
        for k in 0..9 {
            if k > 0 {
                rig.pacer.pause(Duration::from_millis(25)).await;
            }
            rig.sync_clock().await?;
        }
        Ok(rig)
    }

    /// One GetClock round trip into the regression.
    pub async fn sync_clock(&mut self) -> Result<(), LinkError> {
        let sent = self.clock.now_s();
        self.link.send(HostMessage::GetClock).await?;
        loop {
            let (msg, at) = recv_timeout(&mut self.link, Duration::from_secs(3), "a clock reply").await?;
            match msg {
                McuMessage::Clock { clock } => {
                    self.pacer.add_sample(sent, at, clock);
                    return Ok(());
                }
                McuMessage::Shutdown { reason, clock } => return Err(shutdown(reason, clock)),
                McuMessage::Refused { seq, command, reason } => return Err(refused(seq, command, reason)),
                _ => {}
            }
        }
    }

    /// The MCU clock's rate against the host's, from the clock fit [ticks per host second].
    pub fn measured_clock_hz(&self) -> Option<f64> {
        self.fit().map(|f| f.ticks_per_s)
    }

    /// The clock fit: fitted, or exact in a lockstep.
    pub fn fit(&self) -> Option<ClockFit> {
        self.pacer.fit()
    }

    /// The link, for messages outside a stream (`tetherlab doctor`).
    pub fn link_mut(&mut self) -> &mut L {
        &mut self.link
    }

    /// Estimated MCU clock now (exact in a lockstep).
    pub fn mcu_now(&self) -> f64 {
        self.pacer.mcu_now()
    }

    /// The session's host clock.
    pub fn clock(&self) -> Clock {
        self.clock.clone()
    }

    /// Converts both motions to step plans and checks them against the MCU's
    /// limits, without sending anything ([`plan`]).
    pub fn plan(&self, profile: &dyn Profile, cfg: &StreamConfig, start_clock: u64) -> Result<StreamReport, LinkError> {
        plan(&self.info, profile, cfg, start_clock)
    }

    /// Stops everything now (faults).
    pub async fn emergency_stop(&mut self) -> Result<(), LinkError> {
        self.link.send(HostMessage::EmergencyStop).await
    }
}

/// Both motions as step plans for an MCU of `info`, from `start_clock`,
/// checked against its limits and its queues' cover; nothing is sent.
pub fn plan(
    info: &McuInfo,
    profile: &dyn Profile,
    cfg: &StreamConfig,
    start_clock: u64,
) -> Result<StreamReport, LinkError> {
    let hz = f64::from(info.clock_hz);
    let (reel_caps, shaft_caps) = (info.axes[Axis::Reel], info.axes[Axis::MainShaft]);
    let tf = profile.duration_s();
    let l0 = profile.at(0.0).l1_m;
    let reel_scale = AxisScale::of(Axis::Reel, &reel_caps, l0);
    let reel_n = |t: f64| reel_scale.steps(profile.at(t.clamp(0.0, tf)).l1_m);
    let shaft_scale = AxisScale::of(Axis::MainShaft, &shaft_caps, 0.0);
    let shaft = shaft_motion(cfg, tf);
    let shaft_n = |t: f64| shaft_scale.steps(shaft.angle_rad(t));
    let reel_start = start_clock + McuHz(hz).ticks(shaft.ramp_s + cfg.settle_s);
    let report = StreamReport {
        shaft: segments(&step_times(shaft_n, shaft.duration_s(), STEP_DT_S), start_clock, hz),
        reel: segments(&step_times(reel_n, tf, STEP_DT_S), reel_start, hz),
        clock_hz: info.clock_hz,
        motion: shaft,
        reel_origin_l1_m: l0,
    };
    check_limits("reel", &report.reel, &reel_caps, hz)?;
    check_limits("main shaft", &report.shaft, &shaft_caps, hz)?;
    let cover_s = queue_cover_s(&report, info);
    if cover_s < HOST_STALL_BUDGET_S + 0.05 || cfg.lookahead_s < HOST_STALL_BUDGET_S + 0.05 {
        return Err(LinkError::Limits(format!(
            "the MCU's step queues cover only {:.0} ms of this plan at worst, and the lookahead is {:.0} ms: \
             a host stall of {:.0} ms would underrun them (expected at least {:.0} ms)",
            cover_s * 1e3,
            cfg.lookahead_s * 1e3,
            HOST_STALL_BUDGET_S * 1e3,
            (HOST_STALL_BUDGET_S + 0.05) * 1e3
        )));
    }
    Ok(report)
}

/// The host stall a run must survive [s]: the queued motion and the
/// lookahead must both reach this far (with 50 ms to spare) anywhere in the plan.
pub const HOST_STALL_BUDGET_S: f64 = 0.2;

/// The least time full MCU queues cover on `report`'s plans [s].
pub fn queue_cover_s(report: &StreamReport, info: &McuInfo) -> f64 {
    let hz = f64::from(info.clock_hz);
    let shaft = AxisStream::new(
        Axis::MainShaft,
        &report.shaft,
        info.axes[Axis::MainShaft].queue_capacity,
    );
    let reel = AxisStream::new(Axis::Reel, &report.reel, info.axes[Axis::Reel].queue_capacity);
    McuHz(hz).secs(shaft.queue_cover_ticks().min(reel.queue_cover_ticks()))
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

fn shutdown(reason: ShutdownReason, clock: u64) -> LinkError {
    if reason == ShutdownReason::Reset {
        LinkError::Reset
    } else {
        LinkError::Shutdown { reason, clock }
    }
}

fn refused(seq: u8, command: u8, reason: RefuseReason) -> LinkError {
    LinkError::Refused {
        command: HostMessage::name_of(command),
        seq,
        reason,
    }
}

async fn recv_timeout<L: MotionLink>(
    link: &mut L,
    wait: Duration,
    what: &'static str,
) -> Result<(McuMessage, f64), LinkError> {
    tokio::time::timeout(wait, link.recv())
        .await
        .map_err(|_| LinkError::Timeout(what))?
}
