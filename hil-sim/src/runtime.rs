//! The simulated rig behind a real pseudo-terminal: a thread runs the
//! firmware core on the emulated board ([`SimBoard`]) on a wall-clock (or
//! scaled) MCU clock, moves bytes between it and the pty master, injects
//! faults on the way, and feeds the executed steps and the clamp pin to the
//! physics.

use std::collections::VecDeque;
use std::fs::File;
use std::io::{ErrorKind, Read, Write};
use std::os::fd::OwnedFd;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use firmware_core::{Firmware, FirmwareConfig, Stats};
use firmware_protocol::message::ShutdownReason;
use nix::fcntl::{fcntl, FcntlArg, OFlag};
use nix::sys::termios::{cfmakeraw, tcgetattr, tcsetattr, SetArg};

use crate::board::{Rng, SimBoard};
use crate::lateness::PassTimer;
use crate::physics::{Physics, Truth};
use tetherlab::lockstep::SimEnd;

/// Faults to inject, all off by default.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Faults {
    /// Probability that a byte is corrupted (one bit flipped), each direction.
    pub corrupt_rate: f64,
    /// Probability that a whole frame is dropped, each direction.
    pub drop_rate: f64,
    /// Added one-way latency [ms].
    pub latency_ms: f64,
    /// Uniform extra latency up to this [ms].
    pub jitter_ms: f64,
    /// Pull the cable at this MCU time [s]: no more bytes either way, pty master closed.
    pub disconnect_at_s: Option<f64>,
    /// Reboot the MCU at this time [s].
    pub reset_at_s: Option<f64>,
    /// Probability that a reel step is lost (the motor stalls).
    pub stall_rate: f64,
    /// Press the e-stop button at this MCU time [s] (and keep it pressed).
    pub estop_at_s: Option<f64>,
    /// Seed of the fault generator.
    pub seed: u64,
    /// Fast mode: the MCU clock runs this many times faster than the wall
    /// clock (virtual time); the watchdog stays in wall time. `None`: real time.
    pub time_scale: Option<f64>,
}

impl Faults {
    /// The faults `o` asks for (seed 1 when not given), at `time_scale`.
    pub fn from_options(o: &tetherlab::sim_options::SimFaults, time_scale: Option<f64>) -> Self {
        Self {
            corrupt_rate: o.sim_corrupt_rate.unwrap_or(0.0),
            drop_rate: o.sim_drop_rate.unwrap_or(0.0),
            latency_ms: o.sim_latency_ms.unwrap_or(0.0),
            jitter_ms: o.sim_jitter_ms.unwrap_or(0.0),
            disconnect_at_s: o.sim_disconnect_at_s,
            reset_at_s: o.sim_reset_at_s,
            stall_rate: o.sim_stall_rate.unwrap_or(0.0),
            estop_at_s: o.sim_estop_at_s,
            seed: o.sim_seed.unwrap_or(1),
            time_scale,
        }
    }
}

/// What the simulator has seen, for tests and reports.
#[derive(Debug, Clone, Default)]
pub struct Record {
    /// Executed steps per axis `(MCU clock, position)`.
    pub steps: [Vec<(u64, i32)>; 3],
    /// Shutdowns `(reason, MCU clock)`.
    pub shutdowns: Vec<(ShutdownReason, u64)>,
    /// MCU clock of the last intact host frame.
    pub last_host_frame: u64,
    /// The MCU clock now.
    pub now: u64,
    /// The cable was pulled.
    pub disconnected: bool,
    /// The MCU rebooted.
    pub resets: u32,
    /// True rig state from the physics, every 10 ms after the clamp released.
    pub truth: Vec<Truth>,
    /// MCU clock at which the clamp pin released, if it did.
    pub released_at: Option<u64>,
    /// The core's counters (receive overruns among them).
    pub stats: Stats,
    /// Every silence between intact host frames in the session, as this MCU
    /// saw it [ticks] (at the simulator loop's resolution).
    pub host_gaps: Vec<u64>,
    /// The simulator loop's longest gap between two passes [µs] (wall time):
    /// how late this thread itself ran.
    pub longest_loop_gap_us: u64,
    /// Each of [`Record::host_gaps`] less the time the simulator loop itself
    /// stalled within it (passes over [`STALL_US`]) [ticks]: the silence a
    /// real MCU, whose receive interrupt never stalls, would have seen.
    pub host_gaps_awake: Vec<u64>,
}

