//! Homing (section 6.1 of the spec), on any target: without a switch that
//! the suite can close, a `Home` must step exactly `max_steps` times at its
//! interval and end with `Homed { found: false }`; the axis is busy
//! meanwhile and `Halt` ends it silently. (The found path, which needs a
//! switch, is tested on the simulated board: `hil-sim/tests/homing.rs`.)

use firmware_protocol::message::{Axis, Direction, HostMessage, McuMessage, RefuseReason};

use super::*;
use crate::conformance::probe::Probe;

pub(super) fn homing(p: &mut Probe) -> Result<Done, String> {
    let id = ready(p)?;
    let interval = ms(&id, 1.0) as u32;
    let home = |max_steps| HostMessage::Home {
        axis: Axis::Reel,
        dir: Direction::Backward,
        interval,
        max_steps,
    };
    let start = p.mcu_clock()?;
    p.send(home(40))?;
    let seq = p.send(step(Axis::Reel, true, interval, 10, 0, false))?;
    p.expect("Refused(AxisBusy) for a segment while homing", 1.0, |m| {
        refused_with(m, seq, RefuseReason::AxisBusy)
    })?;
    let seq = p.send(home(5))?;
    p.expect("Refused(AxisBusy) for a second Home", 1.0, |m| {
        refused_with(m, seq, RefuseReason::AxisBusy)
    })?;
    let done = p.expect("Homed", 2.0, |m| matches!(m, McuMessage::Homed { .. }))?;
    let McuMessage::Homed {
        axis,
        found,
        steps,
        clock,
    } = done
    else {
        unreachable!("matched above")
    };
    ensure(axis == Axis::Reel && !found && steps == 40, || {
        format!("expected Homed {{ Reel, found: false, steps: 40 }}, got {done:?}")
    })?;
    // 40 steps, then the check that ends it one interval later: at 41 intervals from its arrival.
    let after = clock.saturating_sub(start) as f64 / f64::from(interval);
    let slack = 2.0 + p.jitter_s() * f64::from(id.clock_hz) / f64::from(interval);
    ensure((41.0..=41.0 + slack).contains(&after), || {
        format!("Homed came {after:.1} intervals after the request, expected 41 (+{slack:.1} for the link)")
    })?;
    // Halt ends a homing without Homed; no shutdown either way.
    p.send(home(1000))?;
    p.wait(0.02)?;
    p.send(HostMessage::Halt { axis: Axis::Reel })?;
    ensure(
        !p.arrives(0.1, |m| {
            matches!(m, McuMessage::Homed { .. } | McuMessage::Shutdown { .. })
        })?,
        || "a halted homing reported Homed or shut down".into(),
    )?;
    pass(format!(
        "40 steps at 1 ms, Homed {{ found: false }} {after:.1} intervals after the request; AxisBusy for a segment and a second Home; Halt ends it silently"
    ))
}
