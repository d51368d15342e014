//! How the host's actions are paced against the MCU clock, injected into a
//! [`crate::link::session::Rig`]: the session and its stream core are the
//! same code for a real MCU (wall-clock pacing, the clock fitted from
//! `GetClock` round trips) and for a simulated MCU in lockstep (`--fast`
//! dry-runs: the host acts once per horizon and the MCU clock is exact).
//! This is the only place that knows which of the two runs.

use std::fmt::Debug;
use std::future::Future;
use std::pin::Pin;
use std::sync::Arc;
use std::time::Duration;

use firmware_protocol::message::HostMessage;

use super::clock::ClockSync;
use crate::clock::{Clock, ClockFit, ManualClock};
use crate::lockstep::Lockstep;

/// What a `Clock` reply meant to the pacer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ClockReply {
    /// It answered a clock-sync request: the fit, updated.
    Synced(Option<ClockFit>),
    /// It confirmed that the MCU has handled everything sent at this horizon.
    Stepped,
    /// It confirmed the stream's end (lockstep): the stream may return.
    Finished,
    /// Nothing asked for it.
    Ignored,
}

/// A future the pacer hands out (the trait stays object-safe).
pub type PaceFuture<'a, T = bool> = Pin<Box<dyn Future<Output = T> + Send + 'a>>;

/// Paces the host against the MCU clock.
pub trait Pacer: Send + Sync + Debug {
    /// Estimated MCU clock now [ticks] (exact in a lockstep).
    fn mcu_now(&self) -> f64;
    /// The clock fit, if known.
    fn fit(&self) -> Option<ClockFit>;
    /// Adds a clock-sync sample: `GetClock` sent at `sent_s`, its reply read at `received_s` [host s].
    fn add_sample(&mut self, sent_s: f64, received_s: f64, clock: u64);
    /// The stream's next wake-up (every 2 ms of wall time, 1 ms in a
    /// lockstep; at once on manual time, which it moves on): how late it came [s].
    fn wake(&mut self) -> PaceFuture<'_, f64>;
    /// Waits `d` of host time (on manual time: moves it on by `d`).
    fn pause(&mut self, d: Duration) -> PaceFuture<'_, ()>;
    /// Whether the host may act now (a lockstep acts once per horizon, where the MCU waits).
    fn may_act(&self) -> bool;
    /// What to send after acting at `host_s` (a `GetClock`, or nothing).
    fn after_act(&mut self, host_s: f64) -> Option<HostMessage>;
    /// The stream is over: `true` if its end must be confirmed by one more round trip.
    fn finish(&mut self) -> bool;
    /// A `Clock` reply, read at `at_s`.
    fn on_clock(&mut self, clock: u64, at_s: f64) -> ClockReply;
    /// Waits until what is sent reaches the MCU at a known clock (a lockstep's
    /// horizon); `false` if the MCU never got there.
    fn hold(&self) -> PaceFuture<'_>;
    /// While waiting for the MCU outside a stream: let its clock move on.
    fn let_run(&self);
    /// What lets the MCU run freely once the motion is over, however the
    /// stream ends (a guard calls it on drop, also when the stream is cancelled).
    fn free_run(&self) -> FreeRun;
}

/// Lets a lockstepped MCU run freely when dropped (nothing on a real MCU).
pub struct FreeRun(Option<Arc<Lockstep>>);

impl Debug for FreeRun {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(if self.0.is_some() {
            "FreeRun(lockstep)"
        } else {
            "FreeRun(none)"
        })
    }
}

impl Drop for FreeRun {
    fn drop(&mut self) {
        if let Some(l) = &self.0 {
            l.free_run();
        }
    }
}

/// A real MCU: act every 2 ms of wall time, and keep the clock fit fresh
/// with a `GetClock` every 0.25 s, its reply handled when it comes. On
/// [`WallPacer::manual`] time the same, with the host's time moved on by
/// each wake-up instead of waited for (the session's tests).
#[derive(Debug)]
pub struct WallPacer {
    sync: ClockSync,
    clock: Clock,
    /// The clock-sync request out, sent at [host s].
    request: Option<f64>,
    last_sync_s: f64,
    time: Time,
}

