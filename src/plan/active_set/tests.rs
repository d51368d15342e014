use nalgebra::{DMatrix, DVector};
use rand::{RngExt, SeedableRng};

use super::{solve, Failure, Qp};

/// A random strictly convex QP: n variables, m equalities, k bounds, whose
/// bounds are drawn around the unconstrained minimum so some are active.
fn random_qp(rng: &mut rand::rngs::Xoshiro256PlusPlus, n: usize, m: usize, k: usize) -> [DMatrix<f64>; 3] {
    let a = DMatrix::from_fn(n, n, |_, _| rng.random::<f64>() - 0.5);
    let h = &a * a.transpose() + DMatrix::identity(n, n) * 0.1;
    let c = DMatrix::from_fn(m, n, |_, _| rng.random::<f64>() - 0.5);
    let g = DMatrix::from_fn(k, n, |_, _| rng.random::<f64>() - 0.5);
    [h, c, g]
}

/// The KKT conditions of a convex QP, which make d its global minimum.
fn assert_kkt(qp: Qp<'_>, (d, lambda, nu): &(DVector<f64>, DVector<f64>, DVector<f64>)) {
    let stationarity = qp.h * d + qp.g + qp.eq.0.transpose() * lambda - qp.bounds.0.transpose() * nu;
    let scale = 1.0 + qp.g.amax() + nu.amax() + lambda.amax();
    assert!(
        stationarity.amax() < 1e-9 * scale,
        "stationarity {}",
        stationarity.amax()
    );
    let eq = qp.eq.1 + qp.eq.0 * d;
    assert!(eq.amax() < 1e-9, "equalities {}", eq.amax());
    let margin = qp.bounds.1 + qp.bounds.0 * d;
    for (i, (&s, &v)) in margin.iter().zip(nu.iter()).enumerate() {
        assert!(s > -1e-9, "bound {i} violated by {s}");
        assert!(v >= 0.0, "bound {i}'s multiplier {v} < 0");
        assert!(
            (s * v).abs() < 1e-8 * scale,
            "bound {i}: margin {s} with multiplier {v}"
        );
    }
}

#[test]
fn random_qps_meet_their_kkt_conditions_and_agree_with_the_interior_point() {
    let mut rng = rand::rngs::Xoshiro256PlusPlus::seed_from_u64(7);
    let (mut active_seen, mut compared, mut infeasible) = (0, 0, 0);
    for trial in 0..200 {
        let (n, m, k) = (3 + trial % 20, trial % 4, 5 + (trial * 7) % 60);
        let [h, c, g] = random_qp(&mut rng, n, m.min(n - 1), k);
        let grad = DVector::from_fn(n, |_, _| rng.random::<f64>() - 0.5);
        let cv = DVector::from_fn(c.nrows(), |_, _| 0.1 * (rng.random::<f64>() - 0.5));
        // Margins from -0.15 to 1: some bounds hold at d = 0 and some do
        // not, and some sets of them cannot hold together.
        let mv = DVector::from_fn(k, |_, _| rng.random::<f64>() * 1.15 - 0.15);
        let qp = Qp {
            h: &h,
            g: &grad,
            eq: (&c, &cv),
            bounds: (&g, &mv),
        };
        let Ok(sol) = solve(qp) else {
            // Then the interior point must say infeasible too.
            let ip = crate::plan::sqp::interior_point(qp);
            assert!(
                matches!(ip, Err(crate::plan::PlanError::InfeasibleTension)),
                "trial {trial}: {ip:?}"
            );
            infeasible += 1;
            continue;
        };
        assert_kkt(qp, &sol);
        active_seen += sol.2.iter().filter(|&&v| v > 0.0).count();
        // Clarabel at its tolerances of 1e-12 stalls on a few of these.
        if let Ok((d_ip, _, _)) = crate::plan::sqp::interior_point(qp) {
            assert!(
                (&sol.0 - &d_ip).amax() < 1e-6 * (1.0 + d_ip.amax()),
                "trial {trial}: steps differ"
            );
            compared += 1;
        }
    }
    assert!(
        active_seen > 200,
        "the trials should make bounds active ({active_seen} were)"
    );
    assert!(compared > 120, "only {compared} compared with the interior point");
    assert!(infeasible > 5, "only {infeasible} infeasible");
}

#[test]
fn contradicting_bounds_are_infeasible() {
    // d >= 1 and d <= -1 (as -d - 1 >= 0).
    let h = DMatrix::identity(1, 1);
    let g = DVector::zeros(1);
    let c = DMatrix::zeros(0, 1);
    let cv = DVector::zeros(0);
    let gm = DMatrix::from_row_slice(2, 1, &[1.0, -1.0]);
    let mv = DVector::from_vec(vec![-1.0, -1.0]);
    let qp = Qp {
        h: &h,
        g: &g,
        eq: (&c, &cv),
        bounds: (&gm, &mv),
    };
    assert_eq!(solve(qp), Err(Failure::Infeasible));
    let not_pd = -DMatrix::identity(1, 1);
    assert_eq!(solve(Qp { h: &not_pd, ..qp }), Err(Failure::Singular));
}
