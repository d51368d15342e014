//! The optimal-transit planner: convergence of every case and variant from
//! both guesses, hard constraints, agreement with the adaptive simulator,
//! the gradient, grid convergence, the paper's main claim, bad requests.

mod common;

use nalgebra::DVector;
use tetherlab::dynamics::Model;
use tetherlab::plan::{cost_and_gradient, guess_controls, plan, Guess, PlanError, PlanRequest, Terminal};
use tetherlab::profile::Direction;
use tetherlab::reproduce::{run_case, Metrics, PAPER_TF_ORBITS};
use tetherlab::simulate::{simulate, SimOptions, Tolerances};

fn models() -> [(&'static str, Model); 2] {
    [("orbit", common::orbit()), ("rig", common::rig(12.0, 0.0197))]
}

#[test]
fn every_case_and_variant_converges_from_both_guesses_and_meets_its_constraints() {
    for (name, model) in models() {
        let n = model.orbit_rate_radps;
        for direction in [Direction::Descent, Direction::Ascent] {
            for tf in PAPER_TF_ORBITS {
                for terminal in [Terminal::Paper, Terminal::Penalty, Terminal::All] {
                    for guess in [Guess::Cubic, Guess::Constant] {
                        let tag = format!("{name} {direction:?} tf {tf} {terminal:?} from {guess:?}");
                        let req = PlanRequest {
                            terminal,
                            guess,
                            ..PlanRequest::new(direction, tf * model.orbit_period_s())
                        };
                        let p = plan(&model, &req).unwrap_or_else(|e| panic!("{tag}: {e}"));
                        let x = p.nodes[p.nodes.len() - 1];
                        let (_, target) = direction.endpoints_m(model.l_m, model.e_m);
                        assert!(
                            (x[4] - target).abs() < 1e-8 * model.l_m.max(1.0),
                            "{tag}: L1(tf) = {}",
                            x[4]
                        );
                        assert!(x[5].abs() < 1e-8, "{tag}: L1dot(tf) = {}", x[5]);
                        let hard = match (terminal, direction) {
                            (Terminal::Penalty, _) => [false; 4],
                            (Terminal::All, _) => [true; 4],
                            (Terminal::Paper, Direction::Descent) => [true, false, true, false],
                            (Terminal::Paper, Direction::Ascent) => [false, true, false, true],
                        };
                        for i in 0..4 {
                            if hard[i] {
                                assert!(x[i].abs() < 1e-8, "{tag}: hard terminal {i} = {:e}", x[i]);
                            }
                        }
                        assert!(p.kkt_residual < 1e-5, "{tag}: KKT residual {:e}", p.kkt_residual);
                        assert!(
                            p.refinements.len() >= 2,
                            "{tag}: the grid must be refined at least once"
                        );
                        let rates_scaled = [x[0], x[1], x[2] / n, x[3] / n];
                        assert!(rates_scaled.iter().all(|v| v.is_finite()));
                    }
                }
            }
        }
    }
}

#[test]
fn resimulated_profile_reproduces_the_planner_terminal_state() {
    for (name, model) in models() {
        for direction in [Direction::Descent, Direction::Ascent] {
            for tf in PAPER_TF_ORBITS {
                let p = plan(&model, &PlanRequest::new(direction, tf * model.orbit_period_s())).expect("converges");
                let opts = SimOptions {
                    tol: Tolerances {
                        rtol: 1e-11,
                        atol: 1e-13,
                    },
                    samples: 201,
                    ..SimOptions::default()
                };
                let traj = simulate(&model, &p.profile(), &opts).expect("integrates");
                let x = p.nodes[p.nodes.len() - 1];
                let s = traj.before_stop;
                let n = model.orbit_rate_radps;
                for (i, (planned, simulated)) in [
                    (x[0], s.q[0]),
                    (x[1], s.q[1]),
                    (x[2] / n, s.qd[0] / n),
                    (x[3] / n, s.qd[1] / n),
                ]
                .iter()
                .enumerate()
                {
                    assert!(
                        (planned - simulated).abs() < 1e-6,
                        "{name} {direction:?} {tf}: component {i}: {planned} vs {simulated}"
                    );
                }
            }
        }
    }
}

#[test]
fn gradient_matches_finite_differences() {
    for (name, model) in models() {
        for terminal in [Terminal::Paper, Terminal::Penalty] {
            let req = PlanRequest {
                terminal,
                ..PlanRequest::new(Direction::Descent, 0.8 * model.orbit_period_s())
            };
            let n = 25;
            // A generic point: the cubic guess plus a smooth perturbation.
            let base = guess_controls(&model, &req, n);
            let scale = base.amax();
            let u = DVector::from_iterator(
                n + 1,
                base.iter()
                    .enumerate()
                    .map(|(k, v)| v + 0.05 * scale * (std::f64::consts::TAU * k as f64 / n as f64).sin()),
            );
            let (_, grad) = cost_and_gradient(&model, &req, n, &u);
            for k in [0, 3, 12, 20, 25] {
                let h = 1e-5 * scale;
                let mut up = u.clone();
                let mut um = u.clone();
                up[k] += h;
                um[k] -= h;
                let fd =
                    (cost_and_gradient(&model, &req, n, &up).0 - cost_and_gradient(&model, &req, n, &um).0) / (2.0 * h);
                let tol = 1e-6 * grad.amax();
                assert!(
                    (grad[k] - fd).abs() < tol,
                    "{name} {terminal:?} dJ/du[{k}]: {} vs finite difference {fd}",
                    grad[k]
                );
            }
        }
    }
}

#[test]
fn doubling_the_final_grid_changes_j_by_less_than_0_1_percent() {
    for (name, model) in models() {
        for direction in [Direction::Descent, Direction::Ascent] {
            let req = PlanRequest::new(direction, 0.6 * model.orbit_period_s());
            let p = plan(&model, &req).expect("converges");
            let finer = PlanRequest {
                initial_intervals: 2 * p.grid.intervals,
                max_intervals: 2 * p.grid.intervals,
                refine_tol: f64::INFINITY,
                ..req
            };
            let q = plan(&model, &finer).expect("converges");
            assert_eq!(q.grid.intervals, 2 * p.grid.intervals);
            let change = ((q.j - p.j) / p.j).abs();
            assert!(change < 1e-3, "{name} {direction:?}: J {} -> {} ({change:e})", p.j, q.j);
        }
    }
}

#[test]
fn optimal_profiles_leave_less_residual_libration_than_constant_speed() {
    for (name, model) in models() {
        for direction in [Direction::Descent, Direction::Ascent] {
            for tf in PAPER_TF_ORBITS {
                let case = run_case(&model, direction, tf).expect("plans");
                let (c, o) = (Metrics::of(&case.constant), Metrics::of(&case.optimal));
                assert!(
                    o.residual_theta1_rad < c.residual_theta1_rad && o.residual_theta2_rad < c.residual_theta2_rad,
                    "{name} {direction:?} tf {tf}: optimal {o:?} vs constant {c:?}"
                );
            }
        }
    }
}

#[test]
fn tension_bound_is_met_and_an_impossible_one_is_reported() {
    let rig = common::rig(12.0, 0.0197);
    let req = PlanRequest {
        min_tension_n: Some(0.1),
        ..PlanRequest::new(Direction::Descent, 0.6 * rig.orbit_period_s())
    };
    let p = plan(&rig, &req).expect("a 0.1 N floor is feasible");
    assert!(p.tension_violation_n < 1e-9);
    let traj = simulate(
        &rig,
        &p.profile(),
        &SimOptions {
            samples: 2001,
            ..SimOptions::default()
        },
    )
    .expect("integrates");
    let t_min = traj.samples.iter().map(|s| s.t_n).fold(f64::INFINITY, f64::min);
    assert!(t_min > 0.1 - 2e-3, "between the nodes T dips at most slightly: {t_min}");
    let unconstrained =
        plan(&rig, &PlanRequest::new(Direction::Descent, 0.6 * rig.orbit_period_s())).expect("converges");
    assert!(p.j >= unconstrained.j, "a constraint cannot lower J");

    let impossible = PlanRequest {
        min_tension_n: Some(0.2),
        ..req
    };
    assert!(matches!(plan(&rig, &impossible), Err(PlanError::InfeasibleTension)));
}

#[test]
fn bad_requests_are_rejected_with_reasons() {
    let model = common::orbit();
    let ok = PlanRequest::new(Direction::Descent, 0.6 * model.orbit_period_s());
    let err = |req: &PlanRequest, m: &Model| match plan(m, req) {
        Err(PlanError::Invalid(msg)) => msg,
        other => panic!("expected an invalid-request error, got {other:?}"),
    };
    assert!(err(
        &PlanRequest {
            tf_s: 0.0,
            ..ok.clone()
        },
        &model
    )
    .contains("tf"));
    assert!(err(
        &PlanRequest {
            tf_s: -1.0,
            ..ok.clone()
        },
        &model
    )
    .contains("tf"));
    assert!(err(
        &PlanRequest {
            weights: [25.0, -1.0, 2.5e6, 2.5e6],
            ..ok.clone()
        },
        &model
    )
    .contains("w2"));
    let mut wide = model.clone();
    wide.e_m = 0.5 * wide.l_m;
    assert!(err(&ok, &wide).contains("e must"));
}

#[test]
fn rig_cost_uses_the_orbit_equivalent_scaling_of_physics_md_section_7() {
    let (kt, kl) = tetherlab::plan::orbit_equivalent_scales(&common::rig(12.0, 0.0197));
    assert!((kt - 889.34).abs() < 0.01, "kt = {kt}");
    assert!((kl - 2.5e5).abs() < 1e-6, "kl = {kl}");
    let control = kl * kl / kt.powi(3);
    assert!((control - 88.853).abs() < 1e-3, "control factor {control}");
    // Equivalently J = 88.853 x (rig-SI J with w1 = w2 = 0.28136, w3 = w4 = 0.035574).
    assert!((25.0 / control - 0.28136).abs() < 1e-5);
    assert!((2.5e6 / (kt * kt) / control - 0.035574).abs() < 1e-6);
    assert_eq!(tetherlab::plan::orbit_equivalent_scales(&common::orbit()), (1.0, 1.0));
}
