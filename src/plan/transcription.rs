//! The discretised transit: control `u = L1ddot` piecewise linear on a
//! uniform grid of N intervals, state `x = [th1, th2, th1dot, th2dot, L1, L1dot]`
//! integrated by the DOP853 8th-order formula at a fixed step (a few substeps
//! per interval), with the exact derivative of that discrete map with
//! respect to the N + 1 control nodes (forward sensitivities through the
//! Runge-Kutta stages).
//!
//! A fixed step makes the discrete J a smooth function of the controls, so
//! Gauss-Newton converges and finite differences agree with the gradient;
//! `tetherlab simulate` re-integrates the result adaptively as a check.

use nalgebra::{DMatrix, DVector, RowDVector, SVector, Vector3};

use crate::dynamics::{Model, State};
use crate::ode::tableau::{A, B, C, N_STAGES};

/// `[th1, th2, th1dot, th2dot, L1, L1dot]` [rad, rad/s, m, m/s].
pub type X = SVector<f64, 6>;

/// A uniform control grid.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Grid {
    /// Transit time [s].
    pub tf_s: f64,
    /// Control intervals.
    pub intervals: usize,
    /// Integration substeps per interval.
    pub substeps: usize,
}

/// The transit for given control nodes, with sensitivities.
#[derive(Debug, Clone)]
pub struct Evaluation {
    /// State at each control node (N + 1 of them).
    pub nodes: Vec<X>,
    /// `d x(t_k) / d u` at each node (6 x (N + 1)), when requested.
    pub node_sens: Vec<DMatrix<f64>>,
    /// `d x(tf) / d u`.
    pub final_sens: DMatrix<f64>,
}

impl Grid {
    /// Interval length [s].
    pub fn h_s(&self) -> f64 {
        self.tf_s / self.intervals as f64
    }

    /// Node times [s].
    pub fn node_times_s(&self) -> Vec<f64> {
        (0..=self.intervals)
            .map(|k| self.tf_s * k as f64 / self.intervals as f64)
            .collect()
    }
}

/// Right-hand side `dx/dt` for control value `u` [m/s^2].
pub fn rhs(model: &Model, x: &X, u: f64) -> X {
    let s = State {
        q: Vector3::new(x[0], x[1], x[4]),
        qd: Vector3::new(x[2], x[3], x[5]),
    };
    let thdd = model.prescribed(&s, u).thdd_radps2;
    X::new(x[2], x[3], thdd[0], thdd[1], x[5], u)
}

/// Reel force T [N] at state `x` with control `u`.
pub fn reel_force(model: &Model, x: &X, u: f64) -> f64 {
    let s = State {
        q: Vector3::new(x[0], x[1], x[4]),
        qd: Vector3::new(x[2], x[3], x[5]),
    };
    model.prescribed(&s, u).t_n
}

/// Central-difference gradient of `g(x, u)` with respect to `[x; u]` (7
/// entries), for the tension path bound (once per node, not per stage).
/// Steps are `1e-5 * scale[i]`, so the error is about 1e-10 relative.
pub fn gradient_xu(g: impl Fn(&X, f64) -> f64, x: &X, u: f64, scale: &[f64; 7]) -> [f64; 7] {
    std::array::from_fn(|i| {
        let h = 1e-5 * scale[i];
        let (mut xp, mut xm, mut up, mut um) = (*x, *x, u, u);
        if i < 6 {
            xp[i] += h;
            xm[i] -= h;
        } else {
            up += h;
            um -= h;
        }
        (g(&xp, up) - g(&xm, um)) / (2.0 * h)
    })
}

/// Derivative with respect to the controls p of `g(x(p), u(p))`, from the
/// gradient `g_xu` of g in `[x; u]`, the state sensitivity `sens = dx/dp`
/// (6 x P) and the nonzero entries `(j, du/dp_j)` of the control's derivative.
pub fn chain_rule(sens: &DMatrix<f64>, g_xu: &[f64; 7], du: &[(usize, f64)]) -> RowDVector<f64> {
    let mut row = sens.row(0) * g_xu[0];
    for (i, gi) in g_xu.iter().enumerate().take(6).skip(1) {
        row += sens.row(i) * *gi;
    }
    for &(j, d) in du {
        row[j] += g_xu[6] * d;
    }
    row
}

/// Columns of [`crate::dynamics::AccelJacobian`] for `[x; u]` in this
/// module's order `[th1, th2, th1dot, th2dot, L1, L1dot, u]`.
const JAC_COLUMN: [usize; 7] = [0, 1, 3, 4, 2, 5, 6];

