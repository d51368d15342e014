//! The paper's twelve cases (Table 1, Figs 7-10): constant-speed and optimal
//! transits, ascent and descent, tf = 0.6, 0.8, 1.0 orbits, each followed by
//! two orbits with the climber parked to measure the residual libration.

use serde::Serialize;

use crate::dynamics::Model;
use crate::plan::{plan, PlanError, PlanRequest};
use crate::profile::{Direction, Profile};
use crate::simulate::{simulate, SimOptions, Trajectory};

/// The paper's transit times [orbits].
pub const PAPER_TF_ORBITS: [f64; 3] = [0.6, 0.8, 1.0];

/// Orbits observed after arrival.
pub const OBSERVE_ORBITS: f64 = 2.0;

/// Terminal angles and residual libration of one transit.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Metrics {
    /// th1 at arrival [rad].
    pub theta1_tf_rad: f64,
    /// th2 at arrival [rad].
    pub theta2_tf_rad: f64,
    /// Largest |th1| over the observation after arrival [rad].
    pub residual_theta1_rad: f64,
    /// Largest |th2| over the observation after arrival [rad].
    pub residual_theta2_rad: f64,
}

/// One case: both profiles on one model.
#[derive(Debug, Clone)]
pub struct Case {
    /// Direction.
    pub direction: Direction,
    /// Transit time [orbits].
    pub tf_orbits: f64,
    /// Constant-speed transit and observation.
    pub constant: Trajectory,
    /// Optimal transit (paper variant) and observation.
    pub optimal: Trajectory,
    /// Its cost J.
    pub j_optimal: f64,
    /// Planner wall time [s].
    pub plan_wall_s: f64,
}

impl Metrics {
    /// From a trajectory that continues after the stop.
    pub fn of(traj: &Trajectory) -> Self {
        let after = &traj.samples[traj.tf_index..];
        let peak = |i: usize| after.iter().map(|s| s.angles[i].abs()).fold(0.0, f64::max);
        Self {
            theta1_tf_rad: traj.before_stop.q[0],
            theta2_tf_rad: traj.before_stop.q[1],
            residual_theta1_rad: peak(0),
            residual_theta2_rad: peak(1),
        }
    }
}

/// Plans and simulates one case with the paper's weights and terminal conditions.
pub fn run_case(model: &Model, direction: Direction, tf_orbits: f64) -> Result<Case, PlanError> {
    let period = model.orbit_period_s();
    let tf_s = tf_orbits * period;
    let opts = SimOptions {
        samples: 601,
        observe_s: OBSERVE_ORBITS * period,
        ..SimOptions::default()
    };
    let sim = |p: &dyn Profile| simulate(model, p, &opts).map_err(|e| PlanError::Qp(format!("simulation failed: {e}")));
    let constant =
        crate::check::reel_constant_speed(model, direction, tf_s).map_err(|e| PlanError::Invalid(e.to_string()))?;
    let constant = sim(&constant)?;
    let planned = plan(model, &PlanRequest::new(direction, tf_s))?;
    let optimal = sim(&planned.profile())?;
    Ok(Case {
        direction,
        tf_orbits,
        constant,
        optimal,
        j_optimal: planned.j,
        plan_wall_s: planned.wall_s,
    })
}
