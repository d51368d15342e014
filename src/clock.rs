//! The host's one clock. Every time the daemon reads (when a message
//! arrived, when a request went out, a frame's exposure on a host-stamped
//! camera, telemetry age, latency) comes from a [`HostClock`], in seconds
//! from the clock's epoch. Three implementations, as embassy's time driver
//! and copper-rs's `RobotClock::mock()` do it:
//! - [`WallClock`]: `std::time::Instant` from its creation (real runs, real-time dry-runs);
//! - [`ManualClock`]: set by a test, so daemon tests need no wall-clock sleeps;
//! - [`crate::lockstep::Lockstep`]: the simulated MCU's virtual time, in `--fast` dry-runs.
//!
//! [`RunClock`] is the one place the run's time axes meet: host seconds,
//! MCU ticks (through the clock fit) and run time (seconds from the transit start).

use std::fmt::Debug;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Instant;

/// A monotonic host clock [s from its epoch].
pub trait HostClock: Send + Sync + Debug {
    /// Now [s].
    fn now_s(&self) -> f64;
}

/// A shared clock handle.
pub type Clock = Arc<dyn HostClock>;

/// Wall time from the clock's creation.
#[derive(Debug, Clone, Copy)]
pub struct WallClock {
    epoch: Instant,
}

impl WallClock {
    /// A wall clock starting now.
    pub fn new() -> Self {
        Self { epoch: Instant::now() }
    }

    /// As a shared handle.
    pub fn shared() -> Clock {
        Arc::new(Self::new())
    }
}

impl Default for WallClock {
    fn default() -> Self {
        Self::new()
    }
}

impl HostClock for WallClock {
    fn now_s(&self) -> f64 {
        self.epoch.elapsed().as_secs_f64()
    }
}

/// Wall time elapsed since a start: how long something took (a solve, a
/// stall, a wait), never a point on the run's time axes (those come from a
/// [`HostClock`]). With [`WallClock`] the only reader of `Instant::now`
/// outside the serial I/O thread.
#[derive(Debug, Clone, Copy)]
pub struct Stopwatch(Instant);

impl Stopwatch {
    /// Started now.
    pub fn start() -> Self {
        Self(Instant::now())
    }

    /// Since the start.
    pub fn elapsed(&self) -> std::time::Duration {
        self.0.elapsed()
    }

    /// Since the start [s].
    pub fn elapsed_s(&self) -> f64 {
        self.0.elapsed().as_secs_f64()
    }

    /// What is left of `d` after the start (zero once past).
    pub fn left(&self, d: std::time::Duration) -> std::time::Duration {
        d.saturating_sub(self.0.elapsed())
    }
}

/// Now in UTC, RFC 3339 to the second: the stamp of a run directory and its `run.toml`.
pub fn utc_now_rfc3339() -> String {
    humantime::format_rfc3339_seconds(std::time::SystemTime::now()).to_string()
}

/// Now, as milliseconds since the Unix epoch: the one clock a browser on
/// this machine shares with the run (the monitor's latency).
pub fn unix_ms_now() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64() * 1e3)
}

/// A clock that moves only when told to [ns].
#[derive(Debug, Default)]
pub struct ManualClock {
    ns: AtomicU64,
}

impl ManualClock {
    /// At 0 s.
    pub fn new() -> Arc<Self> {
        Arc::new(Self::default())
    }

    /// Moves the clock `dt_s` forward.
    pub fn advance_s(&self, dt_s: f64) {
        self.ns.fetch_add((dt_s * 1e9).round() as u64, Ordering::SeqCst);
    }

    /// Sets the clock (never backwards).
    pub fn set_s(&self, t_s: f64) {
        self.ns.fetch_max((t_s * 1e9).round() as u64, Ordering::SeqCst);
    }
}

impl HostClock for ManualClock {
    fn now_s(&self) -> f64 {
        self.ns.load(Ordering::SeqCst) as f64 * 1e-9
    }
}

/// The fitted line `mcu = offset_ticks + ticks_per_s host_s` between the
/// host clock [s] and the MCU clock [ticks]: the one clock fit, made by the
/// link's [`crate::link::clock::ClockSync`] (or exact in a lockstep) and
/// used by the run's [`RunClock`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClockFit {
    /// MCU clock at host time 0 [ticks].
    pub offset_ticks: f64,
    /// MCU ticks per host second [Hz] (more than the MCU's rate on a fast simulated rig).
    pub ticks_per_s: f64,
}

