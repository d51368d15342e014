//! `trajectory.csv` and the JSON summary of a simulated transit.

use std::io::Write;

use serde::Serialize;

use super::Trajectory;

/// Key numbers of a transit, as printed by `tetherlab simulate --json`.
/// Rates "at tf" are before the stop step unless the key says `after_stop`.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Summary {
    /// Transit time [s].
    pub tf_s: f64,
    /// Transit time [orbits].
    pub tf_orbits: f64,
    /// th1 at tf [rad].
    pub theta1_tf_rad: f64,
    /// th2 at tf [rad].
    pub theta2_tf_rad: f64,
    /// th1dot at tf, before the stop step [rad/s].
    pub theta1dot_tf_radps: f64,
    /// th2dot at tf, before the stop step [rad/s].
    pub theta2dot_tf_radps: f64,
    /// th1dot at tf, after the stop step [rad/s].
    pub theta1dot_tf_after_stop_radps: f64,
    /// th2dot at tf, after the stop step [rad/s].
    pub theta2dot_tf_after_stop_radps: f64,
    /// Largest |th1| over the samples [rad].
    pub theta1_peak_abs_rad: f64,
    /// When it occurs [orbits].
    pub theta1_peak_t_orbits: f64,
    /// Largest |th2| over the samples [rad].
    pub theta2_peak_abs_rad: f64,
    /// When it occurs [orbits].
    pub theta2_peak_t_orbits: f64,
    /// Smallest reel force over the samples [N].
    #[serde(rename = "T_min_N")]
    pub t_min_n: f64,
    /// When it occurs [orbits].
    #[serde(rename = "T_min_t_orbits")]
    pub t_min_t_orbits: f64,
    /// Smallest tether-2 tension over the samples [N].
    #[serde(rename = "T2_min_N")]
    pub t2_min_n: f64,
    /// Right-hand-side evaluations of the integrator.
    pub rhs_evaluations: u32,
}

impl Summary {
    /// Summarises a trajectory; `orbit_period_s` converts times to orbits.
    pub fn new(traj: &Trajectory, orbit_period_s: f64) -> Self {
        let orbits = |t: f64| t / orbit_period_s;
        let extreme = |key: &dyn Fn(&super::Sample) -> f64| {
            traj.samples
                .iter()
                .map(|s| (key(s), s.t_s))
                .fold((f64::NEG_INFINITY, 0.0), |a, b| if b.0 > a.0 { b } else { a })
        };
        let th1 = extreme(&|s| s.angles[0].abs());
        let th2 = extreme(&|s| s.angles[1].abs());
        let t_min = extreme(&|s| -s.t_n);
        let t2_min = extreme(&|s| -s.t2_n);
        let (b, a) = (&traj.before_stop, &traj.after_stop);
        Self {
            tf_s: traj.tf_s,
            tf_orbits: orbits(traj.tf_s),
            theta1_tf_rad: b.q[0],
            theta2_tf_rad: b.q[1],
            theta1dot_tf_radps: b.qd[0],
            theta2dot_tf_radps: b.qd[1],
            theta1dot_tf_after_stop_radps: a.qd[0],
            theta2dot_tf_after_stop_radps: a.qd[1],
            theta1_peak_abs_rad: th1.0,
            theta1_peak_t_orbits: orbits(th1.1),
            theta2_peak_abs_rad: th2.0,
            theta2_peak_t_orbits: orbits(th2.1),
            t_min_n: -t_min.0,
            t_min_t_orbits: orbits(t_min.1),
            t2_min_n: -t2_min.0,
            rhs_evaluations: traj.evaluations,
        }
    }
}

/// Writes the trajectory as `trajectory.csv`
/// ([`crate::csv_rows::motion::TrajectoryRow`]), full precision.
pub fn write_trajectory_csv(out: impl Write, traj: &Trajectory, orbit_period_s: f64) -> std::io::Result<()> {
    let rows = traj
        .samples
        .iter()
        .map(|s| crate::csv_rows::motion::trajectory_row(s, orbit_period_s));
    crate::csv_rows::write_all(out, rows)
}
