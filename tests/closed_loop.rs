//! The closed loop on the rig model: its observer against the truth, a
//! transit on a mismatched rig against open loop, and the re-plans that
//! must leave the plan running (late, not delivered).

use rand::SeedableRng;
use tetherlab::campaign::{request, Case};
use tetherlab::check::{check_profile_from, Limits, CHECK_SAMPLES};
use tetherlab::closed_loop::{
    fit_window, run_closed_loop, Camera, Controller, Deadline, Executed, LinkFaults, LoopConfig, RateEstimator,
    ReplanOutcome,
};
use tetherlab::dynamics::{Model, ModelParams, RigParams};
use tetherlab::plan::plan;
use tetherlab::profile::{Profile, SampledProfile};
use tetherlab::simulate::{simulate, SimOptions};

struct Setup {
    nominal: Model,
    limits: Limits,
    req: tetherlab::plan::PlanRequest,
    plan: SampledProfile,
}

fn setup(case: usize) -> Setup {
    let p = ModelParams::Rig(RigParams::default());
    let nominal = Model::new(&p);
    let req = request(&nominal, &Case::paper()[case]);
    let plan = plan(&nominal, &req).expect("plan").profile();
    Setup {
        limits: Limits::from_params(&p, None),
        nominal,
        req,
        plan,
    }
}

fn mismatched() -> Model {
    let mut t = RigParams::default();
    t.damping_ratio *= 2.0;
    t.phi_deg -= 0.5;
    t.m1_kg *= 0.9;
    t.m2_kg *= 1.1;
    Model::new(&ModelParams::Rig(t))
}

/// Largest |th1|, |th2| from tf over 2 orbits on `truth`.
fn residual(truth: &Model, p: &dyn Profile, release: [f64; 4]) -> [f64; 2] {
    let traj = simulate(
        truth,
        p,
        &SimOptions {
            samples: 601,
            observe_s: 2.0 * truth.orbit_period_s(),
            initial: release,
            ..SimOptions::default()
        },
    )
    .expect("simulate");
    let after = &traj.samples[traj.tf_index..];
    [0, 1].map(|j| after.iter().map(|s| s.angles[j].abs()).fold(0.0, f64::max))
}