impl ClockFit {
    /// MCU clock at host time `host_s` [ticks].
    pub fn mcu_at(&self, host_s: f64) -> f64 {
        self.offset_ticks + self.ticks_per_s * host_s
    }

    /// Host time of MCU clock `mcu` [s].
    pub fn host_at(&self, mcu: f64) -> f64 {
        (mcu - self.offset_ticks) / self.ticks_per_s
    }
}

/// An MCU clock rate [Hz]: the one place MCU ticks and seconds convert, with
/// one rounding rule (to the nearest tick, never below 0).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct McuHz(pub f64);

impl McuHz {
    /// The MCU's declared rate.
    pub fn of(clock_hz: u32) -> Self {
        Self(f64::from(clock_hz))
    }

    /// `s` seconds as ticks (a duration or a clock value), rounded.
    pub fn ticks(self, s: f64) -> u64 {
        (s * self.0).round().max(0.0) as u64
    }

    /// `s` seconds as fractional ticks (for comparisons against an estimated clock).
    pub fn ticks_f(self, s: f64) -> f64 {
        s * self.0
    }

    /// `ticks` as seconds.
    pub fn secs(self, ticks: f64) -> f64 {
        ticks / self.0
    }
}

/// The run's time axes, known once the motion is planned.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RunClock {
    /// MCU clock of the transit start (profile t = 0) [ticks].
    pub transit_start_clock: f64,
    /// MCU clock rate [Hz].
    pub clock_hz: f64,
    /// The clock fit.
    pub fit: ClockFit,
}

impl RunClock {
    /// Run time of MCU clock `mcu` [s].
    pub fn run_s_of_mcu(&self, mcu: f64) -> f64 {
        run_s(mcu, self.transit_start_clock, self.clock_hz)
    }

    /// Host time of MCU clock `mcu` [s].
    pub fn host_s_of_mcu(&self, mcu: f64) -> f64 {
        self.fit.host_at(mcu)
    }

    /// MCU clock at host time `host_s` [ticks].
    pub fn mcu_of_host_s(&self, host_s: f64) -> f64 {
        self.fit.mcu_at(host_s)
    }

    /// Run time of host time `host_s` [s].
    pub fn run_s_of_host(&self, host_s: f64) -> f64 {
        self.run_s_of_mcu(self.mcu_of_host_s(host_s))
    }
}

/// Run time [s from the transit start] of MCU clock `mcu` [ticks], for a
/// transit starting at `transit_start_clock` on a `clock_hz` clock: the one
/// place that conversion is written (before the clock fit exists too).
pub fn run_s(mcu: f64, transit_start_clock: f64, clock_hz: f64) -> f64 {
    (mcu - transit_start_clock) / clock_hz
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_manual_clock_moves_only_forward_and_only_when_told() {
        let c = ManualClock::new();
        assert_eq!(c.now_s(), 0.0);
        c.advance_s(0.25);
        c.set_s(0.1);
        assert!((c.now_s() - 0.25).abs() < 1e-12);
        c.set_s(2.0);
        assert!((c.now_s() - 2.0).abs() < 1e-12);
    }

    #[test]
    fn the_run_clock_converts_both_ways() {
        // MCU 1 MHz, 20 ppm fast, 3 s ahead of the host; transit at MCU 5 s.
        let rc = RunClock {
            transit_start_clock: 5e6,
            clock_hz: 1e6,
            fit: ClockFit {
                offset_ticks: 3e6,
                ticks_per_s: 1e6 * (1.0 + 20e-6),
            },
        };
        let host = rc.host_s_of_mcu(5e6);
        assert!((rc.mcu_of_host_s(host) - 5e6).abs() < 1e-6);
        assert!(rc.run_s_of_host(host).abs() < 1e-9);
        assert!((rc.run_s_of_mcu(6e6) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn mcu_seconds_round_to_the_nearest_tick_and_never_below_zero() {
        let hz = McuHz(1e6);
        assert_eq!(hz.ticks(1.0000004), 1_000_000);
        assert_eq!(hz.ticks(1.0000006), 1_000_001);
        assert_eq!(hz.ticks(-0.5), 0);
        assert!((hz.secs(2.5e6) - 2.5).abs() < 1e-12);
    }
}