/// A pass of the simulator loop longer than this [µs] counts as the
/// simulator's own stall (its nominal pass is a 100 µs sleep plus the work).
pub const STALL_US: u64 = 2_000;

impl Record {
    /// Appends what the MCU's pins did since the last call: new truth, the
    /// executed steps per axis, the first clamp release.
    pub(crate) fn add(&mut self, truth: Vec<Truth>, steps: &[Vec<(u64, i32)>; 3], release: Option<u64>) {
        self.truth.extend(truth);
        if self.released_at.is_none() {
            self.released_at = release;
        }
        for (log, new) in self.steps.iter_mut().zip(steps) {
            log.extend_from_slice(new);
        }
    }

    /// Moves what `pending` gathered (truth, steps, release, host gaps, loop
    /// gap) into this record and empties it.
    pub(crate) fn merge(&mut self, pending: &mut Record) {
        let steps = std::mem::take(&mut pending.steps);
        self.add(std::mem::take(&mut pending.truth), &steps, pending.released_at.take());
        self.host_gaps.append(&mut pending.host_gaps);
        self.host_gaps_awake.append(&mut pending.host_gaps_awake);
        self.longest_loop_gap_us = self
            .longest_loop_gap_us
            .max(std::mem::take(&mut pending.longest_loop_gap_us));
    }

    /// The MCU's view of the link so far: host silences and its own lateness.
    pub fn link_report(&self, clock_hz: f64) -> LinkReport {
        let g = self.host_gaps.iter().map(|&t| t as f64 / clock_hz * 1e3);
        LinkReport {
            host_gap_ms: tetherlab::quantile::p50_p99_max(g),
            host_gaps: self.host_gaps.len(),
            longest_host_silence_ms: self.stats.longest_host_silence_ticks as f64 / clock_hz * 1e3,
            longest_host_silence_awake_ms: self
                .host_gaps_awake
                .iter()
                .max()
                .map_or(0.0, |&t| t as f64 / clock_hz * 1e3),
            longest_loop_gap_ms: self.longest_loop_gap_us as f64 * 1e-3,
            shutdowns: self.shutdowns.iter().map(|(r, c)| (format!("{r:?}"), *c)).collect(),
            rx_overruns: self.stats.rx_overruns,
            bad_frames: self.stats.bad_frames,
        }
    }
}

pub use tetherlab::daemon::summary::McuLink as LinkReport;

/// A running simulated rig.
#[derive(Debug)]
pub struct Sim {
    /// Device path the host opens (the pty slave).
    pub device: PathBuf,
    record: Arc<Mutex<Record>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    _slave: OwnedFd,
}

impl Sim {
    /// Opens a pty and starts the firmware thread (no physics).
    pub fn start(cfg: FirmwareConfig, faults: Faults) -> std::io::Result<Self> {
        Self::start_with_physics(cfg, faults, None)
    }

    /// As [`Sim::start`], with the rig physics coupled to the executed reel steps.
    pub fn start_with_physics(cfg: FirmwareConfig, faults: Faults, physics: Option<Physics>) -> std::io::Result<Self> {
        Self::start_lockstep(cfg, faults, physics, None)
    }

    /// As [`Sim::start_with_physics`]; with `lockstep`, the MCU clock never
    /// passes the horizon the host grants on that socket ([`tetherlab::lockstep`]).
    pub fn start_lockstep(
        cfg: FirmwareConfig,
        faults: Faults,
        physics: Option<Physics>,
        lockstep: Option<&std::path::Path>,
    ) -> std::io::Result<Self> {
        Self::start_rig(cfg, faults, physics, lockstep, [None; 3])
    }

