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
//! correlated, so there are fewer independent samples than frames. With two
//! runs or more, `c` and `phi` also get a jackknife over the runs (each run
//! left out in turn), which sees what differs from run to run (a systematic
//! error of one run's camera or profile) and the Jacobian cannot; the larger
//! of the two is reported.

use std::path::{Path, PathBuf};

use levenberg_marquardt::{LeastSquaresProblem, LevenbergMarquardt};
use nalgebra::{DMatrix, DVector, Dyn, Owned};
use serde::Serialize;

use crate::dynamics::{Model, ModelParams, RigParams};
use crate::profile::{Profile, ProfilePoint, SampledProfile};
use crate::simulate::{simulate, SimOptions};

/// One recorded run, as the fit uses it.
#[derive(Debug, Clone)]
pub struct RunData {
    /// The run directory.
    pub dir: PathBuf,
    /// Its commanded profile.
    pub profile: SampledProfile,
    /// The clamp released this long before the transit [s].
    pub release_lead_s: f64,
    /// Frames `(run time [s], th1, th2)` with both filtered angles [rad].
    pub frames: Vec<(f64, f64, f64)>,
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
    let profile = SampledProfile::from_csv_path(&profile_path, l_m).map_err(|e| bad(&profile_path, e.to_string()))?;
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
        release_lead_s: lead,
        frames,
    })
}

/// Fits `c`, `phi` and the release angles of `runs`, starting from `base`.
pub fn identify(base: &RigParams, runs: &[RunData]) -> Result<Identified, IdentifyError> {
    let mut fit = identify_once(base, runs)?;
    if runs.len() >= 2 {
        let n = runs.len() as f64;
        let mut shared = Vec::new();
        for k in 0..runs.len() {
            let rest: Vec<RunData> = runs
                .iter()
                .enumerate()
                .filter(|(i, _)| *i != k)
                .map(|(_, r)| r.clone())
                .collect();
            let f = identify_once(base, &rest)?;
            shared.push([f.c_per_s[0], f.phi_deg[0]]);
        }
        for (j, out) in [&mut fit.c_per_s, &mut fit.phi_deg].into_iter().enumerate() {
            let mean = shared.iter().map(|s| s[j]).sum::<f64>() / n;
            let jack = ((n - 1.0) / n * shared.iter().map(|s| (s[j] - mean).powi(2)).sum::<f64>()).sqrt();
            out[1] = out[1].max(jack);
        }
        fit.g_sin_phi_mps2[1] = base.g_mps2 * fit.phi_deg[0].to_radians().cos() * fit.phi_deg[1].to_radians();
    }
    Ok(fit)
}

/// One fit of all of `runs`, uncertainties from its Jacobian.
fn identify_once(base: &RigParams, runs: &[RunData]) -> Result<Identified, IdentifyError> {
    let c0 = base.drag_per_s();
    let problem = Fit {
        base: base.clone(),
        runs,
        x: DVector::zeros(2 + 2 * runs.len()),
        c0,
    };
    let before = problem
        .residuals()
        .ok_or_else(|| IdentifyError::Fit("the model cannot be simulated".into()))?;
    let rms = |r: &DVector<f64>| (r.norm_squared() / r.len() as f64).sqrt();
    let rms_before_rad = rms(&before);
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
    let inflate = autocorrelation_time(&r, runs);
    let cov = (j.transpose() * &j)
        .try_inverse()
        .ok_or_else(|| IdentifyError::Fit("the parameters are not determined by these runs".into()))?
        * (s2 * inflate);
    let sd = |i: usize| cov[(i, i)].max(0.0).sqrt();
    let params = fit.params_at(&fit.x);
    let g_sin = |phi_deg: f64| base.g_mps2 * phi_deg.to_radians().sin();
    let phi = params.phi_deg;
    Ok(Identified {
        c_per_s: [params.drag_per_s(), sd(0) * c0],
        phi_deg: [phi, sd(1)],
        g_sin_phi_mps2: [g_sin(phi), base.g_mps2 * phi.to_radians().cos() * sd(1).to_radians()],
        release_rad: (0..runs.len())
            .map(|k| {
                let i = 2 + 2 * k;
                [
                    [fit.x[i] * ANGLE_SCALE, sd(i) * ANGLE_SCALE],
                    [fit.x[i + 1] * ANGLE_SCALE, sd(i + 1) * ANGLE_SCALE],
                ]
            })
            .collect(),
        rms_before_rad,
        rms_after_rad: rms(&r),
        frames: m / 2,
        params,
    })
}

/// The largest integrated autocorrelation time [samples] of the residual
/// series (each run's th1 and th2 residuals, in frame order); at least 1.
fn autocorrelation_time(r: &DVector<f64>, runs: &[RunData]) -> f64 {
    let mut worst = 1.0f64;
    let mut at = 0;
    for run in runs {
        let n = run.frames.len();
        for j in 0..2 {
            let x: Vec<f64> = (0..n).map(|i| r[at + 2 * i + j]).collect();
            let mean = x.iter().sum::<f64>() / n as f64;
            let var = x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n as f64;
            if var <= 0.0 {
                continue;
            }
            let rho = |k: usize| (0..n - k).map(|i| (x[i] - mean) * (x[i + k] - mean)).sum::<f64>() / (n as f64 * var);
            let mut tau = 1.0;
            for k in 1..n / 2 {
                tau += 2.0 * rho(k);
                // Sokal: stop once the window is 5 autocorrelation times wide.
                if k as f64 >= 5.0 * tau {
                    break;
                }
            }
            worst = worst.max(tau);
        }
        at += 2 * n;
    }
    worst
}

