//! Identifying the rig from its own runs (`tetherlab identify`): the rig
//! model's uncertain parameters fitted to the camera's angles of recorded
//! runs by Levenberg-Marquardt (the `levenberg-marquardt` crate, a port of
//! MINPACK's `lmder`).
//!
//! Fitted: the drag coefficient `c` [1/s] and the table inclination `phi`
//! (the effective in-plane gravity `g sin phi`), shared by all runs, and per
//! run the angles `th1, th2` at which the clamp released them (at rest: a
//! misaligned clamp). Each run is simulated from its release (`release_lead_s`
//! before the transit, L1 held at the start until then) through its transit
//! (its `profile.csv`) and the free libration after it, and compared with its
//! filtered camera angles (`tracking.csv`) at every frame.
//!
//! Uncertainties come from the Jacobian at the solution, `s^2 (J^T J)^-1`,
//! with the variance inflated by the residuals' integrated autocorrelation
//! time (in frames, Sokal's self-consistent window): the zero-phase filter
//! and any slow model or camera error make neighbouring frames' residuals
//! correlated, so there are fewer independent samples than frames.
//!
//! Two fits: `c` and `phi` (with the release angles, which the dynamics
//! need) from the frames where both tethers are at least [`MIN_TETHER_M`]
//! long, then, warm-started there, every parameter from every frame, of
//! which the release angles are reported. At the rig's end positions the
//! tracking is biased (a marker's sub-pixel centroid bias over a 4 cm
//! tether), the same frame after frame; fitted on every frame, phi took it
//! for dynamics. Checked against the truth over 50 simulated rigs
//! (`tests/identify_coverage.rs`): the 68 % and 95 % intervals hold c in
//! 58 % and 94 % of fits, phi in 58 % and 88 %, the release angles in 72.5 %
//! and 91 % (one fit on every frame: c 70 / 94 %, phi 38 / 74 %). A sandwich
//! (Newey-West) covariance covered less (c 44 % and 72 %), and the jackknife
//! over runs that stood beside it cost a fit per run; both are gone.
//!
//! Each run's residuals and its block of the Jacobian (central differences:
//! the shared parameters and its own release angles, the rest is 0) are
//! computed on their own, the runs in parallel (rayon).

use std::path::{Path, PathBuf};

use levenberg_marquardt::{LeastSquaresProblem, LevenbergMarquardt};
use nalgebra::{DMatrix, DVector};

mod autocorrelation;
mod fit;

use fit::{Fit, ANGLE_SCALE};
use serde::Serialize;

use crate::dynamics::{ModelParams, RigParams};
use crate::profile::{Profile, SampledProfile};

/// One recorded run, as the fit uses it.
#[derive(Debug, Clone)]
pub struct RunData {
    /// The run directory.
    pub dir: PathBuf,
    /// The reel's motion: as executed (`motion.csv`), else as commanded
    /// (`profile.csv`, a run recorded before motion.csv existed).
    pub profile: SampledProfile,
    /// Which of the two `profile` is.
    pub motion: MotionSource,
    /// The clamp released this long before the transit [s].
    pub release_lead_s: f64,
    /// Frames `(run time [s], th1, th2)` with both filtered angles [rad].
    pub frames: Vec<(f64, f64, f64)>,
    /// The run's host died before it ended: its records stop there.
    pub interrupted: Option<crate::daemon::rundir::Interrupted>,
}

impl RunData {
    /// The frames where both tethers are at least [`MIN_TETHER_M`] long
    /// (`l_m` the whole tether [m]).
    pub fn without_short_tethers(&self, l_m: f64) -> RunData {
        let frames = self
            .frames
            .iter()
            .copied()
            .filter(|&(t, _, _)| {
                let l1_m = self.profile.at(t.max(0.0)).l1_m;
                l1_m.min(l_m - l1_m) >= MIN_TETHER_M
            })
            .collect();
        RunData {
            dir: self.dir.clone(),
            profile: self.profile.clone(),
            motion: self.motion,
            release_lead_s: self.release_lead_s,
            frames,
            interrupted: self.interrupted.clone(),
        }
    }
}

/// c and phi are fitted without the frames where a tether is shorter than
/// this [m] (the rig's end positions, 4 cm). There a marker centroid's
/// sub-pixel bias is 0.2-1.2 mrad of angle, the same frame after frame, and
/// it moved phi by twice its stated uncertainty (phi's error correlated
/// -0.61 with the descent's th1 release angle over the coverage test's 50
/// fits). The release angles need those frames (the tethers rest there).
const MIN_TETHER_M: f64 = 0.06;

/// Where a run's reel motion comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum MotionSource {
    /// Every step as the MCU executed it (`motion.csv`): with the closed
    /// loop, its re-plans from their cuts on.
    Executed,
    /// The commanded profile (`profile.csv`): a run without `motion.csv`.
    Commanded,
}

