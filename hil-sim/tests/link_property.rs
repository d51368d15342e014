//! A property test of the link (issue 21): the suite's host and the firmware
//! core in process on a manual clock, with a wire between them that drops,
//! duplicates, corrupts, delays and so reorders frames both ways, from a
//! random schedule. Whatever the schedule: every request is answered exactly
//! once and in order, nothing is executed twice, and the link never locks up
//! (a fault-free reset afterwards gets its `Identify` at once).

use std::time::Duration;

use firmware_core::FirmwareConfig;
use firmware_protocol::message::{Action, HostMessage, McuMessage};
use hil_sim::inprocess::InProcess;
use proptest::prelude::*;
use tetherlab::conformance::probe::Probe;
use tetherlab::conformance::Transport;

/// How the wire misbehaves.
#[derive(Debug, Clone, Copy)]
struct Wire {
    drop: f64,
    duplicate: f64,
    corrupt: f64,
    /// Each frame is delayed by a uniform draw up to this [s]: frames overtake each other.
    max_delay_s: f64,
}

/// The core behind a faulty wire, on the core's manual clock.
struct FaultyWire {
    mcu: InProcess,
    /// The faults now (the test switches them on and off while a probe holds the wire).
    wire: std::rc::Rc<std::cell::Cell<Option<Wire>>>,
    state: u64,
    /// Frames on their way, with their arrival time [s].
    to_mcu: Vec<(f64, Vec<u8>)>,
    to_host: Vec<(f64, Vec<u8>)>,
    /// The MCU's bytes not yet split into frames.
    from_mcu: Vec<u8>,
}

impl FaultyWire {
    fn uniform(&mut self) -> f64 {
        self.state ^= self.state >> 12;
        self.state ^= self.state << 25;
        self.state ^= self.state >> 27;
        (self.state.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11) as f64 / (1u64 << 53) as f64
    }

    /// `frame` on its way, as the wire treats it.
    fn carry(&mut self, mut frame: Vec<u8>, to_mcu: bool) {
        let now = self.mcu.now_s();
        let Some(w) = self.wire.get() else {
            let q = if to_mcu { &mut self.to_mcu } else { &mut self.to_host };
            q.push((now, frame));
            return;
        };
        if self.uniform() < w.drop {
            return;
        }
        if self.uniform() < w.corrupt && frame.len() > 2 {
            let k = frame.len() / 2;
            frame[k] = if frame[k] == 0x55 { 0xAA } else { 0x55 };
        }
        let copies = if self.uniform() < w.duplicate { 2 } else { 1 };
        for _ in 0..copies {
            let at = now + self.uniform() * w.max_delay_s;
            let q = if to_mcu { &mut self.to_mcu } else { &mut self.to_host };
            q.push((at, frame.clone()));
        }
    }

    /// Hands the MCU every frame due by now, earliest first.
    fn deliver_to_mcu(&mut self) -> std::io::Result<()> {
        loop {
            let now = self.mcu.now_s();
            let Some(k) = earliest_due(&self.to_mcu, now) else {
                return Ok(());
            };
            let (_, f) = self.to_mcu.remove(k);
            self.mcu.write(&f)?;
        }
    }

    /// The next arrival on either side [s].
    fn next_arrival(&self) -> Option<f64> {
        self.to_mcu.iter().chain(&self.to_host).map(|f| f.0).reduce(f64::min)
    }
}

fn earliest_due(q: &[(f64, Vec<u8>)], now: f64) -> Option<usize> {
    q.iter()
        .enumerate()
        .filter(|(_, f)| f.0 <= now)
        .min_by(|a, b| a.1 .0.total_cmp(&b.1 .0))
        .map(|(k, _)| k)
}

impl Transport for FaultyWire {
    fn write(&mut self, bytes: &[u8]) -> std::io::Result<()> {
        self.carry(bytes.to_vec(), true);
        self.deliver_to_mcu()
    }

    fn read(&mut self, out: &mut Vec<u8>, wait: Duration) -> std::io::Result<()> {
        // At least one MCU tick passes (1 µs): a wait too short to count must
        // still move time on, as the core in process alone does.
        let until = self.mcu.now_s() + wait.as_secs_f64().max(1e-6);
        loop {
            self.deliver_to_mcu()?;
            let now = self.mcu.now_s();
            while let Some(k) = earliest_due(&self.to_host, now) {
                out.extend(self.to_host.remove(k).1);
            }
            if !out.is_empty() || now >= until {
                return Ok(());
            }
            let step = self.next_arrival().map_or(until, |a| a.max(now + 1e-6)).min(until) - now;
            let mut bytes = Vec::new();
            self.mcu.read(&mut bytes, Duration::from_secs_f64(step.max(1e-6)))?;
            self.from_mcu.extend(bytes);
            while let Some(end) = self.from_mcu.iter().position(|&b| b == 0) {
                let frame: Vec<u8> = self.from_mcu.drain(..=end).collect();
                self.carry(frame, false);
            }
        }
    }

