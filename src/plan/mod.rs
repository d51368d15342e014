//! Optimal climber transits (physics.md section 11, the paper's eqs 48-53).
//!
//! Method: direct single shooting. The control `u = L1ddot` is piecewise
//! linear on a uniform grid (so L1 is C2 and the rig's reel sees no jumps);
//! the dynamics are integrated by a fixed-step 8th-order Runge-Kutta formula
//! with exact forward sensitivities ([`transcription`]); a Gauss-Newton SQP
//! ([`sqp`]) solves each grid, and the grid is doubled (warm-started) until
//! J changes by less than the refinement tolerance. Shooting is well posed
//! here: the librations are stable oscillations over at most a few orbits.

mod active_set;
mod output;
mod problem;
mod replan;
mod sqp;
pub mod transcription;

pub use output::{write_profile_csv, PlanReport, TerminalState};
pub use problem::orbit_equivalent_scales;
pub use replan::{replan, Solve, Spliced};

use nalgebra::DVector;
use serde::{Deserialize, Serialize};

use crate::dynamics::Model;
use crate::profile::{Direction, SampledProfile};
use problem::Problem;
use transcription::Grid;

/// Which terminal conditions are hard (physics.md 11; the variants).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Terminal {
    /// Eqs 50/52: descent fixes th1, th1dot; ascent fixes th2, th2dot; the other angle is penalised.
    Paper,
    /// Only L1 and L1dot are hard; all four angle terms are penalised.
    Penalty,
    /// th1, th1dot, th2 and th2dot are all hard.
    All,
}

/// Initial guess for the controls.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Guess {
    /// Rest-to-rest cubic L1(t): u linear in time.
    Cubic,
    /// Constant speed, with the velocity steps smoothed over the first and last interval.
    Constant,
}

/// What to plan.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlanRequest {
    /// Direction of the transit.
    pub direction: Direction,
    /// Transit time [s].
    pub tf_s: f64,
    /// Terminal variant.
    pub terminal: Terminal,
    /// `[w1, w2, w3, w4]` on th1^2, th2^2, th1dot^2, th2dot^2 (SI at orbit scale).
    pub weights: [f64; 4],
    /// Optional path constraint T(t) >= this [N].
    pub min_tension_n: Option<f64>,
    /// Weight of the libration along the way, `w int (th1^2 + th2^2) dt`
    /// over the control nodes [1/s, the units of `weights` per second]; 0
    /// for the paper's objective. The closed loop's re-plans use it: a plan
    /// that swings the tethers far to cancel a libration relies on the
    /// model most, and the rig is not the model.
    #[serde(default)]
    pub path_weight: f64,
    /// Optional path constraints of the reel (L1 range, speed, acceleration),
    /// at the control nodes. A closed-loop re-plan uses them: its corrections
    /// near the end would otherwise overshoot the end margin.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reel_bounds: Option<ReelBounds>,
    /// Initial guess.
    pub guess: Guess,
    /// Intervals of the first grid.
    pub initial_intervals: usize,
    /// Largest grid tried.
    pub max_intervals: usize,
    /// Relative change of J between grids that ends the refinement.
    pub refine_tol: f64,
    /// SQP iteration limit per grid.
    pub max_iterations: usize,
}

/// The reel's limits as path constraints of a plan.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ReelBounds {
    /// L1 stays in `[l1_min_m, l1_max_m]` [m].
    pub l1_min_m: f64,
    /// See `l1_min_m` [m].
    pub l1_max_m: f64,
    /// |L1dot| limit [m/s].
    pub max_speed_mps: f64,
    /// |L1ddot| limit [m/s^2].
    pub max_accel_mps2: f64,
}

impl ReelBounds {
    /// How far inside its limits a plan keeps at its nodes: the profile
    /// between nodes (cubic L1, quadratic L1dot) may go a little beyond a
    /// node's value, and the check samples it densely.
    pub const BACK_OFF: f64 = 0.02;
}

impl PlanRequest {
    /// The paper's weights: w1 = w2 = 25, w3 = w4 = 2.5e6.
    pub const PAPER_WEIGHTS: [f64; 4] = [25.0, 25.0, 2.5e6, 2.5e6];

    /// A request with the defaults (paper variant and weights, cubic guess).
    pub fn new(direction: Direction, tf_s: f64) -> Self {
        Self {
            direction,
            tf_s,
            terminal: Terminal::Paper,
            weights: Self::PAPER_WEIGHTS,
            min_tension_n: None,
            path_weight: 0.0,
            reel_bounds: None,
            guess: Guess::Cubic,
            initial_intervals: 25,
            max_intervals: 400,
            refine_tol: 1e-3,
            max_iterations: 60,
        }
    }
}