/// The result of a fit.
#[derive(Debug, Clone, Serialize)]
pub struct Identified {
    /// Drag coefficient c [1/s] and its 1-sigma uncertainty.
    pub c_per_s: [f64; 2],
    /// Inclination phi [deg] and its uncertainty.
    pub phi_deg: [f64; 2],
    /// Effective in-plane gravity g sin phi [m/s^2] and its uncertainty.
    pub g_sin_phi_mps2: [f64; 2],
    /// Per run: release angles `[th1, th2]` [rad] and their uncertainties.
    pub release_rad: Vec<[[f64; 2]; 2]>,
    /// RMS of camera minus model over every frame of every run [rad], with
    /// the starting parameters (release angles 0) and with the fitted ones.
    pub rms_before_rad: f64,
    /// After the fit.
    pub rms_after_rad: f64,
    /// Frames used.
    pub frames: usize,
    /// The fitted parameters, ready for `--params`.
    #[serde(skip)]
    pub params: RigParams,
}

/// Why a fit could not be made.
#[derive(Debug, thiserror::Error)]
pub enum IdentifyError {
    /// A run directory's file is missing or bad.
    #[error("{path}: {detail}")]
    Run {
        /// The file.
        path: String,
        /// What is wrong.
        detail: String,
    },
    /// The solver did not converge, or the model could not be simulated.
    #[error("the fit failed: {0}")]
    Fit(String),
}

/// Reads what the fit needs from a run directory.
pub fn load_run(dir: &Path, l_m: f64) -> Result<RunData, IdentifyError> {
    let bad = |p: &Path, d: String| IdentifyError::Run {
        path: p.display().to_string(),
        detail: d,
    };
    let run_toml = dir.join("run.toml");
    let text = std::fs::read_to_string(&run_toml).map_err(|e| bad(&run_toml, e.to_string()))?;
    let doc: toml::Table = text
        .parse()
        .map_err(|e: toml::de::Error| bad(&run_toml, e.to_string()))?;
    let get = |path: &[&str]| -> Option<f64> {
        let mut v = doc.get(path[0])?;
        for k in &path[1..] {
            v = v.get(k)?;
        }
        v.as_float()
    };
    let lead = get(&["config", "resolved", "clamp", "release_lead_s"])
        .ok_or_else(|| bad(&run_toml, "no config.resolved.clamp.release_lead_s".into()))?;
    let profile_path = dir.join("profile.csv");
    let commanded = SampledProfile::from_csv_path(&profile_path, l_m).map_err(|e| bad(&profile_path, e.to_string()))?;
    let (profile, motion) = executed_profile(dir, commanded.duration_s())?
        .map_or((commanded, MotionSource::Commanded), |p| (p, MotionSource::Executed));
    let tracking = dir.join("tracking.csv");
    let mut r = csv::Reader::from_path(&tracking).map_err(|e| bad(&tracking, e.to_string()))?;
    let h = r.headers().map_err(|e| bad(&tracking, e.to_string()))?.clone();
    let col = |n: &str| {
        h.iter()
            .position(|x| x == n)
            .ok_or_else(|| bad(&tracking, format!("no `{n}` column")))
    };
    let (ct, c1, c2) = (col("t_s")?, col("theta1_rad")?, col("theta2_rad")?);
    let mut frames = Vec::new();
    for rec in r.records() {
        let rec = rec.map_err(|e| bad(&tracking, e.to_string()))?;
        let num = |c: usize| rec.get(c).and_then(|v| v.parse::<f64>().ok());
        if let (Some(t), Some(a), Some(b)) = (num(ct), num(c1), num(c2)) {
            if t >= -lead {
                frames.push((t, a, b));
            }
        }
    }
    if frames.len() < 30 {
        return Err(bad(
            &tracking,
            format!(
                "{} frames with both angles after the release: too few to fit",
                frames.len()
            ),
        ));
    }
    Ok(RunData {
        dir: dir.to_path_buf(),
        profile,
        motion,
        release_lead_s: lead,
        frames,
        interrupted: crate::daemon::rundir::interrupted(dir),
    })
}

/// The reel's L1(t) over the transit `[0, tf_s]` from the run's
/// `motion.csv`, every millisecond; `None` for a run without one.
fn executed_profile(dir: &Path, tf_s: f64) -> Result<Option<SampledProfile>, IdentifyError> {
    let path = dir.join("motion.csv");
    if !path.exists() {
        return Ok(None);
    }
    let e = crate::daemon::executed::Executed::read(&path).map_err(|e| IdentifyError::Run {
        path: e.path.clone(),
        detail: format!("line {}: {}", e.line, e.detail),
    })?;
    e.reel_profile(0.0, tf_s, crate::daemon::executed::INTEGRATION_KNOTS_S)
        .map(Some)
        .ok_or_else(|| IdentifyError::Run {
            path: path.display().to_string(),
            detail: "no reel steps with a known position and scale".into(),
        })
}

