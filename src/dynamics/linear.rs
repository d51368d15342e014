//! Small librations about `th1 = th2 = 0` with L1 fixed (physics.md 4.2)
//! and the table inclination that matches the orbit (section 5, eq. 47).
//!
//! These formulas are written from the closed forms of physics.md, not by
//! differentiating [`Model::nonlinear`], so tests can hold one against the other.

use nalgebra::{Matrix2, Vector2};

use super::{Field, Model, RigParams};

/// One mode of the linearised system `M0 thdd + K th = 0`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Mode {
    /// Angular frequency [rad/s].
    pub w_radps: f64,
    /// Mode shape `[th1, th2]`, scaled so its largest entry is 1.
    pub shape: Vector2<f64>,
}

impl Model {
    /// Linearised mass matrix `M0` at `th = 0` [kg m^2].
    pub fn linear_mass(&self, l1_m: f64) -> Matrix2<f64> {
        let (m1, m2, l2) = (self.m1_kg, self.m2_kg, self.l_m - l1_m);
        Matrix2::new((m1 + m2) * l1_m * l1_m, m2 * l1_m * l2, m2 * l1_m * l2, m2 * l2 * l2)
    }

    /// Linearised stiffness `K` at `th = 0` [N m / rad].
    pub fn linear_stiffness(&self, l1_m: f64) -> Matrix2<f64> {
        let (m1, m2, l, r) = (self.m1_kg, self.m2_kg, self.l_m, self.r_m);
        let (l1, l2) = (l1_m, l - l1_m);
        match self.field {
            Field::Orbit { mu_m3ps2, omega2 } => {
                let kl = mu_m3ps2 / (r - l).powi(3) - omega2;
                let k1 = mu_m3ps2 / (r - l1).powi(3) - omega2;
                let k12 = m2 * l1 * l2 * kl;
                Matrix2::new(
                    l1 * (m1 * r * k1 + m2 * (r - l2) * kl),
                    k12,
                    k12,
                    m2 * l2 * (r - l1) * kl,
                )
            }
            Field::Rig {
                g_in_plane_mps2: g,
                wc2,
                omega2,
            } => {
                let ws2 = omega2 - wc2;
                let sin2 = ws2 / omega2;
                let k12 = -m2 * omega2 * l1 * l2;
                Matrix2::new(
                    l1 * ((m1 + m2) * (g - r * wc2) - m1 * ws2 * l1 - m2 * omega2 * (l * sin2 - l2)),
                    k12,
                    k12,
                    m2 * l2 * (g - omega2 * (r * wc2 / omega2 + l * sin2 - l1)),
                )
            }
        }
    }

    /// Both modes at fixed L1, slow first, from `det(K - w^2 M0) = 0`.
    /// `None` if a mode is unstable (w^2 <= 0).
    pub fn linear_modes(&self, l1_m: f64) -> Option<[Mode; 2]> {
        let m = self.linear_mass(l1_m);
        let k = self.linear_stiffness(l1_m);
        let a = m.determinant();
        let b = -(k[(0, 0)] * m[(1, 1)] + k[(1, 1)] * m[(0, 0)] - 2.0 * k[(0, 1)] * m[(0, 1)]);
        let c = k.determinant();
        let disc = (b * b - 4.0 * a * c).max(0.0).sqrt();
        // Numerically stable roots of a x^2 + b x + c = 0 (b < 0 here).
        let big = (-b + disc) / (2.0 * a);
        let small = c / (a * big);
        if small <= 0.0 {
            return None;
        }
        Some([small, big].map(|w2| {
            let row = (k - m * w2).row(0).into_owned();
            let shape = Vector2::new(-row[1], row[0]);
            let shape = shape / shape.amax();
            Mode {
                w_radps: w2.sqrt(),
                shape,
            }
        }))
    }

    /// Libration frequency of a single pendulum of length `l_m` hanging from
    /// the mother [rad/s] (the limit L1 -> 0 or L1 -> L).
    pub fn pendulum_frequency(&self, l_m: f64) -> f64 {
        let r = self.r_m;
        let w2 = match self.field {
            Field::Orbit { mu_m3ps2, omega2 } => r / l_m * (mu_m3ps2 / (r - l_m).powi(3) - omega2),
            Field::Rig {
                g_in_plane_mps2,
                wc2,
                omega2,
            } => (g_in_plane_mps2 - r * wc2) / l_m - (omega2 - wc2),
        };
        w2.sqrt()
    }
}

/// Table inclination [rad] whose single-pendulum restoring torque matches
/// the orbit's linear gravity gradient with `Omega = omega` (eq. 47, with the
/// sign errors of the paper's eq. 46 corrected; physics.md section 5).
pub fn inclination_eq47_rad(p: &RigParams) -> f64 {
    inclination(p, p.r_m - p.l_m)
}

/// Variant of eq. 47 with the emulated orbital rate taken as
/// `Omega = omega cos(phi)`, the in-plane rate that drives Coriolis forces.
pub fn inclination_coriolis_matched_rad(p: &RigParams) -> f64 {
    inclination(p, p.r_m + 2.0 * p.l_m)
}

/// Root of `a w^2 s^2 + g s - (R + 3L) w^2 = 0` for `s = sin(phi)`.
fn inclination(p: &RigParams, a_m: f64) -> f64 {
    let (g, w2) = (p.g_mps2, p.omega_radps * p.omega_radps);
    let s = (-g + (g * g + 4.0 * w2 * w2 * a_m * (p.r_m + 3.0 * p.l_m)).sqrt()) / (2.0 * a_m * w2);
    s.asin()
}