    /// As [`Sim::start_lockstep`], with home switches at the low end of the
    /// axes ([`SimBoard::home_switch_at`], true positions in steps).
    pub fn start_rig(
        cfg: FirmwareConfig,
        faults: Faults,
        physics: Option<Physics>,
        lockstep: Option<&std::path::Path>,
        home_switch_at: [Option<i32>; 3],
    ) -> std::io::Result<Self> {
        let lockstep = lockstep.map(SimEnd::bind).transpose()?;
        let pty = nix::pty::openpty(None, None).map_err(std::io::Error::from)?;
        let mut t = tcgetattr(&pty.slave).map_err(std::io::Error::from)?;
        cfmakeraw(&mut t);
        tcsetattr(&pty.slave, SetArg::TCSANOW, &t).map_err(std::io::Error::from)?;
        let device = nix::unistd::ttyname(&pty.slave).map_err(std::io::Error::from)?;
        fcntl(&pty.master, FcntlArg::F_SETFL(OFlag::O_NONBLOCK)).map_err(std::io::Error::from)?;
        let record = Arc::new(Mutex::new(Record::default()));
        let stop = Arc::new(AtomicBool::new(false));
        let master = File::from(pty.master);
        let (r, s) = (record.clone(), stop.clone());
        let thread = std::thread::Builder::new()
            .name("hil-sim".into())
            .spawn(move || run(master, cfg, faults, physics, lockstep, home_switch_at, &r, &s))?;
        // The slave stays open here so the master never sees EIO while the host reconnects.
        Ok(Self {
            device,
            record,
            stop,
            thread: Some(thread),
            _slave: pty.slave,
        })
    }

    /// A copy of what has been recorded so far.
    pub fn record(&self) -> Record {
        self.record.lock().map(|r| r.clone()).unwrap_or_default()
    }

    /// The link as the MCU saw it so far, without copying the steps and truth.
    pub fn link_report(&self, clock_hz: f64) -> LinkReport {
        link_report_of(&self.record, clock_hz)
    }

    /// A handle on the physics' truth for other threads (the camera).
    pub fn truth(&self) -> TruthSource {
        TruthSource(self.record.clone())
    }

    /// Stops the thread and returns the record.
    pub fn stop(mut self) -> Record {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        self.record()
    }
}

impl Drop for Sim {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Read access to the true rig state as the physics produces it.
#[derive(Debug, Clone)]
pub struct TruthSource(Arc<Mutex<Record>>);

impl TruthSource {
    /// Truth read from `record` as a runtime fills it.
    pub(crate) fn new(record: Arc<Mutex<Record>>) -> Self {
        Self(record)
    }

    /// The state at MCU time `t_s` [s], linear between the 10 ms samples;
    /// `None` until the physics has passed `t_s`.
    pub fn at(&self, t_s: f64) -> Option<Truth> {
        let r = self.0.lock().ok()?;
        let k = r.truth.partition_point(|s| s.t_s <= t_s);
        let (a, b) = (r.truth.get(k.checked_sub(1)?)?, r.truth.get(k)?);
        let f = (t_s - a.t_s) / (b.t_s - a.t_s);
        let lerp = |x: f64, y: f64| x + f * (y - x);
        Some(Truth {
            t_s,
            l1_m: lerp(a.l1_m, b.l1_m),
            theta1_rad: lerp(a.theta1_rad, b.theta1_rad),
            theta2_rad: lerp(a.theta2_rad, b.theta2_rad),
        })
    }

