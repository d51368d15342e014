//! Motion: step-exact execution, the telemetry grid, timed actions, the fail-safes of segments.

use firmware_protocol::message::{Action, Axis, HostMessage, McuMessage, PerAxis, ShutdownReason};

use super::*;
use crate::conformance::probe::{Identity, Probe};

/// Step times of segments `(forward, interval, count, add)` from `base` [ticks].
pub(super) fn step_times(base: u64, segs: &[(bool, u32, u16, i32)]) -> Vec<(u64, i32)> {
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

pub(super) fn telemetry(m: &McuMessage) -> Option<(u64, PerAxis<i32>, PerAxis<u16>, bool)> {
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

pub(super) fn stepping(p: &mut Probe) -> Result<Done, String> {
    let id = ready(p)?;
    let scale = f64::from(id.clock_hz) / 1e6;
    let us = |x: f64| (x * scale) as u32;
    let segs = [
        (true, us(1000.0), 50, 0),
        (true, us(800.0), 100, -(us(2.0) as i32)),
        (false, us(500.0), 60, us(3.0) as i32),
    ];
    let start_pos = match p.inbox.iter().find_map(|m| telemetry(&m.1)) {
        Some(t) => t.1[Axis::Reel],
        None => 0,
    };
    let base = p.mcu_clock()? + ms(&id, 50.0);
    p.send(HostMessage::ConfigureTelemetry {
        period_ticks: ms(&id, 5.0) as u32,
    })?;
    p.send(reset_clock(Axis::Reel, base))?;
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
            let o = *origin.get_or_insert(if clock < base { position[Axis::Reel] } else { start_pos });
            let expected = want.iter().take_while(|w| w.0 <= clock).last().map_or(0, |w| w.1);
            ensure(position[Axis::Reel] - o == expected, || {
                format!(
                    "at MCU clock {clock} the reel is at {} steps, the segments say {expected}",
                    position[Axis::Reel] - o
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

pub(super) fn telemetry_grid(p: &mut Probe) -> Result<Done, String> {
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
        let off_grid = clocks
            .iter()
            .filter(|&&c| !(c - clocks[0]).is_multiple_of(period))
            .count();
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

pub(super) fn timed_actions(p: &mut Probe) -> Result<Done, String> {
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
    // One more, cancelled before its clock: it must not run.
    let cancelled = match id.outputs {
        0 => Action::EnableDrivers { on: false },
        _ => Action::Output { index: 0, high: false },
    };
    p.send(schedule(now + ms(&id, 170.0), cancelled))?;
    p.send(HostMessage::CancelAction { action: cancelled })?;
    // 1 ms on the MCU's own clock; a target behind a pty gets its timing
    // tolerance too (QEMU's emulated timer fires late when the PC is busy: a
    // clean clone's CI saw 1.14 ms). The core in process is held to 1 ms.
    let tol = ms(&id, 1.0).max(ms(&id, p.jitter_s() * 1e3));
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
    let ran = p.arrives(
        0.1 + p.jitter_s(),
        |m| matches!(m, McuMessage::ActionRan { action, .. } if *action == cancelled),
    )?;
    ensure(!ran, || format!("the cancelled {cancelled:?} ran"))?;
    pass(format!(
        "{} actions, each within {worst} ticks of its clock; a cancelled one did not run",
        plan.len()
    ))
}

pub(super) fn fail_safes(p: &mut Probe) -> Result<Done, String> {
    let id = ready(p)?;
    let reel = id.axes[Axis::Reel];
    let min_iv = u64::from(id.clock_hz).div_ceil(u64::from(reel.max_step_rate_hz.max(1))) as u32;
    let cases = fail_safe_cases();
    let mut done = Vec::new();
    for (name, want, msgs) in cases {
        if want == ShutdownReason::AxisAbsent && id.axes[Axis::Slider].present {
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
    exact_rate_allowed(p, &id, min_iv)?;
    pass(format!("{}; exactly max_step_rate_hz accepted", done.join(", ")))
}

/// A segment at exactly `max_step_rate_hz` (interval `min_iv`) runs without a shutdown.
fn exact_rate_allowed(p: &mut Probe, id: &Identity, min_iv: u32) -> Result<(), String> {
    let reel = id.axes[Axis::Reel];
    ready(p)?;
    let c = p.mcu_clock()?;
    p.send(reset_clock(Axis::Reel, c + lead(id)))?;
    p.send(step(Axis::Reel, true, min_iv, 20, 0, false))?;
    if let Ok(McuMessage::Shutdown { reason, clock }) =
        p.expect("", LEAD_S + 0.1, |m| matches!(m, McuMessage::Shutdown { .. }))
    {
        let late_ms = (clock as f64 - (c + lead(id)) as f64) / f64::from(id.clock_hz) * 1e3;
        return Err(format!(
            "a segment at exactly {} steps/s shut down ({reason:?} at {late_ms:+.1} ms from its start)",
            reel.max_step_rate_hz
        ));
    }
    Ok(())
}

/// A fail-safe case: its name, the shutdown it must cause, and what to send
/// for it (given the MCU's identity, its clock and the shortest step interval).
type Case = (
    &'static str,
    ShutdownReason,
    fn(&Identity, u64, u32) -> Vec<HostMessage>,
);

/// Every fail-safe the spec lists (section 5), one message sequence each.
fn fail_safe_cases() -> [Case; 9] {
    [
        ("segment in the past", ShutdownReason::SegmentInPast, |id, c, _| {
            vec![
                reset_clock(Axis::Reel, c - ms(id, 50.0)),
                step(Axis::Reel, true, ms(id, 1.0) as u32, 5, 0, false),
            ]
        }),
        ("underrun", ShutdownReason::QueueUnderrun, |id, c, _| {
            vec![
                reset_clock(Axis::Reel, c + lead(id)),
                step(Axis::Reel, true, ms(id, 1.0) as u32, 5, 0, true),
            ]
        }),
        ("position limit", ShutdownReason::PositionLimit, |id, c, _| {
            let n = (id.axes[Axis::Reel].max_position.min(60_000) + 1) as u16;
            vec![
                reset_clock(Axis::Reel, c + ms(id, 500.0)),
                step(Axis::Reel, true, ms(id, 1.0) as u32, n, 0, false),
            ]
        }),
        (
            "one tick above max_step_rate_hz",
            ShutdownReason::StepRate,
            |id, c, min_iv| {
                vec![
                    reset_clock(Axis::Reel, c + lead(id)),
                    step(Axis::Reel, true, min_iv, 2, 0, false),
                    step(Axis::Reel, true, min_iv - 1, 2, 0, false),
                ]
            },
        ),
        ("count 0", ShutdownReason::EmptySegment, |id, c, _| {
            vec![
                reset_clock(Axis::Reel, c + lead(id)),
                step(Axis::Reel, true, ms(id, 1.0) as u32, 0, 0, false),
            ]
        }),
        ("queue overflow", ShutdownReason::QueueOverflow, |id, c, _| {
            let mut v = vec![reset_clock(Axis::Reel, c + ms(id, 5_000.0))];
            let n = usize::from(id.axes[Axis::Reel].queue_capacity) + 1;
            v.extend((0..n).map(|_| step(Axis::Reel, true, ms(id, 1.0) as u32, 1, 0, true)));
            v
        }),
        ("step with drivers off", ShutdownReason::DriversOff, |id, c, _| {
            vec![
                HostMessage::Schedule {
                    clock: 0,
                    action: Action::EnableDrivers { on: false },
                },
                reset_clock(Axis::Reel, c + lead(id)),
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
                reset_clock(Axis::Slider, c),
            ]
        }),
    ]
}
