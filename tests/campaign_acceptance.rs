//! Issue 14's acceptance, tightened by issue 22: over 200 draws of the
//! mismatch distribution for each of the paper's six transits, the closed
//! loop's median residual amplitude of both th1 and th2 is at most a quarter
//! of open-loop optimal's,
//! and no draw of any strategy breaks a limit or the tension bound (on the
//! true rig) or aborts; and (issue 22) the closed loop's p90 and worst
//! residual are no larger than open loop's in every case, for both angles. About 5 minutes on 2 cores in a release build, so
//! it is left out of the README's test command and runs as its own CI step:
//! `cargo test --release --test campaign_acceptance -- --ignored`.

use tetherlab::campaign::{run, summarise, Campaign, Case, Mismatch, Strategy};
use tetherlab::closed_loop::LoopConfig;
use tetherlab::dynamics::RigParams;

#[test]
#[ignore = "a long acceptance run: `cargo test --release --test campaign_acceptance -- --ignored`"]
fn over_200_draws_per_case_the_closed_loop_halves_the_open_loop_residual_with_no_violation() {
    let c = Campaign {
        nominal: RigParams::default(),
        cases: Case::paper(),
        draws: 200,
        seed: 1,
        mismatch: Mismatch::default(),
        loop_cfg: LoopConfig::default(),
    };
    let outcomes = run(&c, &|_| {}).expect("campaign");
    assert_eq!(outcomes.len(), 6 * 200 * 4);
    let s = summarise(&outcomes);
    for (case, r) in &s.closed_over_open {
        eprintln!(
            "{case}: closed-loop median residual / open-loop's: th1 {:.3}, th2 {:.3}",
            r[0], r[1]
        );
    }
    for (st, n) in &s.violated_or_aborted {
        eprintln!("{}: {n} runs violated a limit or aborted", st.name());
    }
    // Issue 22: the closed loop's median at most a quarter of open loop's
    // (issue 14 asked for half).
    for (case, r) in &s.closed_over_open {
        assert!(r[0] <= 0.25 && r[1] <= 0.25, "{case}: {r:?}");
    }
    // Issue 22: the closed loop's tail is no worse than open loop's, in
    // every case and for both angles: its p90 and its worst residual.
    for case in Case::paper() {
        for j in 0..2 {
            let of = |st: Strategy| -> Vec<f64> {
                let mut v: Vec<f64> = outcomes
                    .iter()
                    .filter(|o| o.case == case.label() && o.strategy == st)
                    .map(|o| if j == 0 { o.residual1_rad } else { o.residual2_rad })
                    .collect();
                v.sort_by(f64::total_cmp);
                v
            };
            let (open, closed) = (of(Strategy::OpenLoop), of(Strategy::ClosedLoop));
            let p90 = |v: &[f64]| tetherlab::quantile::quantile(v, 0.9).expect("200 draws");
            let worst = |v: &[f64]| v[v.len() - 1];
            eprintln!(
                "{} th{}: p90 closed {:.1} open {:.1} mrad, worst closed {:.1} open {:.1} mrad",
                case.label(),
                j + 1,
                1e3 * p90(&closed),
                1e3 * p90(&open),
                1e3 * worst(&closed),
                1e3 * worst(&open)
            );
            assert!(p90(&closed) <= p90(&open), "{} th{}: p90", case.label(), j + 1);
            assert!(worst(&closed) <= worst(&open), "{} th{}: worst", case.label(), j + 1);
        }
    }
    // No run of any strategy breaks a limit or aborts (each executed profile
    // checked on its true rig from its release).
    let bad: Vec<_> = outcomes
        .iter()
        .filter(|o| o.violations > 0 || o.aborted.is_some())
        .collect();
    assert!(bad.is_empty(), "{bad:#?}");
    // The loop re-plans: a run whose every re-plan was predicted worse than
    // the plan in force runs the open-loop plan, and that must stay rare
    // (4 of 1200 on seed 1, all ascent-0.6).
    let closed: Vec<_> = outcomes.iter().filter(|o| o.strategy == Strategy::ClosedLoop).collect();
    let none = closed.iter().filter(|o| o.replans_accepted == 0).count();
    eprintln!(
        "closed loop: {none} of {} runs kept the open-loop plan throughout",
        closed.len()
    );
    assert!(
        none * 100 <= closed.len(),
        "{none} of {} runs accepted no re-plan",
        closed.len()
    );
    assert!(s.accepted());
}
