//! Feasibility of a profile on a model: L1 inside its margins, reel speed
//! and acceleration within the reel's limits, and both tensions above the
//! minimum. Used by `tetherlab check-profile`, by `plan` on its own output,
//! and (later) by `run` and `dry-run`, which refuse a profile with violations.

use serde::Serialize;

use crate::dynamics::{Model, ModelParams};
use crate::profile::Profile;
use crate::simulate::{simulate, IntegrationError, SimOptions, Trajectory};

/// The limits a profile is checked against.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Limits {
    /// L1 must stay inside [margin, L - margin] [m].
    pub margin_m: f64,
    /// |L1dot| limit [m/s], if the reel has one.
    pub max_speed_mps: Option<f64>,
    /// |L1ddot| limit [m/s^2], if the reel has one.
    pub max_accel_mps2: Option<f64>,
    /// T(t) must stay at or above this [N], if the climber can only be pulled.
    pub min_tension_n: Option<f64>,
    /// T2(t) must stay at or above this [N] (a slack tether-2 breaks the model).
    pub min_tension2_n: f64,
}

/// One contiguous run of samples that break one limit.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Violation {
    /// The quantity: `L1_m`, `L1dot_mps`, `L1ddot_mps2`, `T_N` or `T2_N`.
    pub quantity: &'static str,
    /// First violating sample [s].
    pub t_start_s: f64,
    /// Last violating sample [s].
    pub t_end_s: f64,
    /// Worst value in the run.
    pub worst_value: f64,
    /// When it occurs [s].
    pub t_worst_s: f64,
    /// The limit it breaks.
    pub limit: f64,
}

impl Limits {
    /// The limits of a parameter set: the rig's reel limits and string
    /// tension; for the orbit, none on T (an orbital climber grips the tether).
    pub fn from_params(params: &ModelParams, margin_m: Option<f64>) -> Self {
        match params {
            ModelParams::Rig(p) => Self {
                margin_m: margin_m.unwrap_or(p.e_m),
                max_speed_mps: Some(p.reel_max_speed_mps),
                max_accel_mps2: Some(p.reel_max_accel_mps2),
                min_tension_n: Some(p.min_tension_n),
                min_tension2_n: 0.0,
            },
            ModelParams::Orbit(p) => Self {
                margin_m: margin_m.unwrap_or(p.e_m),
                max_speed_mps: None,
                max_accel_mps2: None,
                min_tension_n: None,
                min_tension2_n: 0.0,
            },
        }
    }
}

impl std::fmt::Display for Violation {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} = {:.6e} at t = {:.4} s (limit {:.6e}; violated from {:.4} s to {:.4} s)",
            self.quantity, self.worst_value, self.t_worst_s, self.limit, self.t_start_s, self.t_end_s
        )
    }
}

/// Simulates `profile` (from rest, `samples` over the transit) and lists every violation.
pub fn check_profile(
    model: &Model,
    profile: &dyn Profile,
    limits: &Limits,
    samples: usize,
) -> Result<(Vec<Violation>, Trajectory), IntegrationError> {
    let traj = simulate(
        model,
        profile,
        &SimOptions {
            samples,
            ..SimOptions::default()
        },
    )?;
    let rows = &traj.samples[..=traj.tf_index];
    let mut out = Vec::new();
    let (lo, hi) = (limits.margin_m, model.l_m - limits.margin_m);
    // Each check: quantity, value, limit, and the signed excess (> 0 is a violation).
    let mut scan = |quantity: &'static str, value: &dyn Fn(usize) -> f64, excess: &dyn Fn(f64) -> (f64, f64)| {
        let mut run: Option<Violation> = None;
        for (k, s) in rows.iter().enumerate() {
            let v = value(k);
            let (over, limit) = excess(v);
            if over > 1e-12 * limit.abs().max(1e-9) {
                let r = run.get_or_insert(Violation {
                    quantity,
                    t_start_s: s.t_s,
                    t_end_s: s.t_s,
                    worst_value: v,
                    t_worst_s: s.t_s,
                    limit,
                });
                r.t_end_s = s.t_s;
                if excess(r.worst_value).0 < over {
                    r.worst_value = v;
                    r.t_worst_s = s.t_s;
                    r.limit = limit;
                }
            } else if let Some(r) = run.take() {
                out.push(r);
            }
        }
        out.extend(run);
    };
    scan("L1_m", &|k| rows[k].profile.l1_m, &|v| {
        if v < lo {
            (lo - v, lo)
        } else {
            (v - hi, hi)
        }
    });
    if let Some(vmax) = limits.max_speed_mps {
        scan("L1dot_mps", &|k| rows[k].profile.l1dot_mps, &|v| (v.abs() - vmax, vmax));
    }
    if let Some(amax) = limits.max_accel_mps2 {
        scan("L1ddot_mps2", &|k| rows[k].profile.l1ddot_mps2, &|v| {
            (v.abs() - amax, amax)
        });
    }
    if let Some(tmin) = limits.min_tension_n {
        scan("T_N", &|k| rows[k].t_n, &|v| (tmin - v, tmin));
    }
    let t2min = limits.min_tension2_n;
    scan("T2_N", &|k| rows[k].t2_n, &|v| (t2min - v, t2min));
    Ok((out, traj))
}
