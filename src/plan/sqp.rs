//! Gauss-Newton SQP on one grid: each iteration linearises the terminal
//! residuals and constraints (exact sensitivities), solves the QP
//! `min 1/2 d^T H d + g^T d  s.t.  c + C d = 0,  m + G d >= 0`
//! and takes a step along d with a backtracking line search on the l1
//! merit function `J + mu (|c|_1 + |min(m, 0)|_1)`.
//!
//! Equality-only QPs are solved from their KKT system (nalgebra LU); with
//! bounds (tension, the reel's limits), by the dual active-set method of
//! [`super::active_set`], with Clarabel (interior point) as its fallback.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus, SupportedConeT, ZeroConeT,
};
use nalgebra::{DMatrix, DVector};

use super::active_set::{self, Failure, Qp};
use super::problem::{Linearisation, Problem};
use super::PlanError;

/// Result of the SQP on one grid.
#[derive(Debug, Clone)]
pub struct GridSolution {
    /// Scaled controls p.
    pub p: DVector<f64>,
    /// Linearisation at p.
    pub lin: Linearisation,
    /// SQP iterations taken.
    pub iterations: usize,
    /// `|grad J + C^T lambda - G^T nu|_inf`, relative to `|grad J|_inf`.
    pub kkt_residual: f64,
    /// Largest normalised equality violation.
    pub constraint_residual: f64,
    /// Largest tension-bound violation [N] (0 without the bound).
    pub tension_violation_n: f64,
}

const STEP_TOL: f64 = 1e-10;
const KKT_TOL: f64 = 1e-6;
const FEAS_TOL: f64 = 1e-11;

/// Runs the SQP from `p0`.
pub fn solve(problem: &Problem<'_>, p0: DVector<f64>) -> Result<GridSolution, PlanError> {
    let mut p = p0;
    let mut mu: f64 = 1.0;
    for it in 0..problem.req.max_iterations {
        let lin = problem.linearise(&p, true);
        let (d, lambda, nu) = qp_step(&lin)?;
        let stationarity = &lin.grad + lin.c_jac.transpose() * &lambda - lin.t_jac.transpose() * &nu;
        let kkt = stationarity.amax() / lin.grad.amax().max(1e-12);
        let feas = lin.c.amax();
        let t_viol = lin.t_margin.iter().fold(0.0_f64, |a, &m| a.max(-m));
        let predicted = lin.grad.dot(&d).abs();
        let small_step = d.amax() < STEP_TOL * p.amax().max(1.0) || predicted < 1e-14 * lin.j.abs().max(1e-12);
        if (small_step || kkt < KKT_TOL) && feas < FEAS_TOL && t_viol < 1e-9 {
            return Ok(GridSolution {
                p,
                lin,
                iterations: it,
                kkt_residual: kkt,
                constraint_residual: feas,
                tension_violation_n: t_viol,
            });
        }
        tracing::debug!(
            it,
            intervals = problem.grid.intervals,
            j = lin.j,
            feas,
            step = d.amax(),
            kkt,
            t_viol,
            "sqp iteration"
        );
        mu = mu.max(2.0 * lambda.amax().max(nu.amax()));
        p = line_search(problem, &p, &d, &lin, mu);
    }
    Err(PlanError::NotConverged {
        iterations: problem.req.max_iterations,
        intervals: problem.grid.intervals,
    })
}

/// One real-time iteration (the RTI scheme of nonlinear MPC, Diehl, Bock
/// and Schloeder 2005): linearise at `p0`, solve the QP, take the full step.
/// Between two re-plans of a closed loop the state moves little, so one
/// Gauss-Newton step from the last solution tracks the optimum, and the next
/// re-plan refines it further: the iterations of a full solve are spread
/// over the re-plans instead of being made all at once. The residuals
/// reported are those after the step (the caller checks them).
pub fn iterate_once(problem: &Problem<'_>, p0: DVector<f64>) -> Result<GridSolution, PlanError> {
    let lin0 = problem.linearise(&p0, true);
    let (d, lambda, nu) = qp_step(&lin0)?;
    let stationarity = &lin0.grad + lin0.c_jac.transpose() * &lambda - lin0.t_jac.transpose() * &nu;
    let kkt_residual = stationarity.amax() / lin0.grad.amax().max(1e-12);
    let p = p0 + d;
    let lin = problem.linearise(&p, false);
    Ok(GridSolution {
        constraint_residual: lin.c.amax(),
        tension_violation_n: lin.t_margin.iter().fold(0.0_f64, |a, &m| a.max(-m)),
        p,
        lin,
        iterations: 1,
        kkt_residual,
    })
}

fn violation(c: &DVector<f64>, margin: &DVector<f64>) -> f64 {
    c.abs().sum() + margin.iter().map(|m| (-m).max(0.0)).sum::<f64>()
}

fn line_search(
    problem: &Problem<'_>,
    p: &DVector<f64>,
    d: &DVector<f64>,
    lin: &Linearisation,
    mu: f64,
) -> DVector<f64> {
    let phi0 = lin.j + mu * violation(&lin.c, &lin.t_margin);
    let slope = lin.grad.dot(d) - mu * violation(&lin.c, &lin.t_margin);
    let mut alpha = 1.0;
    for _ in 0..30 {
        let trial = p + d * alpha;
        let (j, c, m) = problem.merit_parts(&trial);
        if j + mu * violation(&c, &m) <= phi0 + 1e-4 * alpha * slope.min(0.0) {
            return trial;
        }
        alpha *= 0.5;
    }
    p + d * alpha
}

