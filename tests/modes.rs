//! Small librations (physics.md 4.2), damping (section 6) and the table
//! inclination (section 5): closed forms against the table of physics.md,
//! and periods and decay rates measured from simulation against the closed forms.

mod common;

use tetherlab::dynamics::linear::{inclination_coriolis_matched_rad, inclination_eq47_rad};
use tetherlab::dynamics::{Model, ModelParams, OrbitParams, RigParams};
use tetherlab::profile::ConstantSpeed;
use tetherlab::simulate::{simulate, SimOptions, Tolerances, Trajectory};

const AMPLITUDE_RAD: f64 = 1e-4;

/// Free libration at fixed L1 from `initial`, `periods` periods of `w`, 400 samples a period.
fn free(model: &Model, l1_m: f64, initial: [f64; 4], w_radps: f64, periods: f64) -> Trajectory {
    let duration_s = periods * std::f64::consts::TAU / w_radps;
    let hold = ConstantSpeed {
        l1_start_m: l1_m,
        l1_end_m: l1_m,
        duration_s,
        ramp_mps2: None,
    };
    let opts = SimOptions {
        tol: Tolerances {
            rtol: 1e-12,
            atol: 1e-16,
        },
        samples: (400.0 * periods) as usize + 1,
        initial,
        ..SimOptions::default()
    };
    simulate(model, &hold, &opts).expect("integrates")
}

/// Mean period of the angle `which` from its upward zero crossings.
fn measured_period(traj: &Trajectory, which: usize) -> f64 {
    let t: Vec<f64> = traj.samples.iter().map(|s| s.t_s).collect();
    let x: Vec<f64> = traj.samples.iter().map(|s| s.angles[which]).collect();
    let xd: Vec<f64> = traj.samples.iter().map(|s| s.angles[which + 2]).collect();
    let c = common::upward_crossings(&t, &x, &xd);
    assert!(c.len() >= 5, "only {} crossings", c.len());
    (c[c.len() - 1] - c[0]) / (c.len() - 1) as f64
}

/// The largest component of a mode shape, so crossings are clean.
fn dominant(shape: &nalgebra::Vector2<f64>) -> usize {
    if shape[0].abs() >= shape[1].abs() {
        0
    } else {
        1
    }
}

#[test]
fn closed_form_frequencies_match_the_physics_table() {
    // (model, L1 / L or pendulum length, expected w / orbit rate), from physics.md 4.2.
    let orbit = common::orbit();
    let rig12 = common::rig(12.0, 0.0);
    let rig47 = Model::new(&ModelParams::Rig(RigParams {
        phi_deg: inclination_eq47_rad(&RigParams::default()).to_degrees(),
        damping_ratio: 0.0,
        ..RigParams::default()
    }));
    let pendulum = [
        (&orbit, 1.0, 1.7588),
        (&orbit, 0.1, 1.7347),
        (&rig12, 1.0, 1.7110),
        (&rig12, 0.1, 5.4464),
        (&rig47, 1.0, 1.7321),
        (&rig47, 0.1, 5.5137),
    ];
    for (m, frac, want) in pendulum {
        let got = m.pendulum_frequency(frac * m.l_m) / m.orbit_rate_radps;
        assert!((got - want).abs() < 6e-5, "pendulum {frac} L: {got} vs {want}");
    }
    let two_mass = [
        (
            &orbit,
            [(0.1, 1.7585, 6.0990), (0.5, 1.7561, 4.2764), (0.9, 1.7576, 8.0221)],
        ),
        (
            &rig12,
            [(0.1, 1.7586, 8.5775), (0.5, 1.8590, 5.0007), (0.9, 1.7535, 9.0606)],
        ),
        (
            &rig47,
            [(0.1, 1.7801, 8.6672), (0.5, 1.8818, 5.0501), (0.9, 1.7751, 9.1450)],
        ),
    ];
    for (m, rows) in two_mass {
        for (frac, slow, fast) in rows {
            let modes = m.linear_modes(frac * m.l_m).expect("stable");
            let (s, f) = (
                modes[0].w_radps / m.orbit_rate_radps,
                modes[1].w_radps / m.orbit_rate_radps,
            );
            assert!(
                (s - slow).abs() < 6e-5 && (f - fast).abs() < 6e-5,
                "L1 = {frac} L: {s} / {f} vs {slow} / {fast}"
            );
        }
    }
}

