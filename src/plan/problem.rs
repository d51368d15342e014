//! The optimal-transit problem of physics.md section 11 on one control grid:
//! objective, terminal constraints and the optional tension path
//! constraint, with their derivatives with respect to the scaled controls.

use nalgebra::{DMatrix, DVector, RowDVector};

use super::transcription::{chain_rule, evaluate, gradient_xu, reel_force, Evaluation, Grid, X};
use super::{PlanRequest, ReelBounds, Terminal};
use crate::dynamics::{Model, ModelKind, ModelParams, OrbitParams};
use crate::profile::Direction;

/// Everything fixed while the controls vary.
#[derive(Debug, Clone)]
pub struct Problem<'a> {
    /// The model.
    pub model: &'a Model,
    /// The request.
    pub req: &'a PlanRequest,
    /// Control grid.
    pub grid: Grid,
    /// Initial state.
    pub x0: X,
    /// Target L1 at tf [m].
    pub l1_target_m: f64,
    /// Control unit: the variables are `p = u / u_ref` [m/s^2].
    pub u_ref: f64,
    /// Weights on `[th1, th2, th1dot, th2dot]` after orbit-equivalent scaling.
    pub w_eff: [f64; 4],
    /// Factor on `int u^2 dt` (1 for the orbit, kl^2 / kt^3 for the rig).
    pub k_control: f64,
    /// Which of the four angle terms are hard constraints.
    pub hard: [bool; 4],
    /// Finite-difference scales for `[x; u]` (the tension bound's gradient).
    pub fd_scale: [f64; 7],
}

/// Values and derivatives at one point.
#[derive(Debug, Clone)]
pub struct Linearisation {
    /// Objective J (orbit-equivalent units).
    pub j: f64,
    /// Terminal part of J, with the path weight's libration along the way.
    pub j_terminal: f64,
    /// Control part of J.
    pub j_control: f64,
    /// Gradient of J with respect to p.
    pub grad: DVector<f64>,
    /// Gauss-Newton Hessian of J: `2 (R^T R + Q)`.
    pub hess: DMatrix<f64>,
    /// Normalised equality constraints (must be 0).
    pub c: DVector<f64>,
    /// Their Jacobian.
    pub c_jac: DMatrix<f64>,
    /// Tension margins `T(t_k) - T_min` [N] (must be >= 0), if constrained.
    pub t_margin: DVector<f64>,
    /// Their Jacobian.
    pub t_jac: DMatrix<f64>,
    /// The integration behind it.
    pub eval: Evaluation,
}

impl<'a> Problem<'a> {
    /// Sets up the problem for `req` on `grid`.
    pub fn new(model: &'a Model, req: &'a PlanRequest, grid: Grid) -> Self {
        let (l1_0, l1_target_m) = req.direction.endpoints_m(model.l_m, model.e_m);
        let x0 = X::new(0.0, 0.0, 0.0, 0.0, l1_0, 0.0);
        let (kt, kl) = orbit_equivalent_scales(model);
        let w = req.weights;
        let w_eff = [w[0], w[1], w[2] / (kt * kt), w[3] / (kt * kt)];
        let hard = match (req.terminal, req.direction) {
            (Terminal::Penalty, _) => [false; 4],
            (Terminal::All, _) => [true; 4],
            (Terminal::Paper, Direction::Descent) => [true, false, true, false],
            (Terminal::Paper, Direction::Ascent) => [false, true, false, true],
        };
        let d = (l1_target_m - l1_0).abs();
        let u_ref = d / (grid.tf_s * grid.tf_s);
        let n = model.orbit_rate_radps;
        let fd_scale = [1.0, 1.0, n, n, model.l_m, model.l_m / grid.tf_s, u_ref];
        Self {
            model,
            req,
            grid,
            x0,
            l1_target_m,
            u_ref,
            w_eff,
            k_control: kl * kl / (kt * kt * kt),
            hard,
            fd_scale,
        }
    }

    /// Number of control variables.
    pub fn n_vars(&self) -> usize {
        self.grid.intervals + 1
    }

    /// Quadratic form of `k_control int u^2 dt` in p (piecewise-linear u): J_control = p^T Q p.
    pub fn control_matrix(&self) -> DMatrix<f64> {
        let n = self.n_vars();
        let h = self.grid.h_s();
        let k = self.k_control * self.u_ref * self.u_ref * h / 6.0;
        let mut q = DMatrix::zeros(n, n);
        for i in 0..n - 1 {
            q[(i, i)] += 2.0 * k;
            q[(i + 1, i + 1)] += 2.0 * k;
            q[(i, i + 1)] += k;
            q[(i + 1, i)] += k;
        }
        q
    }

