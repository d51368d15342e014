//! The simulated rig behind a real pseudo-terminal: a thread runs the
//! firmware core on the emulated board ([`crate::board::SimBoard`]) on a wall-clock (or
//! scaled) MCU clock, moves bytes between it and the pty master, injects
//! faults on the way, and feeds the executed steps and the clamp pin to the
//! physics.

use std::fs::File;
use std::os::fd::OwnedFd;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;

use firmware_core::{FirmwareConfig, Stats};
use firmware_protocol::message::ShutdownReason;
use nix::fcntl::{fcntl, FcntlArg, OFlag};
use nix::sys::termios::{cfmakeraw, tcgetattr, tcsetattr, SetArg};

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
    /// axes ([`crate::board::SimBoard::home_switch_at`], true positions in steps).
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
        let thread = std::thread::Builder::new().name("hil-sim".into()).spawn(move || {
            let parts = crate::mcu_loop::Parts {
                cfg,
                faults,
                physics,
                lockstep,
                home_switch_at,
            };
            crate::mcu_loop::McuLoop::new(master, parts).run(&r, &s)
        })?;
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
