//! The closed-loop transit (issue 14, section 2): every `replan_period_s`,
//! the rest of the transit is re-planned from the live estimate of the
//! angles and replaces the queued plan from a cut a little ahead.
//!
//! **Terminal form: both angles hard** ([`Terminal::All`]: th1, th1dot,
//! th2, th2dot = 0 at tf). The paper's form penalises one angle and fixes
//! the other, which leaves the penalised one's libration to the weights; a
//! re-plan from a disturbed state that fixes all four removes the residual
//! in the model, and on the rig the next re-plan corrects what the model
//! got wrong. Every offline plan the loop starts from uses the same form.
//!
//! **Each re-plan**: the estimate ([`RateEstimator`], at a frame's exposure
//! time) is propagated on the model under the profile being executed to the
//! cut (`cut_lead_s` ahead of now: covers the solve and the link); one SQP
//! iteration from the profile in force re-solves the remaining horizon
//! ([`crate::plan::replan`] with [`crate::plan::Solve::OneIteration`]); the result passes the limit and tension
//! checks of an offline plan ([`check_profile_from`]) from the predicted
//! state; the libration it leaves after tf must be no larger than the plan
//! in force's, both predicted from the same state at the cut
//! ([`predicted_residual_rad`]); then the link replaces everything queued
//! after the cut. When the hard form has no solution within the reel's
//! limits (late in a transit), breaks one or is worse, the soft form
//! ([`Form::Soft`]) is tried. A re-plan that fails, breaks a limit, is worse,
//! comes late or is refused leaves the current plan running, and its record
//! says why.

mod estimator;
mod executed;
mod figure;
mod observer;
mod residual;
mod sim;

pub use estimator::{Estimate, RateEstimator};
pub use executed::Executed;
pub use figure::draw_realised;
pub use observer::fit_window;
pub use residual::{libration_amplitude_rad, predicted_residual_rad};
pub use sim::{run_closed_loop, Camera, LinkFaults};

use serde::Serialize;

use crate::check::{check_profile_from, Limits, CHECK_SAMPLES};
use crate::dynamics::Model;
use crate::plan::{replan, PlanRequest, ReelBounds, Solve, Terminal};
use crate::profile::{Profile, SampledProfile};
use crate::simulate::{integrate_segment, Angles, Tolerances};

/// How the loop re-plans.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LoopConfig {
    /// Time between re-plans [s] (0.1 s: every 6 frames at 60 fps).
    pub replan_period_s: f64,
    /// Intervals of each re-plan's grid.
    pub intervals: usize,
    /// From the re-plan's start (now) to its cut [s]: the solve, the checks
    /// and the link's trip must fit in it.
    pub cut_lead_s: f64,
    /// No re-plan with less than this left after the cut [s].
    pub min_left_s: f64,
    /// The observer's window: the model is fitted to this much of the past [s].
    pub observer_window_s: f64,
    /// The differentiator's window (the observer's first guess, and the
    /// estimate before the observer's window has filled) [s].
    pub diff_window_s: f64,
    /// What a re-plan that took longer than `cut_lead_s` does.
    pub deadline: Deadline,
    /// Each re-plan keeps the reel force this far above the limit's
    /// minimum tension, as a path constraint [N]: the re-plan is checked on
    /// the model, and the rig's masses and friction are not the model's.
    pub tension_margin_n: f64,
    /// Each re-plan's weight on the libration along the way
    /// ([`PlanRequest::path_weight`]). 1e6: with the rig's masses 10 % off
    /// the model, plans that swing the tethers far to cancel a libration
    /// left ascents worse than open loop; at 1e4 it changed nothing, at
    /// 1e6 to 1e8 the worst ascent-0.6 residual fell from 128 to 59 mrad.
    pub path_weight: f64,
}

impl Default for LoopConfig {
    fn default() -> Self {
        Self {
            replan_period_s: 0.1,
            intervals: 20,
            cut_lead_s: 0.15,
            min_left_s: 0.4,
            observer_window_s: 0.5,
            diff_window_s: 0.2,
            deadline: Deadline::Enforce,
            tension_margin_n: 0.02,
            path_weight: 1e6,
        }
    }
}