    fn now_s(&self) -> f64 {
        self.mcu.now_s()
    }

    fn jitter_s(&self) -> f64 {
        self.wire.get().map_or(0.0, |w| w.max_delay_s)
    }
}

/// Requests per case: `GetClock`s, with an immediate output toggle every fifth.
const REQUESTS: usize = 30;

fn run_case(wire: Wire, seed: u64) -> Result<(), String> {
    let faults = std::rc::Rc::new(std::cell::Cell::new(None));
    let mut t = FaultyWire {
        mcu: InProcess::boot(FirmwareConfig::paper_rig()),
        wire: faults.clone(),
        state: seed.max(1),
        to_mcu: Vec::new(),
        to_host: Vec::new(),
        from_mcu: Vec::new(),
    };
    {
        let mut p = Probe::new(&mut t);
        p.connect()?;
        p.send(HostMessage::ClearShutdown)?;
        p.wait(0.05)?;
        p.inbox.clear();
        // The faults start inside the session: a frame reordered across a link reset
        // is outside the protocol's transport (spec section 8, point 16).
        faults.set(Some(wire));
        let mut toggles = 0;
        for k in 0..REQUESTS {
            if k % 5 == 4 {
                let action = Action::Output {
                    index: 0,
                    high: k % 2 == 0,
                };
                p.send(HostMessage::Schedule { clock: 0, action })?;
                toggles += 1;
            } else {
                p.send(HostMessage::GetClock)?;
            }
        }
        let clocks = |p: &Probe| {
            p.inbox
                .iter()
                .filter(|m| matches!(m.1, McuMessage::Clock { .. }))
                .count()
        };
        let ran = |p: &Probe| {
            p.inbox
                .iter()
                .filter(|m| matches!(m.1, McuMessage::ActionRan { .. }))
                .count()
        };
        let until = p.now_s() + 10.0;
        while (clocks(&p) + ran(&p) < REQUESTS) && p.now_s() < until {
            p.wait(0.01)?;
        }
        p.wait(0.5)?;
        let replies: Vec<u64> = p
            .inbox
            .iter()
            .filter_map(|m| match m.1 {
                McuMessage::Clock { clock } => Some(clock),
                _ => None,
            })
            .collect();
        if replies.len() != REQUESTS - toggles || ran(&p) != toggles {
            return Err(format!(
                "{} GetClock and {toggles} actions: {} Clock and {} ActionRan",
                REQUESTS - toggles,
                replies.len(),
                ran(&p)
            ));
        }
        if !replies.windows(2).all(|w| w[0] <= w[1]) {
            return Err("replies out of order".into());
        }
    }
    // No lock-up: with the wire fixed, and what it still carried delivered (a
    // serial line is FIFO: nothing of the old session follows the new one's
    // reset), a new session starts at once.
    faults.set(None);
    let drain_until = t.now_s() + 0.05;
    while t.now_s() < drain_until {
        let mut drained = Vec::new();
        t.read(&mut drained, Duration::from_millis(5))
            .map_err(|e| e.to_string())?;
    }
    let mut p = Probe::new(&mut t);
    let start = p.now_s();
    p.connect().map_err(|e| format!("after the faults: {e}"))?;
    let took = p.now_s() - start;
    if took > 0.1 {
        return Err(format!("the reset after the faults took {:.0} ms", took * 1e3));
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 5000, ..ProptestConfig::default() })]

    #[test]
    fn every_request_is_answered_once_in_order_through_any_wire(
        drop in 0.0..0.12f64,
        duplicate in 0.0..0.06f64,
        corrupt in 0.0..0.06f64,
        max_delay_s in 0.0..0.03f64,
        seed in any::<u64>(),
    ) {
        let wire = Wire { drop, duplicate, corrupt, max_delay_s };
        if let Err(e) = run_case(wire, seed) {
            return Err(TestCaseError::fail(format!("{wire:?}, seed {seed}: {e}")));
        }
    }
}
