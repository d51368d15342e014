//! Lockstep virtual time for `--fast` dry-runs: the simulated MCU's clock
//! runs faster than the wall clock, but never past a horizon the host
//! grants. The host grants it only once it has acted on everything up to
//! the current horizon, so machine load slows a fast dry-run down but
//! cannot starve it, and every host message reaches the MCU at the same MCU
//! clock in every run: two fast dry-runs of the same inputs give the same
//! MCU-side record (Klipper's batch mode and simulavr do the same with
//! their virtual clocks).
//!
//! Wire: two Unix datagram sockets. The simulator (`tetherlab-sim
//! --lockstep PATH`) binds `PATH.sim` and sends its clock [MCU ticks, u64
//! little-endian] to `PATH`; the host binds `PATH` and sends the horizon
//! [ticks, u64 LE] to `PATH.sim`. The host's clock ([`HostClock`]) is then
//! the MCU's virtual clock itself (host seconds = MCU ticks / clock rate),
//! so no clock fit is needed.

use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use crate::clock::{HostClock, Stopwatch};

/// The horizon granted before the run is planned [s of MCU time]: the
/// simulator runs freely up to here (connect, handshake, camera), then waits.
pub const HOLD_S: f64 = 1.0;

/// How far the horizon moves per host step [s of MCU time].
pub const STEP_S: f64 = 0.05;

/// The host's side of the lockstep.
#[derive(Debug)]
pub struct Lockstep {
    sock: UnixDatagram,
    peer: PathBuf,
    clock_hz: f64,
    mcu: AtomicU64,
    horizon: AtomicU64,
}

impl Lockstep {
    /// Binds `path` for a simulated MCU at `clock_hz`; the horizon starts at [`HOLD_S`].
    pub fn bind(path: &Path, clock_hz: f64) -> std::io::Result<Arc<Self>> {
        let _ = std::fs::remove_file(path);
        let sock = UnixDatagram::bind(path)?;
        sock.set_read_timeout(Some(Duration::from_millis(5)))?;
        let me = Arc::new(Self {
            sock,
            peer: sim_path(path),
            clock_hz,
            mcu: AtomicU64::new(0),
            horizon: AtomicU64::new(crate::clock::McuHz(clock_hz).ticks(HOLD_S)),
        });
        // The reader holds only a weak handle: it ends with the last user of the lockstep.
        let weak = Arc::downgrade(&me);
        std::thread::Builder::new().name("lockstep".into()).spawn(move || {
            let mut buf = [0u8; 8];
            let mut sent: Option<Stopwatch> = None;
            while let Some(l) = weak.upgrade() {
                if let Ok(8) = l.sock.recv(&mut buf) {
                    l.mcu.fetch_max(u64::from_le_bytes(buf), Ordering::SeqCst);
                }
                // The simulator may bind after us, and a datagram may be lost: repeat the horizon.
                if sent.is_none_or(|s| s.elapsed() > Duration::from_millis(10)) {
                    l.send_horizon();
                    sent = Some(Stopwatch::start());
                }
            }
        })?;
        Ok(me)
    }

    /// The simulated MCU's clock as last reported [ticks].
    pub fn mcu_now(&self) -> u64 {
        self.mcu.load(Ordering::SeqCst)
    }

    /// The MCU clock rate this lockstep converts with [Hz].
    pub fn clock_hz(&self) -> f64 {
        self.clock_hz
    }

    /// The horizon granted [ticks].
    pub fn horizon(&self) -> u64 {
        self.horizon.load(Ordering::SeqCst)
    }

    /// The simulated MCU has reached the horizon and waits for the host.
    pub fn paused(&self) -> bool {
        self.mcu_now() >= self.horizon()
    }

    /// Grants the MCU time up to `ticks` (never backwards).
    pub fn grant(&self, ticks: u64) {
        self.horizon.fetch_max(ticks, Ordering::SeqCst);
        self.send_horizon();
    }

    /// Grants one [`STEP_S`] beyond the current horizon.
    pub fn step(&self) {
        self.grant(self.horizon() + crate::clock::McuHz(self.clock_hz).ticks(STEP_S));
    }

    /// No horizon any more: the MCU runs at its time scale (after the motion).
    pub fn free_run(&self) {
        self.grant(u64::MAX);
    }

    /// Waits (polling) until the MCU has reached the horizon; `false` if it
    /// did not within `patience` of wall time (the simulator stopped).
    pub async fn wait_paused(&self, patience: Duration) -> bool {
        let waiting = Stopwatch::start();
        while !self.paused() {
            if waiting.elapsed() > patience {
                return false;
            }
            tokio::time::sleep(Duration::from_micros(200)).await;
        }
        true
    }

    fn send_horizon(&self) {
        let _ = self.sock.send_to(&self.horizon().to_le_bytes(), &self.peer);
    }
}

impl HostClock for Lockstep {
    fn now_s(&self) -> f64 {
        self.mcu_now() as f64 / self.clock_hz
    }
}

/// The simulator's socket for a lockstep at `path`.
pub fn sim_path(path: &Path) -> PathBuf {
    let mut p = path.as_os_str().to_owned();
    p.push(".sim");
    PathBuf::from(p)
}

/// The simulator's side: reports its clock, reads the horizon.
#[derive(Debug)]
pub struct SimEnd {
    sock: UnixDatagram,
    host: PathBuf,
    horizon: u64,
    reported: u64,
}

impl SimEnd {
    /// Binds `PATH.sim` for the host at `path`.
    pub fn bind(path: &Path) -> std::io::Result<Self> {
        let own = sim_path(path);
        let _ = std::fs::remove_file(&own);
        let sock = UnixDatagram::bind(&own)?;
        sock.set_nonblocking(true)?;
        Ok(Self {
            sock,
            host: path.to_path_buf(),
            horizon: 0,
            reported: 0,
        })
    }

    /// The horizon granted so far [ticks] (reads what the host sent).
    pub fn horizon(&mut self) -> u64 {
        let mut buf = [0u8; 8];
        while let Ok(8) = self.sock.recv(&mut buf) {
            self.horizon = self.horizon.max(u64::from_le_bytes(buf));
        }
        self.horizon
    }

    /// Reports the clock `now` [ticks] when it moved by `min_ticks` or reached the horizon.
    pub fn report(&mut self, now: u64, min_ticks: u64) {
        let due =
            now >= self.reported + min_ticks || (now >= self.horizon && now != self.reported) || self.reported == 0;
        if due && self.sock.send_to(&now.to_le_bytes(), &self.host).is_ok() {
            self.reported = now;
        }
    }
}