/// A planning failure.
#[derive(Debug, thiserror::Error)]
pub enum PlanError {
    /// A request field is out of range.
    #[error("invalid request: {0}")]
    Invalid(String),
    /// The SQP did not converge.
    #[error("the solver did not converge in {iterations} iterations on {intervals} intervals; no profile written")]
    NotConverged {
        /// Iterations taken.
        iterations: usize,
        /// Grid size.
        intervals: usize,
    },
    /// The grid refinement did not settle.
    #[error("J still changed by {change:.2e} (relative) at {intervals} intervals; no profile written")]
    NotRefined {
        /// Last relative change.
        change: f64,
        /// Last grid.
        intervals: usize,
    },
    /// The QP subproblem's KKT matrix is singular.
    #[error("singular KKT system in the QP subproblem (conflicting hard constraints?)")]
    SingularKkt,
    /// The tension bound cannot be met.
    #[error("the path constraints are infeasible for this transit: no profile keeps T(t) above the minimum-tension bound (and within the reel bounds, when given)")]
    InfeasibleTension,
    /// The QP solver failed.
    #[error("QP solver failed: {0}")]
    Qp(String),
}

/// A converged plan.
#[derive(Debug, Clone)]
pub struct Plan {
    /// The final grid.
    pub grid: Grid,
    /// Control nodes u_k [m/s^2].
    pub u_mps2: DVector<f64>,
    /// State at each node `[th1, th2, th1dot, th2dot, L1, L1dot]`.
    pub nodes: Vec<transcription::X>,
    /// J (orbit-equivalent units for the rig).
    pub j: f64,
    /// Terminal part of J.
    pub j_terminal: f64,
    /// Control part of J.
    pub j_control: f64,
    /// SQP iterations summed over grids.
    pub iterations: usize,
    /// Relative KKT stationarity residual on the final grid.
    pub kkt_residual: f64,
    /// Largest normalised equality-constraint violation on the final grid.
    pub constraint_residual: f64,
    /// Largest tension-bound violation at the nodes [N].
    pub tension_violation_n: f64,
    /// `(intervals, J)` for each grid solved.
    pub refinements: Vec<(usize, f64)>,
    /// Wall time [s].
    pub wall_s: f64,
}

impl Plan {
    /// The planned L1(t) as a profile, exact at the control nodes (a cubic per interval).
    pub fn profile(&self) -> SampledProfile {
        let t = self.grid.node_times_s();
        let l1 = self.nodes.iter().map(|x| x[4]).collect();
        let v = self.nodes.iter().map(|x| x[5]).collect();
        SampledProfile::from_knots(t, l1, Some(v), Some(self.u_mps2.iter().copied().collect()))
    }
}

/// Plans an optimal transit of `model` for `req`.
pub fn plan(model: &Model, req: &PlanRequest) -> Result<Plan, PlanError> {
    validate(model, req)?;
    let start = crate::clock::Stopwatch::start();
    let mut intervals = req.initial_intervals;
    let mut p = initial_guess(req, intervals);
    let mut refinements = Vec::new();
    let mut iterations = 0;
    loop {
        let grid = Grid {
            tf_s: req.tf_s,
            intervals,
            substeps: substeps(model, req.tf_s, intervals),
        };
        let problem = Problem::new(model, req, grid);
        let sol = sqp::solve(&problem, p)?;
        iterations += sol.iterations;
        refinements.push((intervals, sol.lin.j));
        let change = match refinements.len() {
            1 => f64::INFINITY,
            n => ((refinements[n - 1].1 - refinements[n - 2].1) / refinements[n - 1].1).abs(),
        };
        if change <= req.refine_tol || 2 * intervals > req.max_intervals {
            if change > req.refine_tol {
                return Err(PlanError::NotRefined { change, intervals });
            }
            return Ok(Plan {
                grid,
                u_mps2: problem.controls(&sol.p),
                nodes: sol.lin.eval.nodes.clone(),
                j: sol.lin.j,
                j_terminal: sol.lin.j_terminal,
                j_control: sol.lin.j_control,
                iterations,
                kkt_residual: sol.kkt_residual,
                constraint_residual: sol.constraint_residual,
                tension_violation_n: sol.tension_violation_n,
                refinements,
                wall_s: start.elapsed().as_secs_f64(),
            });
        }
        p = refine(&sol.p);
        intervals *= 2;
    }
}

