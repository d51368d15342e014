//! Replacing queued motion (section 6.2 of the spec): steps after the cut
//! are dropped, the next segment counts from the last step kept, and a cut
//! less than 1 ms ahead is refused with the motion unchanged.

use firmware_protocol::message::{Axis, HostMessage, McuMessage, RefuseReason};

use super::motion::telemetry;
use super::*;
use crate::conformance::probe::Probe;

pub(super) fn replace(p: &mut Probe) -> Result<Done, String> {
    let id = ready(p)?;
    let tick = ms(&id, 1.0);
    let start = match p.inbox.iter().rev().find_map(|m| telemetry(&m.1)) {
        Some(t) => t.1[Axis::Reel],
        None => {
            p.send(HostMessage::ConfigureTelemetry {
                period_ticks: ms(&id, 5.0) as u32,
            })?;
            let m = p.expect("telemetry", 1.0, |m| telemetry(m).is_some())?;
            p.send(HostMessage::ConfigureTelemetry { period_ticks: 0 })?;
            telemetry(&m).map_or(0, |t| t.1[Axis::Reel])
        }
    };
    let base = p.mcu_clock()? + ms(&id, 60.0);
    p.send(reset_clock(Axis::Reel, base))?;
    p.send(step(Axis::Reel, true, tick as u32, 100, 0, true))?;
    p.send(step(Axis::Reel, true, tick as u32, 100, 0, true))?;
    // Keep the steps at base + 1 .. 120 ms: all of the first segment, 20 of the second.
    let cut = base + 120 * tick + tick / 2;
    p.send(HostMessage::ReplaceAfter {
        axis: Axis::Reel,
        clock: cut,
    })?;
    let m = p.expect("Replaced", 1.0, |m| matches!(m, McuMessage::Replaced { .. }))?;
    let McuMessage::Replaced {
        axis,
        last_step_clock,
        position,
    } = m
    else {
        unreachable!("matched above")
    };
    ensure(
        axis == Axis::Reel && last_step_clock == base + 120 * tick && position == start + 120,
        || {
            format!(
                "Replaced {{ {axis:?}, last step at {last_step_clock}, position {position} }}: expected the step at {} and position {}",
                base + 120 * tick,
                start + 120
            )
        },
    )?;
    // The new plan: 30 steps back at 2 ms, counting from the last step kept.
    p.send(step(Axis::Reel, false, 2 * tick as u32, 30, 0, false))?;
    // A cut less than 1 ms ahead is refused, and changes nothing.
    let now = p.mcu_clock()?;
    let seq = p.send(HostMessage::ReplaceAfter {
        axis: Axis::Reel,
        clock: now,
    })?;
    p.expect("Refused(TooLate)", 1.0, |m| refused_with(m, seq, RefuseReason::TooLate))?;
    let end = base + 120 * tick + 60 * tick;
    while p.mcu_clock()? < end + ms(&id, 20.0) {
        p.wait(0.02)?;
        if let Some(s) = p.inbox.iter().find(|m| matches!(m.1, McuMessage::Shutdown { .. })) {
            return Err(format!("shut down: {:?}", s.1));
        }
    }
    p.send(HostMessage::ConfigureTelemetry {
        period_ticks: ms(&id, 5.0) as u32,
    })?;
    let m = p.expect("telemetry", 1.0, |m| telemetry(m).is_some())?;
    p.send(HostMessage::ConfigureTelemetry { period_ticks: 0 })?;
    let at = telemetry(&m).map_or(i32::MIN, |t| t.1[Axis::Reel]);
    ensure(at == start + 90, || {
        format!(
            "the reel ended at {} steps, expected {} (120 kept, 30 back)",
            at - start,
            90
        )
    })?;
    pass("120 of 200 steps kept to the cut, Replaced names the last step's clock and position, 30 steps back follow on from it; a cut 0 ms ahead Refused(TooLate); no shutdown")
}
