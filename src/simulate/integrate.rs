//! Adaptive integration of the prescribed-L1 angle dynamics over one
//! smooth piece of a profile, with dense output on a uniform grid.
//!
//! The integrator is our DOP853 ([`crate::ode`]) in SI time, with the
//! reference's tolerances: `atol` rad on the angles and `atol * n` rad/s on
//! the rates (n: the orbit rate), `rtol` on both.

use nalgebra::{SVector, Vector3};

use crate::dynamics::{Model, State};
use crate::ode::{solve_dense, Tolerance};
use crate::profile::ProfilePoint;

/// Integration failed (step size underflow, step limit, stiffness).
#[derive(Debug, thiserror::Error)]
#[error("integration from t = {t0_s} s to {t1_s} s failed: {reason}")]
pub struct IntegrationError {
    /// Segment start [s].
    pub t0_s: f64,
    /// Segment end [s].
    pub t1_s: f64,
    /// The integrator's reason.
    pub reason: String,
}

/// Angles and rates `[th1, th2, th1dot, th2dot]` [rad, rad/s] at one time.
pub type Angles = [f64; 4];

/// Dense samples of one segment and the integrator's effort.
#[derive(Debug, Clone)]
pub struct Segment {
    /// Sample times [s], uniform from t0 to t1 inclusive.
    pub t_s: Vec<f64>,
    /// Angles and rates at those times.
    pub angles: Vec<Angles>,
    /// Right-hand-side evaluations used.
    pub evaluations: u32,
}

/// Tolerances of the error control.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tolerances {
    /// Relative tolerance.
    pub rtol: f64,
    /// Absolute tolerance on angles [rad] (and on rates, in units of the orbit rate).
    pub atol: f64,
}

impl Default for Tolerances {
    fn default() -> Self {
        Self {
            rtol: 1e-10,
            atol: 1e-12,
        }
    }
}

/// Integrates from `t0_s` to `t1_s` with the climber following `law(t)`,
/// sampling `samples >= 2` uniform instants including both ends.
pub fn integrate_segment(
    model: &Model,
    law: impl Fn(f64) -> ProfilePoint,
    t0_s: f64,
    t1_s: f64,
    start: Angles,
    samples: usize,
    tol: Tolerances,
) -> Result<Segment, IntegrationError> {
    let n = model.orbit_rate_radps;
    let samples = samples.max(2);
    let fail = |reason: String| IntegrationError { t0_s, t1_s, reason };
    let t_out: Vec<f64> = (0..samples)
        .map(|k| {
            if k + 1 == samples {
                t1_s
            } else {
                t0_s + (t1_s - t0_s) * k as f64 / (samples - 1) as f64
            }
        })
        .collect();
    let tolerance = Tolerance {
        rtol: tol.rtol,
        atol: SVector::<f64, 4>::new(tol.atol, tol.atol, tol.atol * n, tol.atol * n),
        max_steps: 1_000_000,
    };
    let rhs = |t: f64, y: &SVector<f64, 4>| {
        let p = law(t);
        let s = State {
            q: Vector3::new(y[0], y[1], p.l1_m),
            qd: Vector3::new(y[2], y[3], p.l1dot_mps),
        };
        let thdd = model.prescribed(&s, p.l1ddot_mps2).thdd_radps2;
        SVector::<f64, 4>::new(y[2], y[3], thdd[0], thdd[1])
    };
    let (ys, stats) =
        solve_dense(rhs, t0_s, SVector::<f64, 4>::from(start), &t_out, &tolerance).map_err(|e| fail(e.to_string()))?;
    Ok(Segment {
        t_s: t_out,
        angles: ys.iter().map(|y| [y[0], y[1], y[2], y[3]]).collect(),
        evaluations: stats.evaluations,
    })
}