/// The fitted parameters as a `--params` file.
pub fn params_toml(p: &RigParams) -> String {
    let text = toml::to_string(&ModelParams::Rig(p.clone())).unwrap_or_default();
    format!("# Fitted by `tetherlab identify`: c and phi from the runs' libration.\n{text}")
}

/// Release angles are fitted in units of this [rad] (the parameters O(1)).
const ANGLE_SCALE: f64 = 0.01;

/// The least-squares problem. Parameters (scaled to order 1): `x0 =
/// c / c0 - 1`, `x1 = phi - phi0` [deg], then per run `th1, th2` at release / [`ANGLE_SCALE`].
struct Fit<'a> {
    base: RigParams,
    runs: &'a [RunData],
    x: DVector<f64>,
    c0: f64,
}

impl Fit<'_> {
    fn params_at(&self, x: &DVector<f64>) -> RigParams {
        let mut p = self.base.clone();
        p.phi_deg = self.base.phi_deg + x[1];
        // c = 2 zeta sqrt(g sin phi / L): the damping ratio that gives c at this phi.
        let c = self.c0 * (1.0 + x[0]);
        p.damping_ratio = (c / (2.0 * (p.g_mps2 * p.phi_deg.to_radians().sin() / p.l_m).sqrt())).max(0.0);
        p
    }

    fn residuals_at(&self, x: &DVector<f64>) -> Option<DVector<f64>> {
        let model = Model::new(&ModelParams::Rig(self.params_at(x)));
        let mut out = Vec::new();
        for (k, run) in self.runs.iter().enumerate() {
            let held = Held {
                inner: &run.profile,
                hold_s: run.release_lead_s,
            };
            let last = run.frames.last()?.0;
            let tf = held.duration_s();
            let opts = SimOptions {
                samples: ((tf * 500.0) as usize).max(200),
                observe_s: (last + run.release_lead_s - tf).max(0.0) + 0.01,
                initial: [x[2 + 2 * k] * ANGLE_SCALE, x[3 + 2 * k] * ANGLE_SCALE, 0.0, 0.0],
                ..SimOptions::default()
            };
            let traj = simulate(&model, &held, &opts).ok()?;
            let s = &traj.samples;
            for &(t, a, b) in &run.frames {
                let ts = t + run.release_lead_s;
                let i = s.partition_point(|q| q.t_s <= ts).clamp(1, s.len() - 1);
                let (p, q) = (&s[i - 1], &s[i]);
                let f = ((ts - p.t_s) / (q.t_s - p.t_s)).clamp(0.0, 1.0);
                out.push(a - (p.angles[0] + f * (q.angles[0] - p.angles[0])));
                out.push(b - (p.angles[1] + f * (q.angles[1] - p.angles[1])));
            }
        }
        Some(DVector::from_vec(out))
    }
}

impl LeastSquaresProblem<f64, Dyn, Dyn> for Fit<'_> {
    type ResidualStorage = Owned<f64, Dyn>;
    type JacobianStorage = Owned<f64, Dyn, Dyn>;
    type ParameterStorage = Owned<f64, Dyn>;

    fn set_params(&mut self, x: &DVector<f64>) {
        self.x.copy_from(x);
    }

    fn params(&self) -> DVector<f64> {
        self.x.clone()
    }

    fn residuals(&self) -> Option<DVector<f64>> {
        self.residuals_at(&self.x)
    }

    /// Central differences (each column two simulations).
    fn jacobian(&self) -> Option<DMatrix<f64>> {
        // Two residuals (th1, th2) per frame of every run.
        let rows = 2 * self.runs.iter().map(|r| r.frames.len()).sum::<usize>();
        let mut j = DMatrix::zeros(rows, self.x.len());
        for i in 0..self.x.len() {
            let h = 1e-4;
            let (mut up, mut down) = (self.x.clone(), self.x.clone());
            up[i] += h;
            down[i] -= h;
            let d = (self.residuals_at(&up)? - self.residuals_at(&down)?) / (2.0 * h);
            j.set_column(i, &d);
        }
        Some(j)
    }
}

/// A profile held at its start for `hold_s` first (the clamp released
/// before the transit): run time `-hold_s` is this profile's t = 0.
#[derive(Debug)]
struct Held<'a> {
    inner: &'a SampledProfile,
    hold_s: f64,
}

impl Profile for Held<'_> {
    fn duration_s(&self) -> f64 {
        self.hold_s + self.inner.duration_s()
    }

    fn at(&self, t_s: f64) -> ProfilePoint {
        if t_s < self.hold_s {
            ProfilePoint {
                l1dot_mps: 0.0,
                l1ddot_mps2: 0.0,
                ..self.inner.at(0.0)
            }
        } else {
            self.inner.at(t_s - self.hold_s)
        }
    }
}