/// A QP solution: the step, the equality multipliers, the tension multipliers.
type QpSolution = active_set::Solution;

/// Solves the QP subproblem; returns the step and the multipliers of the
/// equality and tension constraints.
///
/// Without bounds, the KKT system (LU). With them, the dual active-set
/// method ([`active_set`]), which starts from the equality-constrained step
/// and adds only the bounds that step breaks; Clarabel (interior point)
/// where that method cannot go on (H not positive definite, dependent
/// equalities, cycling).
fn qp_step(lin: &Linearisation) -> Result<QpSolution, PlanError> {
    if lin.t_margin.is_empty() {
        let (d, lambda) = equality_step(lin)?;
        return Ok((d, lambda, DVector::zeros(0)));
    }
    let qp = Qp {
        h: &lin.hess,
        g: &lin.grad,
        eq: (&lin.c_jac, &lin.c),
        bounds: (&lin.t_jac, &lin.t_margin),
    };
    match active_set::solve(qp) {
        Ok(sol) => Ok(sol),
        // Clarabel agreed on every such verdict: 42 random QPs in the tests,
        // and all 23 of a campaign draw's six transits (it costs 5 ms a QP).
        Err(Failure::Infeasible) => Err(PlanError::InfeasibleTension),
        Err(Failure::Singular | Failure::Stalled) => interior_point(qp),
    }
}

/// The step of the QP without its bounds, from its KKT system (LU), and the
/// equality multipliers.
fn equality_step(lin: &Linearisation) -> Result<(DVector<f64>, DVector<f64>), PlanError> {
    let n = lin.grad.len();
    let m = lin.c.len();
    let mut kkt = DMatrix::zeros(n + m, n + m);
    kkt.view_mut((0, 0), (n, n)).copy_from(&lin.hess);
    kkt.view_mut((0, n), (n, m)).copy_from(&lin.c_jac.transpose());
    kkt.view_mut((n, 0), (m, n)).copy_from(&lin.c_jac);
    let mut rhs = DVector::zeros(n + m);
    rhs.rows_mut(0, n).copy_from(&(-&lin.grad));
    rhs.rows_mut(n, m).copy_from(&(-&lin.c));
    let sol = kkt.lu().solve(&rhs).ok_or(PlanError::SingularKkt)?;
    Ok((sol.rows(0, n).into_owned(), sol.rows(n, m).into_owned()))
}

/// The QP with its bounds by Clarabel (interior point), which also
/// certifies an infeasible bound.
pub(super) fn interior_point(qp: Qp<'_>) -> Result<QpSolution, PlanError> {
    let (c_jac, c) = qp.eq;
    let (t_jac, t_margin) = qp.bounds;
    let n = qp.g.len();
    let m = c.len();
    let k = t_margin.len();
    // Clarabel: min 1/2 d^T P d + q^T d, A d + s = b, s in K.
    // Rows: C d + s = -c (s = 0); -G d + s = m (s >= 0).
    let p_mat = csc_upper(qp.h);
    let mut a = DMatrix::zeros(m + k, n);
    a.view_mut((0, 0), (m, n)).copy_from(c_jac);
    a.view_mut((m, 0), (k, n)).copy_from(&(-t_jac));
    let a_mat = csc_full(&a);
    let b: Vec<f64> = (-c).iter().chain(t_margin.iter()).copied().collect();
    let q: Vec<f64> = qp.g.iter().copied().collect();
    let cones: [SupportedConeT<f64>; 2] = [ZeroConeT(m), NonnegativeConeT(k)];
    let settings = DefaultSettingsBuilder::default()
        .verbose(false)
        .tol_gap_abs(1e-12)
        .tol_gap_rel(1e-12)
        .tol_feas(1e-12)
        .build()
        .map_err(|e| PlanError::Qp(format!("{e:?}")))?;
    let mut solver =
        DefaultSolver::new(&p_mat, &q, &a_mat, &b, &cones, settings).map_err(|e| PlanError::Qp(format!("{e:?}")))?;
    solver.solve();
    match solver.solution.status {
        SolverStatus::Solved | SolverStatus::AlmostSolved => {}
        SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible => {
            return Err(PlanError::InfeasibleTension)
        }
        other => return Err(PlanError::Qp(format!("QP status {other:?}"))),
    }
    let d = DVector::from_column_slice(&solver.solution.x);
    let z = &solver.solution.z;
    Ok((
        d,
        DVector::from_column_slice(&z[..m]),
        DVector::from_column_slice(&z[m..]),
    ))
}

fn csc_full(a: &DMatrix<f64>) -> CscMatrix<f64> {
    csc_from(a, |_, _| true)
}

fn csc_upper(a: &DMatrix<f64>) -> CscMatrix<f64> {
    csc_from(a, |i, j| i <= j)
}

fn csc_from(a: &DMatrix<f64>, keep: impl Fn(usize, usize) -> bool) -> CscMatrix<f64> {
    let (rows, cols) = a.shape();
    let mut colptr = vec![0];
    let mut rowval = Vec::new();
    let mut nzval = Vec::new();
    for j in 0..cols {
        for i in 0..rows {
            let v = a[(i, j)];
            if v != 0.0 && keep(i, j) {
                rowval.push(i);
                nzval.push(v);
            }
        }
        colptr.push(rowval.len());
    }
    CscMatrix::new(rows, cols, colptr, rowval, nzval)
}
