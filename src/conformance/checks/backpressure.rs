//! Every acknowledged request gets its reply (spec section 3.2): with the
//! host's acknowledgements held back, and through a lossy wire.

use firmware_protocol::message::{HostMessage, McuMessage};

use super::*;
use crate::conformance::probe::{Probe, WireFaults};

/// Requests in each check.
const HELD_REQUESTS: usize = 100;
const PIPELINED_REQUESTS: usize = 200;
/// How long the acks are held back [s]: well inside the MCU's dead-link time
/// (8 expiries of an RTO of at least 10 ms, doubling to 200 ms: 0.91 s).
const HOLD_S: f64 = 0.5;

/// The `Clock` replies in the inbox, in arrival order.
fn clocks(p: &Probe) -> Vec<u64> {
    p.inbox
        .iter()
        .filter_map(|m| match m.1 {
            McuMessage::Clock { clock } => Some(clock),
            _ => None,
        })
        .collect()
}

/// Waits until `n` replies are in, for at most `timeout_s`.
fn await_replies(p: &mut Probe, n: usize, timeout_s: f64) -> Result<Vec<u64>, String> {
    let until = p.now_s() + timeout_s;
    while clocks(p).len() < n && p.now_s() < until {
        p.wait(0.01)?;
    }
    p.wait(0.05 + p.jitter_s())?;
    Ok(clocks(p))
}

/// Each request answered once, in order: `n` replies whose clocks never go back.
fn once_in_order(got: &[u64], n: usize) -> Result<(), String> {
    ensure(got.len() == n, || format!("{n} GetClock, {} Clock replies", got.len()))?;
    ensure(got.windows(2).all(|w| w[0] <= w[1]), || {
        "the Clock replies came out of order".into()
    })
}

pub(super) fn held_acks(p: &mut Probe) -> Result<Done, String> {
    p.connect()?;
    p.inbox.clear();
    p.hold_acks();
    let start = p.now_s();
    let (mut sent, mut sent_while_held) = (0, 0);
    while sent < HELD_REQUESTS {
        if p.held_ack.is_some() && p.now_s() - start > HOLD_S {
            p.held_ack = None;
            sent_while_held = sent;
        }
        if p.link.can_send() {
            p.send(HostMessage::GetClock)?;
            sent += 1;
        } else {
            p.pump(std::time::Duration::from_millis(2))?;
        }
        ensure(p.now_s() - start < 5.0, || format!("only {sent} requests sent in 5 s"))?;
    }
    if p.held_ack.take().is_some() {
        sent_while_held = sent;
    }
    let got = await_replies(p, HELD_REQUESTS, 3.0)?;
    once_in_order(&got, HELD_REQUESTS)?;
    pass(format!(
        "acks held back {HOLD_S} s: {sent_while_held} requests taken meanwhile, then {} of {HELD_REQUESTS} \
         replies, once each, in order",
        got.len()
    ))
}

pub(super) fn pipelined_faults(p: &mut Probe) -> Result<Done, String> {
    p.connect()?;
    p.inbox.clear();
    p.faults = Some(WireFaults::new(0.05, 0.03, 0.02, 0x5eed));
    let mut result = Ok(Vec::new());
    for _ in 0..PIPELINED_REQUESTS {
        if let Err(e) = p.send(HostMessage::GetClock) {
            result = Err(e);
            break;
        }
    }
    if result.is_ok() {
        result = await_replies(p, PIPELINED_REQUESTS, 5.0);
    }
    let injected = p.faults.take().map(|f| f.injected).unwrap_or_default();
    let got = result?;
    once_in_order(&got, PIPELINED_REQUESTS)?;
    pass(format!(
        "{PIPELINED_REQUESTS} GetClock pipelined through 5 % loss each way, 3 % duplicates and 2 % corruption \
         ({} lost out, {} lost in, {} duplicated, {} corrupted): {} replies, once each, in order",
        injected[0],
        injected[1],
        injected[2],
        injected[3],
        got.len()
    ))
}

/// Dead-link cycles in a row (issue 21's acceptance).
const DEAD_LINK_CYCLES: usize = 20;

/// A reset must bring `Identify` back this soon after its first frame [s]
/// (plus the target's timing tolerance).
const RECOVERY_S: f64 = 0.1;

/// The MCU declares the link dead after 8 expiries without progress; after
/// the faults its RTO may already be at its 200 ms maximum (1.6 s), plus the
/// expiry in progress, on a clock of its own (an emulator's may lag): waiting
/// this long covers it [s].
const DEAD_AFTER_S: f64 = 2.5;

pub(super) fn dead_link_recovery(p: &mut Probe) -> Result<Done, String> {
    let mut worst_s: f64 = 0.0;
    for cycle in 1..=DEAD_LINK_CYCLES {
        let err = |e: String| format!("cycle {cycle}: {e}");
        // Cleared: a dead link must shut a running MCU down.
        ready(p).map_err(err)?;
        // The link faults that locked QEMU up: 8 % lost each way, 6 % duplicated, 4 % corrupted.
        p.faults = Some(WireFaults::new(0.08, 0.06, 0.04, 0xdead ^ cycle as u64));
        p.inbox.clear();
        for _ in 0..20 {
            p.send(HostMessage::GetClock).map_err(err)?;
        }
        let got = await_replies(p, 20, 3.0).map_err(err)?;
        p.faults = None;
        once_in_order(&got, 20).map_err(err)?;
        // Then the host stops acknowledging (heartbeats still feed the watchdog): the MCU
        // must declare the link dead and stop.
        p.acking = false;
        // A request whose reply will never be acknowledged: the MCU has data in flight.
        p.send(HostMessage::GetClock).map_err(err)?;
        p.wait(DEAD_AFTER_S + p.jitter_s()).map_err(err)?;
        p.acking = true;
        let start = p.now_s();
        let id = p.connect().map_err(err)?;
        let took_s = p.now_s() - start;
        worst_s = worst_s.max(took_s);
        ensure(id.shutdown_at_connect == Some(ShutdownReason::LinkDead), || {
            format!(
                "cycle {cycle}: the MCU reports {:?} after the dead link, not LinkDead",
                id.shutdown_at_connect
            )
        })?;
        ensure(took_s <= RECOVERY_S + p.jitter_s(), || {
            format!(
                "cycle {cycle}: Identify {:.0} ms after the first reset frame",
                took_s * 1e3
            )
        })?;
    }
    pass(format!(
        "{DEAD_LINK_CYCLES} of {DEAD_LINK_CYCLES} dead links (after 8 % loss, 6 % duplicates, 4 % corruption) \
         shut down LinkDead and recovered: Identify at most {:.1} ms after the first reset frame",
        worst_s * 1e3
    ))
}
