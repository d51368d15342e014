//! The closed loop's re-solve against its frame budget (issue 14: p99 under
//! 10 ms on this machine). The re-solves are the closed loop's own
//! ([`Controller`] with its defaults: one SQP iteration warm-started from
//! the plan in force, both angles hard, the reel's limits and the tension
//! margin as path constraints), on the paper's six rig transits run on a
//! mismatched rig (friction x2, inclination +0.5 deg, masses +10 %,
//! release angles 0.04 and -0.04 rad, 2 mrad camera noise, 30 ms latency).
//! Prints p50, p99 and max of the solve times and, beside them, those of a
//! converged re-solve (`plan::replan`) from the same states; exits non-zero
//! if the p99 is over budget. `cargo bench --bench replan`.

use std::time::Instant;

use rand::SeedableRng;
use tetherlab::campaign::{request, Case};
use tetherlab::check::Limits;
use tetherlab::closed_loop::{run_closed_loop, Camera, Controller, Deadline, LinkFaults, LoopConfig};
use tetherlab::dynamics::{Model, ModelParams, RigParams};
use tetherlab::plan::{plan, replan, Solve};

const BUDGET_MS: f64 = 10.0;

fn main() {
    let nominal = RigParams::default();
    let model = Model::new(&ModelParams::Rig(nominal.clone()));
    let limits = Limits::from_params(&ModelParams::Rig(nominal.clone()), None);
    let mut truth = nominal.clone();
    truth.damping_ratio *= 2.0;
    truth.phi_deg += 0.5;
    truth.m1_kg *= 1.1;
    truth.m2_kg *= 1.1;
    let truth = Model::new(&ModelParams::Rig(truth));
    let camera = Camera {
        fps: 60.0,
        noise_rad: 2e-3,
        latency_s: 0.03,
    };
    let (mut rti_ms, mut full_ms, mut failed, mut full_failed) = (Vec::new(), Vec::new(), 0, 0);
    let mut total_ms = Vec::new();
    for case in Case::paper() {
        let req = request(&model, &case);
        let nominal_plan = plan(&model, &req).expect("plan").profile();
        for seed in 0..3u64 {
            let cfg = LoopConfig {
                deadline: Deadline::Record,
                ..LoopConfig::default()
            };
            let mut ctl = Controller::new(&model, &req, limits, cfg, nominal_plan.clone());
            let mut rng = rand::rngs::Xoshiro256PlusPlus::seed_from_u64(seed);
            let faults = LinkFaults { loss_probability: 0.0 };
            run_closed_loop(&truth, [0.04, -0.04, 0.0, 0.0], &mut ctl, &camera, &faults, &mut rng).expect("run");
            for r in ctl.records() {
                if r.solve_ms > 0.0 {
                    rti_ms.push(r.solve_ms);
                    total_ms.push(r.total_ms);
                } else {
                    failed += 1;
                }
                if seed > 0 || !r.x0[0].is_finite() {
                    continue;
                }
                // The converged re-solve from the same state, for comparison.
                let rest = tetherlab::plan::PlanRequest {
                    tf_s: req.tf_s - r.cut_s,
                    ..ctl.request().clone()
                };
                let (cut, piece) = ctl.executed().piece_at(r.cut_s);
                let t = Instant::now();
                match replan(
                    &model,
                    &rest,
                    (r.x0, cfg.intervals),
                    Some((piece, r.cut_s - cut)),
                    Solve::Converged,
                ) {
                    Ok(_) => full_ms.push(t.elapsed().as_secs_f64() * 1e3),
                    Err(_) => full_failed += 1,
                }
            }
        }
    }
    let stats = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        let q = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
        (q(0.5), q(0.99), q(1.0), v.len())
    };
    let (p50, p99, max, n) = stats(&mut rti_ms);
    let (f50, f99, fmax, fnum) = stats(&mut full_ms);
    let (t50, t99, tmax, _) = stats(&mut total_ms);
    println!(
        "closed-loop re-solve (one SQP iteration, {} intervals): {n} solves, p50 {p50:.2} ms, p99 {p99:.2} ms, max {max:.2} ms (budget p99 {BUDGET_MS} ms); {failed} without a solve",
        LoopConfig::default().intervals
    );
    println!(
        "the whole re-plan (prediction to the cut, re-solve, limit and tension check; no link here): p50 {t50:.2} ms, p99 {t99:.2} ms, max {tmax:.2} ms (its lead {:.0} ms)",
        LoopConfig::default().cut_lead_s * 1e3
    );
    println!(
        "converged re-solve from the same states, beside it: {fnum} solves, p50 {f50:.2} ms, p99 {f99:.2} ms, max {fmax:.2} ms; {full_failed} failed; ratio of p99s {:.1}",
        f99 / p99
    );
    if p99 > BUDGET_MS {
        eprintln!("over budget: p99 {p99:.2} ms > {BUDGET_MS} ms");
        std::process::exit(1);
    }
}
