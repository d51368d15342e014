//! Equations of motion `M(q) qdd + f(q, qd) = [0, 0, -T] - c M(q) qd`
//! (physics.md sections 2-4), in the vector form of section 2.4.

use nalgebra::{Matrix2, Matrix2x3, Matrix3, Vector2, Vector3};

use super::Model;

/// Generalized coordinates and rates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct State {
    /// `[th1, th2, L1]` [rad, rad, m].
    pub q: Vector3<f64>,
    /// `[th1dot, th2dot, L1dot]` [rad/s, rad/s, m/s].
    pub qd: Vector3<f64>,
}

/// Result of the prescribed-L1 dynamics at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Prescribed {
    /// Angular accelerations `[th1dd, th2dd]` [rad/s^2].
    pub thdd_radps2: Vector2<f64>,
    /// Reel force T on the climber along tether-1 [N]; T > 0 pulls it toward the mother.
    pub t_n: f64,
    /// Tension of tether-2 [N]; must stay > 0 for a taut tether.
    pub t2_n: f64,
}

/// The prescribed-L1 dynamics at one state up to the angular accelerations:
/// what [`Model::prescribed`] and its derivative (`tangent.rs`) both start from.
pub(super) struct Solved {
    /// The kinematics (sines and cosines, J_i, displacements).
    pub(super) k: Kinematics,
    /// The mass matrix M [kg m^2, kg m, kg].
    pub(super) mass: Matrix3<f64>,
    /// The bias accelerations `sigma_i + cor_i - g(r_i)` [m/s^2].
    pub(super) acc: [Vector2<f64>; 2],
    /// `-f - c M qd` [N m, N m, N].
    pub(super) rhs: Vector3<f64>,
    /// The angular accelerations [rad/s^2].
    pub(super) thdd: Vector2<f64>,
}

/// Per-body kinematics in the rotating frame.
pub(super) struct Kinematics {
    /// Displacement of body i from the mother [m].
    pub(super) d: [Vector2<f64>; 2],
    /// `rdot_i = J_i qd`.
    pub(super) jac: [Matrix2x3<f64>; 2],
    /// `(sin, cos)` of th1 and th2: computed once per state (the sines and
    /// cosines were a fifth of a campaign's time, at seven per evaluation).
    pub(super) trig: [(f64, f64); 2],
}

impl Model {
    /// Mass matrix `M(q) = sum_i m_i J_i^T J_i` [kg m^2, kg m, kg].
    pub fn mass_matrix(&self, q: &Vector3<f64>) -> Matrix3<f64> {
        self.mass_of(&self.kinematics(q))
    }

    /// Nonlinear vector `f(q, qd) = sum_i m_i J_i^T (sigma_i + cor_i - g(r_i))`
    /// (Coriolis, centripetal, gravity and centrifugal terms; no drag).
    pub fn nonlinear(&self, s: &State) -> Vector3<f64> {
        let k = self.kinematics(&s.q);
        self.generalized(&k, &self.bias_accels(s, &k))
    }

    /// Angular accelerations, reel force and tether-2 tension when L1(t) is
    /// prescribed: rows 1-2 of the EOM give `thdd`, row 3 gives T
    /// (physics.md section 3). `l1dd_mps2` is the commanded L1ddot.
    pub fn prescribed(&self, s: &State, l1dd_mps2: f64) -> Prescribed {
        let Solved {
            k,
            mass,
            acc,
            rhs,
            thdd,
        } = self.solve_angles(s, l1dd_mps2);
        let qdd = Vector3::new(thdd[0], thdd[1], l1dd_mps2);
        let t_n = -((mass.row(2) * qdd)[0] - rhs[2]);

        // Newton's law on m2 along tether-2: m2 (a2 - g(r2) + c rdot2) = T2 (cos th2, sin th2).
        let rdot2 = k.jac[1] * s.qd;
        let a2 = k.jac[1] * qdd + acc[1] + rdot2 * self.c_per_s;
        let (s2, c2) = k.trig[1];
        let t2_n = self.m2_kg * a2.dot(&Vector2::new(c2, s2));
        Prescribed {
            thdd_radps2: thdd,
            t_n,
            t2_n,
        }
    }

    /// Rows 1-2 of the EOM solved for `thdd` with L1ddot prescribed.
    pub(super) fn solve_angles(&self, s: &State, l1dd_mps2: f64) -> Solved {
        let k = self.kinematics(&s.q);
        let mass = self.mass_of(&k);
        let acc = self.bias_accels(s, &k);
        let f = self.generalized(&k, &acc);
        let rhs = -f - self.c_per_s * (mass * s.qd);
        let m_aa = mass.fixed_view::<2, 2>(0, 0).into_owned();
        let m_al = Vector2::new(mass[(0, 2)], mass[(1, 2)]);
        let b = Vector2::new(rhs[0], rhs[1]) - m_al * l1dd_mps2;
        let thdd = solve_2x2(&m_aa, &b);
        Solved {
            k,
            mass,
            acc,
            rhs,
            thdd,
        }
    }

    /// Jacobi function `h = qd^T M qd / 2 + V_eff(q)` [J] (physics.md 4.1),
    /// with V_eff referred to a position-independent constant. Conserved
    /// when L1 is fixed and c = 0; otherwise `dh/dt = -T L1dot - c qd^T M qd`.
    pub fn jacobi(&self, s: &State) -> f64 {
        0.5 * s.qd.dot(&(self.mass_matrix(&s.q) * s.qd)) + self.potential(&s.q)
    }

