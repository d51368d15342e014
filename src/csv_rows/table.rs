//! Table 1 of the paper: terminal angles and residual libration, from the
//! models (`reproduce`) and from runs on the simulated rig (`reproduce --rig sim`).

use serde::Serialize;

use crate::reproduce::Metrics;

/// One row of `table1.csv`: a profile simulated on one model.
#[derive(Debug, Default, Serialize)]
pub struct Table1Row {
    /// `orbit` or `rig`.
    pub model: String,
    /// `descent` or `ascent`.
    pub direction: String,
    /// Transit time [orbits].
    pub tf_orbits: f64,
    /// `constant` or `optimal`.
    pub profile: String,
    /// th1 at arrival [rad].
    pub theta1_tf_rad: f64,
    /// th2 at arrival [rad].
    pub theta2_tf_rad: f64,
    /// Largest |th1| over the observation after arrival [rad].
    pub residual_theta1_rad: f64,
    /// Largest |th2| after arrival [rad].
    pub residual_theta2_rad: f64,
    /// The plan's cost (`inf` for the constant-speed profile, which has none).
    #[serde(rename = "J")]
    pub j: f64,
}

/// One row of `table1_rig.csv`: a profile's simulation and its dry-run. The
/// experiment's cells are empty for a run that did not complete (its figures
/// are partial).
#[derive(Debug, Default, Serialize)]
pub struct Table1RigRow {
    /// `descent` or `ascent`.
    pub direction: String,
    /// Transit time [orbits].
    pub tf_orbits: f64,
    /// `constant` or `optimal`.
    pub profile: String,
    /// Simulated th1 at arrival [rad].
    pub sim_theta1_tf_rad: f64,
    /// Simulated th2 at arrival [rad].
    pub sim_theta2_tf_rad: f64,
    /// Simulated largest |th1| after arrival [rad].
    pub sim_residual_theta1_rad: f64,
    /// Simulated largest |th2| after arrival [rad].
    pub sim_residual_theta2_rad: f64,
    /// The camera's th1 at arrival [rad].
    pub exp_theta1_tf_rad: Option<f64>,
    /// The camera's th2 at arrival [rad].
    pub exp_theta2_tf_rad: Option<f64>,
    /// The camera's largest |th1| after arrival [rad].
    pub exp_residual_theta1_rad: Option<f64>,
    /// The camera's largest |th2| after arrival [rad].
    pub exp_residual_theta2_rad: Option<f64>,
    /// RMS of the camera's filtered th1 against the simulator's truth [rad].
    pub camera_vs_truth_rms_theta1_rad: Option<f64>,
    /// The same for th2 [rad].
    pub camera_vs_truth_rms_theta2_rad: Option<f64>,
    /// RMS of the truth's th1 against the rig model's run of the profile [rad].
    pub truth_vs_model_rms_theta1_rad: Option<f64>,
    /// The same for th2 [rad].
    pub truth_vs_model_rms_theta2_rad: Option<f64>,
    /// Largest reel error against the commanded position [steps].
    pub reel_max_error_steps: Option<f64>,
    /// Run time over wall time.
    pub speedup: Option<f64>,
    /// Clamp release against its schedule [ms].
    pub release_error_ms: Option<f64>,
    /// The run's status, or why it aborted.
    pub status: String,
    /// The run directory.
    pub run_dir: String,
}

impl Table1Row {
    /// The row of `m`, a `profile` of `direction` at `tf_orbits` on `model`.
    pub fn of(model: &str, direction: &str, tf_orbits: f64, profile: &str, m: &Metrics, j: f64) -> Self {
        Self {
            model: model.into(),
            direction: direction.into(),
            tf_orbits,
            profile: profile.into(),
            theta1_tf_rad: m.theta1_tf_rad,
            theta2_tf_rad: m.theta2_tf_rad,
            residual_theta1_rad: m.residual_theta1_rad,
            residual_theta2_rad: m.residual_theta2_rad,
            j,
        }
    }
}
