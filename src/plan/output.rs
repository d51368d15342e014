//! What `tetherlab plan` writes: the profile CSV and its JSON report.

use std::io::Write;

use serde::Serialize;

use super::{Plan, PlanRequest};
use crate::check::Violation;
use crate::dynamics::ModelParams;
use crate::simulate::Trajectory;

/// Terminal state at tf [rad, rad/s, m, m/s].
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct TerminalState {
    /// th1(tf).
    pub theta1_rad: f64,
    /// th2(tf).
    pub theta2_rad: f64,
    /// th1dot(tf).
    pub theta1dot_radps: f64,
    /// th2dot(tf).
    pub theta2dot_radps: f64,
    /// L1(tf).
    pub l1_m: f64,
    /// L1dot(tf).
    pub l1dot_mps: f64,
}

/// The content of the JSON report beside the profile CSV.
#[derive(Debug, Clone, Serialize)]
pub struct PlanReport {
    /// `orbit` or `rig`: the model the profile is for.
    pub model: &'static str,
    /// Its parameters.
    pub params: ModelParams,
    /// Set when the plan was made on the orbit and re-expressed on the rig (`--scale-to rig`).
    pub planned_on: &'static str,
    /// The request (weights, variant, direction, tf, tension bound, grid settings).
    pub request: PlanRequest,
    /// Transit time [orbits of the model the plan was made on].
    pub tf_orbits: f64,
    /// Cost J (orbit-equivalent units for a rig plan).
    #[serde(rename = "J")]
    pub j: f64,
    /// Terminal part of J.
    #[serde(rename = "J_terminal")]
    pub j_terminal: f64,
    /// Control part of J.
    #[serde(rename = "J_control")]
    pub j_control: f64,
    /// Terminal state from the planner's own integration.
    pub terminal_state: TerminalState,
    /// Terminal state re-simulated adaptively from the written profile.
    pub terminal_state_resimulated: TerminalState,
    /// Smallest reel force over the transit [N] and when [orbits].
    #[serde(rename = "T_min_N")]
    pub t_min_n: f64,
    /// When T is smallest [orbits].
    #[serde(rename = "T_min_t_orbits")]
    pub t_min_t_orbits: f64,
    /// Control intervals of the final grid.
    pub intervals: usize,
    /// Integration substeps per interval on that grid.
    pub substeps: usize,
    /// `[intervals, J]` of every grid solved.
    pub refinements: Vec<(usize, f64)>,
    /// SQP iterations over all grids.
    pub iterations: usize,
    /// Relative KKT stationarity residual.
    pub kkt_residual: f64,
    /// Largest normalised equality-constraint violation.
    pub constraint_residual: f64,
    /// Largest violation of the tension bound at the nodes [N].
    pub tension_violation_n: f64,
    /// Wall time of the solve [s].
    pub wall_s: f64,
    /// Feasibility check of the written profile on its model.
    pub violations: Vec<Violation>,
}

impl TerminalState {
    /// From a planner node `[th1, th2, th1dot, th2dot, L1, L1dot]`.
    pub fn from_node(x: &super::transcription::X) -> Self {
        Self {
            theta1_rad: x[0],
            theta2_rad: x[1],
            theta1dot_radps: x[2],
            theta2dot_radps: x[3],
            l1_m: x[4],
            l1dot_mps: x[5],
        }
    }

    /// From a trajectory, just before the stop (for a rest-to-rest plan, the same as after).
    pub fn from_trajectory(traj: &Trajectory) -> Self {
        let s = &traj.before_stop;
        // The simulator's state is q = [th1, th2, L1], qd = their rates; a node's order differs.
        Self::from_node(&super::transcription::X::from([
            s.q[0], s.q[1], s.qd[0], s.qd[1], s.q[2], s.qd[2],
        ]))
    }
}

impl Plan {
    /// Terminal state of the plan.
    pub fn terminal_state(&self) -> TerminalState {
        TerminalState::from_node(&self.nodes[self.nodes.len() - 1])
    }
}

/// Writes the transit part of `traj` as a planned profile CSV
/// ([`crate::csv_rows::motion::PlanRow`]; readable by `tetherlab simulate --profile`).
pub fn write_profile_csv(out: impl Write, traj: &Trajectory) -> std::io::Result<()> {
    let rows = traj.samples[..=traj.tf_index]
        .iter()
        .map(crate::csv_rows::motion::plan_row);
    crate::csv_rows::write_all(out, rows)
}