#[test]
fn simulated_two_mass_periods_match_the_linearised_modes() {
    for (name, model) in common::undamped_models() {
        for frac in [0.1, 0.5, 0.9] {
            let l1 = frac * model.l_m;
            for mode in model.linear_modes(l1).expect("stable") {
                let sh = mode.shape * AMPLITUDE_RAD;
                let traj = free(&model, l1, [sh[0], sh[1], 0.0, 0.0], mode.w_radps, 12.0);
                let period = measured_period(&traj, dominant(&mode.shape));
                let want = std::f64::consts::TAU / mode.w_radps;
                let rel = (period / want - 1.0).abs();
                assert!(
                    rel < 1e-4,
                    "{name}, L1 = {frac} L, w = {}: period {period} vs {want} ({rel:e})",
                    mode.w_radps
                );
            }
        }
    }
}

#[test]
fn simulated_single_pendulum_limit_matches_the_pendulum_formula() {
    // With a vanishing subsatellite mass the climber is a pendulum of length L1 (physics.md 4.2).
    let orbit = Model::new(&ModelParams::Orbit(OrbitParams {
        m2_kg: 1e-6,
        ..OrbitParams::default()
    }));
    let rig = Model::new(&ModelParams::Rig(RigParams {
        m2_kg: 1e-10,
        damping_ratio: 0.0,
        ..RigParams::default()
    }));
    for (name, model) in [("orbit", orbit), ("rig", rig)] {
        for frac in [0.1, 0.5, 0.9] {
            let l1 = frac * model.l_m;
            let w = model.pendulum_frequency(l1);
            let slow = model.linear_modes(l1).expect("stable");
            assert!(
                slow.iter().any(|m| (m.w_radps / w - 1.0).abs() < 1e-6),
                "{name}: modes {slow:?} vs pendulum {w}"
            );
            let traj = free(&model, l1, [AMPLITUDE_RAD, AMPLITUDE_RAD, 0.0, 0.0], w, 12.0);
            let rel = (measured_period(&traj, 0) * w / std::f64::consts::TAU - 1.0).abs();
            assert!(
                rel < 1e-4,
                "{name}, pendulum L1 = {frac} L: relative period error {rel:e}"
            );
        }
    }
}

#[test]
fn friction_decays_every_mode_as_exp_minus_c_t_over_2() {
    let model = common::rig(12.0, 0.0197);
    assert!((model.c_per_s - 0.0889).abs() < 5e-5, "c = {}", model.c_per_s);
    for frac in [0.1, 0.5, 0.9] {
        let l1 = frac * model.l_m;
        for mode in model.linear_modes(l1).expect("stable") {
            let sh = mode.shape * AMPLITUDE_RAD;
            let periods = 8.0 * mode.w_radps / model.linear_modes(l1).expect("stable")[0].w_radps;
            let traj = free(&model, l1, [sh[0], sh[1], 0.0, 0.0], mode.w_radps, periods.min(60.0));
            let which = dominant(&mode.shape);
            let t: Vec<f64> = traj.samples.iter().map(|s| s.t_s).collect();
            let x: Vec<f64> = traj
                .samples
                .iter()
                .map(|s| s.angles[which] * mode.shape[which].signum())
                .collect();
            let peaks = common::maxima(&t, &x);
            assert!(peaks.len() >= 6, "only {} peaks", peaks.len());
            let (t0, a0) = peaks[0];
            for &(tk, ak) in &peaks[1..] {
                let want = (-model.c_per_s * (tk - t0) / 2.0).exp();
                let got = ak / a0;
                assert!(
                    (got / want - 1.0).abs() < 0.01,
                    "L1 = {frac} L, w = {}: envelope {got} vs {want} at {tk} s",
                    mode.w_radps
                );
            }
            let last = peaks[peaks.len() - 1];
            assert!(
                last.1 / a0 < 0.5,
                "the test must span a real decay, got {}",
                last.1 / a0
            );
        }
    }
}

#[test]
fn eq47_inclination_of_the_paper_rig_is_12_19_deg() {
    let p = RigParams::default();
    let phi = inclination_eq47_rad(&p).to_degrees();
    assert!((phi - 12.19).abs() <= 0.01, "phi = {phi}");
    assert!((inclination_eq47_rad(&p).sin() - 0.211114).abs() < 1e-6);
    assert!((inclination_coriolis_matched_rad(&p).to_degrees() - 11.8600).abs() < 1e-4);
    // At that inclination the rig's length-L pendulum librates at sqrt(3) omega, as the orbit's linear gravity gradient.
    let m = Model::new(&ModelParams::Rig(RigParams {
        phi_deg: phi,
        damping_ratio: 0.0,
        ..p
    }));
    assert!((m.pendulum_frequency(m.l_m) / m.orbit_rate_radps - 3f64.sqrt()).abs() < 1e-9);
}