/// Where a pacer's wake-ups come from.
#[derive(Debug)]
enum Time {
    /// A tokio interval of this period (made at the first wake-up).
    Wall(Duration, Option<tokio::time::Interval>),
    /// A manual clock, moved on by this much per wake-up.
    Manual(Arc<ManualClock>, Duration),
}

impl WallPacer {
    /// Host time on `clock`; the MCU's declared rate `nominal_hz`.
    pub fn new(clock: Clock, nominal_hz: f64) -> Self {
        Self::with_time(clock, nominal_hz, Time::Wall(Duration::from_millis(2), None))
    }

    /// On manual time: `clock` is moved on by 2 ms at each wake-up.
    pub fn manual(clock: Arc<ManualClock>, nominal_hz: f64) -> Self {
        let c: Clock = clock.clone();
        Self::with_time(c, nominal_hz, Time::Manual(clock, Duration::from_millis(2)))
    }

    fn with_time(clock: Clock, nominal_hz: f64, time: Time) -> Self {
        Self {
            sync: ClockSync::new(nominal_hz, 32),
            clock,
            request: None,
            last_sync_s: f64::NEG_INFINITY,
            time,
        }
    }
}

impl Time {
    fn wake(&mut self) -> PaceFuture<'_, f64> {
        match self {
            Time::Wall(period, interval) => Box::pin(async move {
                let i = interval.get_or_insert_with(|| {
                    let mut i = tokio::time::interval(*period);
                    i.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
                    i
                });
                i.tick().await.elapsed().as_secs_f64()
            }),
            Time::Manual(clock, step) => {
                clock.advance_s(step.as_secs_f64());
                Box::pin(async {
                    tokio::task::yield_now().await;
                    0.0
                })
            }
        }
    }

    fn pause(&mut self, d: Duration) -> PaceFuture<'_, ()> {
        match self {
            Time::Wall(..) => Box::pin(tokio::time::sleep(d)),
            Time::Manual(clock, _) => {
                clock.advance_s(d.as_secs_f64());
                Box::pin(tokio::task::yield_now())
            }
        }
    }
}

/// How often the stream re-syncs the clock [s of host time].
const SYNC_EVERY_S: f64 = 0.25;

impl Pacer for WallPacer {
    fn mcu_now(&self) -> f64 {
        self.sync.mcu_at(self.clock.now_s()).unwrap_or(0.0)
    }

    fn fit(&self) -> Option<ClockFit> {
        self.sync.fit()
    }

    fn add_sample(&mut self, sent_s: f64, received_s: f64, clock: u64) {
        self.sync.add(sent_s, received_s, clock);
        self.last_sync_s = received_s;
    }

    fn wake(&mut self) -> PaceFuture<'_, f64> {
        self.time.wake()
    }

    fn pause(&mut self, d: Duration) -> PaceFuture<'_, ()> {
        self.time.pause(d)
    }

    fn may_act(&self) -> bool {
        true
    }

    fn after_act(&mut self, host_s: f64) -> Option<HostMessage> {
        if self.request.is_some() || host_s - self.last_sync_s <= SYNC_EVERY_S {
            return None;
        }
        self.request = Some(host_s);
        self.last_sync_s = host_s;
        Some(HostMessage::GetClock)
    }

    fn finish(&mut self) -> bool {
        false
    }

    fn on_clock(&mut self, clock: u64, at_s: f64) -> ClockReply {
        match self.request.take() {
            Some(sent) => {
                self.sync.add(sent, at_s, clock);
                ClockReply::Synced(self.sync.fit())
            }
            None => ClockReply::Ignored,
        }
    }

    fn hold(&self) -> PaceFuture<'_> {
        Box::pin(std::future::ready(true))
    }

    fn let_run(&self) {
        if let Time::Manual(clock, step) = &self.time {
            clock.advance_s(step.as_secs_f64());
        }
    }

    fn free_run(&self) -> FreeRun {
        FreeRun(None)
    }
}