/// One stage's derivative `k = f(xs, u(s))` and its sensitivity to the
/// control nodes, `ks = d k / d u`, from the stage state's `dxs` (only the
/// first `active` columns: the nodes up to `k + 1`, the others are zero);
/// the control is `(1 - s) u_k + s u_{k+1}` in interval `k`.
fn stage_sens(
    model: &Model,
    ks: &mut DMatrix<f64>,
    dxs: &DMatrix<f64>,
    (xs, us): (&X, f64),
    (k, s, active): (usize, f64, usize),
) -> X {
    let mut ks = ks.columns_mut(0, active);
    let dxs = dxs.columns(0, active);
    // Rows 0, 1: d(th_dot); rows 4: d(L1dot); row 5: du/dp (hat functions).
    ks.row_mut(0).copy_from(&dxs.row(2));
    ks.row_mut(1).copy_from(&dxs.row(3));
    ks.row_mut(4).copy_from(&dxs.row(5));
    ks.row_mut(5).fill(0.0);
    ks[(5, k)] = 1.0 - s;
    ks[(5, k + 1)] = s;
    let state = State {
        q: Vector3::new(xs[0], xs[1], xs[4]),
        qd: Vector3::new(xs[2], xs[3], xs[5]),
    };
    let (thdd, jac) = model.prescribed_jacobian(&state, us);
    for row in 0..2 {
        let g: [f64; 7] = std::array::from_fn(|i| jac[(row, JAC_COLUMN[i])]);
        // `chain_rule(dxs, g, ...)`, written in place.
        let mut out = ks.row_mut(2 + row);
        out.zip_apply(&dxs.row(0), |y, v| *y = v * g[0]);
        for (i, gi) in g.iter().enumerate().take(6).skip(1) {
            out.zip_apply(&dxs.row(i), |y, v| *y += v * *gi);
        }
        out[k] += g[6] * (1.0 - s);
        out[k + 1] += g[6] * s;
    }
    X::new(xs[2], xs[3], thdd[0], thdd[1], xs[5], us)
}

/// Integrates from `x0` with control nodes `u` (N + 1 values), returning node
/// states and (`with_sens`) `dx/du`; `keep_node_sens` keeps it at every node.
pub fn evaluate(
    model: &Model,
    grid: &Grid,
    x0: &X,
    u: &DVector<f64>,
    with_sens: bool,
    keep_node_sens: bool,
) -> Evaluation {
    let n = grid.intervals;
    let p = n + 1;
    let hs = grid.h_s() / grid.substeps as f64;
    let mut x = *x0;
    let p = if with_sens { p } else { 0 };
    let mut sens = DMatrix::<f64>::zeros(6, p);
    let mut nodes = Vec::with_capacity(p);
    let mut node_sens = Vec::new();
    nodes.push(x);
    if keep_node_sens {
        node_sens.push(sens.clone());
    }
    let mut k_val = [X::zeros(); N_STAGES];
    let mut k_sens: Vec<DMatrix<f64>> = vec![DMatrix::zeros(6, p); N_STAGES];
    // The stage's sensitivity, updated in place (no allocation per stage).
    let mut dxs = DMatrix::<f64>::zeros(6, p);
    for k in 0..n {
        // In interval k only the nodes up to k + 1 have moved the state yet.
        let active = if with_sens { k + 2 } else { 0 };
        for m in 0..grid.substeps {
            // Control inside the interval: u(s) = (1 - s) u_k + s u_{k+1}, s in [0, 1].
            let s0 = m as f64 / grid.substeps as f64;
            for st in 0..N_STAGES {
                let mut xs = x;
                if with_sens {
                    dxs.columns_mut(0, active).copy_from(&sens.columns(0, active));
                }
                for j in 0..st {
                    if A[st][j] != 0.0 {
                        xs += k_val[j] * (hs * A[st][j]);
                        if with_sens {
                            let a = hs * A[st][j];
                            dxs.columns_mut(0, active)
                                .zip_apply(&k_sens[j].columns(0, active), |y, v| *y += v * a);
                        }
                    }
                }
                let s = s0 + C[st] / grid.substeps as f64;
                let us = (1.0 - s) * u[k] + s * u[k + 1];
                k_val[st] = if with_sens {
                    stage_sens(model, &mut k_sens[st], &dxs, (&xs, us), (k, s, active))
                } else {
                    rhs(model, &xs, us)
                };
            }
            for st in 0..N_STAGES {
                if B[st] != 0.0 {
                    x += k_val[st] * (hs * B[st]);
                    if with_sens {
                        let b = hs * B[st];
                        sens.columns_mut(0, active)
                            .zip_apply(&k_sens[st].columns(0, active), |y, v| *y += v * b);
                    }
                }
            }
        }
        nodes.push(x);
        if keep_node_sens {
            node_sens.push(sens.clone());
        }
    }
    Evaluation {
        nodes,
        node_sens,
        final_sens: sens,
    }
}
