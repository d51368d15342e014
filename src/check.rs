//! Feasibility of a profile on a model: L1 inside its margins, reel speed
//! and acceleration within the reel's limits, and both tensions above the
//! minimum. Used by `tetherlab check-profile`, by `plan` on its own output,
//! and (later) by `run` and `dry-run`, which refuse a profile with violations.

use serde::Serialize;

use crate::dynamics::{Model, ModelParams};
use crate::profile::{ConstantSpeed, Direction, Profile, RampError};
use crate::simulate::{simulate, simulate_continuation, IntegrationError, SimOptions, Trajectory};

/// How far a value may pass a limit and still meet it: this fraction of the
/// limit's magnitude, and at least [`LIMIT_ABS_TOL`] in the limit's unit.
///
/// This is the one tolerance of every feasibility check: `plan` on its own
/// output, `check-profile`, and `run`/`dry-run` before anything moves. It is
/// far above the planner's solver tolerance (about 1e-8 relative) and the
/// re-sampling of a profile CSV, and far below anything the rig could feel
/// (1e-4 of a 0.1 N tension is 10 uN; of a 40 mm margin, 4 um, under one reel
/// step).
pub const LIMIT_REL_TOL: f64 = 1e-4;
/// The floor of the tolerance, for limits at or near zero (T2 >= 0).
pub const LIMIT_ABS_TOL: f64 = 1e-9;

/// The tolerance of a limit (see [`LIMIT_REL_TOL`]).
pub fn tolerance(limit: f64) -> f64 {
    (LIMIT_REL_TOL * limit.abs()).max(LIMIT_ABS_TOL)
}

/// Samples over the transit of every feasibility check (the same grid for
/// `plan`, `check-profile` and the daemon, so that they see the same dips).
pub const CHECK_SAMPLES: usize = 2001;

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
    /// The quantity: `L1_m`, `L1dot_mps`, `L1ddot_mps2`, `T_N`, `T2_N`, or
    /// `L1dot_step_mps`, a step of the speed from or to rest at 0 or tf,
    /// which an acceleration-limited reel cannot make.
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
        if self.quantity == "L1dot_step_mps" {
            return write!(
                f,
                "L1dot_step_mps = {:.6e} at t = {:.4} s: the speed steps to or from rest, which an \
                 acceleration-limited reel cannot do (ramp it at the reel's limit, as the rig model's constant-speed transit does)",
                self.worst_value, self.t_worst_s
            );
        }
        write!(
            f,
            "{} = {:.6e} at t = {:.4} s (limit {:.6e}; violated from {:.4} s to {:.4} s)",
            self.quantity, self.worst_value, self.t_worst_s, self.limit, self.t_start_s, self.t_end_s
        )
    }
}

/// The least tension [N] a reel's constant-speed ramps leave in either tether.
pub const RAMP_TENSION_MARGIN_N: f64 = 1e-3;

/// The constant-speed transit of `direction` in `duration_s` that `model`'s
/// reel can run: ideal steps on the orbit (no reel); on the rig, smooth ramps
/// ([`ConstantSpeed`]) with the largest peak acceleration, up to the reel's
/// limit, that keeps both tensions at or above [`RAMP_TENSION_MARGIN_N`] (a
/// string only pulls: ramping a descent's climber away from the reel unloads
/// tether 1; the margin keeps the written CSV's re-sampling above 0). If no
/// ramp keeps them, the gentlest that covers the distance is returned and
/// the check will say why.
pub fn reel_constant_speed(model: &Model, direction: Direction, duration_s: f64) -> Result<ConstantSpeed, RampError> {
    reel_constant_speed_with_margin(model, direction, duration_s, RAMP_TENSION_MARGIN_N)
}