/// A simulated MCU in lockstep: the host acts only where the MCU waits at
/// its horizon, then asks `GetClock`; the reply (every message before it
/// handled at this horizon) grants the next one.
#[derive(Debug)]
pub struct LockstepPacer {
    lockstep: Arc<Lockstep>,
    time: Time,
    /// A `GetClock` is out that grants the next horizon when it returns.
    step_pending: bool,
    /// The stream's end was sent at this horizon and waits for its confirmation.
    finishing: bool,
}

impl LockstepPacer {
    /// Paces by `lockstep`.
    pub fn new(lockstep: Arc<Lockstep>) -> Self {
        Self {
            lockstep,
            time: Time::Wall(Duration::from_millis(1), None),
            step_pending: false,
            finishing: false,
        }
    }
}

impl Pacer for LockstepPacer {
    fn mcu_now(&self) -> f64 {
        self.lockstep.mcu_now() as f64
    }

    fn fit(&self) -> Option<ClockFit> {
        Some(ClockFit {
            offset_ticks: 0.0,
            ticks_per_s: self.lockstep.clock_hz(),
        })
    }

    fn add_sample(&mut self, _sent_s: f64, _received_s: f64, _clock: u64) {}

    fn wake(&mut self) -> PaceFuture<'_, f64> {
        self.time.wake()
    }

    fn pause(&mut self, d: Duration) -> PaceFuture<'_, ()> {
        self.time.pause(d)
    }

    fn may_act(&self) -> bool {
        !self.step_pending && self.lockstep.paused()
    }

    fn after_act(&mut self, _host_s: f64) -> Option<HostMessage> {
        self.step_pending = true;
        Some(HostMessage::GetClock)
    }

    fn finish(&mut self) -> bool {
        self.finishing = true;
        true
    }

    fn on_clock(&mut self, _clock: u64, _at_s: f64) -> ClockReply {
        if !self.step_pending {
            return ClockReply::Ignored;
        }
        self.step_pending = false;
        if self.finishing {
            return ClockReply::Finished;
        }
        self.lockstep.step();
        ClockReply::Stepped
    }

    fn hold(&self) -> PaceFuture<'_> {
        Box::pin(self.lockstep.wait_paused(Duration::from_secs(30)))
    }

    fn let_run(&self) {
        if self.lockstep.paused() {
            self.lockstep.step();
        }
    }

    fn free_run(&self) -> FreeRun {
        FreeRun(Some(self.lockstep.clone()))
    }
}

/// The pacer for a rig: lockstep with `lockstep`, wall-clock otherwise.
pub fn pacer(lockstep: Option<Arc<Lockstep>>, clock: Clock, nominal_hz: f64) -> Box<dyn Pacer> {
    match lockstep {
        Some(l) => Box::new(LockstepPacer::new(l)),
        None => Box::new(WallPacer::new(clock, nominal_hz)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_wall_pacer_asks_the_clock_every_quarter_second_and_one_request_at_a_time() {
        let clock = ManualClock::new();
        let mut p = WallPacer::new(clock.clone(), 1e6);
        p.add_sample(0.0, 0.001, 500);
        assert_eq!(p.after_act(0.1), None, "synced 0.1 s ago");
        assert_eq!(p.after_act(0.3), Some(HostMessage::GetClock));
        assert_eq!(p.after_act(0.9), None, "one request out at a time");
        let ClockReply::Synced(Some(fit)) = p.on_clock(300_500, 0.301) else {
            panic!("the reply updates the fit");
        };
        assert!((fit.ticks_per_s - 1e6).abs() < 1.0, "{fit:?}");
        assert_eq!(p.on_clock(1, 0.4), ClockReply::Ignored);
        clock.set_s(0.301);
        assert!((p.mcu_now() - 301_000.0).abs() < 2.0);
        assert!(!p.finish(), "a wall-clock stream ends at once");
    }
}