    /// Effective potential `V_eff(q)` [J], up to a constant (see [`Model::jacobi`]).
    pub fn potential(&self, q: &Vector3<f64>) -> f64 {
        let d = self.displacements(q);
        self.m1_kg * self.potential_per_kg(d[0]) + self.m2_kg * self.potential_per_kg(d[1])
    }

    /// Angular rates just after L1dot jumps to `new_l1dot_mps` at fixed q:
    /// `M_aa d(thdot) = -M_al dL1dot` (the impulse rule of physics.md section 3).
    pub fn velocity_step(&self, s: &State, new_l1dot_mps: f64) -> State {
        let mass = self.mass_matrix(&s.q);
        let dl = new_l1dot_mps - s.qd[2];
        let m_aa = mass.fixed_view::<2, 2>(0, 0).into_owned();
        let dth = solve_2x2(&m_aa, &(-Vector2::new(mass[(0, 2)], mass[(1, 2)]) * dl));
        State {
            q: s.q,
            qd: Vector3::new(s.qd[0] + dth[0], s.qd[1] + dth[1], new_l1dot_mps),
        }
    }

    /// Displacements of climber and subsatellite from the mother [m], frame (a1, a2).
    pub fn displacements(&self, q: &Vector3<f64>) -> [Vector2<f64>; 2] {
        let (s1, c1) = q[0].sin_cos();
        let (s2, c2) = q[1].sin_cos();
        let (l1, l2) = (q[2], self.l_m - q[2]);
        let d1 = Vector2::new(-l1 * c1, -l1 * s1);
        [d1, d1 + Vector2::new(-l2 * c2, -l2 * s2)]
    }

    /// `sum_i m_i J_i^T J_i`.
    pub(super) fn mass_of(&self, k: &Kinematics) -> Matrix3<f64> {
        self.m1_kg * k.jac[0].transpose() * k.jac[0] + self.m2_kg * k.jac[1].transpose() * k.jac[1]
    }

    /// Generalized force of per-unit-mass accelerations: `sum_i m_i J_i^T a_i`.
    pub(super) fn generalized(&self, k: &Kinematics, a: &[Vector2<f64>; 2]) -> Vector3<f64> {
        self.m1_kg * k.jac[0].transpose() * a[0] + self.m2_kg * k.jac[1].transpose() * a[1]
    }

    pub(super) fn kinematics(&self, q: &Vector3<f64>) -> Kinematics {
        let (s1, c1) = q[0].sin_cos();
        let (s2, c2) = q[1].sin_cos();
        let (l1, l2) = (q[2], self.l_m - q[2]);
        let j1 = Matrix2x3::new(l1 * s1, 0.0, -c1, -l1 * c1, 0.0, -s1);
        let j2 = j1 + Matrix2x3::new(0.0, l2 * s2, c2, 0.0, -l2 * c2, s2);
        // As `displacements`, from the same sines and cosines.
        let d1 = Vector2::new(-l1 * c1, -l1 * s1);
        Kinematics {
            d: [d1, d1 + Vector2::new(-l2 * c2, -l2 * s2)],
            jac: [j1, j2],
            trig: [(s1, c1), (s2, c2)],
        }
    }

    /// `sigma_i + cor_i - g(r_i)`: the part of each body's acceleration not
    /// proportional to qdd, minus the field (physics.md 2.4).
    pub(super) fn bias_accels(&self, s: &State, k: &Kinematics) -> [Vector2<f64>; 2] {
        let [(s1, c1), (s2, c2)] = k.trig;
        let (l1, l2) = (s.q[2], self.l_m - s.q[2]);
        let (th1d, th2d, l1d) = (s.qd[0], s.qd[1], s.qd[2]);
        let sigma1 = Vector2::new(
            2.0 * l1d * th1d * s1 + l1 * th1d * th1d * c1,
            -2.0 * l1d * th1d * c1 + l1 * th1d * th1d * s1,
        );
        let sigma2 = sigma1
            + Vector2::new(
                -2.0 * l1d * th2d * s2 + l2 * th2d * th2d * c2,
                2.0 * l1d * th2d * c2 + l2 * th2d * th2d * s2,
            );
        let sigma = [sigma1, sigma2];
        std::array::from_fn(|i| {
            let v = k.jac[i] * s.qd;
            let coriolis = Vector2::new(-v.y, v.x) * (2.0 * self.w_radps);
            sigma[i] + coriolis - self.field_accel(k.d[i])
        })
    }
}

/// Solves a 2x2 system by Cramer's rule; `a` is the positive definite
/// angular block of M, with `det = m2 L1^2 L2^2 (m1 + m2 s12^2) > 0`.
pub(super) fn solve_2x2(a: &Matrix2<f64>, b: &Vector2<f64>) -> Vector2<f64> {
    let det = a[(0, 0)] * a[(1, 1)] - a[(0, 1)] * a[(1, 0)];
    Vector2::new(
        (a[(1, 1)] * b[0] - a[(0, 1)] * b[1]) / det,
        (a[(0, 0)] * b[1] - a[(1, 0)] * b[0]) / det,
    )
}
