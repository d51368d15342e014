//! The closed loop's re-solve against its frame budget (issue 14: p99 under
//! 10 ms): re-plans of the rest of each paper rig transit from the states a
//! misaligned release (0.03, -0.02 rad) leads to, every 0.1 s of the
//! transit, warm-started from the nominal plan, on a 25-interval grid.
//! Prints p50, p99 and max of the solve times; `cargo bench --bench replan`.

use std::time::Instant;

use tetherlab::dynamics::{Model, ModelParams};
use tetherlab::plan::{plan, replan, PlanRequest};
use tetherlab::profile::Direction;
use tetherlab::reproduce::PAPER_TF_ORBITS;
use tetherlab::simulate::{simulate, SimOptions};

const INTERVALS: usize = 25;

fn main() {
    let model = Model::new(&ModelParams::preset("rig-paper").expect("preset"));
    let mut times_ms = Vec::new();
    let mut failed = 0;
    let mut per_iteration_ms = Vec::new();
    for direction in [Direction::Descent, Direction::Ascent] {
        for tf in PAPER_TF_ORBITS {
            let tf_s = tf * model.orbit_period_s();
            let req = PlanRequest::new(direction, tf_s);
            let nominal = plan(&model, &req).expect("plan");
            let profile = nominal.profile();
            let traj = simulate(
                &model,
                &profile,
                &SimOptions {
                    samples: (tf_s * 100.0) as usize + 1,
                    initial: [0.03, -0.02, 0.0, 0.0],
                    ..SimOptions::default()
                },
            )
            .expect("simulate");
            for s in traj.samples.iter().take(traj.tf_index).step_by(10).skip(1) {
                let left = tf_s - s.t_s;
                if left < 0.2 {
                    continue;
                }
                let x0 = s.state();
                let rest = PlanRequest {
                    tf_s: left,
                    ..req.clone()
                };
                let t = Instant::now();
                let r = replan(&model, &rest, x0, INTERVALS, Some((&profile, s.t_s)));
                let ms = t.elapsed().as_secs_f64() * 1e3;
                times_ms.push(ms);
                match r {
                    Ok(p) => per_iteration_ms.push(ms / (p.iterations + 1) as f64),
                    Err(_) => failed += 1,
                }
            }
        }
    }
    times_ms.sort_by(f64::total_cmp);
    per_iteration_ms.sort_by(f64::total_cmp);
    let per_it = per_iteration_ms[per_iteration_ms.len() / 2];
    let q = |p: f64| times_ms[((times_ms.len() - 1) as f64 * p).round() as usize];
    println!(
        "replan ({INTERVALS} intervals, warm start): {} solves, p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms (budget 10 ms); {failed} failed; one SQP iteration (linearisation, QP, line search) p50 {per_it:.2} ms",
        times_ms.len(),
        q(0.5),
        q(0.99),
        q(1.0)
    );
}
