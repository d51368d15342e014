//! Connecting: the handshake and boot state, versions, the clock, host restarts, the window.

use firmware_protocol::message::{Axis, HostMessage, McuMessage, RefuseReason, ShutdownReason};

use super::*;
use crate::conformance::probe::Probe;

pub(super) fn handshake(p: &mut Probe) -> Result<Done, String> {
    // Before any reset: a data frame gets the no-session answer (reset frame, nonce 0).
    let seen = p.frames.len();
    let f = p.craft(0, &[2]);
    p.write(&f)?;
    p.keepalive = false;
    p.wait(0.1 + p.jitter_s())?;
    p.keepalive = true;
    let no_session = p.frames[seen..].iter().any(|f| f.1.reset && f.1.ack == 0);
    let id = p.connect()?;
    let fresh = id.shutdown_at_connect == Some(ShutdownReason::Reset);
    p.send(HostMessage::ClearShutdown)?;
    let again = p.connect()?;
    ensure(again.shutdown_at_connect.is_none(), || {
        format!("still shut down after ClearShutdown: {:?}", again.shutdown_at_connect)
    })?;
    ensure(id.clock_hz > 0 && id.receive_window >= 1, || {
        format!("odd Identify {id:?}")
    })?;
    let boot = match (fresh, no_session) {
        (true, true) => "booted shut down (Reset), no-session answer before the reset",
        (true, false) => return Err("a freshly booted MCU answered a data frame before any link reset".into()),
        (false, _) => "MCU had a session before: boot state not exercised",
    };
    pass(format!(
        "reset echoed, Identify v2: {} Hz, window {}, watchdog {} ms; {boot}",
        id.clock_hz, id.receive_window, id.heartbeat_timeout_ms
    ))
}

pub(super) fn version(p: &mut Probe) -> Result<Done, String> {
    p.reset()?;
    let c = p.mcu_clock()?;
    let seq = p.send(HostMessage::ClearShutdown)?;
    p.expect(
        "Refused(NotIdentified)",
        1.0,
        |m| matches!(m, McuMessage::Refused { seq: s, command: 7, reason: RefuseReason::NotIdentified } if *s == seq),
    )?;
    for v in [1u16, 3] {
        let seq = p.send(HostMessage::Identify { protocol_version: v })?;
        p.expect("Refused(VersionMismatch)", 1.0, |m| {
            matches!(m, McuMessage::Refused { seq: s, command: 0, reason: RefuseReason::VersionMismatch } if *s == seq)
        })?;
    }
    p.connect()?;
    pass(format!(
        "GetClock before Identify ({c}), NotIdentified, versions 1 and 3 refused, 2 accepted"
    ))
}

pub(super) fn clock_rate(p: &mut Probe) -> Result<Done, String> {
    let id = p.connect()?;
    let mut samples = Vec::new();
    for _ in 0..11 {
        let sent = p.now_s();
        let c = p.mcu_clock()?;
        samples.push((0.5 * (sent + p.now_s()), c as f64));
        p.wait(0.05)?;
    }
    let (t0, c0) = samples[0];
    let (t1, c1) = samples[samples.len() - 1];
    let rate = (c1 - c0) / (t1 - t0);
    let err = rate / f64::from(id.clock_hz) - 1.0;
    let tol = 0.002 + 4.0 * p.jitter_s() / (t1 - t0);
    ensure(err.abs() <= tol, || {
        format!(
            "MCU clock runs at {rate:.0} Hz, declared {} ({:+.2} %)",
            id.clock_hz,
            err * 100.0
        )
    })?;
    pass(format!(
        "{rate:.0} Hz against {} declared ({:+.3} %)",
        id.clock_hz,
        err * 100.0
    ))
}

pub(super) fn host_restart(p: &mut Probe) -> Result<Done, String> {
    let id = ready(p)?;
    for _ in 0..40 {
        p.send(HostMessage::Heartbeat)?;
    }
    let c = p.mcu_clock()?;
    p.send(reset_clock(Axis::MainShaft, c + lead(&id)))?;
    p.send(step(Axis::MainShaft, true, ms(&id, 1.0) as u32, 5000, 0, false))?;
    let old_seq = p.link.next_seq();
    // A new host: its link starts at seq 0 against an MCU that expects `old_seq`.
    let again = p.connect()?;
    ensure(again.shutdown_at_connect == Some(ShutdownReason::SessionReset), || {
        format!(
            "a restart during motion left the MCU in {:?}, expected SessionReset",
            again.shutdown_at_connect
        )
    })?;
    ready(p)?;
    let c = p.mcu_clock()?;
    p.send(HostMessage::ConfigureTelemetry {
        period_ticks: ms(&id, 10.0) as u32,
    })?;
    p.send(reset_clock(Axis::Reel, c + lead(&id)))?;
    p.send(step(Axis::Reel, true, ms(&id, 1.0) as u32, 50, 0, false))?;
    p.wait(LEAD_S + 0.15)?;
    let moved = p
        .inbox
        .iter()
        .filter_map(|m| telemetry(&m.1))
        .map(|t| t.1[Axis::Reel])
        .collect::<Vec<_>>();
    ensure(
        moved.last().zip(moved.first()).is_some_and(|(b, a)| b - a >= 40),
        || format!("the reel did not move after the restart: {moved:?}"),
    )?;
    p.send(HostMessage::ConfigureTelemetry { period_ticks: 0 })?;
    pass(format!(
        "restart at host seq 0 after seq {old_seq}: SessionReset reported, cleared, motion runs"
    ))
}

pub(super) fn window(p: &mut Probe) -> Result<Done, String> {
    let id = p.connect()?;
    let n = 3 * usize::from(id.receive_window);
    let before = p.link.stats().retransmitted;
    for _ in 0..n {
        p.send(HostMessage::GetClock)?;
    }
    p.wait(0.1 + p.jitter_s())?;
    let replies = p
        .inbox
        .iter()
        .filter(|m| matches!(m.1, McuMessage::Clock { .. }))
        .count();
    let resent = p.link.stats().retransmitted - before;
    ensure(replies == n && resent == 0, || {
        format!(
            "{n} messages in a window of {}: {replies} replies, {resent} retransmissions",
            id.receive_window
        )
    })?;
    pass(format!(
        "window {} honoured: {n} messages, {replies} replies, no retransmission",
        id.receive_window
    ))
}

/// Spec section 3.1: the new session starts at the echo in the byte stream,
/// so the MCU's first frames after it (here telemetry, due every 1 ms) may
/// reach the host in the same read. A host that resets its link only after
/// reading them loses seq 0 for good and waits for ever.
pub(super) fn reset_mid_telemetry(p: &mut Probe) -> Result<Done, String> {
    const ROUNDS: usize = 20;
    let id = ready(p)?;
    p.send(HostMessage::ConfigureTelemetry {
        period_ticks: ms(&id, 1.0) as u32,
    })?;
    p.wait(0.05)?;
    for round in 0..ROUNDS {
        p.connect().map_err(|e| format!("round {round} of {ROUNDS}: {e}"))?;
        p.expect("telemetry after the reset", 1.0, |m| {
            matches!(m, McuMessage::Telemetry { .. })
        })
        .map_err(|e| format!("round {round} of {ROUNDS}: {e}"))?;
    }
    p.send(HostMessage::ConfigureTelemetry { period_ticks: 0 })?;
    pass(format!(
        "{ROUNDS} link resets while telemetry streams every 1 ms: Identify and telemetry after each"
    ))
}
