//! What a transit leaves behind: the free libration after tf, predicted on
//! the linearised model at L1(tf) (physics.md section 4.2). The closed loop
//! accepts a re-plan only if the libration it predicts is no larger than
//! the plan in force's, from the same predicted state at the cut.

use nalgebra::Vector2;

use crate::dynamics::{Model, State};
use crate::profile::{Profile, ProfilePoint};
use crate::simulate::{simulate_continuation, Angles, IntegrationError, SimOptions};

/// The largest |th1| and |th2| the free libration from `state` can reach
/// at fixed `l1_m` [rad]: each mode's amplitude (its energy) times its
/// shape, summed over the two modes (their frequencies are incommensurate,
/// so the peaks meet). Damping only lowers it. `None` if a mode is unstable.
pub fn libration_amplitude_rad(model: &Model, l1_m: f64, state: Angles) -> Option<[f64; 2]> {
    let m = model.linear_mass(l1_m);
    let th = Vector2::new(state[0], state[1]);
    let thd = Vector2::new(state[2], state[3]);
    let mut amp = [0.0; 2];
    for mode in model.linear_modes(l1_m)? {
        // Mass-normalised shape: q = phi^T M th, and the modes are M-orthogonal.
        let phi = mode.shape / (mode.shape.transpose() * m * mode.shape)[0].sqrt();
        let q = (phi.transpose() * m * th)[0];
        let qd = (phi.transpose() * m * thd)[0];
        let a = q.hypot(qd / mode.w_radps);
        amp[0] += phi[0].abs() * a;
        amp[1] += phi[1].abs() * a;
    }
    Some(amp)
}

/// The libration `profile` leaves at its end when it starts at `start`
/// `[th1, th2, th1dot, th2dot]` already under way (the rest of a transit
/// from a cut): integrated on `model` to tf, the stop step applied
/// ([`simulate_continuation`]), then [`libration_amplitude_rad`] [rad].
pub fn predicted_residual_rad(
    model: &Model,
    profile: &dyn Profile,
    start: Angles,
) -> Result<[f64; 2], IntegrationError> {
    let opts = SimOptions {
        samples: 2,
        ..SimOptions::default()
    };
    let traj = simulate_continuation(model, profile, &opts, start)?;
    Ok(left_at_rest_rad(model, &traj.after_stop))
}

/// [`libration_amplitude_rad`] of a state at rest after the stop step;
/// infinite if a mode is unstable there [rad].
pub fn left_at_rest_rad(model: &Model, s: &State) -> [f64; 2] {
    let state = [s.q[0], s.q[1], s.qd[0], s.qd[1]];
    libration_amplitude_rad(model, s.q[2], state).unwrap_or([f64::INFINITY; 2])
}

/// `inner` from `t0_s` on, with its own t = 0 there: the plan in force as
/// the rest of the transit from a cut.
#[derive(Debug)]
pub struct RestOf<'a> {
    /// The whole profile.
    pub inner: &'a dyn Profile,
    /// Where the rest starts [s].
    pub t0_s: f64,
}

impl Profile for RestOf<'_> {
    fn duration_s(&self) -> f64 {
        self.inner.duration_s() - self.t0_s
    }

    fn at(&self, t_s: f64) -> ProfilePoint {
        self.inner.at((self.t0_s + t_s).min(self.inner.duration_s()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dynamics::{ModelParams, RigParams};

    /// A pure mode oscillates at its amplitude; the prediction from any
    /// phase of it is the same (its energy is conserved), and a state of
    /// rest predicts nothing.
    #[test]
    fn a_single_mode_keeps_its_amplitude_whatever_its_phase() {
        let model = Model::new(&ModelParams::Rig(RigParams::default()));
        let l1 = 0.3 * model.l_m;
        let modes = model.linear_modes(l1).expect("stable");
        for mode in modes {
            let a0 = 0.01;
            for phase in [0.0, 0.7, 1.9, 3.0] {
                let th = mode.shape * a0 * f64::cos(phase);
                let thd = -mode.shape * a0 * mode.w_radps * f64::sin(phase);
                let amp = libration_amplitude_rad(&model, l1, [th[0], th[1], thd[0], thd[1]]).expect("stable");
                for (j, got) in amp.iter().enumerate() {
                    let want = (mode.shape[j] * a0).abs();
                    assert!((got - want).abs() < 1e-9 + 1e-6 * want, "{j}: {got} vs {want}");
                }
            }
        }
        assert_eq!(libration_amplitude_rad(&model, l1, [0.0; 4]), Some([0.0, 0.0]));
    }

    /// Against an independent computation: the nonlinear model integrated
    /// at fixed L1 without drag over 40 s (about 15 periods of the slow
    /// mode) from a small two-mode state reaches, in each angle, close to
    /// the predicted bound and never beyond it.
    #[test]
    fn the_bound_is_what_a_long_free_libration_reaches() {
        let params = RigParams {
            damping_ratio: 0.0,
            ..RigParams::default()
        };
        let model = Model::new(&ModelParams::Rig(params));
        let l1 = 0.4 * model.l_m;
        let still = crate::profile::SampledProfile::from_knots(vec![0.0, 40.0], vec![l1, l1], None, None);
        let start = [2e-3, -1e-3, 0.0, 3e-3];
        let bound = libration_amplitude_rad(&model, l1, start).expect("stable");
        let traj = simulate_continuation(
            &model,
            &still,
            &SimOptions {
                samples: 40_001,
                ..SimOptions::default()
            },
            start,
        )
        .expect("integrates");
        for (j, bound) in bound.iter().enumerate() {
            let reached = traj.samples.iter().map(|s| s.angles[j].abs()).fold(0.0, f64::max);
            assert!(reached <= bound * 1.01, "th{j}: {reached} over the bound {bound}");
            assert!(reached >= bound * 0.9, "th{j}: {reached} far under the bound {bound}");
        }
    }
}
