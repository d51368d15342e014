//! Stopping: the watchdog, the e-stop and its clearing, refusals.

use firmware_protocol::message::{
    Action, Axis, HostMessage, McuMessage, PerAxis, RefuseReason, ShutdownReason, UNPARSED_COMMAND,
};

use super::*;
use crate::conformance::probe::Probe;

pub(super) fn watchdog(p: &mut Probe) -> Result<Done, String> {
    let id = ready(p)?;
    let c = p.mcu_clock()?;
    p.send(reset_clock(Axis::MainShaft, c + lead(&id)))?;
    p.send(step(Axis::MainShaft, true, ms(&id, 1.0) as u32, 5000, 0, true))?;
    p.send(HostMessage::ConfigureTelemetry {
        period_ticks: ms(&id, 20.0) as u32,
    })?;
    p.wait(LEAD_S + 0.05)?;
    // The last host frame is this GetClock: then total silence, not even acks.
    p.send(HostMessage::GetClock)?;
    p.acking = false;
    p.keepalive = false;
    let got = p.expect("Shutdown(HeartbeatTimeout)", 2.0, |m| {
        is_shutdown(m, ShutdownReason::HeartbeatTimeout)
    });
    p.acking = true;
    p.keepalive = true;
    let shut_at = match got? {
        McuMessage::Shutdown { clock, .. } => clock,
        _ => unreachable!("matched above"),
    };
    let last = p.inbox.iter().rev().find_map(|m| match m.1 {
        McuMessage::Clock { clock } => Some(clock),
        _ => None,
    });
    let last = last.ok_or("no Clock reply to the last GetClock")?;
    let wd = ms(&id, f64::from(id.heartbeat_timeout_ms)) as i64;
    let err = shut_at as i64 - last as i64 - wd;
    ensure(err.unsigned_abs() <= ms(&id, 1.0), || {
        format!(
            "shut down {} ms after the last host frame, watchdog {} ms",
            (err + wd) as f64 * 1e3 / f64::from(id.clock_hz),
            id.heartbeat_timeout_ms
        )
    })?;
    let after: Vec<_> = p
        .inbox
        .iter()
        .filter_map(|m| telemetry(&m.1))
        .filter(|t| t.0 > shut_at)
        .collect();
    ensure(
        after.windows(2).all(|w| w[0].1 == w[1].1 && w[1].2 == PerAxis([0; 3])),
        || "the shaft moved on after the watchdog".into(),
    )?;
    pass(format!(
        "shutdown {:.3} ms after the last host frame (watchdog {} ms); motion stopped",
        (err + wd) as f64 * 1e3 / f64::from(id.clock_hz),
        id.heartbeat_timeout_ms
    ))
}

pub(super) fn estop_and_clear(p: &mut Probe) -> Result<Done, String> {
    let id = ready(p)?;
    p.send(HostMessage::EmergencyStop)?;
    p.expect("Shutdown(EmergencyStop)", 1.0, |m| {
        is_shutdown(m, ShutdownReason::EmergencyStop)
    })?;
    let c = p.mcu_clock()?;
    let s1 = p.send(reset_clock(Axis::Reel, c))?;
    let s2 = p.send(step(Axis::Reel, true, ms(&id, 10.0) as u32, 1, 0, false))?;
    let s3 = p.send(schedule(0, Action::EnableDrivers { on: true }))?;
    for (s, what) in [(s1, "ResetStepClock"), (s2, "QueueStep"), (s3, "drivers on")] {
        p.expect(what, 1.0, |m| refused_with(m, s, RefuseReason::ShutDown))?;
    }
    p.send(HostMessage::Halt { axis: Axis::Reel })?;
    p.send(schedule(0, Action::Clamp { hold: true }))?;
    p.expect("the clamp while shut down", 1.0, |m| {
        matches!(
            m,
            McuMessage::ActionRan {
                action: Action::Clamp { hold: true },
                ..
            }
        )
    })?;
    p.send(HostMessage::ClearShutdown)?;
    p.send(schedule(0, Action::EnableDrivers { on: true }))?;
    p.expect("drivers on after clear", 1.0, |m| {
        matches!(
            m,
            McuMessage::ActionRan {
                action: Action::EnableDrivers { on: true },
                ..
            }
        )
    })?;
    let mut hw = "the hardware e-stop input is not wired on this target";
    if p.set_estop(true) {
        p.expect("Shutdown(EStopInput)", 1.0, |m| {
            is_shutdown(m, ShutdownReason::EStopInput)
        })?;
        let s = p.send(HostMessage::ClearShutdown)?;
        p.expect("Refused(EStopActive)", 1.0, |m| {
            refused_with(m, s, RefuseReason::EStopActive)
        })?;
        p.set_estop(false);
        p.send(HostMessage::ClearShutdown)?;
        hw = "e-stop input shuts down, clear refused while pressed";
    }
    let c = p.mcu_clock()?;
    p.send(reset_clock(Axis::Reel, c + lead(&id)))?;
    p.send(schedule(0, Action::EnableDrivers { on: true }))?;
    p.send(step(Axis::Reel, true, ms(&id, 1.0) as u32, 10, 0, false))?;
    p.wait(LEAD_S + 0.1)?;
    ensure(
        !p.inbox
            .iter()
            .any(|m| matches!(m.1, McuMessage::Shutdown { .. } | McuMessage::Refused { .. })),
        || "motion after ClearShutdown was not accepted".into(),
    )?;
    pass(format!(
        "EmergencyStop; motion and drivers refused (seq named), clamp and Halt accepted; cleared; {hw}"
    ))
}

pub(super) fn refusals(p: &mut Probe) -> Result<Done, String> {
    let id = ready(p)?;
    for (what, payload) in [
        ("unknown variant", vec![42u8]),
        ("trailing bytes", vec![2, 0]),
        ("bad enum value", vec![9, 7]),
    ] {
        let seq = p.send_payload(&payload)?;
        p.expect(what, 1.0, |m| {
            matches!(m, McuMessage::Refused { seq: s, command: UNPARSED_COMMAND, reason: RefuseReason::Malformed } if *s == seq)
        })?;
    }
    let c = p.mcu_clock()?;
    p.send(reset_clock(Axis::Reel, c + lead(&id)))?;
    p.send(step(Axis::Reel, true, ms(&id, 1.0) as u32, 200, 0, false))?;
    let seq = p.send(reset_clock(Axis::Reel, c))?;
    p.expect(
        "Refused(AxisBusy)",
        1.0,
        |m| matches!(m, McuMessage::Refused { seq: s, command: 3, reason: RefuseReason::AxisBusy } if *s == seq),
    )?;
    let seq = p.send(schedule(
        0,
        Action::Output {
            index: id.outputs,
            high: true,
        },
    ))?;
    p.expect("Refused(NoSuchOutput)", 1.0, |m| {
        refused_with(m, seq, RefuseReason::NoSuchOutput)
    })?;
    p.send(HostMessage::Halt { axis: Axis::Reel })?;
    ensure(!p.arrives(0.05, |m| matches!(m, McuMessage::Shutdown { .. }))?, || {
        "a refusal shut down".into()
    })?;
    pass("Malformed x3, AxisBusy, NoSuchOutput, each naming its seq and command, no shutdown (ShutDown, NotIdentified, VersionMismatch, EStopActive: other checks)")
}
