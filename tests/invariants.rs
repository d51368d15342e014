//! Invariants of the equations of motion (physics.md section 4.1):
//! the Jacobi integral with L1 fixed, the energy balance with the climber
//! moving, and the structure of the mass matrix.

mod common;

use nalgebra::Vector3;
use proptest::prelude::*;
use tetherlab::dynamics::{Model, State};
use tetherlab::profile::{ConstantSpeed, Profile, SampledProfile};
use tetherlab::simulate::{simulate, SimOptions, Tolerances, Trajectory};

fn state_at(traj: &Trajectory, k: usize) -> State {
    let s = &traj.samples[k];
    State {
        q: Vector3::new(s.angles[0], s.angles[1], s.profile.l1_m),
        qd: Vector3::new(s.angles[2], s.angles[3], s.profile.l1dot_mps),
    }
}

#[test]
fn jacobi_integral_is_conserved_with_l1_fixed_and_no_friction() {
    for (name, model) in common::undamped_models() {
        let (l, e) = (model.l_m, model.e_m);
        for l1 in [e, 0.5 * l, l - e] {
            let hold = ConstantSpeed {
                l1_start_m: l1,
                l1_end_m: l1,
                duration_s: 3.0 * model.orbit_period_s(),
                ramp_mps2: None,
            };
            let opts = SimOptions {
                tol: Tolerances {
                    rtol: 1e-12,
                    atol: 1e-14,
                },
                samples: 301,
                initial: [0.3, -0.2, 0.0, 0.5 * model.orbit_rate_radps],
                ..SimOptions::default()
            };
            let traj = simulate(&model, &hold, &opts).expect("integrates");
            // h relative to the hanging equilibrium, so the drift is measured against the libration energy.
            let rest = model.potential(&Vector3::new(0.0, 0.0, l1));
            let h0 = model.jacobi(&state_at(&traj, 0)) - rest;
            assert!(h0 > 0.0);
            let drift = (0..traj.samples.len())
                .map(|k| ((model.jacobi(&state_at(&traj, k)) - rest - h0) / h0).abs())
                .fold(0.0_f64, f64::max);
            assert!(drift < 1e-9, "{name}, L1 = {l1}: relative drift {drift:e}");
        }
    }
}

/// Along any solution `dh/dt = -T L1dot - c qd^T M qd`; integrate the right
/// side by Simpson's rule and compare with the change of h.
fn check_energy_balance(name: &str, model: &Model, profile: &dyn Profile) {
    let opts = SimOptions {
        tol: Tolerances {
            rtol: 1e-12,
            atol: 1e-14,
        },
        samples: 4001,
        ..SimOptions::default()
    };
    let traj = simulate(model, profile, &opts).expect("integrates");
    let n = traj.tf_index + 1;
    let power: Vec<f64> = (0..n)
        .map(|k| {
            let s = state_at(&traj, k);
            let m = model.mass_matrix(&s.q);
            -traj.samples[k].t_n * s.qd[2] - model.c_per_s * s.qd.dot(&(m * s.qd))
        })
        .collect();
    let h: Vec<f64> = (0..n).map(|k| model.jacobi(&state_at(&traj, k))).collect();
    let dt = traj.samples[1].t_s - traj.samples[0].t_s;
    let work_scale = power.iter().map(|p| p.abs()).sum::<f64>() * dt;
    let mut worst = 0.0_f64;
    let mut work = 0.0;
    for k in (2..n).step_by(2) {
        work += dt / 3.0 * (power[k - 2] + 4.0 * power[k - 1] + power[k]);
        worst = worst.max(((h[k] - h[0]) - work).abs() / work_scale);
    }
    assert!(
        worst < 1e-8,
        "{name}: energy balance off by {worst:e} of the work scale"
    );
}

#[test]
fn energy_balance_holds_with_the_climber_moving() {
    let orbit = common::orbit();
    let rig = common::rig(12.0, 0.0197);
    assert!(rig.c_per_s > 0.08);
    for (name, model) in [("orbit", &orbit), ("rig with friction", &rig)] {
        let (l, e, period) = (model.l_m, model.e_m, model.orbit_period_s());
        let constant = ConstantSpeed {
            l1_start_m: e,
            l1_end_m: l - e,
            duration_s: 0.8 * period,
            ramp_mps2: None,
        };
        check_energy_balance(&format!("{name}, constant descent"), model, &constant);
        // A smooth rest-to-rest ascent through the sampled-profile path.
        let tf = 1.0 * period;
        let t: Vec<f64> = (0..=40).map(|i| tf * f64::from(i) / 40.0).collect();
        let l1: Vec<f64> = t
            .iter()
            .map(|&t| {
                let s = t / tf;
                (l - e) - (l - 2.0 * e) * (3.0 * s * s - 2.0 * s * s * s)
            })
            .collect();
        let smooth = SampledProfile::from_knots(t, l1, None, None);
        check_energy_balance(&format!("{name}, spline ascent"), model, &smooth);
    }
}

#[test]
fn jacobi_drops_when_friction_acts() {
    // With L1 fixed and c > 0, dh/dt = -c qd^T M qd < 0: h decreases monotonically.
    let model = common::rig(12.0, 0.0197);
    let hold = ConstantSpeed {
        l1_start_m: 0.2,
        l1_end_m: 0.2,
        duration_s: 12.0,
        ramp_mps2: None,
    };
    let opts = SimOptions {
        samples: 241,
        initial: [0.2, -0.1, 0.0, 0.0],
        ..SimOptions::default()
    };
    let traj = simulate(&model, &hold, &opts).expect("integrates");
    let h: Vec<f64> = (0..traj.samples.len())
        .map(|k| model.jacobi(&state_at(&traj, k)))
        .collect();
    assert!(h.windows(2).all(|w| w[1] <= w[0] + 1e-15), "h must not increase");
    assert!(h[h.len() - 1] < h[0]);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]

    #[test]
    fn mass_matrix_is_symmetric_positive_definite(
        th1 in -1.5f64..1.5,
        th2 in -1.5f64..1.5,
        frac in 0.001f64..0.999,
        rig in any::<bool>(),
    ) {
        let model = if rig { common::rig(12.0, 0.0197) } else { common::orbit() };
        let m = model.mass_matrix(&Vector3::new(th1, th2, frac * model.l_m));
        let scale = m.amax();
        prop_assert!((m - m.transpose()).amax() <= 1e-14 * scale);
        let eig = m.symmetric_eigen().eigenvalues;
        // Positive definite: every eigenvalue > 0. The angular block's determinant
        // has the closed form m2 L1^2 L2^2 (m1 + m2 sin^2(th1 - th2)).
        prop_assert!(eig.iter().all(|&v| v > 0.0), "eigenvalues {eig:?}");
        let (l1, l2) = (frac * model.l_m, (1.0 - frac) * model.l_m);
        let det = m[(0, 0)] * m[(1, 1)] - m[(0, 1)] * m[(1, 0)];
        let want = model.m2_kg * l1 * l1 * l2 * l2 * (model.m1_kg + model.m2_kg * (th1 - th2).sin().powi(2));
        prop_assert!((det - want).abs() <= 1e-9 * want);
    }
}
