//! Planar dynamics of a two-segment tether with a climber, for the orbit (A)
//! and the inclined turntable rig (B), as stated in `shared/docs/physics.md`.
//!
//! Frame: the rotating frame (a1, a2). The mother ship (or reel) sits at
//! `R a1`; a1 points from the centre (Earth, or main shaft) toward it, a2 along
//! its direction of motion. Coordinates are `q = [th1, th2, L1]` (rad, rad, m):
//! `th > 0` displaces a body toward -a2 (trailing).
//!
//! Both models share one implementation, the vector form of physics.md 2.4:
//! they differ only in the in-plane force field `g(r)`, its potential, the
//! Coriolis rate `W` and the drag coefficient `c`, which [`Model`] holds.

mod eom;
pub mod linear;
mod params;
mod tangent;

pub use eom::{Prescribed, State};
pub use params::{ModelParams, OrbitParams, ParamError, RigParams};
pub use tangent::AccelJacobian;

use nalgebra::{Matrix2, Vector2};

/// The two physical systems.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum ModelKind {
    /// Model A: a TSS on a circular orbit.
    Orbit,
    /// Model B: the inclined turntable rig.
    Rig,
}

impl ModelKind {
    /// `orbit` or `rig`, as in parameter files and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Self::Orbit => "orbit",
            Self::Rig => "rig",
        }
    }
}

impl ModelParams {
    /// Which model these parameters describe.
    pub fn kind(&self) -> ModelKind {
        match self {
            Self::Orbit(_) => ModelKind::Orbit,
            Self::Rig(_) => ModelKind::Rig,
        }
    }
}

/// A ready-to-evaluate model: parameters reduced to what the equations use.
#[derive(Debug, Clone)]
pub struct Model {
    /// Climber mass m1 [kg].
    pub m1_kg: f64,
    /// Subsatellite mass m2 [kg].
    pub m2_kg: f64,
    /// Total tether length L [m].
    pub l_m: f64,
    /// End margin e [m].
    pub e_m: f64,
    /// Mother (reel) distance from the rotation centre R [m].
    pub r_m: f64,
    /// In-plane rotation rate W driving Coriolis forces [rad/s]:
    /// Omega for the orbit, omega cos(phi) for the rig.
    pub w_radps: f64,
    /// The rate that defines one "orbit" [rad/s]: Omega, or the table rate omega.
    pub orbit_rate_radps: f64,
    /// Viscous drag per unit mass, relative to the rotating frame [1/s].
    pub c_per_s: f64,
    /// The reel's acceleration limit [m/s^2] on the rig (`None` for the
    /// orbit): its constant-speed transit ramps at it.
    pub reel_accel_mps2: Option<f64>,
    field: Field,
}

/// The in-plane specific force field (gravity plus centrifugal).
#[derive(Debug, Clone, Copy)]
enum Field {
    /// Exact point-mass gravity in a frame rotating at `omega2 = Omega^2`.
    Orbit { mu_m3ps2: f64, omega2: f64 },
    /// Uniform downhill gravity `g sin(phi)` plus the centrifugal field of
    /// the tilted rotation `omega z`: `(-G + omega^2 cos^2 phi x, omega^2 y)`.
    Rig {
        g_in_plane_mps2: f64,
        wc2: f64,
        omega2: f64,
    },
}

impl Model {
    /// Builds the model from validated parameters.
    pub fn new(params: &ModelParams) -> Self {
        // The bodies and the tether, the same in both systems: [m1, m2, L, e, R].
        let [m1_kg, m2_kg, l_m, e_m, r_m] = match params {
            ModelParams::Orbit(p) => [p.m1_kg, p.m2_kg, p.l_m, p.e_m, p.r_m],
            ModelParams::Rig(p) => [p.m1_kg, p.m2_kg, p.l_m, p.e_m, p.r_m],
        };
        let (w_radps, orbit_rate_radps, c_per_s, reel_accel_mps2, field) = match params {
            ModelParams::Orbit(p) => {
                let omega = (p.mu_m3ps2 / p.r_m.powi(3)).sqrt();
                let field = Field::Orbit {
                    mu_m3ps2: p.mu_m3ps2,
                    omega2: omega * omega,
                };
                (omega, omega, 0.0, None, field)
            }
            ModelParams::Rig(p) => {
                let (s, c) = p.phi_deg.to_radians().sin_cos();
                let w = p.omega_radps;
                let field = Field::Rig {
                    g_in_plane_mps2: p.g_mps2 * s,
                    wc2: w * w * c * c,
                    omega2: w * w,
                };
                (w * c, w, p.drag_per_s(), Some(p.reel_max_accel_mps2), field)
            }
        };
        Self {
            m1_kg,
            m2_kg,
            l_m,
            e_m,
            r_m,
            w_radps,
            orbit_rate_radps,
            c_per_s,
            reel_accel_mps2,
            field,
        }
    }