/// As [`reel_constant_speed`], keeping both tensions at or above `margin_n`
/// [N] on `model` (a rig that is not quite the model needs more than the
/// default's rounding margin).
pub fn reel_constant_speed_with_margin(
    model: &Model,
    direction: Direction,
    duration_s: f64,
    margin_n: f64,
) -> Result<ConstantSpeed, RampError> {
    let (a, b) = direction.endpoints_m(model.l_m, model.e_m);
    let Some(amax) = model.reel_accel_mps2 else {
        return ConstantSpeed::new(a, b, duration_s, None);
    };
    let at = |accel: f64| ConstantSpeed::new(a, b, duration_s, Some(accel));
    let strings_pull = |p: &ConstantSpeed| {
        let limits = Limits {
            margin_m: 0.0,
            max_speed_mps: None,
            max_accel_mps2: None,
            min_tension_n: Some(margin_n),
            min_tension2_n: margin_n,
        };
        check_profile(model, p, &limits, CHECK_SAMPLES).is_ok_and(|(v, _)| v.is_empty())
    };
    let fastest = at(amax)?;
    if strings_pull(&fastest) {
        return Ok(fastest);
    }
    // Bisect between the gentlest ramp that covers the distance and the limit.
    let (mut lo, mut hi) = (8.0 * (b - a).abs() / (duration_s * duration_s) * (1.0 + 1e-9), amax);
    if !strings_pull(&at(lo)?) {
        return at(lo);
    }
    for _ in 0..30 {
        let mid = 0.5 * (lo + hi);
        if strings_pull(&at(mid)?) {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    at(lo)
}

/// Simulates `profile` (from rest, `samples` over the transit) and lists every violation.
pub fn check_profile(
    model: &Model,
    profile: &dyn Profile,
    limits: &Limits,
    samples: usize,
) -> Result<(Vec<Violation>, Trajectory), IntegrationError> {
    check_profile_from(model, profile, limits, samples, None)
}

/// As [`check_profile`]; with `continuing` = the angles at t = 0
/// `[th1, th2, th1dot, th2dot]`, `profile` is the rest of a motion under way
/// (a closed-loop re-plan from that state): no start step, so its speed at 0
/// is not a step; the same limits and tension bound apply from there to tf.
pub fn check_profile_from(
    model: &Model,
    profile: &dyn Profile,
    limits: &Limits,
    samples: usize,
    continuing: Option<crate::simulate::Angles>,
) -> Result<(Vec<Violation>, Trajectory), IntegrationError> {
    let opts = SimOptions {
        samples,
        ..SimOptions::default()
    };
    let traj = match continuing {
        Some(a) => simulate_continuation(model, profile, &opts, a)?,
        None => simulate(model, profile, &opts)?,
    };
    let rows = &traj.samples[..=traj.tf_index];
    let mut out = Vec::new();
    let (lo, hi) = (limits.margin_m, model.l_m - limits.margin_m);
    let mut scan = |quantity, value: &dyn Fn(usize) -> f64, excess: &dyn Fn(f64) -> (f64, f64)| {
        out.extend(violations(rows, quantity, value, excess));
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
        scan("L1ddot_mps2", &|k| accel_at(rows, k), &|v| (v.abs() - amax, amax));
    }
    if let Some(tmin) = limits.min_tension_n {
        scan("T_N", &|k| rows[k].t_n, &|v| (tmin - v, tmin));
    }
    let t2min = limits.min_tension2_n;
    scan("T2_N", &|k| rows[k].t2_n, &|v| (t2min - v, t2min));
    if limits.max_accel_mps2.is_some() {
        out.extend(end_steps(rows, limits, continuing.is_some()));
    }
    Ok((out, traj))
}

/// The runs of samples where `value` is beyond its limit: `excess(v)` is the
/// signed excess (> 0 is a violation) and the limit it is measured against.
fn violations(
    rows: &[crate::simulate::Sample],
    quantity: &'static str,
    value: &dyn Fn(usize) -> f64,
    excess: &dyn Fn(f64) -> (f64, f64),
) -> Vec<Violation> {
    let mut out = Vec::new();
    let mut run: Option<Violation> = None;
    for (k, s) in rows.iter().enumerate() {
        let v = value(k);
        let (over, limit) = excess(v);
        if over > tolerance(limit) {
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
    out
}

/// The acceleration a sample states, or the one its speed implies since the
/// sample before, whichever is larger: a profile CSV whose speed jumps
/// between rows while its L1ddot column says 0 is caught.
fn accel_at(rows: &[crate::simulate::Sample], k: usize) -> f64 {
    let stated = rows[k].profile.l1ddot_mps2;
    let implied = k.checked_sub(1).map_or(0.0, |j| {
        (rows[k].profile.l1dot_mps - rows[j].profile.l1dot_mps) / (rows[k].t_s - rows[j].t_s)
    });
    if implied.abs() > stated.abs() {
        implied
    } else {
        stated
    }
}

/// Before 0 and after tf the climber is at rest: a speed at either end is a
/// step the reel cannot make (its largest step is zero). A continuation has
/// no start step.
fn end_steps(rows: &[crate::simulate::Sample], limits: &Limits, continuing: bool) -> Vec<Violation> {
    let ends = [0, rows.len() - 1];
    let step_tol = limits.max_speed_mps.map_or(LIMIT_ABS_TOL, tolerance);
    ends.into_iter()
        .skip(usize::from(continuing))
        .filter(|&k| rows[k].profile.l1dot_mps.abs() > step_tol)
        .map(|k| Violation {
            quantity: "L1dot_step_mps",
            t_start_s: rows[k].t_s,
            t_end_s: rows[k].t_s,
            worst_value: rows[k].profile.l1dot_mps,
            t_worst_s: rows[k].t_s,
            limit: 0.0,
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::profile::{ConstantSpeed, SampledProfile};

    fn rig() -> (Model, Limits) {
        let params = ModelParams::preset("rig-paper").expect("preset");
        (Model::new(&params), Limits::from_params(&params, Some(0.04)))
    }

    /// An ascent that ends `short_m` inside the 0.04 m margin, ramped at 1 m/s^2.
    fn ascent_ending(short_m: f64) -> SampledProfile {
        let p = ConstantSpeed::new(0.36, 0.04 - short_m, 4.0, Some(1.0)).expect("feasible");
        let t: Vec<f64> = (0..=400).map(|k| 4.0 * f64::from(k) / 400.0).collect();
        let pts: Vec<_> = t.iter().map(|&t| p.at(t)).collect();
        SampledProfile::from_knots(
            t,
            pts.iter().map(|p| p.l1_m).collect(),
            Some(pts.iter().map(|p| p.l1dot_mps).collect()),
            Some(pts.iter().map(|p| p.l1ddot_mps2).collect()),
        )
    }

    #[test]
    fn one_tolerance_a_solver_rounding_passes_and_a_real_excess_does_not() {
        let (model, limits) = rig();
        assert!((tolerance(0.04) - 4e-6).abs() < 1e-18 && tolerance(0.0) == LIMIT_ABS_TOL);
        // 0.039999 m against a 0.04 m margin: inside the tolerance.
        let (v, _) = check_profile(&model, &ascent_ending(1e-6), &limits, CHECK_SAMPLES).expect("sim");
        assert!(v.is_empty(), "{v:?}");
        // 0.0399 m: a real excess of 0.1 mm.
        let (v, _) = check_profile(&model, &ascent_ending(1e-4), &limits, CHECK_SAMPLES).expect("sim");
        assert_eq!(v.len(), 1, "{v:?}");
        assert_eq!(v[0].quantity, "L1_m");
        assert!((v[0].worst_value - 0.0399).abs() < 1e-9);
    }
}
