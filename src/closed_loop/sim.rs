//! A closed-loop transit on a model of the rig, for the campaign: the true
//! rig (a [`Model`] with its own parameters and release angles) moves under
//! the executed profile, a camera samples it with noise and latency, the
//! [`Controller`] re-plans from what it sees on its own (nominal) model, and
//! a faulty link loses some replacements. On virtual time: the result
//! depends on the seed only.

use std::collections::VecDeque;

use rand::RngExt;

use super::{Controller, RateEstimator};
use crate::dynamics::Model;
use crate::profile::Profile;
use crate::simulate::{integrate_segment, start_step, Angles, IntegrationError, Tolerances};

/// The simulated camera.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Camera {
    /// Frame rate [1/s].
    pub fps: f64,
    /// Standard deviation of each measured angle [rad].
    pub noise_rad: f64,
    /// From a frame's exposure to its angles reaching the loop [s].
    pub latency_s: f64,
}

/// The link's faults, as the closed loop meets them.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct LinkFaults {
    /// Chance that a replacement does not take (lost, or refused as too late).
    pub loss_probability: f64,
}

/// Runs the transit of `ctl`'s plan on `truth` from the release state
/// `release` `[th1, th2, th1dot, th2dot]`, re-planning as `ctl` decides.
pub fn run_closed_loop(
    truth: &Model,
    release: Angles,
    ctl: &mut Controller<'_>,
    camera: &Camera,
    faults: &LinkFaults,
    rng: &mut impl RngExt,
) -> Result<(), IntegrationError> {
    let tf = ctl.executed().duration_s();
    let dt = 1.0 / camera.fps;
    let mut estimator = RateEstimator::new(ctl.cfg.observer_window_s, ctl.cfg.diff_window_s);
    let mut angles = start_step(truth, ctl.executed(), release);
    let mut in_flight: VecDeque<(f64, f64, [f64; 2])> = VecDeque::new();
    let mut t = 0.0;
    for k in 1.. {
        let tk = f64::from(k) * dt;
        if tk > tf {
            break;
        }
        let executed = ctl.executed();
        let seg = integrate_segment(truth, |t| executed.at(t), t, tk, angles, 2, Tolerances::default())?;
        angles = seg.angles[seg.angles.len() - 1];
        t = tk;
        let noisy = [
            angles[0] + camera.noise_rad * gaussian(rng),
            angles[1] + camera.noise_rad * gaussian(rng),
        ];
        in_flight.push_back((tk + camera.latency_s, tk, noisy));
        while in_flight.front().is_some_and(|f| f.0 <= tk + 1e-12) {
            let (_, exposed, th) = in_flight.pop_front().expect("checked");
            estimator.push(exposed, th);
        }
        if ctl.due(tk) {
            if let Some(est) = ctl.estimate(&estimator) {
                let taken = rng.random::<f64>() >= faults.loss_probability;
                ctl.replan(tk, est, |_, _| taken);
            }
        }
    }
    Ok(())
}

/// A standard normal draw (Box-Muller).
fn gaussian(rng: &mut impl RngExt) -> f64 {
    let u1: f64 = rng.random::<f64>().max(f64::MIN_POSITIVE);
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}