#[test]
fn the_observer_recovers_the_rates_the_differentiator_misses() {
    let s = setup(0);
    let release = [0.03, -0.03, 0.0, 0.0];
    let fps = 60.0;
    let traj = simulate(
        &s.nominal,
        &s.plan,
        &SimOptions {
            samples: (s.req.tf_s * fps) as usize + 1,
            initial: release,
            ..SimOptions::default()
        },
    )
    .expect("simulate");
    let mut rng = rand::rngs::Xoshiro256PlusPlus::seed_from_u64(7);
    let sigma = 2e-3;
    let mut noise = || {
        use rand::RngExt;
        // Sum of 12 uniforms: a near-Gaussian of unit variance.
        (0..12).map(|_| rng.random::<f64>()).sum::<f64>() - 6.0
    };
    let mut window = RateEstimator::new(0.5, 0.2);
    let (mut err_obs, mut err_diff) = (Vec::new(), Vec::new());
    for (k, smp) in traj.samples.iter().enumerate() {
        window.push(
            smp.t_s,
            [smp.angles[0] + sigma * noise(), smp.angles[1] + sigma * noise()],
        );
        if k % 6 != 0 || smp.t_s < 0.6 {
            continue;
        }
        let obs = fit_window(&s.nominal, &s.plan, &window.frames()).expect("observer");
        let diff = window.estimate().expect("differentiator");
        assert!((obs.t_s - smp.t_s).abs() < 1e-12);
        for j in 2..4 {
            err_obs.push((obs.angles[j] - smp.angles[j]).abs());
            err_diff.push((diff.angles[j] - smp.angles[j]).abs());
        }
    }
    let rms = |v: &[f64]| (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt();
    let (o, d) = (rms(&err_obs), rms(&err_diff));
    eprintln!(
        "rate error RMS at 2 mrad noise: observer {:.2} mrad/s, differentiator {:.2} mrad/s",
        o * 1e3,
        d * 1e3
    );
    // The differentiator's noise is about sigma sqrt(12/N)/W = 2e-3 * 1 / 0.2 = 10 mrad/s.
    assert!(d > 4e-3, "the differentiator should be noisy: {d}");
    assert!(o < 0.35 * d && o < 3e-3, "observer {o} vs differentiator {d}");
}

/// One closed-loop transit of `s`'s plan on `truth` from `release`, re-planned
/// on `s`'s nominal model: a 60 fps camera 30 ms late with `noise_rad`, and
/// that share of re-plans lost; seeded.
fn transit(
    s: &Setup,
    truth: &Model,
    release: [f64; 4],
    (noise_rad, loss_probability): (f64, f64),
    seed: u64,
) -> (Executed, Vec<tetherlab::closed_loop::ReplanRecord>) {
    let cfg = LoopConfig {
        deadline: Deadline::Record,
        ..LoopConfig::default()
    };
    let mut ctl = Controller::new(&s.nominal, &s.req, s.limits, cfg, s.plan.clone());
    let camera = Camera {
        fps: 60.0,
        noise_rad,
        latency_s: 0.03,
    };
    let mut rng = rand::rngs::Xoshiro256PlusPlus::seed_from_u64(seed);
    let faults = LinkFaults { loss_probability };
    run_closed_loop(truth, release, &mut ctl, &camera, &faults, &mut rng).expect("run");
    ctl.into_parts()
}

#[test]
fn on_a_mismatched_rig_the_closed_loop_leaves_under_half_the_open_loop_residual_within_the_limits() {
    for case in [0, 3] {
        let s = setup(case);
        let truth = mismatched();
        let release = [0.04, -0.04, 0.0, 0.0];
        let open = residual(&truth, &s.plan, release);
        let (executed, records) = transit(&s, &truth, release, (2e-3, 0.1), 3);
        let closed = residual(&truth, &executed, release);
        let accepted = records
            .iter()
            .filter(|r| r.outcome == ReplanOutcome::Accepted || r.outcome == ReplanOutcome::Late { accepted: true })
            .count();
        let lost = records
            .iter()
            .filter(|r| r.outcome == ReplanOutcome::NotDelivered)
            .count();
        eprintln!(
            "case {case}: residual open [{:.1}, {:.1}] mrad, closed [{:.1}, {:.1}] mrad; {} re-plans, {accepted} in force, {lost} lost",
            open[0] * 1e3,
            open[1] * 1e3,
            closed[0] * 1e3,
            closed[1] * 1e3,
            records.len()
        );
        assert_eq!(accepted, executed.replans().len());
        assert!(lost > 0, "a 10 % loss should lose some of {} re-plans", records.len());
        for j in 0..2 {
            assert!(
                closed[j] < 0.5 * open[j],
                "case {case} th{}: {closed:?} vs {open:?}",
                j + 1
            );
        }
        // On the true rig, from the release: every limit and the tension bound hold.
        let (v, _) = check_profile_from(&truth, &executed, &s.limits, CHECK_SAMPLES, Some(release)).expect("check");
        assert!(v.is_empty(), "{v:?}");
    }
}

#[test]
fn a_late_or_undelivered_re_plan_leaves_the_plan_running() {
    let s = setup(1);
    let truth = mismatched();
    let camera = Camera {
        fps: 60.0,
        noise_rad: 1e-3,
        latency_s: 0.02,
    };
    for (cfg, loss, want) in [
        (
            LoopConfig {
                cut_lead_s: 1e-6,
                deadline: Deadline::Enforce,
                ..LoopConfig::default()
            },
            0.0,
            ReplanOutcome::Late { accepted: false },
        ),
        (LoopConfig::default(), 1.0, ReplanOutcome::NotDelivered),
    ] {
        let mut ctl = Controller::new(&s.nominal, &s.req, s.limits, cfg, s.plan.clone());
        let mut rng = rand::rngs::Xoshiro256PlusPlus::seed_from_u64(1);
        let faults = LinkFaults { loss_probability: loss };
        run_closed_loop(&truth, [0.02, 0.0, 0.0, 0.0], &mut ctl, &camera, &faults, &mut rng).expect("run");
        let (executed, records) = ctl.into_parts();
        // Late in the transit a re-plan may fail (no solution within the
        // reel's limits) or be worse than the plan in force: that too leaves
        // the plan running.
        let outcomes: Vec<_> = records.iter().map(|r| &r.outcome).collect();
        assert!(outcomes.iter().filter(|o| ***o == want).count() > 10, "{outcomes:?}");
        assert!(
            outcomes
                .iter()
                .all(|o| **o == want || matches!(o, ReplanOutcome::Failed { .. } | ReplanOutcome::Worse)),
            "{outcomes:?}"
        );
        assert!(executed.replans().is_empty());
        for k in 0..=100 {
            let t = s.req.tf_s * f64::from(k) / 100.0;
            assert_eq!(executed.at(t), s.plan.at(t));
        }
    }
}

#[test]
fn a_cut_cannot_rewrite_the_past() {
    let s = setup(0);
    let mut e = Executed::new(s.plan.clone());
    e.replace_after(1.0, s.plan.clone()).expect("first cut");
    let err = e.replace_after(0.5, s.plan.clone()).expect_err("before the last cut");
    assert!(err.contains("after the last one"), "{err}");
    assert!(e.replace_after(s.req.tf_s, s.plan.clone()).is_err(), "a cut at tf");
    // After the cut the re-plan runs from its own t = 0.
    assert_eq!(e.at(1.25), s.plan.at(0.25));
    assert_eq!(e.at(0.75), s.plan.at(0.75));
}

/// Issue 22: on a rig that is the model, each accepted hard re-plan's
/// cost-to-go is no larger than the one before it (Bellman's principle: the
/// rest of an optimal plan is optimal, and what was spent between the cuts
/// is gone). One SQP iteration per re-plan and the camera's noise make it
/// hold to a tolerance, not exactly.
#[test]
fn on_the_nominal_rig_the_cost_to_go_falls_from_re_plan_to_re_plan() {
    for case in [0, 3] {
        let s = setup(case);
        let release = [0.03, -0.02, 0.0, 0.0];
        let (_, records) = transit(&s, &s.nominal, release, (2e-4, 0.0), 5);
        let costs: Vec<(f64, f64)> = records
            .iter()
            .filter(|r| r.outcome == ReplanOutcome::Accepted && r.form == tetherlab::closed_loop::Form::Hard)
            .map(|r| (r.cut_s, r.cost_to_go))
            .collect();
        eprintln!("case {case}: cost-to-go at each accepted re-plan's cut: {costs:.4?}");
        assert!(
            costs.len() >= 5,
            "case {case}: {} accepted hard re-plans of {}",
            costs.len(),
            records.len()
        );
        for w in costs.windows(2) {
            assert!(
                w[1].1 <= w[0].1 * 1.02 + 1e-9,
                "case {case}: the cost-to-go rose from {:.5} at {:.2} s to {:.5} at {:.2} s",
                w[0].1,
                w[0].0,
                w[1].1,
                w[1].0
            );
        }
    }
}
