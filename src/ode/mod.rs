//! DOP853: the explicit Runge-Kutta 8(5,3) pair of Dormand & Prince with
//! Hairer's error control and 7th-order dense output, for small fixed-size
//! systems (`nalgebra::SVector`).
//!
//! Why our own: the maintained crate we tried first (`ode_solvers` 0.6.2)
//! evaluates the 12th stage at the wrong time (so `y' = cos t` fails as
//! "stiff") and returns wrong dense output at the last step. This is a
//! direct port of SciPy's `solve_ivp(method="DOP853")` step control, with
//! its coefficient table generated from SciPy (`scripts/gen_dop853_tableau.py`),
//! so our results and the SciPy reference of `tests/data/` share one method.

pub mod tableau;

use nalgebra::SVector;
use tableau::{A, B, C, D, E3, E5, INTERPOLATOR_POWER, N_STAGES, N_STAGES_EXTENDED};

/// Integration could not reach the end.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum OdeError {
    /// The step size fell below the resolution of `t`.
    #[error("step size too small at t = {t}")]
    StepTooSmall {
        /// Where.
        t: f64,
    },
    /// The step budget ran out.
    #[error("more than {steps} steps needed (stopped at t = {t})")]
    TooManySteps {
        /// Where.
        t: f64,
        /// The budget.
        steps: u32,
    },
    /// The right-hand side returned NaN or infinity.
    #[error("the right-hand side is not finite at t = {t}")]
    NonFinite {
        /// Where.
        t: f64,
    },
}

/// Effort spent by one integration.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Stats {
    /// Right-hand-side evaluations.
    pub evaluations: u32,
    /// Accepted steps.
    pub accepted: u32,
    /// Rejected steps.
    pub rejected: u32,
}

/// Error control: a step is accepted when the RMS of
/// `err_i / (atol_i + rtol max(|y_i|, |y_new_i|))` is below 1.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tolerance<const N: usize> {
    /// Relative tolerance.
    pub rtol: f64,
    /// Absolute tolerance, per component.
    pub atol: SVector<f64, N>,
    /// Step budget.
    pub max_steps: u32,
}

const SAFETY: f64 = 0.9;
const MIN_FACTOR: f64 = 0.2;
const MAX_FACTOR: f64 = 10.0;
const ERROR_EXPONENT: f64 = -1.0 / 8.0;

type Stages<const N: usize> = [SVector<f64, N>; N_STAGES_EXTENDED];

/// Integrates `y' = f(t, y)` from `(t0, y0)` to the last of `t_out` and
/// returns y at every `t_out` (ascending, all >= t0). Values inside a step
/// come from the dense output; the end point is the step's own solution.
pub fn solve_dense<const N: usize>(
    mut f: impl FnMut(f64, &SVector<f64, N>) -> SVector<f64, N>,
    t0: f64,
    y0: SVector<f64, N>,
    t_out: &[f64],
    tol: &Tolerance<N>,
) -> Result<(Vec<SVector<f64, N>>, Stats), OdeError> {
    let mut stats = Stats::default();
    let mut out = Vec::with_capacity(t_out.len());
    let Some(&t_end) = t_out.last() else {
        return Ok((out, stats));
    };
    let mut next = 0;
    while next < t_out.len() && t_out[next] <= t0 {
        out.push(y0);
        next += 1;
    }
    let mut eval = |t: f64, y: &SVector<f64, N>| {
        stats.evaluations += 1;
        f(t, y)
    };
    let (mut t, mut y) = (t0, y0);
    let mut fy = eval(t, &y);
    let mut h_abs = initial_step(&mut eval, t, &y, &fy, t_end - t0, tol);
    let mut k: Stages<N> = [SVector::zeros(); N_STAGES_EXTENDED];
    while t < t_end {
        if stats.accepted + stats.rejected >= tol.max_steps {
            return Err(OdeError::TooManySteps {
                t,
                steps: tol.max_steps,
            });
        }
        let min_step = 10.0 * (next_up(t) - t);
        let mut rejected_once = false;
        let (t_new, y_new, f_new, h) = loop {
            if h_abs < min_step {
                return Err(OdeError::StepTooSmall { t });
            }
            let t_new = (t + h_abs).min(t_end);
            let h = t_new - t;
            let (y_new, f_new) = rk_step(&mut eval, t, &y, &fy, h, &mut k);
            if !(y_new.iter().all(|v| v.is_finite()) && f_new.iter().all(|v| v.is_finite())) {
                return Err(OdeError::NonFinite { t });
            }
            let err = error_norm(&k, h, &y, &y_new, tol);
            if err < 1.0 {
                let mut factor = if err == 0.0 {
                    MAX_FACTOR
                } else {
                    MAX_FACTOR.min(SAFETY * err.powf(ERROR_EXPONENT))
                };
                if rejected_once {
                    factor = factor.min(1.0);
                }
                h_abs = h * factor;
                stats.accepted += 1;
                break (t_new, y_new, f_new, h);
            }
            h_abs = h * MIN_FACTOR.max(SAFETY * err.powf(ERROR_EXPONENT));
            rejected_once = true;
            stats.rejected += 1;
        };
        if next < t_out.len() && t_out[next] < t_new {
            let dense = dense_polynomials(&mut eval, t, &y, &y_new, &fy, &f_new, h, &mut k);
            while next < t_out.len() && t_out[next] < t_new {
                let x = (t_out[next] - t) / h;
                out.push(eval_dense(&dense, &y, x));
                next += 1;
            }
        }
        while next < t_out.len() && t_out[next] == t_new {
            out.push(y_new);
            next += 1;
        }
        (t, y, fy) = (t_new, y_new, f_new);
    }
    Ok((out, stats))
}