    /// The main shaft's true angle at MCU time `t_s` [rad]: its executed
    /// steps, linear between two (the rotor moves between them), for a
    /// motor of scale `shaft` on a `clock_hz` MCU clock.
    pub fn shaft_rad_at(&self, t_s: f64, shaft: &tetherlab::link::scale::AxisScale, clock_hz: f64) -> f64 {
        let Ok(r) = self.0.lock() else { return 0.0 };
        let steps = &r.steps[1];
        let c = t_s * clock_hz;
        let k = steps.partition_point(|s| (s.0 as f64) <= c);
        let position = match (k.checked_sub(1).map(|i| steps[i]), steps.get(k)) {
            (Some(a), Some(b)) => f64::from(a.1) + (c - a.0 as f64) / (b.0 - a.0).max(1) as f64 * f64::from(b.1 - a.1),
            (Some(a), None) => f64::from(a.1),
            (None, _) => 0.0,
        };
        shaft.value(position)
    }

    /// The MCU clock now [ticks].
    pub fn mcu_now(&self) -> u64 {
        self.0.lock().map(|r| r.now).unwrap_or(0)
    }
}

/// The link report of a record shared with a runtime: the link's fields are
/// copied under the lock (not the steps and truth), the report made outside it.
pub(crate) fn link_report_of(record: &Mutex<Record>, clock_hz: f64) -> LinkReport {
    let light = record.lock().map(|r| Record {
        host_gaps: r.host_gaps.clone(),
        host_gaps_awake: r.host_gaps_awake.clone(),
        longest_loop_gap_us: r.longest_loop_gap_us,
        shutdowns: r.shutdowns.clone(),
        stats: r.stats,
        ..Record::default()
    });
    light.map(|r| r.link_report(clock_hz)).unwrap_or_default()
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

#[allow(clippy::too_many_arguments)]
fn run(
    master: File,
    mut cfg: FirmwareConfig,
    faults: Faults,
    mut physics: Option<Physics>,
    mut lockstep: Option<SimEnd>,
    home_switch_at: [Option<i32>; 3],
    record: &Mutex<Record>,
    stop: &AtomicBool,
) {
    let start = Instant::now();
    let scale = faults.time_scale.unwrap_or(1.0).max(1e-3);
    let hz = f64::from(cfg.clock_hz);
    let ticks = |t: Duration| (t.as_secs_f64() * hz * scale) as u64;
    // The watchdog stays in wall time when the MCU clock runs faster.
    cfg.watchdog_ticks = Some((f64::from(cfg.heartbeat_timeout_ms) * 1e-3 * hz * scale) as u64);
    let mut master = Some(master);
    let mut fw = Firmware::boot(cfg, 0);
    let mut board = SimBoard::default();
    board.home_switch_at = home_switch_at;
    board.stall_rate = faults.stall_rate;
    board.seed_stalls(faults.seed);
    let mut rng = Rng(faults.seed.max(1));
    let (mut to_fw, mut to_host) = (Wire::new(), Wire::new());
    let mut buf = [0u8; 4096];
    let mut reset_done = false;
    let (mut prev_us, mut prev_frame) = (0u64, None::<u64>);
    let mut pending = Record::default();
    let mut unsent: Vec<u8> = Vec::new();
    if let tetherlab::realtime::Priority::Normal(why) = tetherlab::realtime::raise_current_thread() {
        eprintln!("tetherlab-sim: the MCU thread runs at normal priority (SCHED_FIFO not allowed: {why}); a busy PC delays it as it would not a real MCU");
    }
    // With a lockstep, the MCU clock advances at the time scale but never past the horizon.
    let (mut virtual_now, mut prev_free) = (0u64, 0u64);
    let report_ticks = (100e-6 * hz) as u64;
    let mut pass = PassTimer::start();
    // The simulator's own stalls since the last host frame [ticks].
    let mut stalled = 0u64;
    while !stop.load(Ordering::SeqCst) {
        let last = std::mem::replace(&mut pass, PassTimer::start());
        let elapsed = start.elapsed();
        let free = ticks(elapsed);
        let now = match lockstep.as_mut() {
            Some(l) => {
                virtual_now = (virtual_now + (free - prev_free)).min(l.horizon()).max(virtual_now);
                l.report(virtual_now, report_ticks);
                virtual_now
            }
            None => free,
        };
        prev_free = free;
        let now_us = elapsed.as_micros() as u64;
        let loop_gap_us = now_us - prev_us;
        prev_us = now_us;
        if loop_gap_us > STALL_US {
            stalled += ticks(Duration::from_micros(loop_gap_us));
        }
        if loop_gap_us > 50_000 {
            eprintln!(
                "tetherlab-sim: the simulator loop ran {:.1} ms late at MCU time {:.3} s: {}",
                loop_gap_us as f64 * 1e-3,
                now as f64 / hz,
                last.explain()
            );
        }
        let t_s = now as f64 / hz;
        if faults.disconnect_at_s.is_some_and(|d| t_s >= d) && master.is_some() {
            master = None;
            if let Ok(mut r) = record.lock() {
                r.disconnected = true;
            }
        }
        if !reset_done && faults.reset_at_s.is_some_and(|r| t_s >= r) {
            // A reboot: the core starts over; the motors stay where they are.
            reset_done = true;
            fw = Firmware::boot(cfg, now);
            board.drivers_on = false;
            board.clamp_hold = true;
            if let Ok(mut r) = record.lock() {
                r.resets += 1;
            }
        }
        board.estop = faults.estop_at_s.is_some_and(|e| t_s >= e);
        pass.mark();
        if let Some(m) = master.as_mut() {
            match m.read(&mut buf) {
                Ok(n) if n > 0 => to_fw.push(&buf[..n], now_us, &faults, &mut rng),
                Ok(_) => {}
                // Nothing to read. (EIO, "no slave open", cannot happen: this side keeps the slave open.)
                Err(e) if e.kind() == ErrorKind::WouldBlock || e.kind() == ErrorKind::Interrupted => {}
                Err(_) => {}
            }
        }
        pass.mark();
        let incoming = to_fw.due(now_us);
        if !incoming.is_empty() {
            fw.receive(&incoming, now, &mut board);
        }
        crate::board::advance_due(&mut fw, now, &mut board);
        let out = board.take_output();
        to_host.push(&out, now_us, &faults, &mut rng);
        unsent.extend(to_host.due(now_us));
        pass.mark();
        if let Some(m) = master.as_mut() {
            // Non-blocking: what the pty cannot take now waits here, never dropped.
            match m.write(&unsent) {
                Ok(n) => drop(unsent.drain(..n)),
                Err(e) if e.kind() == ErrorKind::WouldBlock || e.kind() == ErrorKind::Interrupted => {}
                Err(_) => unsent.clear(),
            }
        }
        pass.mark();
        let (steps, release) = board.take_motion();
        let new_truth = physics
            .as_mut()
            .map(|ph| {
                ph.move_slider(&steps[2]);
                ph.feed(&steps[0], release, now, hz)
            })
            .unwrap_or_default();
        pass.mark();
        let frame_at = fw.last_host_frame();
        if let Some(p) = prev_frame.filter(|&p| p != frame_at) {
            pending.host_gaps.push(frame_at - p);
            pending.host_gaps_awake.push((frame_at - p).saturating_sub(stalled));
        }
        if frame_at != prev_frame.unwrap_or(u64::MAX) {
            stalled = 0;
        }
        if prev_frame.is_none_or(|p| p != frame_at) {
            prev_frame = fw.in_session().then_some(frame_at);
        }
        pending.longest_loop_gap_us = pending.longest_loop_gap_us.max(loop_gap_us);
        pending.add(new_truth, &steps, release);
        // The MCU never waits for a reader of the record (the camera, the
        // status loop): what the lock cannot take now goes in on a later pass.
        if let Ok(mut r) = record.try_lock() {
            r.merge(&mut pending);
            r.now = now;
            r.last_host_frame = fw.last_host_frame();
            r.shutdowns.clone_from(&board.shutdowns);
            r.stats = fw.stats();
        }
        pass.mark();
        std::thread::sleep(Duration::from_micros(100));
        pass.mark();
    }
}
