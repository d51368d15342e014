//! The checks, one function each, from the spec's sections 2 to 6.

use firmware_protocol::message::{Action, Axis, Direction, HostMessage, McuMessage, RefuseReason, ShutdownReason};

use super::probe::{Identity, Probe};

mod backpressure;
mod homing;
mod link;
mod motion;
mod replace;
mod safety;
mod session;

use backpressure::*;
use homing::*;
use link::*;
use motion::*;
use replace::*;
use safety::*;
use session::*;

/// A check that held, and what it measured.
pub(super) enum Done {
    Pass(String),
}

pub(super) type Check = fn(&mut Probe) -> Result<Done, String>;

/// Every check, in order (the handshake first: it sees a freshly booted MCU).
pub(super) const ALL: &[(&str, Check)] = &[
    ("handshake", handshake),
    ("version", version),
    ("clock-rate", clock_rate),
    ("stepping", stepping),
    ("telemetry-grid", telemetry_grid),
    ("timed-actions", timed_actions),
    ("watchdog", watchdog),
    ("estop-and-clear", estop_and_clear),
    ("link-robustness", link_robustness),
    ("retransmission", retransmission),
    ("refusals", refusals),
    ("fail-safes", fail_safes),
    ("host-restart", host_restart),
    ("reset-mid-telemetry", reset_mid_telemetry),
    ("window", window),
    ("held-acks", held_acks),
    ("pipelined-faults", pipelined_faults),
    ("dead-link-recovery", dead_link_recovery),
    ("homing", homing),
    ("replace", replace),
];

pub(super) fn pass(s: impl Into<String>) -> Result<Done, String> {
    Ok(Done::Pass(s.into()))
}

pub(super) fn ensure(ok: bool, msg: impl FnOnce() -> String) -> Result<(), String> {
    if ok {
        Ok(())
    } else {
        Err(msg())
    }
}

/// Connected, cleared, idle, drivers on, telemetry off.
pub(super) fn ready(p: &mut Probe) -> Result<Identity, String> {
    let id = p.connect()?;
    p.send(HostMessage::ClearShutdown)?;
    p.send(HostMessage::ConfigureTelemetry { period_ticks: 0 })?;
    for axis in [Axis::Reel, Axis::MainShaft, Axis::Slider] {
        p.send(HostMessage::Halt { axis })?;
    }
    p.send(schedule(0, Action::EnableDrivers { on: true }))?;
    p.expect("drivers on", 1.0, |m| {
        matches!(
            m,
            McuMessage::ActionRan {
                action: Action::EnableDrivers { on: true },
                ..
            }
        )
    })?;
    Ok(id)
}

pub(super) fn schedule(clock: u64, action: Action) -> HostMessage {
    HostMessage::Schedule { clock, action }
}

/// `ResetStepClock`: the next segment of `axis` counts from `clock`.
pub(super) fn reset_clock(axis: Axis, clock: u64) -> HostMessage {
    HostMessage::ResetStepClock { axis, clock }
}

pub(super) fn step(axis: Axis, forward: bool, interval: u32, count: u16, add: i32, more: bool) -> HostMessage {
    let dir = if forward {
        Direction::Forward
    } else {
        Direction::Backward
    };
    HostMessage::QueueStep {
        axis,
        dir,
        interval,
        count,
        add,
        more,
    }
}

/// How far ahead of a `GetClock` reading a check starts its first step [s].
///
/// It covers the reply's trip back, the next message's trip out and the
/// MCU's latency in taking it. An emulated MCU on a busy 2-core PC (QEMU's
/// TCG thread, or the simulator, behind a pty) has taken over 20 ms at
/// times; a segment that lands in the past is a `SegmentInPast` shutdown,
/// which would fail a check for a reason it is not testing.
pub(super) const LEAD_S: f64 = 0.1;

/// [`LEAD_S`] in MCU ticks.
pub(super) fn lead(id: &Identity) -> u64 {
    ms(id, LEAD_S * 1e3)
}

pub(super) fn ms(id: &Identity, ms: f64) -> u64 {
    (ms * 1e-3 * f64::from(id.clock_hz)) as u64
}

pub(super) fn is_shutdown(m: &McuMessage, want: ShutdownReason) -> bool {
    matches!(m, McuMessage::Shutdown { reason, .. } if *reason == want)
}

pub(super) fn refused_with(m: &McuMessage, want_seq: u8, want: RefuseReason) -> bool {
    matches!(m, McuMessage::Refused { seq, reason, .. } if *seq == want_seq && *reason == want)
}
