//! The simulated MCU's thread: the firmware core on the emulated board,
//! behind the pty, with the link's faults on the wire, the rig physics fed
//! by the executed steps, and the record the host side reads. One pass of
//! [`McuLoop::run`] every 100 µs: the clock (wall time at the time scale, or
//! a lockstep's), the scheduled faults, the pty both ways, the physics, the
//! record.

use std::collections::VecDeque;
use std::fs::File;
use std::io::{ErrorKind, Read, Write};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Mutex;
use std::time::Duration;

use firmware_core::{Firmware, FirmwareConfig};

use crate::board::{Rng, SimBoard};
use crate::physics::Physics;
use crate::runtime::{Faults, Record, STALL_US};
use tetherlab::clock::Stopwatch;
use tetherlab::lockstep::SimEnd;
use tetherlab::realtime::lateness::PassTimer;

/// What the thread is started with.
pub(crate) struct Parts {
    pub cfg: FirmwareConfig,
    pub faults: Faults,
    pub physics: Option<Physics>,
    pub lockstep: Option<SimEnd>,
    pub home_switch_at: [Option<i32>; 3],
}

/// The sections of one pass of the simulator loop, in order.
const SECTIONS: [&str; 7] = [
    "clock",
    "pty read",
    "firmware",
    "pty write",
    "physics",
    "record",
    "sleep",
];

/// The simulated MCU's state between passes.
pub(crate) struct McuLoop {
    master: Option<File>,
    cfg: FirmwareConfig,
    faults: Faults,
    physics: Option<Physics>,
    lockstep: Option<SimEnd>,
    start: Stopwatch,
    /// MCU ticks per second of wall time (the clock rate times the time scale).
    ticks_per_s: f64,
    hz: f64,
    fw: Firmware,
    board: SimBoard,
    rng: Rng,
    to_fw: Wire,
    to_host: Wire,
    buf: [u8; 4096],
    reset_done: bool,
    prev_us: u64,
    prev_frame: Option<u64>,
    pending: Record,
    unsent: Vec<u8>,
    /// With a lockstep, the MCU clock advances at the time scale but never past the horizon.
    virtual_now: u64,
    prev_free: u64,
    pass: PassTimer,
    /// The simulator's own stalls since the last host frame [ticks].
    stalled: u64,
}

/// The clock of one pass.
#[derive(Clone, Copy)]
struct Now {
    /// MCU clock [ticks].
    ticks: u64,
    /// Wall time since the start [µs].
    us: u64,
    /// Since the last pass [µs].
    gap_us: u64,
}

impl McuLoop {
    pub(crate) fn new(master: File, p: Parts) -> Self {
        let mut cfg = p.cfg;
        let scale = p.faults.time_scale.unwrap_or(1.0).max(1e-3);
        let hz = f64::from(cfg.clock_hz);
        // The watchdog stays in wall time when the MCU clock runs faster.
        cfg.watchdog_ticks = Some((f64::from(cfg.heartbeat_timeout_ms) * 1e-3 * hz * scale) as u64);
        let mut board = SimBoard::default();
        board.home_switch_at = p.home_switch_at;
        board.stall_rate = p.faults.stall_rate;
        board.seed_stalls(p.faults.seed);
        Self {
            master: Some(master),
            cfg,
            faults: p.faults,
            physics: p.physics,
            lockstep: p.lockstep,
            start: Stopwatch::start(),
            ticks_per_s: hz * scale,
            hz,
            fw: Firmware::boot(cfg, 0),
            board,
            rng: Rng(p.faults.seed.max(1)),
            to_fw: Wire::new(),
            to_host: Wire::new(),
            buf: [0u8; 4096],
            reset_done: false,
            prev_us: 0,
            prev_frame: None,
            pending: Record::default(),
            unsent: Vec::new(),
            virtual_now: 0,
            prev_free: 0,
            pass: PassTimer::start(&SECTIONS),
            stalled: 0,
        }
    }