/// One step of the 12-stage method; fills `k[0..=12]` (k[12] = f(t+h, y_new)).
fn rk_step<const N: usize>(
    f: &mut impl FnMut(f64, &SVector<f64, N>) -> SVector<f64, N>,
    t: f64,
    y: &SVector<f64, N>,
    fy: &SVector<f64, N>,
    h: f64,
    k: &mut Stages<N>,
) -> (SVector<f64, N>, SVector<f64, N>) {
    k[0] = *fy;
    for s in 1..N_STAGES {
        let dy = (0..s).fold(SVector::zeros(), |acc, j| acc + k[j] * A[s][j]) * h;
        k[s] = f(t + C[s] * h, &(y + dy));
    }
    let y_new = y + (0..N_STAGES).fold(SVector::zeros(), |acc, j| acc + k[j] * B[j]) * h;
    let f_new = f(t + h, &y_new);
    k[N_STAGES] = f_new;
    (y_new, f_new)
}

/// Hairer's blended 5th/3rd-order error norm, as SciPy computes it.
fn error_norm<const N: usize>(
    k: &Stages<N>,
    h: f64,
    y: &SVector<f64, N>,
    y_new: &SVector<f64, N>,
    tol: &Tolerance<N>,
) -> f64 {
    let scale = tol.atol + y.abs().sup(&y_new.abs()) * tol.rtol;
    let sum = |e: &[f64; N_STAGES + 1]| (0..=N_STAGES).fold(SVector::<f64, N>::zeros(), |acc, j| acc + k[j] * e[j]);
    let err5 = sum(&E5).component_div(&scale).norm_squared();
    let err3 = sum(&E3).component_div(&scale).norm_squared();
    if err5 == 0.0 && err3 == 0.0 {
        return 0.0;
    }
    h.abs() * err5 / ((err5 + 0.01 * err3) * N as f64).sqrt()
}

/// The interpolation polynomials of the last step (three extra stages).
#[allow(clippy::too_many_arguments)]
fn dense_polynomials<const N: usize>(
    f: &mut impl FnMut(f64, &SVector<f64, N>) -> SVector<f64, N>,
    t_old: f64,
    y_old: &SVector<f64, N>,
    y_new: &SVector<f64, N>,
    f_old: &SVector<f64, N>,
    f_new: &SVector<f64, N>,
    h: f64,
    k: &mut Stages<N>,
) -> [SVector<f64, N>; INTERPOLATOR_POWER] {
    for s in N_STAGES + 1..N_STAGES_EXTENDED {
        let dy = (0..s).fold(SVector::zeros(), |acc, j| acc + k[j] * A[s][j]) * h;
        k[s] = f(t_old + C[s] * h, &(y_old + dy));
    }
    let dy = y_new - y_old;
    let mut poly = [SVector::zeros(); INTERPOLATOR_POWER];
    poly[0] = dy;
    poly[1] = f_old * h - dy;
    poly[2] = dy * 2.0 - (f_new + f_old) * h;
    for (i, row) in D.iter().enumerate() {
        poly[3 + i] = k.iter().zip(row).fold(SVector::zeros(), |acc, (kj, d)| acc + kj * *d) * h;
    }
    poly
}

fn eval_dense<const N: usize>(
    poly: &[SVector<f64, N>; INTERPOLATOR_POWER],
    y_old: &SVector<f64, N>,
    x: f64,
) -> SVector<f64, N> {
    let mut y = SVector::zeros();
    for (i, p) in poly.iter().rev().enumerate() {
        y += p;
        y *= if i % 2 == 0 { x } else { 1.0 - x };
    }
    y + y_old
}

