//! Adaptive integration of the prescribed-L1 angle dynamics over one
//! smooth piece of a profile, with dense output on a uniform grid.
//!
//! The integrator is our DOP853 ([`crate::ode`]) in SI time, with the
//! reference's tolerances: `atol` rad on the angles and `atol * n` rad/s on
//! the rates (n: the orbit rate), `rtol` on both.

use nalgebra::{Matrix4, SVector, Vector3};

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

/// Dense samples of one segment with the derivative of each sample with
/// respect to the start: `sens[k][(i, j)] = d angles_i(t_k) / d start_j`.
#[derive(Debug, Clone)]
pub struct SensitiveSegment {
    /// Angles and rates at the sample times (as [`Segment::angles`]).
    pub angles: Vec<Angles>,
    /// Their derivatives with respect to the start angles and rates [1 for
    /// like quantities, s for an angle per start rate, 1/s for a rate per start angle].
    pub sens: Vec<Matrix4<f64>>,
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
    let fail = |reason: String| IntegrationError { t0_s, t1_s, reason };
    let t_out = uniform_times(t0_s, t1_s, samples);
    let tolerance = Tolerance {
        rtol: tol.rtol,
        atol: SVector::<f64, 4>::from(angle_atol(model, tol)),
        max_steps: 1_000_000,
    };
    let rhs = |t: f64, y: &SVector<f64, 4>| {
        let p = law(t);
        let thdd = model
            .prescribed(&angle_state(y.as_slice(), &p), p.l1ddot_mps2)
            .thdd_radps2;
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

/// As [`integrate_segment`], with the variational equations
/// `dS/dt = A(t) S`, `S(t0) = I` (A: the exact Jacobian of the angle
/// dynamics, [`Model::prescribed_jacobian`]) integrated alongside: one
/// integration instead of one per start component for a finite difference.
/// The step control sees the angles only, at the tolerances they have in
/// [`integrate_segment`] (the error norm is an RMS: the sixteen uncontrolled
/// components would dilute it by sqrt(5), which the tolerances undo).
pub fn integrate_with_sensitivity(
    model: &Model,
    law: impl Fn(f64) -> ProfilePoint,
    (t0_s, t1_s): (f64, f64),
    start: Angles,
    samples: usize,
    tol: Tolerances,
) -> Result<SensitiveSegment, IntegrationError> {
    let fail = |reason: String| IntegrationError { t0_s, t1_s, reason };
    let t_out = uniform_times(t0_s, t1_s, samples);
    // The error norm is the RMS over the components: the 16 uncontrolled
    // ones (infinite atol) would dilute the angles' by sqrt(20 / 4).
    let dilution = (SENS_DIM as f64 / 4.0).sqrt();
    let mut atol = SVector::<f64, SENS_DIM>::repeat(f64::INFINITY);
    for (i, a) in angle_atol(model, tol).iter().enumerate() {
        atol[i] = a / dilution;
    }
    let tolerance = Tolerance {
        rtol: tol.rtol / dilution,
        atol,
        max_steps: 1_000_000,
    };
    let rhs = |t: f64, y: &SVector<f64, SENS_DIM>| variational_rhs(model, &law(t), y);
    let mut y0 = SVector::<f64, SENS_DIM>::zeros();
    y0.fixed_rows_mut::<4>(0).copy_from_slice(&start);
    for j in 0..4 {
        y0[4 + 5 * j] = 1.0;
    }
    let (ys, _) = solve_dense(rhs, t0_s, y0, &t_out, &tolerance).map_err(|e| fail(e.to_string()))?;
    Ok(SensitiveSegment {
        angles: ys.iter().map(|y| [y[0], y[1], y[2], y[3]]).collect(),
        sens: ys
            .iter()
            .map(|y| Matrix4::from_column_slice(&y.as_slice()[4..]))
            .collect(),
    })
}

/// The angles and the 4 x 4 sensitivity, stored by columns after them.
const SENS_DIM: usize = 20;

/// The absolute tolerances on `[th1, th2, th1dot, th2dot]`: `atol` rad on
/// the angles, `atol * n` rad/s on the rates (n: the orbit rate).
fn angle_atol(model: &Model, tol: Tolerances) -> [f64; 4] {
    let n = model.orbit_rate_radps;
    [tol.atol, tol.atol, tol.atol * n, tol.atol * n]
}

/// The model's state from the angles and rates `y[0..4]` and the climber's `p`.
fn angle_state(y: &[f64], p: &ProfilePoint) -> State {
    State {
        q: Vector3::new(y[0], y[1], p.l1_m),
        qd: Vector3::new(y[2], y[3], p.l1dot_mps),
    }
}

/// `samples >= 2` uniform instants from t0 to t1, both included (t1 exactly).
fn uniform_times(t0_s: f64, t1_s: f64, samples: usize) -> Vec<f64> {
    let samples = samples.max(2);
    (0..samples)
        .map(|k| {
            if k + 1 == samples {
                t1_s
            } else {
                t0_s + (t1_s - t0_s) * k as f64 / (samples - 1) as f64
            }
        })
        .collect()
}

/// `[angles' rates; A S]` for `y = [angles; S by columns]`: `S[(i, j)] = y[4 + 4 j + i]`.
fn variational_rhs(model: &Model, p: &ProfilePoint, y: &SVector<f64, SENS_DIM>) -> SVector<f64, SENS_DIM> {
    let (thdd, jac) = model.prescribed_jacobian(&angle_state(y.as_slice(), p), p.l1ddot_mps2);
    let mut dy = SVector::<f64, SENS_DIM>::zeros();
    dy[0] = y[2];
    dy[1] = y[3];
    dy[2] = thdd[0];
    dy[3] = thdd[1];
    for j in 0..4 {
        let col = |i: usize| y[4 + 4 * j + i];
        dy[4 + 4 * j] = col(2);
        dy[4 + 4 * j + 1] = col(3);
        for r in 0..2 {
            // AccelJacobian's columns: th1, th2, (L1), th1dot, th2dot.
            dy[4 + 4 * j + 2 + r] =
                jac[(r, 0)] * col(0) + jac[(r, 1)] * col(1) + jac[(r, 3)] * col(2) + jac[(r, 4)] * col(3);
        }
    }
    dy
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dynamics::{ModelParams, RigParams};

    #[test]
    fn the_sensitivities_agree_with_finite_differences_of_the_integration() {
        let model = Model::new(&ModelParams::Rig(RigParams::default()));
        let law = |t: f64| ProfilePoint {
            l1_m: 0.15 + 0.01 * t + 0.005 * t * t,
            l1dot_mps: 0.01 + 0.01 * t,
            l1ddot_mps2: 0.01,
        };
        let tol = Tolerances {
            rtol: 1e-11,
            atol: 1e-13,
        };
        let z0 = [0.2, -0.1, 0.05, -0.08];
        let (t0, t1) = (1.0, 3.0);
        let with = integrate_with_sensitivity(&model, law, (t0, t1), z0, 21, tol).expect("integrates");
        let plain = integrate_segment(&model, law, t0, t1, z0, 21, tol).expect("integrates");
        for (a, b) in with.angles.iter().zip(&plain.angles) {
            assert!((0..4).all(|i| (a[i] - b[i]).abs() < 1e-10), "{a:?} vs {b:?}");
        }
        let h = 1e-4;
        for j in 0..4 {
            let shifted = |sign: f64| {
                let mut z = z0;
                z[j] += sign * h;
                integrate_segment(&model, law, t0, t1, z, 21, tol)
                    .expect("integrates")
                    .angles
            };
            let (p, m) = (shifted(1.0), shifted(-1.0));
            for k in [5, 20] {
                for i in 0..4 {
                    let fd = (p[k][i] - m[k][i]) / (2.0 * h);
                    let exact = with.sens[k][(i, j)];
                    assert!(
                        (fd - exact).abs() < 1e-6 * (1.0 + fd.abs()),
                        "d y{i}(t{k}) / d z{j}: {exact} vs {fd}"
                    );
                }
            }
        }
    }
}