    /// Runs until `stop`, sharing what happened in `record`.
    pub(crate) fn run(mut self, record: &Mutex<Record>, stop: &AtomicBool) {
        if let tetherlab::realtime::Priority::Normal(why) = tetherlab::realtime::raise_current_thread() {
            eprintln!("tetherlab-sim: the MCU thread runs at normal priority (SCHED_FIFO not allowed: {why}); a busy PC delays it as it would not a real MCU");
        }
        self.pass = PassTimer::start(&SECTIONS);
        while !stop.load(Ordering::SeqCst) {
            let last = std::mem::replace(&mut self.pass, PassTimer::start(&SECTIONS));
            let now = self.clock(&last);
            self.scheduled_faults(now.ticks, record);
            self.pass.mark();
            self.read_pty(now.us);
            self.pass.mark();
            self.run_firmware(now);
            self.pass.mark();
            self.write_pty();
            self.pass.mark();
            self.record(now, record);
            self.pass.mark();
            std::thread::sleep(Duration::from_micros(100));
            self.pass.mark();
        }
    }

    fn ticks(&self, t: Duration) -> u64 {
        (t.as_secs_f64() * self.ticks_per_s) as u64
    }

    /// The MCU clock of this pass (a lockstep's horizon caps it), and the
    /// simulator's own stall since the last pass.
    fn clock(&mut self, last: &PassTimer) -> Now {
        let elapsed = self.start.elapsed();
        let free = self.ticks(elapsed);
        let ticks = match self.lockstep.as_mut() {
            Some(l) => {
                let v = (self.virtual_now + (free - self.prev_free))
                    .min(l.horizon())
                    .max(self.virtual_now);
                self.virtual_now = v;
                l.report(v, (100e-6 * self.hz) as u64);
                v
            }
            None => free,
        };
        self.prev_free = free;
        let us = elapsed.as_micros() as u64;
        let gap_us = us - self.prev_us;
        self.prev_us = us;
        if gap_us > STALL_US {
            self.stalled += self.ticks(Duration::from_micros(gap_us));
        }
        if gap_us > 50_000 {
            eprintln!(
                "tetherlab-sim: the simulator loop ran {:.1} ms late at MCU time {:.3} s: {}",
                gap_us as f64 * 1e-3,
                ticks as f64 / self.hz,
                last.explain()
            );
        }
        Now { ticks, us, gap_us }
    }

    /// The faults due by MCU clock `now`: a disconnect, a reboot, the e-stop.
    fn scheduled_faults(&mut self, now: u64, record: &Mutex<Record>) {
        let t_s = now as f64 / self.hz;
        if self.faults.disconnect_at_s.is_some_and(|d| t_s >= d) && self.master.is_some() {
            self.master = None;
            if let Ok(mut r) = record.lock() {
                r.disconnected = true;
            }
        }
        if !self.reset_done && self.faults.reset_at_s.is_some_and(|r| t_s >= r) {
            // A reboot: the core starts over; the motors stay where they are.
            self.reset_done = true;
            self.fw = Firmware::boot(self.cfg, now);
            self.board.drivers_on = false;
            self.board.clamp_hold = true;
            if let Ok(mut r) = record.lock() {
                r.resets += 1;
            }
        }
        self.board.estop = self.faults.estop_at_s.is_some_and(|e| t_s >= e);
    }

    /// What the host wrote, onto the wire toward the firmware.
    fn read_pty(&mut self, now_us: u64) {
        let Some(m) = self.master.as_mut() else { return };
        match m.read(&mut self.buf) {
            Ok(n) if n > 0 => self.to_fw.push(&self.buf[..n], now_us, &self.faults, &mut self.rng),
            Ok(_) => {}
            // Nothing to read. (EIO, "no slave open", cannot happen: this side keeps the slave open.)
            Err(e) if e.kind() == ErrorKind::WouldBlock || e.kind() == ErrorKind::Interrupted => {}
            Err(_) => {}
        }
    }

