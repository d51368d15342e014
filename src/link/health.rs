//! The link's health as the operator's view shows it while a run goes on:
//! how long the host was silent on the wire (what the MCU's watchdog sees)
//! and how many frames had to be retransmitted. The serial I/O thread
//! writes it with relaxed atomics (never a lock, never a wait); a reader
//! takes the longest silence since its last look.

use std::sync::atomic::{AtomicU32, AtomicU64, Ordering};
use std::time::Duration;

/// Written by the link's I/O thread, read by the view.
#[derive(Debug, Default)]
pub struct LinkHealth {
    /// The longest gap between two host frames since the last [`LinkHealth::take`] [µs].
    silence_max_us: AtomicU64,
    /// The longest gap since the link opened [µs].
    silence_all_us: AtomicU64,
    /// Frames retransmitted since the link opened.
    retransmitted: AtomicU32,
}

/// What [`LinkHealth::take`] reads.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct HealthSample {
    /// The longest host silence on the wire since the last look [ms].
    pub host_silence_ms: f64,
    /// The longest since the link opened [ms].
    pub host_silence_max_ms: f64,
    /// Frames retransmitted since the link opened.
    pub retransmitted: u32,
}

impl LinkHealth {
    /// A host frame went out `gap` after the one before it.
    pub fn sent_after(&self, gap: Duration) {
        let us = gap.as_micros().min(u128::from(u64::MAX)) as u64;
        self.silence_max_us.fetch_max(us, Ordering::Relaxed);
        self.silence_all_us.fetch_max(us, Ordering::Relaxed);
    }

    /// The link's count of retransmitted frames.
    pub fn set_retransmitted(&self, n: u32) {
        self.retransmitted.store(n, Ordering::Relaxed);
    }

    /// The figures, the recent silence restarting from here.
    pub fn take(&self) -> HealthSample {
        let ms = |us: u64| us as f64 / 1e3;
        HealthSample {
            host_silence_ms: ms(self.silence_max_us.swap(0, Ordering::Relaxed)),
            host_silence_max_ms: ms(self.silence_all_us.load(Ordering::Relaxed)),
            retransmitted: self.retransmitted.load(Ordering::Relaxed),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_recent_silence_restarts_at_each_look_and_the_longest_stays() {
        let h = LinkHealth::default();
        h.sent_after(Duration::from_millis(20));
        h.sent_after(Duration::from_millis(7));
        h.set_retransmitted(3);
        let a = h.take();
        assert_eq!(
            (a.host_silence_ms, a.host_silence_max_ms, a.retransmitted),
            (20.0, 20.0, 3)
        );
        h.sent_after(Duration::from_millis(5));
        let b = h.take();
        assert_eq!((b.host_silence_ms, b.host_silence_max_ms), (5.0, 20.0));
        assert_eq!(h.take().host_silence_ms, 0.0);
    }
}
