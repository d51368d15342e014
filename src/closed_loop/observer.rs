//! A moving-horizon fit of the model to the last window of camera angles:
//! the state whose model trajectory, under the profile executed, best
//! explains every frame of the window (least squares, Gauss-Newton).
//!
//! Why not the differentiator alone: the re-plans near the end of a
//! transit have little time left, so their gain on the estimate's error is
//! high, and a rate differentiated from 0.2 s of 2 mrad frames is off by
//! about 40 mrad/s. Fitting the model's four states to 0.5 s of frames (30
//! at 60 fps) averages the noise over the whole window without a lag: the
//! model carries the estimate across it. The error it adds is the model's
//! over the window (friction and inclination off by the mismatch), which
//! the next re-plan sees again. Under small angles the angles are nearly
//! linear in the state, so two Gauss-Newton steps from the differentiator's
//! guess converge, the second with the first's Jacobian. The Jacobian comes
//! from the variational equations integrated with the state
//! ([`integrate_with_sensitivity`]), not from a finite difference per state
//! (the eleven integrations of two such steps were a fifth of a campaign).

use nalgebra::{Matrix4, Vector4};

use super::estimator::quadratic;
use super::Estimate;
use crate::dynamics::Model;
use crate::profile::Profile;
use crate::simulate::{integrate_segment, integrate_with_sensitivity, Angles, Tolerances};

/// Output points per second of each propagation (linear interpolation between).
const OUTPUT_HZ: f64 = 240.0;
const TOL: Tolerances = Tolerances {
    rtol: 1e-8,
    atol: 1e-10,
};

/// Fits `model` under `law` to `frames` `(t_s, [th1, th2])` (in time
/// order, at least 8 over at least 0.2 s): the fitted state at the newest
/// frame, or `None` if a propagation fails.
pub fn fit_window(model: &Model, law: &dyn Profile, frames: &[(f64, [f64; 2])]) -> Option<Estimate> {
    let (t0, t1) = (frames.first()?.0, frames.last()?.0);
    if frames.len() < 8 || t1 - t0 < 0.2 {
        return None;
    }
    let n_out = ((t1 - t0) * OUTPUT_HZ).ceil() as usize + 1;
    let tf = law.duration_s();
    let at = |t: f64| law.at(t.clamp(0.0, tf));
    let run = |z0: &Angles| integrate_segment(model, at, t0, t1, *z0, n_out, TOL).ok();
    // The first guess: the differentiator over the window's first 0.2 s, at its start.
    let head: Vec<_> = frames.iter().copied().take_while(|f| f.0 <= t0 + 0.2).collect();
    let mut z0: Angles = quadratic(&head, t0)?;
    // Two Gauss-Newton steps, the second with the first's Jacobian: the
    // angles are nearly linear in the state over a window.
    let first = integrate_with_sensitivity(model, at, (t0, t1), z0, n_out, TOL).ok()?;
    let step = gauss_newton_step(&first.angles, &first.sens, (t0, t1), frames)?;
    z0 = std::array::from_fn(|k| z0[k] - step[k]);
    let second = run(&z0)?;
    let step = gauss_newton_step(&second.angles, &first.sens, (t0, t1), frames)?;
    z0 = std::array::from_fn(|k| z0[k] - step[k]);
    let fitted = run(&z0)?;
    Some(Estimate {
        t_s: t1,
        angles: fitted.angles[fitted.angles.len() - 1],
    })
}

/// The Gauss-Newton step on the start state from the model's samples
/// `angles` and their sensitivities `sens` to it (the step is subtracted).
fn gauss_newton_step(
    angles: &[Angles],
    sens: &[Matrix4<f64>],
    (t0, t1): (f64, f64),
    frames: &[(f64, [f64; 2])],
) -> Option<Vector4<f64>> {
    let mut jtj = Matrix4::zeros();
    let mut jtr = Vector4::zeros();
    for (k, w, j, measured) in frame_samples(angles.len(), t0, t1, frames) {
        let model_th = angles[k][j] * (1.0 - w) + angles[k + 1][j] * w;
        let row = (sens[k].row(j) * (1.0 - w) + sens[k + 1].row(j) * w).transpose();
        jtj += row * row.transpose();
        jtr += row * (model_th - measured);
    }
    Some(jtj.try_inverse()? * jtr)
}

/// Where each frame's angles fall among `n_out` uniform samples from t0 to
/// t1: `(k, w, angle, measured)`, the model's value being sample k's
/// `(1 - w)` plus sample k + 1's `w` (linear interpolation).
fn frame_samples(
    n_out: usize,
    t0: f64,
    t1: f64,
    frames: &[(f64, [f64; 2])],
) -> impl Iterator<Item = (usize, f64, usize, f64)> + '_ {
    let n = n_out - 1;
    frames.iter().flat_map(move |&(t, th)| {
        let x = (t - t0) / (t1 - t0) * n as f64;
        let k = (x.floor() as usize).min(n.saturating_sub(1));
        let w = x - k as f64;
        [(k, w, 0, th[0]), (k, w, 1, th[1])]
    })
}
