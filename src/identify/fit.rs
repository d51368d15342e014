//! identify's least-squares problem: the runs' residuals (camera minus model
//! at every frame) and their Jacobian, each run on its own, in parallel.

use levenberg_marquardt::LeastSquaresProblem;
use nalgebra::{DMatrix, DVector, Dyn, Owned};
use rayon::prelude::*;

use super::RunData;
use crate::dynamics::{Model, ModelParams, RigParams};
use crate::profile::{Profile, ProfilePoint, SampledProfile};
use crate::simulate::{simulate, SimOptions};

/// Release angles are fitted in units of this [rad] (the parameters O(1)).
pub(super) const ANGLE_SCALE: f64 = 0.01;

/// The least-squares problem. Parameters (scaled to order 1): `x0 =
/// ln(c / c0)` (c stays positive: from a start far off, a step in c / c0 - 1
/// once took c below 0, where drag has no derivative), `x1 = phi - phi0`
/// [deg], then per run `th1, th2` at release / [`ANGLE_SCALE`].
pub(super) struct Fit<'a> {
    pub(super) base: RigParams,
    pub(super) runs: &'a [RunData],
    pub(super) x: DVector<f64>,
    pub(super) c0: f64,
}

impl Fit<'_> {
    pub(super) fn params_at(&self, x: &DVector<f64>) -> RigParams {
        let mut p = self.base.clone();
        p.phi_deg = self.base.phi_deg + x[1];
        // c = 2 zeta sqrt(g sin phi / L): the damping ratio that gives c at this phi.
        let c = self.c0 * x[0].exp();
        p.damping_ratio = (c / (2.0 * (p.g_mps2 * p.phi_deg.to_radians().sin() / p.l_m).sqrt())).max(0.0);
        p
    }

    /// Every run's residuals at `x`, the runs in parallel.
    fn residuals_at(&self, x: &DVector<f64>) -> Option<DVector<f64>> {
        let model = Model::new(&ModelParams::Rig(self.params_at(x)));
        let parts: Option<Vec<Vec<f64>>> = (0..self.runs.len())
            .into_par_iter()
            .map(|k| self.run_residuals(&model, x, k))
            .collect();
        Some(DVector::from_vec(parts?.concat()))
    }

    /// Run `k`'s residuals (th1, th2 at each frame, camera minus model) at
    /// `x` on `model` (the model of `x`'s shared parameters).
    fn run_residuals(&self, model: &Model, x: &DVector<f64>, k: usize) -> Option<Vec<f64>> {
        let run = &self.runs[k];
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
        let traj = simulate(model, &held, &opts).ok()?;
        let s = &traj.samples;
        let mut out = Vec::with_capacity(2 * run.frames.len());
        for &(t, a, b) in &run.frames {
            let ts = t + run.release_lead_s;
            let i = s.partition_point(|q| q.t_s <= ts).clamp(1, s.len() - 1);
            let (p, q) = (&s[i - 1], &s[i]);
            let f = ((ts - p.t_s) / (q.t_s - p.t_s)).clamp(0.0, 1.0);
            out.push(a - (p.angles[0] + f * (q.angles[0] - p.angles[0])));
            out.push(b - (p.angles[1] + f * (q.angles[1] - p.angles[1])));
        }
        Some(out)
    }

    /// Run `k`'s rows of the Jacobian, by central differences: only the
    /// shared columns and its own release angles (the others' are 0: run
    /// k's residuals do not depend on another run's release).
    fn run_jacobian(&self, k: usize) -> Option<DMatrix<f64>> {
        let h = 1e-4;
        let rows = 2 * self.runs[k].frames.len();
        let mut j = DMatrix::zeros(rows, self.x.len());
        // The release angles leave the model as it is at x.
        let here = Model::new(&ModelParams::Rig(self.params_at(&self.x)));
        for i in [0, 1, 2 + 2 * k, 3 + 2 * k] {
            let (mut up, mut down) = (self.x.clone(), self.x.clone());
            up[i] += h;
            down[i] -= h;
            let at = |x: &DVector<f64>| match i {
                0 | 1 => self.run_residuals(&Model::new(&ModelParams::Rig(self.params_at(x))), x, k),
                _ => self.run_residuals(&here, x, k),
            };
            let (ru, rd) = (at(&up)?, at(&down)?);
            for (r, (a, b)) in ru.iter().zip(&rd).enumerate() {
                j[(r, i)] = (a - b) / (2.0 * h);
            }
        }
        Some(j)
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

    /// Central differences, each run's block on its own (in parallel).
    fn jacobian(&self) -> Option<DMatrix<f64>> {
        let blocks: Option<Vec<DMatrix<f64>>> = (0..self.runs.len())
            .into_par_iter()
            .map(|k| self.run_jacobian(k))
            .collect();
        let blocks = blocks?;
        let rows = blocks.iter().map(|b| b.nrows()).sum();
        let mut j = DMatrix::zeros(rows, self.x.len());
        let mut at = 0;
        for b in &blocks {
            j.view_mut((at, 0), b.shape()).copy_from(b);
            at += b.nrows();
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
