//! Motion files: a profile (`check-profile`, `simulate`, `run` and `dry-run`
//! read it), a planned profile (`plan`: the profile with the planned angles
//! and reel force) and a simulated trajectory (`simulate`'s `trajectory.csv`).
//! Each row is a tuple of column groups (the csv crate writes a tuple of
//! structs as one row, its header the fields in order), so a column is
//! declared once.

use serde::Serialize;

use crate::profile::ProfilePoint;
use crate::simulate::Sample;

/// A profile CSV row: `t_s, L1_m, L1dot_mps, L1ddot_mps2`.
pub type ProfileRow = (Time, Motion);
/// A planned profile's row: the profile's columns, the librations, `T_N`.
pub type PlanRow = (Time, Motion, Angles, ReelForce);
/// A `trajectory.csv` row: time in seconds and orbits, the motion, the
/// librations, both tensions.
pub type TrajectoryRow = (OrbitTime, Motion, Angles, Tensions);

/// Time from the transit start.
#[derive(Debug, Default, Serialize)]
pub struct Time {
    /// [s].
    pub t_s: f64,
}

/// Time in seconds and in orbits.
#[derive(Debug, Default, Serialize)]
pub struct OrbitTime {
    /// [s].
    pub t_s: f64,
    /// [orbits].
    pub t_orbits: f64,
}

/// The climber's motion.
#[derive(Debug, Default, Serialize)]
pub struct Motion {
    /// L1 [m].
    #[serde(rename = "L1_m")]
    pub l1_m: f64,
    /// L1dot [m/s].
    #[serde(rename = "L1dot_mps")]
    pub l1dot_mps: f64,
    /// L1ddot [m/s^2].
    #[serde(rename = "L1ddot_mps2")]
    pub l1ddot_mps2: f64,
}

/// The librations and their rates.
#[derive(Debug, Default, Serialize)]
pub struct Angles {
    /// th1 [rad].
    pub theta1_rad: f64,
    /// th2 [rad].
    pub theta2_rad: f64,
    /// th1dot [rad/s].
    pub theta1dot_radps: f64,
    /// th2dot [rad/s].
    pub theta2dot_radps: f64,
}

/// The reel's force.
#[derive(Debug, Default, Serialize)]
pub struct ReelForce {
    /// [N] (> 0 pulls the climber toward the reel).
    #[serde(rename = "T_N")]
    pub t_n: f64,
}

/// The reel's force and tether 2's tension.
#[derive(Debug, Default, Serialize)]
pub struct Tensions {
    /// Reel force [N].
    #[serde(rename = "T_N")]
    pub t_n: f64,
    /// Tether-2 tension [N].
    #[serde(rename = "T2_N")]
    pub t2_n: f64,
}

/// The profile row of `p` at `t_s`.
pub fn profile_row(t_s: f64, p: &ProfilePoint) -> ProfileRow {
    (Time { t_s }, motion(p))
}

/// The planned profile's row of `s`.
pub fn plan_row(s: &Sample) -> PlanRow {
    (
        Time { t_s: s.t_s },
        motion(&s.profile),
        angles(s),
        ReelForce { t_n: s.t_n },
    )
}

/// The trajectory row of `s`, with the orbit period `orbit_period_s` [s].
pub fn trajectory_row(s: &Sample, orbit_period_s: f64) -> TrajectoryRow {
    let time = OrbitTime {
        t_s: s.t_s,
        t_orbits: s.t_s / orbit_period_s,
    };
    let tensions = Tensions {
        t_n: s.t_n,
        t2_n: s.t2_n,
    };
    (time, motion(&s.profile), angles(s), tensions)
}

fn motion(p: &ProfilePoint) -> Motion {
    Motion {
        l1_m: p.l1_m,
        l1dot_mps: p.l1dot_mps,
        l1ddot_mps2: p.l1ddot_mps2,
    }
}

fn angles(s: &Sample) -> Angles {
    let a = &s.angles;
    Angles {
        theta1_rad: a[0],
        theta2_rad: a[1],
        theta1dot_radps: a[2],
        theta2dot_radps: a[3],
    }
}
