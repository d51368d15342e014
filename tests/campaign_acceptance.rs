//! Issue 14's acceptance: over 200 draws of the mismatch distribution for
//! each of the paper's six transits, the closed loop's median residual
//! amplitude of both th1 and th2 is at least 50 % below open-loop optimal's,
//! and no draw of any strategy breaks a limit or the tension bound (on the
//! true rig) or aborts. About 5 minutes on 2 cores in a release build, so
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
    for (case, r) in &s.closed_over_open {
        assert!(r[0] <= 0.5 && r[1] <= 0.5, "{case}: {r:?}");
    }
    // No run of any strategy breaks a limit or aborts (each executed profile
    // checked on its true rig from its release).
    let bad: Vec<_> = outcomes
        .iter()
        .filter(|o| o.violations > 0 || o.aborted.is_some())
        .collect();
    assert!(bad.is_empty(), "{bad:#?}");
    assert!(outcomes
        .iter()
        .filter(|o| o.strategy == Strategy::ClosedLoop)
        .all(|o| o.replans_accepted > 0));
    assert!(s.accepted());
}
