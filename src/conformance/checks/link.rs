//! The link layer: dropped, duplicated and out-of-order frames, retransmission and the dead link.

use firmware_protocol::message::{Axis, HostMessage, McuMessage, ShutdownReason};

use super::*;
use crate::conformance::probe::Probe;

pub(super) fn link_robustness(p: &mut Probe) -> Result<Done, String> {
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

pub(super) fn retransmission(p: &mut Probe) -> Result<Done, String> {
    let id = ready(p)?;
    let c = p.mcu_clock()?;
    p.send(reset_clock(Axis::MainShaft, c + lead(&id)))?;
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
    let j = p.jitter_s() + 1e-6;
    // Each gap, less any freeze of the PC inside it (or just before it, which
    // delayed the send that opens it): an emulated MCU stops when the PC does.
    let gaps: Vec<f64> = times
        .windows(2)
        .map(|w| w[1] - w[0] - p.frozen_s(w[0] - j, w[1]))
        .collect();
    let frozen_s = p.frozen_s(times[0] - j, times[times.len() - 1]);
    ensure(gaps.len() >= 8, || {
        format!("only {} retransmissions in 2.5 s", gaps.len())
    })?;
    ensure(gaps.iter().all(|&g| g >= 0.010 - j && g <= 0.2 + j), || {
        format!(
            "retransmission intervals outside [10, 200] ms: {gaps:.3?} (PC frozen {:.1} ms meanwhile)",
            frozen_s * 1e3
        )
    })?;
    // Doubling until the cap; at the cap a late arrival may make one gap long and the next short.
    let cap = 0.2;
    let doubling = gaps.windows(2).all(|w| w[0] >= cap - j || w[1] >= w[0] - j);
    let capped = gaps.iter().rev().take(4).all(|&g| (g - cap).abs() <= 2.0 * j);
    ensure(doubling && capped, || {
        format!("the backoff does not double to the 200 ms cap: {gaps:.3?}")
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
