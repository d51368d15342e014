//! Host/MCU clock sync: a least-squares line `mcu = a + b host` through the
//! recent (host time, MCU clock) samples, as Klipper's `clocksync` does. Each
//! sample takes the midpoint of the request's send and receive times; a
//! sample whose round trip is much longer than the best one seen (a
//! retransmission, a busy host) is left out of the fit, even if it came first.

use std::collections::VecDeque;

use crate::clock::ClockFit;

/// Fits MCU ticks against host seconds.
#[derive(Debug, Clone)]
pub struct ClockSync {
    /// `(host midpoint, mcu, round trip)`.
    samples: VecDeque<(f64, f64, f64)>,
    capacity: usize,
    nominal_hz: f64,
    min_rtt_s: f64,
}

impl ClockSync {
    /// Keeps the last `capacity` samples; `nominal_hz` is the MCU's declared rate.
    pub fn new(nominal_hz: f64, capacity: usize) -> Self {
        Self {
            samples: VecDeque::new(),
            capacity: capacity.max(2),
            nominal_hz,
            min_rtt_s: f64::INFINITY,
        }
    }

    /// Adds a sample: request sent at `sent_s`, reply read at `received_s`, MCU clock `mcu`.
    pub fn add(&mut self, sent_s: f64, received_s: f64, mcu: u64) {
        let rtt = received_s - sent_s;
        self.min_rtt_s = self.min_rtt_s.min(rtt);
        if self.samples.len() == self.capacity {
            self.samples.pop_front();
        }
        self.samples.push_back((0.5 * (sent_s + received_s), mcu as f64, rtt));
    }

    /// The fit: the nominal rate through the one sample when only one is usable.
    pub fn fit(&self) -> Option<ClockFit> {
        let limit = 2.0 * self.min_rtt_s + 0.002;
        let good: Vec<(f64, f64)> = self
            .samples
            .iter()
            .filter(|s| s.2 <= limit)
            .map(|s| (s.0, s.1))
            .collect();
        let &(x0, y0) = good.first()?;
        if good.len() < 2 {
            return Some(ClockFit {
                offset_ticks: y0 - self.nominal_hz * x0,
                ticks_per_s: self.nominal_hz,
            });
        }
        let n = good.len() as f64;
        let (mx, my) = good
            .iter()
            .fold((0.0, 0.0), |(a, b), &(x, y)| (a + (x - x0), b + (y - y0)));
        let (mx, my) = (mx / n, my / n);
        let (sxx, sxy) = good.iter().fold((0.0, 0.0), |(a, b), &(x, y)| {
            let (dx, dy) = (x - x0 - mx, y - y0 - my);
            (a + dx * dx, b + dx * dy)
        });
        let b = if sxx > 0.0 { sxy / sxx } else { self.nominal_hz };
        Some(ClockFit {
            offset_ticks: y0 + my - b * (x0 + mx),
            ticks_per_s: b,
        })
    }

    /// Estimated MCU clock at host time `host_s`.
    pub fn mcu_at(&self, host_s: f64) -> Option<f64> {
        self.fit().map(|f| f.mcu_at(host_s))
    }

    /// Estimated host time of MCU clock `mcu`.
    pub fn host_at(&self, mcu: f64) -> Option<f64> {
        self.fit().map(|f| f.host_at(mcu))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recovers_offset_and_drift_from_noisy_samples() {
        // MCU runs 50 ppm fast and started 3.2 s before the host's epoch.
        let (hz, offset) = (1e6 * (1.0 + 50e-6), 3.2e6);
        let mut c = ClockSync::new(1e6, 64);
        for k in 0..64 {
            let t = 0.05 * f64::from(k);
            let rtt = 1e-4 + 1e-5 * f64::from(k % 7);
            c.add(t, t + rtt, (offset + hz * (t + rtt / 2.0)) as u64);
        }
        let f = c.fit().expect("fit");
        assert!((f.ticks_per_s / hz - 1.0).abs() < 1e-6, "rate {}", f.ticks_per_s);
        assert!((f.offset_ticks - offset).abs() < 5.0, "offset {}", f.offset_ticks);
        let t = c.host_at(c.mcu_at(1.234).expect("mcu")).expect("host");
        assert!((t - 1.234).abs() < 1e-9);
    }

    #[test]
    fn a_slow_first_sample_does_not_bend_the_fit() {
        // The first reply was retransmitted (40 ms round trip); the rest are quick.
        let hz = 8e6;
        let mut c = ClockSync::new(1e6, 64);
        c.add(0.0, 0.040, (hz * 0.0395) as u64);
        for k in 1..10 {
            let t = 0.05 + 0.025 * f64::from(k);
            c.add(t, t + 2e-4, (hz * (t + 1e-4)) as u64);
        }
        let b = c.fit().expect("fit").ticks_per_s;
        assert!((b / hz - 1.0).abs() < 1e-4, "rate {b}");
        let err = c.mcu_at(2.0).expect("mcu") - hz * 2.0;
        assert!(err.abs() < 100.0, "{err} ticks off after 2 s");
    }
}
