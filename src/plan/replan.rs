//! Re-planning the rest of a transit from a measured state (the closed-loop
//! transit of issue 14): the same problem as [`super::plan`] (objective,
//! terminal variant, tension bound), but from `(th1, th2, th1dot, th2dot,
//! L1, L1dot)` at some time into the transit, over the time left, on one
//! fixed grid, warm-started from the plan being executed. By Bellman's
//! principle the rest of an optimal plan is optimal for the rest of the
//! problem, so from the plan's own state the re-plan returns the plan.

use nalgebra::DVector;

use super::problem::Problem;
use super::transcription::{Grid, X};
use super::{sqp, substeps, Plan, PlanError, PlanRequest};
use crate::dynamics::Model;
use crate::profile::Profile;

/// The smallest distance left that sets the control unit [m]: near the
/// end the distance left vanishes but the controls do not.
const MIN_DISTANCE_M: f64 = 0.01;

/// How far a re-plan solves.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Solve {
    /// To convergence ([`sqp::solve`]).
    Converged,
    /// One SQP iteration ([`sqp::iterate_once`], real-time iteration): the
    /// closed loop's re-solve. Warm-started from the last re-plan, successive
    /// calls converge as a full solve would while each fits a frame. The
    /// result's terminal residual is not zero until they have; the caller
    /// checks limits and tension.
    OneIteration,
}

/// Plans the remaining `req.tf_s` seconds from state `x0` on `intervals`
/// intervals. `warm`, the plan being executed and how far into it `x0` is
/// [s], gives the starting controls (its L1ddot at the new nodes); without
/// it the controls start at zero.
pub fn replan(
    model: &Model,
    req: &PlanRequest,
    (x0, intervals): ([f64; 6], usize),
    warm: Option<(&dyn Profile, f64)>,
    how: Solve,
) -> Result<Plan, PlanError> {
    let start = crate::clock::Stopwatch::start();
    let (problem, p0) = setup(model, req, x0, intervals, warm)?;
    let sol = match how {
        Solve::Converged => sqp::solve(&problem, p0)?,
        Solve::OneIteration => sqp::iterate_once(&problem, p0)?,
    };
    Ok(finish(problem, sol, start))
}

fn setup<'a>(
    model: &'a Model,
    req: &'a PlanRequest,
    x0: [f64; 6],
    intervals: usize,
    warm: Option<(&dyn Profile, f64)>,
) -> Result<(Problem<'a>, DVector<f64>), PlanError> {
    if !(req.tf_s > 0.0 && req.tf_s.is_finite()) || intervals < 2 {
        return Err(PlanError::Invalid(format!(
            "a re-plan needs time left (got {} s) and 2 intervals or more (got {intervals})",
            req.tf_s
        )));
    }
    let grid = Grid {
        tf_s: req.tf_s,
        intervals,
        substeps: substeps(model, req.tf_s, intervals),
    };
    let mut problem = Problem::new(model, req, grid);
    problem.x0 = X::from_column_slice(&x0);
    let d = (problem.l1_target_m - x0[4]).abs().max(MIN_DISTANCE_M);
    problem.u_ref = d / (req.tf_s * req.tf_s);
    problem.fd_scale[5] = model.l_m / req.tf_s;
    problem.fd_scale[6] = problem.u_ref;
    let times = problem.grid.node_times_s();
    let p0 = DVector::from_iterator(
        times.len(),
        times.iter().map(|&t| match warm {
            Some((p, t0)) => p.at((t0 + t).min(p.duration_s())).l1ddot_mps2 / problem.u_ref,
            None => 0.0,
        }),
    );
    Ok((problem, p0))
}

fn finish(problem: Problem<'_>, sol: sqp::GridSolution, start: crate::clock::Stopwatch) -> Plan {
    Plan {
        u_mps2: problem.controls(&sol.p),
        nodes: sol.lin.eval.nodes.clone(),
        j: sol.lin.j,
        j_terminal: sol.lin.j_terminal,
        j_control: sol.lin.j_control,
        iterations: sol.iterations,
        kkt_residual: sol.kkt_residual,
        constraint_residual: sol.constraint_residual,
        tension_violation_n: sol.tension_violation_n,
        refinements: vec![(problem.grid.intervals, sol.lin.j)],
        wall_s: start.elapsed().as_secs_f64(),
        grid: problem.grid,
    }
}

/// One profile until `t0_s`, another after it (its own t = 0 at `t0_s`):
/// what a rig executes when a re-plan replaces the rest of a transit.
#[derive(Debug)]
pub struct Spliced<'a> {
    /// The plan until the switch.
    pub before: &'a dyn Profile,
    /// The re-plan after it.
    pub after: &'a dyn Profile,
    /// The switch [s].
    pub t0_s: f64,
}

impl Profile for Spliced<'_> {
    fn duration_s(&self) -> f64 {
        self.t0_s + self.after.duration_s()
    }

    fn at(&self, t_s: f64) -> crate::profile::ProfilePoint {
        if t_s < self.t0_s {
            self.before.at(t_s)
        } else {
            self.after.at(t_s - self.t0_s)
        }
    }
}
