//! A watch on the PC itself: when did the whole machine stop running threads?
//!
//! A check against a target behind a pty times the MCU's answers on the host.
//! On a virtual machine the PC can freeze for tens of milliseconds (issue 12
//! measured up to 99 ms on this machine's Firecracker VM, with nothing of ours
//! at fault): an emulated MCU then sends late, and a check would blame the
//! firmware. A real-time thread that sleeps 1 ms at a time sees such a freeze
//! as one long sleep; the checks widen a measured interval by the freezes
//! inside it, and by nothing else.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use crate::clock::Stopwatch;

/// A sleep this much longer than asked counts as a freeze [s].
const FREEZE_MIN_S: f64 = 0.003;
const TICK: Duration = Duration::from_millis(1);

/// The freezes seen since [`StallWatch::start`], as `(from_s, to_s)` on its clock.
#[derive(Debug)]
pub struct StallWatch {
    freezes: Arc<Mutex<Vec<(f64, f64)>>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl StallWatch {
    /// Starts the watching thread, at real-time priority where allowed; times
    /// count from `epoch`.
    pub fn start(epoch: Stopwatch) -> Self {
        let freezes = Arc::new(Mutex::new(Vec::new()));
        let stop = Arc::new(AtomicBool::new(false));
        let (f, s) = (freezes.clone(), stop.clone());
        let thread = std::thread::Builder::new()
            .name("stall-watch".into())
            .spawn(move || {
                crate::realtime::raise_current_thread();
                let mut last = epoch.elapsed_s();
                while !s.load(Ordering::Relaxed) {
                    std::thread::sleep(TICK);
                    let now = epoch.elapsed_s();
                    if now - last > TICK.as_secs_f64() + FREEZE_MIN_S {
                        f.lock().unwrap_or_else(|e| e.into_inner()).push((last, now));
                    }
                    last = now;
                }
            })
            .ok();
        Self { freezes, stop, thread }
    }

    /// Total freeze overlapping `[from_s, to_s]` [s].
    pub fn frozen_s(&self, from_s: f64, to_s: f64) -> f64 {
        let f = self.freezes.lock().unwrap_or_else(|e| e.into_inner());
        f.iter()
            .map(|&(a, b)| (b.min(to_s) - a.max(from_s)).max(0.0))
            .sum::<f64>()
            + 0.0
    }
}

impl Drop for StallWatch {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn overlap_is_clipped_to_the_interval() {
        let w = StallWatch::start(Stopwatch::start());
        w.freezes.lock().unwrap().extend([(1.0, 1.05), (2.0, 2.02)]);
        assert!((w.frozen_s(0.0, 3.0) - 0.07).abs() < 1e-9);
        assert!((w.frozen_s(1.04, 2.01) - 0.02).abs() < 1e-9);
        assert_eq!(w.frozen_s(1.1, 1.9), 0.0);
    }
}