/// A re-plan that took longer than its lead.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Deadline {
    /// Is dropped (the live loop: its cut has passed).
    Enforce,
    /// Is applied and counted (a simulation on virtual time, whose result
    /// must not depend on the PC's load).
    Record,
}

/// How one re-plan ended.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "outcome", rename_all = "kebab-case")]
pub enum ReplanOutcome {
    /// Checked and in force from its cut.
    Accepted,
    /// The solver failed; the plan runs on.
    Failed { reason: String },
    /// It broke a limit or the tension bound; the plan runs on.
    Rejected { violations: Vec<String> },
    /// It would leave a larger libration than the plan in force (the
    /// record's `predicted_rad` against `in_force_rad`); the plan runs on.
    Worse,
    /// It took longer than its lead (dropped under [`Deadline::Enforce`]).
    Late { accepted: bool },
    /// The link did not take it (refused as too late, or lost); the plan runs on.
    NotDelivered,
}

/// A re-plan's terminal form.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Form {
    /// Both angles and rates fixed at tf ([`Terminal::All`]).
    Hard,
    /// The angles penalised ([`Terminal::Penalty`], [`SOFT_WEIGHTS`]): the
    /// fallback when the hard form has no solution within the reel's limits,
    /// breaks one, or is worse than the plan in force.
    Soft,
}

/// The soft form's weights on `[th1^2, th2^2, th1dot^2, th2dot^2]` (the
/// units of [`PlanRequest::weights`]): 1000 times the paper's. With the
/// paper's own the control cost won, a late fallback gave th2 up and left 3
/// to 6 times the residual; here the terminal libration dominates and the
/// reel's limits, not the weights, decide what is left.
pub const SOFT_WEIGHTS: [f64; 4] = [2.5e4, 2.5e4, 2.5e9, 2.5e9];

/// A re-plan is worse than the plan in force when it leaves more libration
/// in either angle than this [rad] over the plan's.
const WORSE_BY_RAD: f64 = 0.05e-3;

/// One re-plan, as the run directory records it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ReplanRecord {
    /// When it started [s from the transit start].
    pub at_s: f64,
    /// The estimate it started from.
    pub estimate: Estimate,
    /// Its cut [s].
    pub cut_s: f64,
    /// The state predicted at the cut `[th1, th2, th1dot, th2dot, L1, L1dot]`.
    pub x0: [f64; 6],
    /// The re-solve's time (one SQP iteration) [ms].
    pub solve_ms: f64,
    /// Prediction, re-solve, checks and the hand-over (live: until the MCU
    /// answered) [ms]. The estimate before it is not counted.
    pub total_ms: f64,
    /// Largest normalised terminal-condition residual after the iteration.
    pub terminal_residual: f64,
    /// The re-plan's J from its cut to tf on the nominal model (its form's
    /// terminal part included): the cost-to-go, which by Bellman's principle
    /// falls from one accepted hard re-plan to the next on a rig that is the model.
    pub cost_to_go: f64,
    /// The terminal form the re-plan was solved in.
    pub form: Form,
    /// The libration the plan in force leaves after tf, from the cut's
    /// predicted state: largest |th1|, |th2| ([`libration_amplitude_rad`]) [rad].
    pub in_force_rad: [f64; 2],
    /// The same for the re-plan [rad].
    pub predicted_rad: [f64; 2],
    /// How it ended.
    #[serde(flatten)]
    pub outcome: ReplanOutcome,
}

/// The closed loop's planner: the profile in force, and the re-plans.
#[derive(Debug)]
pub struct Controller<'a> {
    model: &'a Model,
    req: PlanRequest,
    limits: Limits,
    cfg: LoopConfig,
    executed: Executed,
    next_s: f64,
    records: Vec<ReplanRecord>,
}