/// Fits `c`, `phi` and the release angles of `runs`, starting from `base`;
/// uncertainties from the Jacobian (see the module documentation). Two
/// fits: `c` and `phi` from the frames where both tethers are at least
/// [`MIN_TETHER_M`] long, the release angles (warm-started there) from every frame.
pub fn identify(base: &RigParams, runs: &[RunData]) -> Result<Identified, IdentifyError> {
    let c0 = base.drag_per_s();
    let trimmed: Vec<RunData> = runs.iter().map(|r| r.without_short_tethers(base.l_m)).collect();
    let dynamics = solve(base, &trimmed, start(runs), c0)?;
    let all = solve(base, runs, dynamics.fit.x.clone(), c0)?;
    let first = Fit {
        base: base.clone(),
        runs,
        x: start(runs),
        c0,
    };
    let before = first
        .residuals()
        .ok_or_else(|| IdentifyError::Fit("the model cannot be simulated".into()))?;
    let params = dynamics.fit.params_at(&dynamics.fit.x);
    let c_fit = params.drag_per_s();
    let g_sin = |phi_deg: f64| base.g_mps2 * phi_deg.to_radians().sin();
    let phi = params.phi_deg;
    let (sd_c, sd_phi) = (dynamics.sd(0), dynamics.sd(1));
    Ok(Identified {
        c_per_s: [c_fit, sd_c * c_fit],
        phi_deg: [phi, sd_phi],
        g_sin_phi_mps2: [g_sin(phi), base.g_mps2 * phi.to_radians().cos() * sd_phi.to_radians()],
        release_rad: (0..runs.len())
            .map(|k| {
                let i = 2 + 2 * k;
                [
                    [all.fit.x[i] * ANGLE_SCALE, all.sd(i) * ANGLE_SCALE],
                    [all.fit.x[i + 1] * ANGLE_SCALE, all.sd(i + 1) * ANGLE_SCALE],
                ]
            })
            .collect(),
        rms_before_rad: (before.norm_squared() / before.len() as f64).sqrt(),
        rms_after_rad: all.rms_after_rad,
        frames: all.frames,
        params,
    })
}

/// One fit's solution and covariance.
struct Solved<'a> {
    /// The problem at its solution (`fit.x`).
    fit: Fit<'a>,
    cov: DMatrix<f64>,
    rms_after_rad: f64,
    frames: usize,
}

impl Solved<'_> {
    fn sd(&self, i: usize) -> f64 {
        self.cov[(i, i)].max(0.0).sqrt()
    }
}

/// Levenberg-Marquardt on `runs` from `x0`, and the covariance at the solution.
fn solve<'a>(base: &RigParams, runs: &'a [RunData], x0: DVector<f64>, c0: f64) -> Result<Solved<'a>, IdentifyError> {
    let problem = Fit {
        base: base.clone(),
        runs,
        x: x0,
        c0,
    };
    let rms = |r: &DVector<f64>| (r.norm_squared() / r.len() as f64).sqrt();
    let (fit, report) = LevenbergMarquardt::new().with_patience(60).minimize(problem);
    if !report.termination.was_successful() {
        return Err(IdentifyError::Fit(format!("{:?}", report.termination)));
    }
    let r = fit
        .residuals()
        .ok_or_else(|| IdentifyError::Fit("no residuals at the solution".into()))?;
    let j = fit
        .jacobian()
        .ok_or_else(|| IdentifyError::Fit("no Jacobian at the solution".into()))?;
    let (m, n) = (r.len(), fit.x.len());
    let s2 = r.norm_squared() / (m.saturating_sub(n)).max(1) as f64;
    let tau = autocorrelation_time(&r, runs);
    let cov = (j.transpose() * &j).try_inverse().ok_or_else(|| {
        let p = fit.params_at(&fit.x);
        IdentifyError::Fit(format!(
            "the parameters are not determined by these runs (the fit ended at c = {:.5} 1/s, phi = {:.4} deg)",
            p.drag_per_s(),
            p.phi_deg
        ))
    })? * (s2 * tau);
    Ok(Solved {
        fit,
        cov,
        rms_after_rad: rms(&r),
        frames: m / 2,
    })
}

/// The largest integrated autocorrelation time [frames] of the residual
/// series (each run's th1 and th2 residuals, in frame order); at least 1.
fn autocorrelation_time(r: &DVector<f64>, runs: &[RunData]) -> f64 {
    let mut worst = 1.0f64;
    let mut at = 0;
    for run in runs {
        let n = run.frames.len();
        for a in 0..2 {
            let x: Vec<f64> = (0..n).map(|i| r[at + 2 * i + a]).collect();
            worst = worst.max(autocorrelation::integrated_time(&x));
        }
        at += 2 * n;
    }
    worst
}

/// The starting point: nominal c and phi, and each run's release angles as
/// its first frame saw them (the tethers are at rest there).
fn start(runs: &[RunData]) -> DVector<f64> {
    let mut x = DVector::zeros(2 + 2 * runs.len());
    for (k, run) in runs.iter().enumerate() {
        let (_, a, b) = run.frames[0];
        x[2 + 2 * k] = a / ANGLE_SCALE;
        x[3 + 2 * k] = b / ANGLE_SCALE;
    }
    x
}

/// The fitted parameters as a `--params` file.
pub fn params_toml(p: &RigParams) -> String {
    let text = toml::to_string(&ModelParams::Rig(p.clone())).unwrap_or_default();
    format!("# Fitted by `tetherlab identify`: c and phi from the runs' libration.\n{text}")
}
