//! Issue 14 section 2, the re-solve: re-planning the rest of a transit from
//! a state part-way through it (`tetherlab::plan::replan`).
//! - From the plan's own state it returns the plan (Bellman's principle).
//! - From the state a misaligned clamp leads to, the spliced profile meets
//!   the hard terminal conditions again, checked by the adaptive simulator
//!   (an independent integration), where the open-loop plan misses them.

use tetherlab::dynamics::{Model, ModelParams};
use tetherlab::plan::{plan, replan, PlanRequest, Solve, Spliced};
use tetherlab::profile::{Direction, Profile};
use tetherlab::simulate::{simulate, SimOptions};

fn rig() -> Model {
    Model::new(&ModelParams::preset("rig-paper").expect("preset"))
}

#[test]
fn from_the_plans_own_state_the_replan_is_the_rest_of_the_plan() {
    let model = rig();
    let tf = 0.6 * std::f64::consts::TAU / model.orbit_rate_radps;
    let req = PlanRequest::new(Direction::Descent, tf);
    let nominal = plan(&model, &req).expect("plan");
    let profile = nominal.profile();
    let times = nominal.grid.node_times_s();
    let k = times.len() / 3;
    let t0 = times[k];
    let x0: [f64; 6] = nominal.nodes[k].into();
    let rest = PlanRequest {
        tf_s: tf - t0,
        ..req.clone()
    };
    let re = replan(&model, &rest, (x0, 25), Some((&profile, t0)), Solve::Converged).expect("replan");
    let rp = re.profile();
    let worst = (0..=200)
        .map(|i| {
            let s = rest.tf_s * f64::from(i) / 200.0;
            (rp.at(s).l1_m - profile.at(t0 + s).l1_m).abs()
        })
        .fold(0.0, f64::max);
    assert!(worst < 0.5e-3, "the re-plan leaves the plan by {:.3} mm", worst * 1e3);
    eprintln!(
        "re-plan from the plan's own state at {t0:.2} s: within {:.3} mm of the plan, {} SQP iterations, {:.1} ms",
        worst * 1e3,
        re.iterations,
        re.wall_s * 1e3
    );
}

#[test]
fn a_replan_from_a_misaligned_release_meets_the_terminal_conditions_again() {
    let model = rig();
    let tf = 0.6 * std::f64::consts::TAU / model.orbit_rate_radps;
    let req = PlanRequest::new(Direction::Descent, tf);
    let nominal = plan(&model, &req).expect("plan");
    let profile = nominal.profile();
    let opts = SimOptions {
        samples: 1001,
        initial: [0.03, -0.02, 0.0, 0.0],
        ..SimOptions::default()
    };
    // Open loop: the plan made for a release at rest at zero.
    let open = simulate(&model, &profile, &opts).expect("simulate");
    let end = |t: &tetherlab::simulate::Trajectory| t.samples[t.tf_index].angles;
    let open_end = end(&open);
    // Closed loop, once: at 30 % of the transit, re-plan from the state reached.
    let i = 300;
    let s = open.samples[i];
    let t0 = s.t_s;
    let x0 = s.state();
    let rest = PlanRequest {
        tf_s: tf - t0,
        ..req.clone()
    };
    let re = replan(&model, &rest, (x0, 25), Some((&profile, t0)), Solve::Converged).expect("replan");
    let after = re.profile();
    let spliced = Spliced {
        before: &profile,
        after: &after,
        t0_s: t0,
    };
    let closed = simulate(&model, &spliced, &opts).expect("simulate");
    let closed_end = end(&closed);
    // Descent, paper terminal: th1 and th1dot are the hard conditions.
    let w = model.orbit_rate_radps;
    let miss = |a: [f64; 4]| a[0].abs().max(a[2].abs() / w);
    assert!(
        miss(closed_end) < 0.1 * miss(open_end) && miss(closed_end) < 1e-3,
        "th1, th1dot/w at tf: open loop {:?}, closed loop {:?}",
        [open_end[0], open_end[2] / w],
        [closed_end[0], closed_end[2] / w]
    );
    eprintln!(
        "misaligned release (0.03, -0.02 rad): th1(tf) open loop {:+.2} mrad, re-planned once at {t0:.2} s {:+.3} mrad ({:.1} ms)",
        open_end[0] * 1e3,
        closed_end[0] * 1e3,
        re.wall_s * 1e3
    );
}