impl<'a> Controller<'a> {
    /// A loop that executes `plan` (made for `req` on `model`) until its first re-plan.
    pub fn new(model: &'a Model, req: &PlanRequest, limits: Limits, cfg: LoopConfig, plan: SampledProfile) -> Self {
        Self {
            model,
            req: PlanRequest {
                terminal: Terminal::All,
                path_weight: cfg.path_weight,
                min_tension_n: limits.min_tension_n.map(|t| t + cfg.tension_margin_n),
                reel_bounds: limits
                    .max_speed_mps
                    .zip(limits.max_accel_mps2)
                    .map(|(v, a)| ReelBounds {
                        l1_min_m: limits.margin_m,
                        l1_max_m: model.l_m - limits.margin_m,
                        max_speed_mps: v,
                        max_accel_mps2: a,
                    }),
                ..req.clone()
            },
            limits,
            cfg,
            executed: Executed::new(plan),
            next_s: cfg.replan_period_s,
            records: Vec::new(),
        }
    }

    /// The estimate to re-plan from: the model fitted to the frames kept
    /// ([`fit_window`], under the profile executed), once they span 0.2 s
    /// (`0.4 * observer_window_s`). No re-plan before: the differentiator's
    /// rates from the first frames were off by up to 0.2 rad/s, and a
    /// re-plan that cancels a libration that is not there excites one
    /// (campaign ascent-0.8 draw 135: 94 mrad where open loop left 16).
    pub fn estimate(&self, frames: &RateEstimator) -> Option<Estimate> {
        let f = frames.frames();
        let span = f.last().map_or(0.0, |l| l.0) - f.first().map_or(0.0, |l| l.0);
        if span < 0.4 * self.cfg.observer_window_s {
            return None;
        }
        fit_window(self.model, &self.executed, &f)
    }

    /// Whether a re-plan is due at `now_s`.
    pub fn due(&self, now_s: f64) -> bool {
        now_s >= self.next_s && self.executed.duration_s() - (now_s + self.cfg.cut_lead_s) >= self.cfg.min_left_s
    }

    /// Re-plans from `est` at `now_s`; `deliver(cut_s, profile)` hands an
    /// accepted re-plan to the link and says whether the MCU took it.
    pub fn replan(
        &mut self,
        now_s: f64,
        est: Estimate,
        deliver: impl FnOnce(f64, &SampledProfile) -> bool,
    ) -> &ReplanRecord {
        self.next_s = now_s + self.cfg.replan_period_s;
        let started = crate::clock::Stopwatch::start();
        let cut_s = now_s + self.cfg.cut_lead_s;
        let mut record = ReplanRecord {
            at_s: now_s,
            estimate: est,
            cut_s,
            x0: [f64::NAN; 6],
            solve_ms: 0.0,
            total_ms: 0.0,
            terminal_residual: f64::NAN,
            cost_to_go: f64::NAN,
            form: Form::Hard,
            in_force_rad: [f64::NAN; 2],
            predicted_rad: [f64::NAN; 2],
            outcome: ReplanOutcome::Accepted,
        };
        record.outcome = match self.try_replan(&mut record) {
            Err(outcome) => outcome,
            Ok(rest) => {
                record.total_ms = started.elapsed().as_secs_f64() * 1e3;
                let late = record.total_ms > self.cfg.cut_lead_s * 1e3;
                if late && self.cfg.deadline == Deadline::Enforce {
                    ReplanOutcome::Late { accepted: false }
                } else if !deliver(cut_s, &rest) {
                    ReplanOutcome::NotDelivered
                } else {
                    self.executed
                        .replace_after(cut_s, rest)
                        .expect("cuts increase: each is now + lead, and now increases");
                    if late {
                        ReplanOutcome::Late { accepted: true }
                    } else {
                        ReplanOutcome::Accepted
                    }
                }
            }
        };
        record.total_ms = started.elapsed().as_secs_f64() * 1e3;
        self.records.push(record);
        self.records.last().expect("just pushed")
    }

    /// The request each re-plan solves (with its time left).
    pub fn request(&self) -> &PlanRequest {
        &self.req
    }

    /// The profile executed so far (and planned to tf).
    pub fn executed(&self) -> &Executed {
        &self.executed
    }

    /// Every re-plan, in order.
    pub fn records(&self) -> &[ReplanRecord] {
        &self.records
    }

