//! The exact derivative of the prescribed-L1 angular accelerations with
//! respect to the state and the commanded L1ddot, by forward differentiation
//! of [`Model::prescribed`]'s steps (kinematics, mass matrix, bias
//! accelerations, the 2x2 solve), one tangent per variable.
//!
//! Why by hand: the planner needs this Jacobian at every Runge-Kutta stage
//! of its sensitivities, where central differences cost 14 evaluations and
//! 28 sines and cosines (half of a campaign's time). The tangents reuse the
//! base point's sines, cosines, Jacobians and mass matrix; the variables
//! that do not move the bodies (the rates and L1ddot) skip the position terms.

use nalgebra::{Matrix2, Matrix2x3, Matrix3, SMatrix, Vector2, Vector3};

use super::eom::{solve_2x2, Kinematics, Solved};
use super::{Model, State};

/// `d [th1dd, th2dd] / d [th1, th2, L1, th1dot, th2dot, L1dot, L1ddot]`,
/// columns in [1/s^2, 1/s^2, rad/(m s^2), 1/s, 1/s, rad/(m s), rad/m].
pub type AccelJacobian = SMatrix<f64, 2, 7>;

/// A coordinate's derivative of the position-dependent parts.
struct Moves {
    /// `d J_i / d q_col` (J_i's units per unit of q_col).
    dj: [Matrix2x3<f64>; 2],
    /// The unit vector of q_col: the bodies move by `J_i dq`.
    dq: Vector3<f64>,
}

impl Model {
    /// The angular accelerations at `s` under `l1dd_mps2` and their exact
    /// Jacobian ([`AccelJacobian`]'s columns).
    pub fn prescribed_jacobian(&self, s: &State, l1dd_mps2: f64) -> (Vector2<f64>, AccelJacobian) {
        let base = self.solve_angles(s, l1dd_mps2);
        let m_aa = base.mass.fixed_view::<2, 2>(0, 0).into_owned();
        let m_al = Vector2::new(base.mass[(0, 2)], base.mass[(1, 2)]);
        let grads = [self.field_gradient(base.k.d[0]), self.field_gradient(base.k.d[1])];
        let mut jac = AccelJacobian::zeros();
        for col in 0..3 {
            let dsigma = sigma_derivative(self, s, &base.k, col);
            let moves = position_moves(&base.k, s, self.l_m - s.q[2], col);
            let d = self.tangent((s, l1dd_mps2), &base, &moves, &grads, dsigma);
            jac.set_column(col, &d);
        }
        // The rates and L1ddot do not move the bodies: their columns at once,
        // `M_aa^-1 (d rhs_a / d qd)` and `-M_aa^-1 M_al`.
        let inv = inverse_2x2(&m_aa);
        let d_rhs = -self.rate_derivative_of_forces(s, &base.k) - base.mass * self.c_per_s;
        let d_rates = inv * d_rhs.fixed_view::<2, 3>(0, 0);
        jac.fixed_view_mut::<2, 3>(0, 3).copy_from(&d_rates);
        jac.set_column(6, &(-(inv * m_al)));
        (base.thdd, jac)
    }

    /// `d f / d qd` (3 x 3): `sum_i m_i J_i^T (d sigma_i / d qd + 2 W R J_i)`,
    /// R the quarter turn of the Coriolis acceleration.
    fn rate_derivative_of_forces(&self, s: &State, k: &Kinematics) -> Matrix3<f64> {
        let ms = [self.m1_kg, self.m2_kg];
        let d_sigma: [[Vector2<f64>; 2]; 3] = std::array::from_fn(|c| sigma_derivative(self, s, k, 3 + c));
        let mut out = Matrix3::zeros();
        for i in 0..2 {
            let j = &k.jac[i];
            let mut c = Matrix2x3::from_columns(&[d_sigma[0][i], d_sigma[1][i], d_sigma[2][i]]);
            for col in 0..3 {
                c[(0, col)] -= 2.0 * self.w_radps * j[(1, col)];
                c[(1, col)] += 2.0 * self.w_radps * j[(0, col)];
            }
            out += j.transpose() * c * ms[i];
        }
        out
    }