/// Hairer's starting step estimate (SciPy's `select_initial_step`, order 7).
fn initial_step<const N: usize>(
    f: &mut impl FnMut(f64, &SVector<f64, N>) -> SVector<f64, N>,
    t0: f64,
    y0: &SVector<f64, N>,
    f0: &SVector<f64, N>,
    interval: f64,
    tol: &Tolerance<N>,
) -> f64 {
    if interval <= 0.0 {
        return 0.0;
    }
    let scale = tol.atol + y0.abs() * tol.rtol;
    let rms = |v: SVector<f64, N>| v.component_div(&scale).norm() / (N as f64).sqrt();
    let (d0, d1) = (rms(*y0), rms(*f0));
    let h0 = if d0 < 1e-5 || d1 < 1e-5 { 1e-6 } else { 0.01 * d0 / d1 }.min(interval);
    let f1 = f(t0 + h0, &(y0 + f0 * h0));
    let d2 = rms(f1 - f0) / h0;
    let h1 = if d1 <= 1e-15 && d2 <= 1e-15 {
        (h0 * 1e-3).max(1e-6)
    } else {
        (0.01 / d1.max(d2)).powf(1.0 / 8.0)
    };
    (100.0 * h0).min(h1).min(interval)
}

fn next_up(t: f64) -> f64 {
    let next = if t >= 0.0 {
        f64::from_bits(t.to_bits() + 1)
    } else {
        f64::from_bits(t.to_bits() - 1)
    };
    if t == 0.0 {
        f64::from_bits(1)
    } else {
        next
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector2;

    fn tol2(rtol: f64, atol: f64) -> Tolerance<2> {
        Tolerance {
            rtol,
            atol: Vector2::repeat(atol),
            max_steps: 100_000,
        }
    }

    #[test]
    fn time_dependent_rhs_is_integrated_to_tolerance() {
        // y' = cos t, y(0) = 0: y = sin t. (The case ode_solvers 0.6.2 fails.)
        let t_out: Vec<f64> = (0..=100).map(|i| 0.1 * f64::from(i)).collect();
        let (ys, stats) = solve_dense(
            |t, _y: &Vector2<f64>| Vector2::new(t.cos(), 0.0),
            0.0,
            Vector2::zeros(),
            &t_out,
            &tol2(1e-10, 1e-12),
        )
        .expect("integrates");
        for (t, y) in t_out.iter().zip(&ys) {
            assert!((y[0] - t.sin()).abs() < 1e-9, "t = {t}: {} vs {}", y[0], t.sin());
        }
        assert!(stats.accepted < 200, "{stats:?}");
    }

    #[test]
    fn dense_output_and_end_point_of_an_oscillator_are_accurate() {
        // y'' = -y over 10 s: compare dense samples and the end with cos/sin.
        for n in [2usize, 11, 1001] {
            let t_out: Vec<f64> = (0..n).map(|i| 10.0 * i as f64 / (n - 1) as f64).collect();
            let (ys, _) = solve_dense(
                |_, y: &Vector2<f64>| Vector2::new(y[1], -y[0]),
                0.0,
                Vector2::new(1.0, 0.0),
                &t_out,
                &tol2(1e-12, 1e-14),
            )
            .expect("integrates");
            assert_eq!(ys.len(), n);
            for (t, y) in t_out.iter().zip(&ys) {
                assert!(
                    (y[0] - t.cos()).abs() < 1e-10 && (y[1] + t.sin()).abs() < 1e-10,
                    "n = {n}, t = {t}"
                );
            }
        }
    }

    #[test]
    fn error_scales_like_eighth_order() {
        // The global error at rtol 1e-6 vs 1e-9 shrinks by roughly 1e3.
        let err = |rtol: f64| {
            let (ys, _) = solve_dense(
                |_, y: &Vector2<f64>| Vector2::new(y[1], -y[0]),
                0.0,
                Vector2::new(1.0, 0.0),
                &[20.0],
                &tol2(rtol, rtol * 1e-2),
            )
            .expect("integrates");
            (ys[0][0] - 20f64.cos()).abs()
        };
        let (coarse, fine) = (err(1e-6), err(1e-9));
        assert!(fine < coarse / 100.0 && fine < 1e-8, "coarse {coarse:e}, fine {fine:e}");
    }

    #[test]
    fn non_finite_rhs_is_reported() {
        let r = solve_dense(
            |t, _y: &Vector2<f64>| Vector2::new(1.0 / (1.0 - t), 0.0),
            0.0,
            Vector2::zeros(),
            &[2.0],
            &tol2(1e-8, 1e-10),
        );
        assert!(r.is_err());
    }
}