    /// The firmware takes what the wire delivers and runs to `now`; its output goes on the wire back.
    fn run_firmware(&mut self, now: Now) {
        let incoming = self.to_fw.due(now.us);
        if !incoming.is_empty() {
            self.fw.receive(&incoming, now.ticks, &mut self.board);
        }
        crate::board::advance_due(&mut self.fw, now.ticks, &mut self.board);
        let out = self.board.take_output();
        self.to_host.push(&out, now.us, &self.faults, &mut self.rng);
        self.unsent.extend(self.to_host.due(now.us));
    }

    /// Non-blocking: what the pty cannot take now waits here, never dropped.
    fn write_pty(&mut self) {
        let Some(m) = self.master.as_mut() else { return };
        match m.write(&self.unsent) {
            Ok(n) => drop(self.unsent.drain(..n)),
            Err(e) if e.kind() == ErrorKind::WouldBlock || e.kind() == ErrorKind::Interrupted => {}
            Err(_) => self.unsent.clear(),
        }
    }

    /// The executed motion into the physics, the host's silences, and the
    /// record. The MCU never waits for a reader of the record (the camera,
    /// the status loop): what the lock cannot take now goes in on a later pass.
    fn record(&mut self, now: Now, record: &Mutex<Record>) {
        let (steps, release) = self.board.take_motion();
        let hz = self.hz;
        let new_truth = self
            .physics
            .as_mut()
            .map(|ph| {
                ph.move_slider(&steps[2]);
                ph.feed(&steps[0], release, now.ticks, hz)
            })
            .unwrap_or_default();
        self.pass.mark();
        let frame_at = self.fw.last_host_frame();
        if let Some(p) = self.prev_frame.filter(|&p| p != frame_at) {
            self.pending.host_gaps.push(frame_at - p);
            self.pending
                .host_gaps_awake
                .push((frame_at - p).saturating_sub(self.stalled));
        }
        if frame_at != self.prev_frame.unwrap_or(u64::MAX) {
            self.stalled = 0;
        }
        if self.prev_frame.is_none_or(|p| p != frame_at) {
            self.prev_frame = self.fw.in_session().then_some(frame_at);
        }
        self.pending.longest_loop_gap_us = self.pending.longest_loop_gap_us.max(now.gap_us);
        self.pending.add(new_truth, &steps, release);
        if let Ok(mut r) = record.try_lock() {
            r.merge(&mut self.pending);
            r.now = now.ticks;
            r.last_host_frame = self.fw.last_host_frame();
            r.shutdowns.clone_from(&self.board.shutdowns);
            r.stats = self.fw.stats();
        }
    }
}

/// One direction of the faulty wire: frames waiting for their delivery time.
struct Wire {
    partial: Vec<u8>,
    queue: VecDeque<(u64, Vec<u8>)>,
}

impl Wire {
    fn new() -> Self {
        Self {
            partial: Vec::new(),
            queue: VecDeque::new(),
        }
    }

    /// Cuts bytes into frames at delimiters, then drops, corrupts and delays each.
    fn push(&mut self, bytes: &[u8], now_us: u64, f: &Faults, rng: &mut Rng) {
        for &b in bytes {
            self.partial.push(b);
            if b != 0 {
                continue;
            }
            let mut frame = std::mem::take(&mut self.partial);
            if rng.uniform() < f.drop_rate {
                continue;
            }
            for x in frame.iter_mut() {
                if rng.uniform() < f.corrupt_rate {
                    *x ^= 1 << ((rng.uniform() * 8.0) as u32 & 7);
                }
            }
            let delay_us = ((f.latency_ms + f.jitter_ms * rng.uniform()) * 1000.0) as u64;
            let at = (now_us + delay_us).max(self.queue.back().map_or(0, |q| q.0));
            self.queue.push_back((at, frame));
        }
    }

    fn due(&mut self, now_us: u64) -> Vec<u8> {
        let mut out = Vec::new();
        while self.queue.front().is_some_and(|q| q.0 <= now_us) {
            out.extend(self.queue.pop_front().map(|q| q.1).unwrap_or_default());
        }
        out
    }
}