    /// Which system this is.
    pub fn kind(&self) -> ModelKind {
        match self.field {
            Field::Orbit { .. } => ModelKind::Orbit,
            Field::Rig { .. } => ModelKind::Rig,
        }
    }

    /// One orbit (or table revolution) [s].
    pub fn orbit_period_s(&self) -> f64 {
        std::f64::consts::TAU / self.orbit_rate_radps
    }

    /// Specific in-plane force (gravity + centrifugal) [m/s^2] on a body
    /// displaced by `d` [m] from the mother, i.e. at `r = R a1 + d`.
    ///
    /// The orbit uses `Omega^2 r (1 - (R/|r|)^3)` with the cancellation-free
    /// `-expm1(-1.5 log1p(u))`, `u = (2 R dx + |d|^2) / R^2`.
    pub fn field_accel(&self, d: Vector2<f64>) -> Vector2<f64> {
        let r = Vector2::new(self.r_m + d.x, d.y);
        match self.field {
            Field::Orbit { omega2, .. } => {
                let factor = -(-1.5 * self.rel_radius_sq(d).ln_1p()).exp_m1();
                r * (omega2 * factor)
            }
            Field::Rig {
                g_in_plane_mps2,
                wc2,
                omega2,
            } => Vector2::new(-g_in_plane_mps2 + wc2 * r.x, omega2 * r.y),
        }
    }

    /// `d field_accel / d d` [1/s^2] at displacement `d`: constant on the
    /// rig; on the orbit `Omega^2 (f I + 3 (1 - f) r r^T / |r|^2)` with
    /// `f = 1 - (R/|r|)^3` the factor of [`Model::field_accel`].
    pub fn field_gradient(&self, d: Vector2<f64>) -> Matrix2<f64> {
        match self.field {
            Field::Orbit { omega2, .. } => {
                let u = self.rel_radius_sq(d);
                let factor = -(-1.5 * u.ln_1p()).exp_m1();
                let r = Vector2::new(self.r_m + d.x, d.y);
                let rho2 = self.r_m * self.r_m * (1.0 + u);
                (Matrix2::identity() * factor + r * r.transpose() * (3.0 * (1.0 - factor) / rho2)) * omega2
            }
            Field::Rig { wc2, omega2, .. } => Matrix2::new(wc2, 0.0, 0.0, omega2),
        }
    }

    /// Effective potential per unit mass [J/kg] at displacement `d` from the
    /// mother, up to a constant that does not depend on the position.
    ///
    /// Orbit: `mu/R (1 - R/rho) - Omega^2 (rho^2 - R^2)/2`, which is
    /// `-mu/rho - Omega^2 rho^2/2` plus a constant, without cancellation.
    pub fn potential_per_kg(&self, d: Vector2<f64>) -> f64 {
        match self.field {
            Field::Orbit { mu_m3ps2, omega2 } => {
                let u = self.rel_radius_sq(d);
                let one_minus_r_over_rho = -(-0.5 * u.ln_1p()).exp_m1();
                mu_m3ps2 / self.r_m * one_minus_r_over_rho - 0.5 * omega2 * self.r_m * self.r_m * u
            }
            Field::Rig {
                g_in_plane_mps2,
                wc2,
                omega2,
            } => {
                let x = self.r_m + d.x;
                g_in_plane_mps2 * x - 0.5 * (wc2 * x * x + omega2 * d.y * d.y)
            }
        }
    }

    /// `(|r|^2 - R^2) / R^2` for `r = R a1 + d`.
    fn rel_radius_sq(&self, d: Vector2<f64>) -> f64 {
        (2.0 * self.r_m * d.x + d.norm_squared()) / (self.r_m * self.r_m)
    }
}