    /// Controls in m/s^2 from p.
    pub fn controls(&self, p: &DVector<f64>) -> DVector<f64> {
        p * self.u_ref
    }

    /// Objective and normalised constraint violation only (for line searches).
    pub fn merit_parts(&self, p: &DVector<f64>) -> (f64, DVector<f64>, DVector<f64>) {
        let lin = self.linearise(p, false);
        (lin.j, lin.c, lin.t_margin)
    }

    /// Values, gradients and Gauss-Newton Hessian at p. Without
    /// `derivatives`, only the values are meaningful (cheaper).
    pub fn linearise(&self, p: &DVector<f64>, derivatives: bool) -> Linearisation {
        let u = self.controls(p);
        let need_nodes = derivatives
            && (self.req.min_tension_n.is_some() || self.req.reel_bounds.is_some() || self.req.path_weight > 0.0);
        let eval = evaluate(self.model, &self.grid, &self.x0, &u, derivatives, need_nodes);
        let nv = self.n_vars();
        let xf = eval.nodes[eval.nodes.len() - 1];
        let sf = &eval.final_sens * self.u_ref;
        let q = self.control_matrix();
        let j_control = p.dot(&(&q * p));
        let (j_terminal, r, rows_r) = self.least_squares_rows(&eval, &sf);
        // Normalised equality constraints: L1 / D, L1dot tf / D, angles [rad], rates / n.
        let d = (self.l1_target_m - self.x0[4]).abs();
        let n = self.model.orbit_rate_radps;
        let mut c = vec![(xf[4] - self.l1_target_m) / d, xf[5] * self.grid.tf_s / d];
        let mut c_rows = vec![sf.row(4) / d, sf.row(5) * (self.grid.tf_s / d)];
        for i in 0..4 {
            if self.hard[i] {
                let s = if i < 2 { 1.0 } else { 1.0 / n };
                c.push(xf[i] * s);
                c_rows.push(sf.row(i) * s);
            }
        }
        let (t_margin, t_jac) = self.tension(&eval, &u, derivatives);
        let (t_margin, t_jac) = match self.reel(&eval, &u, derivatives) {
            None => (t_margin, t_jac),
            Some((m, jac)) => {
                let mut all_jac = DMatrix::zeros(t_jac.nrows() + jac.nrows(), nv);
                all_jac.view_mut((0, 0), t_jac.shape()).copy_from(&t_jac);
                all_jac.view_mut((t_jac.nrows(), 0), jac.shape()).copy_from(&jac);
                let all: Vec<f64> = t_margin.iter().chain(m.iter()).copied().collect();
                (DVector::from_vec(all), all_jac)
            }
        };
        let (grad, hess, c_jac) = if derivatives {
            let (grad, hess) = if rows_r.is_empty() {
                (&q * p * 2.0, &q * 2.0)
            } else {
                let rm = DMatrix::from_rows(&rows_r);
                let rv = DVector::from_vec(r);
                (
                    rm.transpose() * rv * 2.0 + &q * p * 2.0,
                    (rm.transpose() * &rm + &q) * 2.0,
                )
            };
            (grad, hess, DMatrix::from_rows(&c_rows))
        } else {
            (DVector::zeros(nv), DMatrix::zeros(0, 0), DMatrix::zeros(0, 0))
        };
        Linearisation {
            j: j_terminal + j_control,
            j_terminal,
            j_control,
            grad,
            hess,
            c: DVector::from_vec(c),
            c_jac,
            t_margin,
            t_jac,
            eval,
        }
    }