    /// `d thdd` at the base point `b` (state `s` under `l1dd_mps2` [m/s^2])
    /// for coordinate `moves` (its `dJ_i` and unit `dq`), with the bias
    /// accelerations' own derivative `dsigma`; `grads` are the field
    /// gradients at the bodies.
    fn tangent(
        &self,
        (s, l1dd_mps2): (&State, f64),
        b: &Solved,
        moves: &Moves,
        grads: &[Matrix2<f64>; 2],
        dsigma: [Vector2<f64>; 2],
    ) -> Vector2<f64> {
        let ms = [self.m1_kg, self.m2_kg];
        let mut df = Vector3::zeros();
        let mut dmass = Matrix3::zeros();
        for i in 0..2 {
            let j = &b.k.jac[i];
            let dj = &moves.dj[i];
            let dv = dj * s.qd;
            // d(d_i) = J_i dq: the bodies' displacement moves with q.
            let dacc = dsigma[i] - grads[i] * (j * moves.dq) + Vector2::new(-dv.y, dv.x) * (2.0 * self.w_radps);
            dmass += (dj.transpose() * j + j.transpose() * dj) * ms[i];
            df += (dj.transpose() * b.acc[i] + j.transpose() * dacc) * ms[i];
        }
        let drhs = -df - self.c_per_s * (dmass * s.qd);
        let dm_al = Vector2::new(dmass[(0, 2)], dmass[(1, 2)]);
        let dm_aa = dmass.fixed_view::<2, 2>(0, 0).into_owned();
        let db = Vector2::new(drhs[0], drhs[1]) - dm_al * l1dd_mps2 - dm_aa * b.thdd;
        let m_aa = b.mass.fixed_view::<2, 2>(0, 0).into_owned();
        solve_2x2(&m_aa, &db)
    }
}

/// The inverse of the positive definite angular block of M (see `solve_2x2`).
fn inverse_2x2(a: &Matrix2<f64>) -> Matrix2<f64> {
    let det = a[(0, 0)] * a[(1, 1)] - a[(0, 1)] * a[(1, 0)];
    Matrix2::new(a[(1, 1)], -a[(0, 1)], -a[(1, 0)], a[(0, 0)]) / det
}

/// `d J_i / d q_col` and the unit `dq` for a coordinate (`col` < 3).
fn position_moves(k: &Kinematics, s: &State, l2: f64, col: usize) -> Moves {
    let [(s1, c1), (s2, c2)] = k.trig;
    let l1 = s.q[2];
    let z = Matrix2x3::zeros();
    let (dj1, dj2_extra) = match col {
        0 => (Matrix2x3::new(l1 * c1, 0.0, s1, l1 * s1, 0.0, -c1), z),
        1 => (z, Matrix2x3::new(0.0, l2 * c2, -s2, 0.0, l2 * s2, c2)),
        // L2 = L - L1 shortens as L1 grows.
        _ => (
            Matrix2x3::new(s1, 0.0, 0.0, -c1, 0.0, 0.0),
            Matrix2x3::new(0.0, -s2, 0.0, 0.0, c2, 0.0),
        ),
    };
    Moves {
        dj: [dj1, dj1 + dj2_extra],
        dq: Vector3::from_fn(|i, _| f64::from(u8::from(i == col))),
    }
}