fn validate(model: &Model, req: &PlanRequest) -> Result<(), PlanError> {
    let bad = |m: String| Err(PlanError::Invalid(m));
    if !(req.tf_s > 0.0 && req.tf_s.is_finite()) {
        return bad(format!("tf must be > 0, got {} s", req.tf_s));
    }
    if !(model.e_m > 0.0 && 2.0 * model.e_m < model.l_m) {
        return bad(format!(
            "e must satisfy 0 < e < L/2, got e = {} m, L = {} m",
            model.e_m, model.l_m
        ));
    }
    if let Some(i) = req.weights.iter().position(|w| !(*w >= 0.0 && w.is_finite())) {
        return bad(format!(
            "weight w{} must be a finite number >= 0, got {}",
            i + 1,
            req.weights[i]
        ));
    }
    if req.min_tension_n.is_some_and(|t| !t.is_finite()) {
        return bad("the minimum tension must be finite".into());
    }
    if req.initial_intervals < 4 || req.max_intervals < req.initial_intervals {
        return bad(format!(
            "grid sizes {} .. {} are not usable",
            req.initial_intervals, req.max_intervals
        ));
    }
    Ok(())
}

/// Scaled controls p = u / u_ref for the guess on `n` intervals.
fn initial_guess(req: &PlanRequest, n: usize) -> DVector<f64> {
    match req.guess {
        // L1 = a + D (3 s^2 - 2 s^3): u = 6 D / tf^2 (1 - 2 s), in units of |D| / tf^2.
        Guess::Cubic => {
            let sign = if req.direction == Direction::Descent { 1.0 } else { -1.0 };
            DVector::from_iterator(n + 1, (0..=n).map(|k| sign * 6.0 * (1.0 - 2.0 * k as f64 / n as f64)))
        }
        // Speed D / tf reached over the first interval and shed over the last:
        // a hat of area v at each end, u_0 = 2 v / h.
        Guess::Constant => {
            let sign = if req.direction == Direction::Descent { 1.0 } else { -1.0 };
            let peak = 2.0 * n as f64;
            DVector::from_iterator(
                n + 1,
                (0..=n).map(|k| {
                    if k == 0 {
                        sign * peak
                    } else if k == n {
                        -sign * peak
                    } else {
                        0.0
                    }
                }),
            )
        }
    }
}

/// Doubles a piecewise-linear control grid exactly (midpoints are averages).
fn refine(p: &DVector<f64>) -> DVector<f64> {
    let n = p.len() - 1;
    DVector::from_iterator(
        2 * n + 1,
        (0..=2 * n).map(|i| {
            if i % 2 == 0 {
                p[i / 2]
            } else {
                0.5 * (p[i / 2] + p[i / 2 + 1])
            }
        }),
    )
}

/// Substeps per interval so that the fastest libration moves at most 0.3 rad a step.
fn substeps(model: &Model, tf_s: f64, intervals: usize) -> usize {
    let (l, e) = (model.l_m, model.e_m);
    let w_max = [e, 0.5 * l, l - e]
        .iter()
        .filter_map(|&l1| model.linear_modes(l1))
        .map(|m| m[1].w_radps)
        .fold(model.orbit_rate_radps * 10.0, f64::max);
    ((tf_s / intervals as f64) * w_max / 0.3).ceil().max(1.0) as usize
}

/// J and its gradient with respect to the control nodes u_k [m/s^2] on a
/// grid of `intervals`, with the sensitivities the solver uses; for tests
/// and diagnostics (e.g. against finite differences).
pub fn cost_and_gradient(
    model: &Model,
    req: &PlanRequest,
    intervals: usize,
    u_mps2: &DVector<f64>,
) -> (f64, DVector<f64>) {
    let grid = Grid {
        tf_s: req.tf_s,
        intervals,
        substeps: substeps(model, req.tf_s, intervals),
    };
    let problem = Problem::new(model, req, grid);
    let lin = problem.linearise(&(u_mps2 / problem.u_ref), true);
    (lin.j, lin.grad / problem.u_ref)
}

/// The initial guess of `req` on `intervals`, as control nodes [m/s^2].
pub fn guess_controls(model: &Model, req: &PlanRequest, intervals: usize) -> DVector<f64> {
    let (a, b) = req.direction.endpoints_m(model.l_m, model.e_m);
    initial_guess(req, intervals) * ((b - a).abs() / (req.tf_s * req.tf_s))
}
