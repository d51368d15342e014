//! The checks, one function each, from the spec's sections 2 to 6.

use firmware_protocol::message::{
    Action, Axis, Direction, HostMessage, McuMessage, RefuseReason, ShutdownReason, UNPARSED_COMMAND,
};

use super::probe::{Identity, Probe};

/// A check that held, and what it measured.
pub(super) enum Done {
    Pass(String),
}

type Check = fn(&mut Probe) -> Result<Done, String>;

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
    ("window", window),
];

fn pass(s: impl Into<String>) -> Result<Done, String> {
    Ok(Done::Pass(s.into()))
}

fn ensure(ok: bool, msg: impl FnOnce() -> String) -> Result<(), String> {
    if ok {
        Ok(())
    } else {
        Err(msg())
    }
}

/// Connected, cleared, idle, drivers on, telemetry off.
fn ready(p: &mut Probe) -> Result<Identity, String> {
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

fn schedule(clock: u64, action: Action) -> HostMessage {
    HostMessage::Schedule { clock, action }
}

fn step(axis: Axis, forward: bool, interval: u32, count: u16, add: i32, more: bool) -> HostMessage {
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

fn ms(id: &Identity, ms: f64) -> u64 {
    (ms * 1e-3 * f64::from(id.clock_hz)) as u64
}

fn is_shutdown(m: &McuMessage, want: ShutdownReason) -> bool {
    matches!(m, McuMessage::Shutdown { reason, .. } if *reason == want)
}

fn refused_with(m: &McuMessage, want_seq: u8, want: RefuseReason) -> bool {
    matches!(m, McuMessage::Refused { seq, reason, .. } if *seq == want_seq && *reason == want)
}

fn handshake(p: &mut Probe) -> Result<Done, String> {
    // Before any reset: a data frame gets the no-session answer (reset frame, nonce 0).
    let seen = p.frames.len();
    let f = p.craft(0, &[2]);
    p.write(&f)?;
    p.keepalive = false;
    p.wait(0.1 + p.jitter_s())?;
    p.keepalive = true;
    let no_session = p.frames[seen..].iter().any(|f| f.1.reset && f.1.ack == 0);
    let id = p.connect()?;
    let fresh = id.shutdown == Some(ShutdownReason::Reset);
    p.send(HostMessage::ClearShutdown)?;
    let again = p.connect()?;
    ensure(again.shutdown.is_none(), || {
        format!("still shut down after ClearShutdown: {:?}", again.shutdown)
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

fn version(p: &mut Probe) -> Result<Done, String> {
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

fn clock_rate(p: &mut Probe) -> Result<Done, String> {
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

/// Step times of segments `(forward, interval, count, add)` from `base` [ticks].
fn step_times(base: u64, segs: &[(bool, u32, u16, i32)]) -> Vec<(u64, i32)> {
    let (mut t, mut pos, mut out) = (base, 0i32, Vec::new());
    for &(fwd, interval, count, add) in segs {
        let mut iv = i64::from(interval);
        for _ in 0..count {
            t = (t as i64 + iv) as u64;
            pos += if fwd { 1 } else { -1 };
            out.push((t, pos));
            iv += i64::from(add);
        }
    }
    out
}

fn telemetry(m: &McuMessage) -> Option<(u64, [i32; 3], [u16; 3], bool)> {
    match *m {
        McuMessage::Telemetry {
            clock,
            position,
            queue_depth,
            clamp_hold,
            ..
        } => Some((clock, position, queue_depth, clamp_hold)),
        _ => None,
    }
}

fn stepping(p: &mut Probe) -> Result<Done, String> {
    let id = ready(p)?;
    let scale = f64::from(id.clock_hz) / 1e6;
    let us = |x: f64| (x * scale) as u32;
    let segs = [
        (true, us(1000.0), 50, 0),
        (true, us(800.0), 100, -(us(2.0) as i32)),
        (false, us(500.0), 60, us(3.0) as i32),
    ];
    let start_pos = match p.inbox.iter().find_map(|m| telemetry(&m.1)) {
        Some(t) => t.1[0],
        None => 0,
    };
    let base = p.mcu_clock()? + ms(&id, 50.0);
    p.send(HostMessage::ConfigureTelemetry {
        period_ticks: ms(&id, 5.0) as u32,
    })?;
    p.send(HostMessage::ResetStepClock {
        axis: Axis::Reel,
        clock: base,
    })?;
    for (i, &(fwd, interval, count, add)) in segs.iter().enumerate() {
        p.send(step(Axis::Reel, fwd, interval, count, add, i + 1 < segs.len()))?;
    }
    let want = step_times(base, &segs);
    let end = want.last().map_or(base, |w| w.0);
    let mut compared = 0;
    let mut origin = None;
    while p.mcu_clock()? < end + ms(&id, 30.0) {
        p.wait(0.02)?;
        if let Some(s) = p.inbox.iter().find(|m| matches!(m.1, McuMessage::Shutdown { .. })) {
            return Err(format!("shut down while stepping: {:?}", s.1));
        }
        while let Some(i) = p.inbox.iter().position(|m| telemetry(&m.1).is_some()) {
            let (clock, position, ..) = p.inbox.remove(i).and_then(|m| telemetry(&m.1)).expect("telemetry");
            let o = *origin.get_or_insert(if clock < base { position[0] } else { start_pos });
            let expected = want.iter().take_while(|w| w.0 <= clock).last().map_or(0, |w| w.1);
            ensure(position[0] - o == expected, || {
                format!(
                    "at MCU clock {clock} the reel is at {} steps, the segments say {expected}",
                    position[0] - o
                )
            })?;
            compared += 1;
        }
    }
    p.send(HostMessage::ConfigureTelemetry { period_ticks: 0 })?;
    ensure(compared >= 10, || format!("only {compared} telemetry samples"))?;
    pass(format!(
        "{} steps, position exact at {compared} telemetry samples",
        want.len()
    ))
}

fn telemetry_grid(p: &mut Probe) -> Result<Done, String> {
    let id = p.connect()?;
    let mut report = Vec::new();
    for period_ms in [1.0, 5.0, 20.0] {
        let period = ms(&id, period_ms);
        p.inbox.clear();
        p.send(HostMessage::ConfigureTelemetry {
            period_ticks: period as u32,
        })?;
        p.wait((40.0 * period_ms * 1e-3).max(0.5))?;
        p.send(HostMessage::ConfigureTelemetry { period_ticks: 0 })?;
        p.wait(0.05)?;
        let clocks: Vec<u64> = p.inbox.iter().filter_map(|m| telemetry(&m.1)).map(|t| t.0).collect();
        ensure(clocks.len() >= 20, || {
            format!("{period_ms} ms: only {} samples", clocks.len())
        })?;
        let off_grid = clocks.iter().filter(|&&c| (c - clocks[0]) % period != 0).count();
        ensure(off_grid == 0, || {
            format!("{period_ms} ms: {off_grid} samples off the grid")
        })?;
        let mean = (clocks[clocks.len() - 1] - clocks[0]) as f64 / (clocks.len() - 1) as f64;
        let err = mean / period as f64 - 1.0;
        ensure(err.abs() <= 1e-3, || {
            format!(
                "{period_ms} ms: mean interval {:+.3} % off ({} samples)",
                err * 100.0,
                clocks.len()
            )
        })?;
        report.push(format!("{period_ms} ms {:+.3} % over {}", err * 100.0, clocks.len()));
    }
    pass(format!("on the grid, mean interval: {}", report.join(", ")))
}

fn timed_actions(p: &mut Probe) -> Result<Done, String> {
    let id = ready(p)?;
    let now = p.mcu_clock()?;
    let mut plan = vec![
        (now + ms(&id, 60.0), Action::EnableDrivers { on: true }),
        (now + ms(&id, 100.0), Action::Clamp { hold: false }),
        (now + ms(&id, 140.0), Action::Clamp { hold: true }),
    ];
    if id.outputs > 0 {
        plan.push((now + ms(&id, 120.0), Action::Output { index: 0, high: true }));
    }
    for &(clock, action) in &plan {
        p.send(schedule(clock, action))?;
    }
    let tol = ms(&id, 1.0);
    let mut worst = 0i64;
    for &(at, action) in &plan {
        let got = p.expect(
            "ActionRan",
            1.0,
            |m| matches!(m, McuMessage::ActionRan { action: a, scheduled, .. } if *a == action && *scheduled == at),
        )?;
        if let McuMessage::ActionRan { clock, .. } = got {
            let err = clock as i64 - at as i64;
            ensure(err.unsigned_abs() <= tol, || {
                format!("{action:?} ran {err} ticks from its schedule")
            })?;
            worst = worst.max(err.abs());
        }
    }
    pass(format!(
        "{} actions, each within {worst} ticks of its clock",
        plan.len()
    ))
}

fn watchdog(p: &mut Probe) -> Result<Done, String> {
    let id = ready(p)?;
    let c = p.mcu_clock()?;
    p.send(HostMessage::ResetStepClock {
        axis: Axis::MainShaft,
        clock: c + ms(&id, 20.0),
    })?;
    p.send(step(Axis::MainShaft, true, ms(&id, 1.0) as u32, 5000, 0, true))?;
    p.send(HostMessage::ConfigureTelemetry {
        period_ticks: ms(&id, 20.0) as u32,
    })?;
    p.wait(0.1)?;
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
    ensure(after.windows(2).all(|w| w[0].1 == w[1].1 && w[1].2 == [0; 3]), || {
        "the shaft moved on after the watchdog".into()
    })?;
    pass(format!(
        "shutdown {:.3} ms after the last host frame (watchdog {} ms); motion stopped",
        (err + wd) as f64 * 1e3 / f64::from(id.clock_hz),
        id.heartbeat_timeout_ms
    ))
}

fn estop_and_clear(p: &mut Probe) -> Result<Done, String> {
    let id = ready(p)?;
    p.send(HostMessage::EmergencyStop)?;
    p.expect("Shutdown(EmergencyStop)", 1.0, |m| {
        is_shutdown(m, ShutdownReason::EmergencyStop)
    })?;
    let c = p.mcu_clock()?;
    let s1 = p.send(HostMessage::ResetStepClock {
        axis: Axis::Reel,
        clock: c,
    })?;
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
    p.send(HostMessage::ResetStepClock {
        axis: Axis::Reel,
        clock: c + ms(&id, 20.0),
    })?;
    p.send(schedule(0, Action::EnableDrivers { on: true }))?;
    p.send(step(Axis::Reel, true, ms(&id, 1.0) as u32, 10, 0, false))?;
    p.wait(0.1)?;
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

fn link_robustness(p: &mut Probe) -> Result<Done, String> {
    p.connect()?;
    let clock_replies = |p: &Probe| {
        p.inbox
            .iter()
            .filter(|m| matches!(m.1, McuMessage::Clock { .. }))
            .count()
    };
    let quiet = 0.1 + 2.0 * p.jitter_s();
    // A bad CRC: dropped, not acknowledged; the same seq then goes through.
    let mut bad = p.craft(p.link.next_seq(), &[1]);
    let k = bad.len() - 2;
    bad[k] ^= 0x01;
    if bad[k] == 0 {
        bad[k] = 0x55;
    }
    p.write(&bad)?;
    p.wait(quiet)?;
    ensure(clock_replies(p) == 0, || "a frame with a bad CRC was executed".into())?;
    p.mcu_clock()?;
    // Garbage, an overlong run, and a 121-byte payload: each dropped, the next frame decodes.
    let garbage: Vec<u8> = (1..=60u8).map(|i| i.wrapping_mul(37) | 1).chain([0]).collect();
    let overlong: Vec<u8> = std::iter::repeat_n(0x5A, 300).chain([0]).collect();
    let mut raw = vec![121u8, p.link.next_seq(), p.link.expected()];
    raw.extend(std::iter::repeat_n(1u8, 121));
    let crc = firmware_protocol::CRC.checksum(&raw);
    raw.extend_from_slice(&crc.to_le_bytes());
    let mut long = vec![0u8; 140];
    let n = cobs::encode(&raw, &mut long);
    long.truncate(n);
    long.push(0);
    for (what, bytes) in [("garbage", garbage), ("an overlong run", overlong), ("len 121", long)] {
        p.write(&bytes)?;
        p.mcu_clock().map_err(|e| format!("after {what}: {e}"))?;
    }
    // A duplicate: executed once.
    p.inbox.clear();
    let seq = p.link.next_seq();
    let dup = p.craft(seq, &[1]);
    p.send(HostMessage::GetClock)?;
    p.write(&dup)?;
    p.wait(quiet)?;
    ensure(clock_replies(p) == 1, || {
        format!("a duplicate GetClock got {} replies", clock_replies(p))
    })?;
    // A gap: the frame after a missing one is dropped and re-acked with the missing seq.
    p.inbox.clear();
    let seen = p.frames.len();
    let missing = p.link.next_seq();
    let ahead = p.craft(missing.wrapping_add(1), &[1]);
    p.keepalive = false;
    p.write(&ahead)?;
    p.wait(quiet)?;
    p.keepalive = true;
    ensure(clock_replies(p) == 0, || "a frame after a gap was executed".into())?;
    let acked_missing = p.frames[seen..].iter().any(|f| f.1.ack == missing);
    ensure(acked_missing, || "no ack naming the missing frame".into())?;
    p.mcu_clock()?;
    pass("bad CRC, garbage, overlong, len 121, duplicate and gap each handled; link intact")
}

fn retransmission(p: &mut Probe) -> Result<Done, String> {
    let id = ready(p)?;
    let c = p.mcu_clock()?;
    p.send(HostMessage::ResetStepClock {
        axis: Axis::MainShaft,
        clock: c + ms(&id, 20.0),
    })?;
    p.send(step(Axis::MainShaft, true, ms(&id, 1.0) as u32, 60_000, 0, false))?;
    p.wait(0.05)?;
    // Stop acknowledging the MCU, keep sending heartbeats (data) so the watchdog is fed.
    let seen = p.frames.len();
    p.send(HostMessage::GetClock)?;
    p.acking = false;
    p.wait(2.5)?;
    // Quiet a moment so the MCU's answer to our last heartbeat is in.
    p.keepalive = false;
    p.wait(0.05 + 2.0 * p.jitter_s())?;
    p.keepalive = true;
    let frames: Vec<_> = p.frames[seen..].to_vec();
    let first = frames
        .iter()
        .find(|f| !f.1.payload.is_empty())
        .ok_or("no MCU data frame")?;
    let seq = first.1.seq;
    let times: Vec<f64> = frames
        .iter()
        .filter(|f| f.1.seq == seq && !f.1.payload.is_empty())
        .map(|f| f.0)
        .collect();
    let gaps: Vec<f64> = times.windows(2).map(|w| w[1] - w[0]).collect();
    let j = p.jitter_s() + 1e-6;
    ensure(gaps.len() >= 8, || {
        format!("only {} retransmissions in 2.5 s", gaps.len())
    })?;
    ensure(gaps.iter().all(|&g| g >= 0.025 - j && g <= 0.2 + j), || {
        format!("retransmission intervals outside [25, 200] ms: {gaps:.3?}")
    })?;
    ensure(gaps.windows(2).all(|w| w[1] >= w[0] - j), || {
        format!("the backoff shrank: {gaps:.3?}")
    })?;
    let last_ack = frames.last().map(|f| f.1.ack);
    ensure(last_ack == Some(p.link.next_seq()), || {
        format!(
            "the MCU stopped acknowledging: ack {last_ack:?}, host next seq {}",
            p.link.next_seq()
        )
    })?;
    p.acking = true;
    p.expect("Shutdown(LinkDead)", 2.0, |m| is_shutdown(m, ShutdownReason::LinkDead))?;
    pass(format!(
        "{} retransmissions, intervals {:.0}..{:.0} ms doubling to the 200 ms cap; host data still acked; dead link shut down",
        gaps.len(),
        gaps.first().copied().unwrap_or(0.0) * 1e3,
        gaps.iter().copied().fold(0.0, f64::max) * 1e3
    ))
}

fn refusals(p: &mut Probe) -> Result<Done, String> {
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
    p.send(HostMessage::ResetStepClock {
        axis: Axis::Reel,
        clock: c + ms(&id, 20.0),
    })?;
    p.send(step(Axis::Reel, true, ms(&id, 1.0) as u32, 200, 0, false))?;
    let seq = p.send(HostMessage::ResetStepClock {
        axis: Axis::Reel,
        clock: c,
    })?;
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

fn fail_safes(p: &mut Probe) -> Result<Done, String> {
    let id = ready(p)?;
    let reel = id.axes[0];
    let min_iv = u64::from(id.clock_hz).div_ceil(u64::from(reel.max_step_rate_hz.max(1))) as u32;
    type Case = (
        &'static str,
        ShutdownReason,
        fn(&Identity, u64, u32) -> Vec<HostMessage>,
    );
    let cases: [Case; 9] = [
        ("segment in the past", ShutdownReason::SegmentInPast, |id, c, _| {
            vec![
                HostMessage::ResetStepClock {
                    axis: Axis::Reel,
                    clock: c - ms(id, 50.0),
                },
                step(Axis::Reel, true, ms(id, 1.0) as u32, 5, 0, false),
            ]
        }),
        ("underrun", ShutdownReason::QueueUnderrun, |id, c, _| {
            vec![
                HostMessage::ResetStepClock {
                    axis: Axis::Reel,
                    clock: c + ms(id, 20.0),
                },
                step(Axis::Reel, true, ms(id, 1.0) as u32, 5, 0, true),
            ]
        }),
        ("position limit", ShutdownReason::PositionLimit, |id, c, _| {
            let n = (id.axes[0].max_position.min(60_000) + 1) as u16;
            vec![
                HostMessage::ResetStepClock {
                    axis: Axis::Reel,
                    clock: c + ms(id, 500.0),
                },
                step(Axis::Reel, true, ms(id, 1.0) as u32, n, 0, false),
            ]
        }),
        (
            "one tick above max_step_rate_hz",
            ShutdownReason::StepRate,
            |id, c, min_iv| {
                vec![
                    HostMessage::ResetStepClock {
                        axis: Axis::Reel,
                        clock: c + ms(id, 20.0),
                    },
                    step(Axis::Reel, true, min_iv, 2, 0, false),
                    step(Axis::Reel, true, min_iv - 1, 2, 0, false),
                ]
            },
        ),
        ("count 0", ShutdownReason::EmptySegment, |id, c, _| {
            vec![
                HostMessage::ResetStepClock {
                    axis: Axis::Reel,
                    clock: c + ms(id, 20.0),
                },
                step(Axis::Reel, true, ms(id, 1.0) as u32, 0, 0, false),
            ]
        }),
        ("queue overflow", ShutdownReason::QueueOverflow, |id, c, _| {
            let mut v = vec![HostMessage::ResetStepClock {
                axis: Axis::Reel,
                clock: c + ms(id, 5_000.0),
            }];
            let n = usize::from(id.axes[0].queue_capacity) + 1;
            v.extend((0..n).map(|_| step(Axis::Reel, true, ms(id, 1.0) as u32, 1, 0, true)));
            v
        }),
        ("step with drivers off", ShutdownReason::DriversOff, |id, c, _| {
            vec![
                HostMessage::Schedule {
                    clock: 0,
                    action: Action::EnableDrivers { on: false },
                },
                HostMessage::ResetStepClock {
                    axis: Axis::Reel,
                    clock: c + ms(id, 20.0),
                },
                step(Axis::Reel, true, ms(id, 1.0) as u32, 5, 0, false),
            ]
        }),
        ("action in the past", ShutdownReason::ActionInPast, |id, c, _| {
            vec![HostMessage::Schedule {
                clock: c - ms(id, 10.0),
                action: Action::Clamp { hold: true },
            }]
        }),
        ("absent slider", ShutdownReason::AxisAbsent, |id, c, _| {
            vec![
                step(Axis::Slider, true, ms(id, 1.0) as u32, 1, 0, false),
                HostMessage::ResetStepClock {
                    axis: Axis::Slider,
                    clock: c,
                },
            ]
        }),
    ];
    let mut done = Vec::new();
    for (name, want, msgs) in cases {
        if want == ShutdownReason::AxisAbsent && id.axes[2].present {
            continue;
        }
        ready(p)?;
        let c = p.mcu_clock()?;
        for m in msgs(&id, c, min_iv) {
            p.send(m)?;
        }
        p.expect(name, 1.5, |m| is_shutdown(m, want))
            .map_err(|e| format!("{name}: {e}"))?;
        done.push(name);
    }
    // Exactly max_step_rate_hz is allowed.
    ready(p)?;
    let c = p.mcu_clock()?;
    p.send(HostMessage::ResetStepClock {
        axis: Axis::Reel,
        clock: c + ms(&id, 20.0),
    })?;
    p.send(step(Axis::Reel, true, min_iv, 20, 0, false))?;
    ensure(!p.arrives(0.1, |m| matches!(m, McuMessage::Shutdown { .. }))?, || {
        format!("a segment at exactly {} steps/s shut down", reel.max_step_rate_hz)
    })?;
    pass(format!("{}; exactly max_step_rate_hz accepted", done.join(", ")))
}

fn host_restart(p: &mut Probe) -> Result<Done, String> {
    let id = ready(p)?;
    for _ in 0..40 {
        p.send(HostMessage::Heartbeat)?;
    }
    let c = p.mcu_clock()?;
    p.send(HostMessage::ResetStepClock {
        axis: Axis::MainShaft,
        clock: c + ms(&id, 20.0),
    })?;
    p.send(step(Axis::MainShaft, true, ms(&id, 1.0) as u32, 5000, 0, false))?;
    let old_seq = p.link.next_seq();
    // A new host: its link starts at seq 0 against an MCU that expects `old_seq`.
    let again = p.connect()?;
    ensure(again.shutdown == Some(ShutdownReason::SessionReset), || {
        format!(
            "a restart during motion left the MCU in {:?}, expected SessionReset",
            again.shutdown
        )
    })?;
    ready(p)?;
    let c = p.mcu_clock()?;
    p.send(HostMessage::ConfigureTelemetry {
        period_ticks: ms(&id, 10.0) as u32,
    })?;
    p.send(HostMessage::ResetStepClock {
        axis: Axis::Reel,
        clock: c + ms(&id, 20.0),
    })?;
    p.send(step(Axis::Reel, true, ms(&id, 1.0) as u32, 50, 0, false))?;
    p.wait(0.15)?;
    let moved = p
        .inbox
        .iter()
        .filter_map(|m| telemetry(&m.1))
        .map(|t| t.1[0])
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

fn window(p: &mut Probe) -> Result<Done, String> {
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