    /// The reel bounds' margins at the nodes, each normalised by its limit
    /// (>= 0 holds), and their Jacobian in p; `None` without bounds.
    fn reel(&self, eval: &Evaluation, u: &DVector<f64>, derivatives: bool) -> Option<(DVector<f64>, DMatrix<f64>)> {
        let b = self.req.reel_bounds?;
        let nv = self.n_vars();
        let keep = 1.0 - ReelBounds::BACK_OFF;
        let span = b.l1_max_m - b.l1_min_m;
        // L1 keeps 0.1 % of the range inside (0.3 mm on the paper rig).
        let (lo, hi) = (b.l1_min_m + 1e-3 * span, b.l1_max_m - 1e-3 * span);
        let mut m = Vec::with_capacity(6 * nv);
        let mut jac = DMatrix::zeros(6 * nv, nv);
        for k in 0..nv {
            let x = &eval.nodes[k];
            let rows = [
                ((hi - x[4]) / span, 4, -1.0 / span),
                ((x[4] - lo) / span, 4, 1.0 / span),
                (keep - x[5] / b.max_speed_mps, 5, -1.0 / b.max_speed_mps),
                (keep + x[5] / b.max_speed_mps, 5, 1.0 / b.max_speed_mps),
            ];
            // The first node's L1 and L1dot are the start state and the last
            // node's the terminal conditions: no bound there (a back-off would
            // make the end margin itself infeasible).
            let fixed = k == 0 || k + 1 == nv;
            for (r, &(margin, state, sign)) in rows.iter().enumerate() {
                m.push(if fixed { 1.0 } else { margin });
                if fixed {
                    continue;
                }
                if derivatives {
                    let row = eval.node_sens[k].row(state) * (sign * self.u_ref);
                    jac.row_mut(6 * k + r).copy_from(&row);
                }
            }
            m.push(keep - u[k] / b.max_accel_mps2);
            m.push(keep + u[k] / b.max_accel_mps2);
            jac[(6 * k + 4, k)] = -self.u_ref / b.max_accel_mps2;
            jac[(6 * k + 5, k)] = self.u_ref / b.max_accel_mps2;
        }
        Some((DVector::from_vec(m), jac))
    }

    /// `T(t_k) - T_min` at the nodes and its Jacobian in p.
    /// The least-squares rows of J besides the control's: the penalised
    /// terminal angles, then the path weight's angles at every node after
    /// the first. Returns their sum of squares, the rows and their
    /// derivatives with respect to p (`sf`: `d x(tf) / dp`).
    fn least_squares_rows(&self, eval: &Evaluation, sf: &DMatrix<f64>) -> (f64, Vec<f64>, Vec<RowDVector<f64>>) {
        let xf = eval.nodes[eval.nodes.len() - 1];
        let (mut j, mut r, mut rows) = (0.0, Vec::new(), Vec::new());
        for i in 0..4 {
            if !self.hard[i] {
                let sw = self.w_eff[i].sqrt();
                j += self.w_eff[i] * xf[i] * xf[i];
                r.push(sw * xf[i]);
                rows.push(sf.row(i) * sw);
            }
        }
        if self.req.path_weight > 0.0 {
            let sw = (self.req.path_weight * self.grid.h_s()).sqrt();
            for (k, x) in eval.nodes.iter().enumerate().skip(1) {
                for a in 0..2 {
                    j += sw * sw * x[a] * x[a];
                    r.push(sw * x[a]);
                    rows.push(match eval.node_sens.get(k) {
                        Some(sens) => sens.row(a) * (sw * self.u_ref),
                        None => sf.row(a) * 0.0,
                    });
                }
            }
        }
        (j, r, rows)
    }

    fn tension(&self, eval: &Evaluation, u: &DVector<f64>, derivatives: bool) -> (DVector<f64>, DMatrix<f64>) {
        let Some(t_min) = self.req.min_tension_n else {
            return (DVector::zeros(0), DMatrix::zeros(0, self.n_vars()));
        };
        let nv = self.n_vars();
        let force = |x: &X, u: f64| reel_force(self.model, x, u);
        let margin = DVector::from_iterator(nv, (0..nv).map(|k| force(&eval.nodes[k], u[k]) - t_min));
        let mut jac = DMatrix::zeros(nv, nv);
        if derivatives {
            for k in 0..nv {
                let g = gradient_xu(force, &eval.nodes[k], u[k], &self.fd_scale);
                let row = chain_rule(&eval.node_sens[k], &g, &[(k, 1.0)]);
                jac.row_mut(k).copy_from(&(row * self.u_ref));
            }
        }
        (margin, jac)
    }
}

/// Orbit-equivalent scales `(kt, kl)` of physics.md section 7: time and length
/// factors from this model to the paper's orbit (1 and 1 for an orbit model).
pub fn orbit_equivalent_scales(model: &Model) -> (f64, f64) {
    match model.kind() {
        ModelKind::Orbit => (1.0, 1.0),
        ModelKind::Rig => {
            let orbit = Model::new(&ModelParams::Orbit(OrbitParams::default()));
            (orbit.orbit_period_s() / model.orbit_period_s(), orbit.l_m / model.l_m)
        }
    }
}
