//! The paper's qualitative findings for constant-speed transits on the orbit
//! (section 4.3 of Kojima et al. 2011), and the impulse rule at the stop.

mod common;

use tetherlab::profile::{ConstantSpeed, Direction};
use tetherlab::simulate::{simulate, SimOptions, Trajectory};

fn constant(direction: Direction, tf_orbits: f64) -> (tetherlab::dynamics::Model, Trajectory) {
    let model = common::orbit();
    let (a, b) = direction.endpoints_m(model.l_m, model.e_m);
    let p = ConstantSpeed {
        l1_start_m: a,
        l1_end_m: b,
        duration_s: tf_orbits * model.orbit_period_s(),
        ramp_mps2: None,
    };
    let traj = simulate(
        &model,
        &p,
        &SimOptions {
            samples: 1201,
            ..SimOptions::default()
        },
    )
    .expect("integrates");
    (model, traj)
}

#[test]
fn constant_speed_ascent_peaks_theta1_near_0_29_orbits() {
    let (model, traj) = constant(Direction::Ascent, 0.6);
    let t: Vec<f64> = traj.samples.iter().map(|s| s.t_s / model.orbit_period_s()).collect();
    let th1: Vec<f64> = traj.samples.iter().map(|s| s.angles[0]).collect();
    let first = common::maxima(&t, &th1).first().copied().expect("theta1 has a maximum");
    assert!(
        (first.0 - 0.29).abs() < 0.01,
        "first maximum of theta1 at {} orbits",
        first.0
    );
    assert!(first.1 > 0.05, "a real libration, not noise: {}", first.1);
}

#[test]
fn constant_speed_descent_keeps_theta1_non_positive() {
    for tf in [0.6, 0.8, 1.0] {
        let (_, traj) = constant(Direction::Descent, tf);
        let max = traj
            .samples
            .iter()
            .map(|s| s.angles[0])
            .fold(f64::NEG_INFINITY, f64::max);
        let min = traj.samples.iter().map(|s| s.angles[0]).fold(f64::INFINITY, f64::min);
        assert!(max <= 1e-12, "tf = {tf}: theta1 reaches {max}");
        assert!(
            min < -0.05,
            "tf = {tf}: the climber must actually swing forward, min {min}"
        );
    }
}

#[test]
fn stop_step_obeys_the_impulse_rule_and_start_step_is_zero() {
    let (model, traj) = constant(Direction::Descent, 0.8);
    // At t = 0, th1 = th2 = 0, so M[0:2,2] = 0 and the start step leaves the rates at 0.
    assert_eq!(traj.samples[0].angles[2..], [0.0, 0.0]);
    let (b, a) = (traj.before_stop, traj.after_stop);
    assert_eq!(a.qd[2], 0.0);
    let m = model.mass_matrix(&b.q);
    let dl = a.qd[2] - b.qd[2];
    for row in 0..2 {
        let lhs = m[(row, 0)] * (a.qd[0] - b.qd[0]) + m[(row, 1)] * (a.qd[1] - b.qd[1]);
        let rhs = -m[(row, 2)] * dl;
        assert!(
            (lhs - rhs).abs() <= 1e-12 * rhs.abs().max(1e-30),
            "row {row}: {lhs} vs {rhs}"
        );
    }
    assert!((a.qd[1] - b.qd[1]).abs() > 1e-6, "the stop changes th2dot noticeably");
}
