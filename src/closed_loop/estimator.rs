//! The live estimate the closed loop re-plans from: angles and their rates
//! from the camera's filtered angle stream.
//!
//! **Rates.** The camera gives angles only. Each rate is the slope of a
//! quadratic least-squares fit to the last `window_s` of samples, evaluated
//! at the newest one (a causal Savitzky-Golay differentiator). A quadratic is
//! exact for the libration over a window much shorter than its period (the
//! paper rig's tether swings at about 2.3 rad/s, a period near 2.8 s; the
//! default window is 0.2 s), so the fit adds no lag at the newest sample; its
//! error is the next Taylor term, about `omega^2 W^2 / 11` of the peak rate
//! at the window's end (2 % at 0.2 s). Its noise is large: the slope of a quadratic at the
//! end of its window has a standard deviation of about
//! `sigma * sqrt(192 / N) / W` for camera noise `sigma` and `N` frames over
//! `W` (40 mrad/s at 2 mrad, 60 fps, 0.2 s; 41 measured in
//! `tests/closed_loop.rs`). So it is only the first guess of the observer
//! ([`super::fit_window`]), which fits the model to the whole window
//! instead (2.6 mrad/s measured in the same test), and the estimate before
//! that window has filled.
//!
//! **Lag.** The estimate is for the newest frame's exposure time, which is
//! the camera's latency behind now. The controller does not treat it as
//! now: it propagates it on the model, under the profile being executed, to
//! the clock at which the re-plan will take over ([`super::Controller`]).

use std::collections::VecDeque;

use nalgebra::{Matrix3, Vector3};

/// An estimate of the angles at one instant.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Estimate {
    /// Exposure time of the newest frame used [s from the transit start].
    pub t_s: f64,
    /// `[th1, th2, th1dot, th2dot]` [rad, rad/s].
    pub angles: [f64; 4],
}

/// The angle stream's recent past.
#[derive(Debug, Clone)]
pub struct RateEstimator {
    window_s: f64,
    diff_s: f64,
    samples: VecDeque<(f64, [f64; 2])>,
}

impl RateEstimator {
    /// Keeps the last `window_s` seconds; the differentiator fits the last `diff_s` of them.
    pub fn new(window_s: f64, diff_s: f64) -> Self {
        Self {
            window_s,
            diff_s: diff_s.min(window_s),
            samples: VecDeque::new(),
        }
    }

    /// Adds a frame's `[th1, th2]` [rad] at its exposure time `t_s` (in order).
    pub fn push(&mut self, t_s: f64, theta_rad: [f64; 2]) {
        self.samples.push_back((t_s, theta_rad));
        while self.samples.front().is_some_and(|s| s.0 < t_s - self.window_s) {
            self.samples.pop_front();
        }
    }

    /// The frames kept, oldest first.
    pub fn frames(&self) -> Vec<(f64, [f64; 2])> {
        self.samples.iter().copied().collect()
    }

    /// The differentiator's estimate at the newest frame, once the last
    /// `diff_s` hold at least 5 frames over half of it.
    pub fn estimate(&self) -> Option<Estimate> {
        let &(t_last, _) = self.samples.back()?;
        let recent: Vec<_> = self
            .samples
            .iter()
            .copied()
            .filter(|s| s.0 >= t_last - self.diff_s)
            .collect();
        if recent.len() < 5 || t_last - recent[0].0 < 0.5 * self.diff_s {
            return None;
        }
        Some(Estimate {
            t_s: t_last,
            angles: quadratic(&recent, t_last)?,
        })
    }
}

/// `[th1, th2, th1dot, th2dot]` at `t_ref` from a quadratic least-squares fit to `frames`.
pub(super) fn quadratic(frames: &[(f64, [f64; 2])], t_ref: f64) -> Option<[f64; 4]> {
    let scale = (frames.last()?.0 - frames.first()?.0).max(1e-6);
    let mut ata = Matrix3::zeros();
    let mut atb = [Vector3::zeros(), Vector3::zeros()];
    for &(t, th) in frames {
        let tau = (t - t_ref) / scale;
        let row = Vector3::new(1.0, tau, tau * tau);
        ata += row * row.transpose();
        for (b, &y) in atb.iter_mut().zip(&th) {
            *b += row * y;
        }
    }
    let inv = ata.try_inverse()?;
    let [c1, c2] = atb.map(|b| inv * b);
    Some([c1[0], c2[0], c1[1] / scale, c2[1] / scale])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_quadratic_is_fitted_exactly_and_a_sine_nearly() {
        let mut e = RateEstimator::new(0.2, 0.2);
        for k in 0..=30 {
            let t = k as f64 / 60.0;
            e.push(t, [0.1 + 0.2 * t - 0.3 * t * t, (2.3 * t).sin() * 0.05]);
        }
        let est = e.estimate().expect("enough samples");
        let t = 0.5;
        assert!((est.t_s - t).abs() < 1e-12);
        assert!((est.angles[0] - (0.1 + 0.2 * t - 0.3 * t * t)).abs() < 1e-12);
        assert!((est.angles[2] - (0.2 - 0.6 * t)).abs() < 1e-10);
        // The rig's libration (2.3 rad/s) over 0.2 s: the cubic term's error,
        // about omega^2 W^2 / 11 = 1.9 % of the peak rate.
        let want = 0.05 * 2.3 * (2.3 * t).cos();
        assert!(
            (est.angles[3] - want).abs() < 0.03 * 0.05 * 2.3,
            "{} vs {want}",
            est.angles[3]
        );
    }

    #[test]
    fn too_few_samples_give_no_estimate() {
        let mut e = RateEstimator::new(0.2, 0.2);
        for k in 0..3 {
            e.push(f64::from(k) / 60.0, [0.0; 2]);
        }
        assert!(e.estimate().is_none());
    }
}