/// The derivative of [`Model::bias_accels`]' `sigma_i` (the velocity-product
/// accelerations) with respect to variable `col`.
fn sigma_derivative(model: &Model, s: &State, k: &Kinematics, col: usize) -> [Vector2<f64>; 2] {
    let [(s1, c1), (s2, c2)] = k.trig;
    let (l1, l2) = (s.q[2], model.l_m - s.q[2]);
    let (w1, w2, v) = (s.qd[0], s.qd[1], s.qd[2]);
    // sigma1 = (2 v w1 s1 + l1 w1^2 c1, -2 v w1 c1 + l1 w1^2 s1)
    // sigma2 = sigma1 + (-2 v w2 s2 + l2 w2^2 c2, 2 v w2 c2 + l2 w2^2 s2)
    let (d1, extra) = match col {
        0 => (
            Vector2::new(
                2.0 * v * w1 * c1 - l1 * w1 * w1 * s1,
                2.0 * v * w1 * s1 + l1 * w1 * w1 * c1,
            ),
            Vector2::zeros(),
        ),
        1 => (
            Vector2::zeros(),
            Vector2::new(
                -2.0 * v * w2 * c2 - l2 * w2 * w2 * s2,
                -2.0 * v * w2 * s2 + l2 * w2 * w2 * c2,
            ),
        ),
        2 => (
            Vector2::new(w1 * w1 * c1, w1 * w1 * s1),
            Vector2::new(-w2 * w2 * c2, -w2 * w2 * s2),
        ),
        3 => (
            Vector2::new(2.0 * v * s1 + 2.0 * l1 * w1 * c1, -2.0 * v * c1 + 2.0 * l1 * w1 * s1),
            Vector2::zeros(),
        ),
        4 => (
            Vector2::zeros(),
            Vector2::new(-2.0 * v * s2 + 2.0 * l2 * w2 * c2, 2.0 * v * c2 + 2.0 * l2 * w2 * s2),
        ),
        5 => (
            Vector2::new(2.0 * w1 * s1, -2.0 * w1 * c1),
            Vector2::new(-2.0 * w2 * s2, 2.0 * w2 * c2),
        ),
        _ => (Vector2::zeros(), Vector2::zeros()),
    };
    [d1, d1 + extra]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dynamics::{ModelParams, OrbitParams, RigParams};

    /// Central differences of `prescribed` in every variable, step `h * scale`.
    fn central(model: &Model, s: &State, u: f64, scale: &[f64; 7]) -> AccelJacobian {
        let mut jac = AccelJacobian::zeros();
        for (col, step) in scale.iter().enumerate() {
            let h = 1e-5 * step;
            let shifted = |sign: f64| {
                let (mut t, mut uu) = (*s, u);
                match col {
                    0..=2 => t.q[col] += sign * h,
                    3..=5 => t.qd[col - 3] += sign * h,
                    _ => uu += sign * h,
                }
                model.prescribed(&t, uu).thdd_radps2
            };
            jac.set_column(col, &((shifted(1.0) - shifted(-1.0)) / (2.0 * h)));
        }
        jac
    }

    fn check(model: &Model, states: &[(State, f64)], scale: &[f64; 7]) {
        for (s, u) in states {
            let (thdd, jac) = model.prescribed_jacobian(s, *u);
            let direct = model.prescribed(s, *u).thdd_radps2;
            assert!(
                (thdd - direct).amax() <= 1e-14 * direct.amax().max(1e-300),
                "{thdd} vs {direct}"
            );
            let fd = central(model, s, *u, scale);
            for col in 0..7 {
                let size = (0..7).map(|c| (fd[(0, c)] * scale[c]).abs().max((fd[(1, c)] * scale[c]).abs()));
                let typical = size.fold(0.0, f64::max);
                for row in 0..2 {
                    let err = (jac[(row, col)] - fd[(row, col)]).abs() * scale[col];
                    assert!(
                        err <= 1e-7 * typical,
                        "col {col} row {row}: {} vs {}",
                        jac[(row, col)],
                        fd[(row, col)]
                    );
                }
            }
        }
    }

    fn states(l_m: f64, n: f64) -> Vec<(State, f64)> {
        // Large angles and rates of both signs, the climber anywhere along the tether.
        [
            ([0.3, -0.7, 0.35], [0.8, -1.3, 0.2], 0.4),
            ([-1.1, 0.4, 0.6], [-0.5, 2.0, -0.3], -0.2),
            ([0.05, 0.02, 0.1], [0.01, -0.02, 0.05], 0.0),
        ]
        .iter()
        .map(|&(q, qd, u): &([f64; 3], [f64; 3], f64)| {
            let state = State {
                q: Vector3::new(q[0], q[1], q[2] * l_m),
                qd: Vector3::new(qd[0] * n, qd[1] * n, qd[2] * l_m * n),
            };
            (state, u * l_m * n * n)
        })
        .collect()
    }

    #[test]
    fn the_jacobian_agrees_with_central_differences_on_the_rig_and_the_orbit() {
        for params in [
            ModelParams::Rig(RigParams::default()),
            ModelParams::Orbit(OrbitParams::default()),
        ] {
            let model = Model::new(&params);
            let n = model.orbit_rate_radps;
            let l = model.l_m;
            check(&model, &states(l, n), &[1.0, 1.0, l, n, n, l * n, l * n * n]);
        }
    }
}
