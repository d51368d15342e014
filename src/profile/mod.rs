//! Climber profiles L1(t): what the reel is commanded to do during a transit.
//!
//! A profile is defined on `[0, tf]`. Before 0 and after tf the climber is
//! at rest, so a profile whose speed is not zero at an end has a velocity
//! step there; the simulator applies the impulse rule at those instants.

mod constant;
mod quintic;
mod sampled;

pub use constant::{ConstantSpeed, RampError};
pub use sampled::{ProfileError, SampledProfile};

use serde::{Deserialize, Serialize};

/// Commanded climber motion at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProfilePoint {
    /// Tether-1 length L1 [m].
    pub l1_m: f64,
    /// L1dot [m/s].
    pub l1dot_mps: f64,
    /// L1ddot [m/s^2].
    pub l1ddot_mps2: f64,
}

/// An L1(t) profile over one transit.
pub trait Profile: std::fmt::Debug {
    /// Transit time tf [s].
    fn duration_s(&self) -> f64;
    /// L1, L1dot, L1ddot at `t_s` in `[0, tf]`; at the ends, the values
    /// inside the transit (after the start step, before the stop step).
    fn at(&self, t_s: f64) -> ProfilePoint;
}

/// Which way the climber travels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Direction {
    /// Reel to subsatellite: L1 goes from e to L - e.
    Descent,
    /// Subsatellite to reel: L1 goes from L - e to e.
    Ascent,
}

impl Direction {
    /// Start and end L1 [m] of a transit with end margin `e_m` on a tether of length `l_m`.
    pub fn endpoints_m(self, l_m: f64, e_m: f64) -> (f64, f64) {
        match self {
            Self::Descent => (e_m, l_m - e_m),
            Self::Ascent => (l_m - e_m, e_m),
        }
    }
}

/// Writes `profile` as a profile CSV (`t_s,L1_m,L1dot_mps,L1ddot_mps2`),
/// `rows` uniform in time with both ends, as `check-profile`, `simulate`,
/// `run` and `dry-run` read it.
pub fn write_csv(out: impl std::io::Write, profile: &dyn Profile, rows: usize) -> std::io::Result<()> {
    let (n, tf) = (rows.max(2) - 1, profile.duration_s());
    let rows = (0..=n).map(|k| {
        let t = tf * k as f64 / n as f64;
        crate::csv_rows::motion::profile_row(t, &profile.at(t))
    });
    crate::csv_rows::write_all(out, rows)
}