    /// The executed profile and the records.
    pub fn into_parts(self) -> (Executed, Vec<ReplanRecord>) {
        (self.executed, self.records)
    }

    /// Predicts, re-solves and checks; the profile from the cut on. The
    /// hard form first, then the soft one; the first that keeps every limit
    /// and leaves no more libration than the plan in force is the re-plan.
    fn try_replan(&self, record: &mut ReplanRecord) -> Result<SampledProfile, ReplanOutcome> {
        let failed = |reason: String| ReplanOutcome::Failed { reason };
        let a = self.predict_cut(record)?;
        let cut_s = record.cut_s;
        let in_force = residual::RestOf {
            inner: &self.executed,
            t0_s: cut_s,
        };
        record.in_force_rad = predicted_residual_rad(self.model, &in_force, a).map_err(|e| failed(e.to_string()))?;
        let mut outcome = None;
        for form in [Form::Hard, Form::Soft] {
            match self.solve_and_check(record, form, a) {
                Ok(profile) => return Ok(profile),
                Err(o) => outcome = Some(o),
            }
        }
        Err(outcome.expect("two forms tried"))
    }

    /// The state predicted at the cut from the estimate, under the profile executed.
    fn predict_cut(&self, record: &mut ReplanRecord) -> Result<Angles, ReplanOutcome> {
        let (est, cut_s) = (record.estimate, record.cut_s);
        let seg = integrate_segment(
            self.model,
            |t| self.executed.at(t),
            est.t_s.clamp(0.0, cut_s),
            cut_s,
            est.angles,
            2,
            Tolerances::default(),
        )
        .map_err(|e| ReplanOutcome::Failed { reason: e.to_string() })?;
        let a = seg.angles[seg.angles.len() - 1];
        let p = self.executed.at(cut_s);
        record.x0 = [a[0], a[1], a[2], a[3], p.l1_m, p.l1dot_mps];
        Ok(a)
    }

    /// One SQP iteration in `form` from the predicted cut state `a`, then the
    /// limit, tension and libration checks.
    fn solve_and_check(
        &self,
        record: &mut ReplanRecord,
        form: Form,
        a: Angles,
    ) -> Result<SampledProfile, ReplanOutcome> {
        let failed = |reason: String| ReplanOutcome::Failed { reason };
        let (cut_s, tf) = (record.cut_s, self.executed.duration_s());
        let rest = match form {
            Form::Hard => PlanRequest {
                tf_s: tf - cut_s,
                ..self.req.clone()
            },
            Form::Soft => PlanRequest {
                tf_s: tf - cut_s,
                terminal: Terminal::Penalty,
                weights: SOFT_WEIGHTS,
                ..self.req.clone()
            },
        };
        record.form = form;
        let (piece_cut, piece) = self.executed.piece_at(cut_s);
        let t = crate::clock::Stopwatch::start();
        let warm = Some((piece as &dyn Profile, cut_s - piece_cut));
        let plan = replan(
            self.model,
            &rest,
            (record.x0, self.cfg.intervals),
            warm,
            Solve::OneIteration,
        );
        record.solve_ms += t.elapsed().as_secs_f64() * 1e3;
        let plan = plan.map_err(|e| failed(e.to_string()))?;
        record.terminal_residual = plan.constraint_residual;
        record.cost_to_go = plan.j;
        let profile = plan.profile();
        let samples = ((CHECK_SAMPLES as f64 * rest.tf_s / tf).ceil() as usize).max(201);
        let (violations, traj) = check_profile_from(self.model, &profile, &self.limits, samples, Some(a))
            .map_err(|e| failed(e.to_string()))?;
        if !violations.is_empty() {
            return Err(ReplanOutcome::Rejected {
                violations: violations.iter().map(ToString::to_string).collect(),
            });
        }
        record.predicted_rad = residual::left_at_rest_rad(self.model, &traj.after_stop);
        let worse = (0..2).any(|j| record.predicted_rad[j] > record.in_force_rad[j] + WORSE_BY_RAD);
        if worse {
            return Err(ReplanOutcome::Worse);
        }
        Ok(profile)
    }
}
