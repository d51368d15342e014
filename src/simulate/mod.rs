//! Simulating a climber transit on either model.
//!
//! A run is split at the profile's velocity steps (t = 0 and t = tf): each
//! smooth piece is integrated on its own, and at each step the angular rates
//! jump by the impulse rule (physics.md section 3). After tf the climber may
//! rest for an observation time, as on the rig.

mod integrate;
mod output;

pub use integrate::{
    integrate_segment, integrate_with_sensitivity, Angles, IntegrationError, Segment, SensitiveSegment, Tolerances,
};
pub use output::{write_trajectory_csv, Summary};

use nalgebra::Vector3;

use crate::dynamics::{Model, State};
use crate::profile::{Profile, ProfilePoint};

/// How to run a simulation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimOptions {
    /// Error control of the integrator.
    pub tol: Tolerances,
    /// Samples over the transit, both ends included.
    pub samples: usize,
    /// Rest time after the stop [s], sampled at the transit's spacing.
    pub observe_s: f64,
    /// Angles and rates at t = 0, before the start step [rad, rad/s].
    pub initial: Angles,
}

impl Default for SimOptions {
    fn default() -> Self {
        Self {
            tol: Tolerances::default(),
            samples: 1001,
            observe_s: 0.0,
            initial: [0.0; 4],
        }
    }
}

/// One output sample; the row of `trajectory.csv`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// Time [s].
    pub t_s: f64,
    /// Commanded climber motion.
    pub profile: ProfilePoint,
    /// `[th1, th2, th1dot, th2dot]` [rad, rad/s].
    pub angles: Angles,
    /// Reel force [N] (> 0 pulls the climber toward the reel).
    pub t_n: f64,
    /// Tether-2 tension [N].
    pub t2_n: f64,
}

impl Sample {
    /// The full state `[th1, th2, th1dot, th2dot, L1, L1dot]` (what
    /// `plan::replan` re-plans from).
    pub fn state(&self) -> [f64; 6] {
        let a = self.angles;
        [a[0], a[1], a[2], a[3], self.profile.l1_m, self.profile.l1dot_mps]
    }
}

/// A simulated transit.
#[derive(Debug, Clone)]
pub struct Trajectory {
    /// Samples over the transit, then over the observation time. The row at
    /// t = 0 is after the start step, the row at tf before the stop step.
    pub samples: Vec<Sample>,
    /// Index of the sample at tf.
    pub tf_index: usize,
    /// Transit time tf [s].
    pub tf_s: f64,
    /// State at tf just before the stop step.
    pub before_stop: State,
    /// State at tf just after the stop step.
    pub after_stop: State,
    /// Right-hand-side evaluations used.
    pub evaluations: u32,
}

/// Simulates `profile` on `model` from rest at the profile's start.
pub fn simulate(model: &Model, profile: &dyn Profile, opts: &SimOptions) -> Result<Trajectory, IntegrationError> {
    let started = start_step(model, profile, opts.initial);
    simulate_from(model, profile, opts, &state(started, profile.at(0.0)))
}

/// The angles just after the start of `profile`, from `at_rest` (angles and
/// rates at rest before it): the impulse rule of the velocity step to the
/// profile's speed at t = 0 (physics.md section 3; none if it starts at rest).
pub fn start_step(model: &Model, profile: &dyn Profile, at_rest: Angles) -> Angles {
    let p0 = profile.at(0.0);
    let rest = state(at_rest, ProfilePoint { l1dot_mps: 0.0, ..p0 });
    angles(&model.velocity_step(&rest, p0.l1dot_mps))
}

/// Simulates `profile` as the rest of a motion already under way (a
/// re-plan): at t = 0 the angles are `start` `[th1, th2, th1dot, th2dot]`
/// with the climber already at the profile's speed, so there is no start
/// step (`opts.initial` is not used); the stop step at tf applies.
pub fn simulate_continuation(
    model: &Model,
    profile: &dyn Profile,
    opts: &SimOptions,
    start: Angles,
) -> Result<Trajectory, IntegrationError> {
    simulate_from(model, profile, opts, &state(start, profile.at(0.0)))
}

fn simulate_from(
    model: &Model,
    profile: &dyn Profile,
    opts: &SimOptions,
    started: &State,
) -> Result<Trajectory, IntegrationError> {
    let tf_s = profile.duration_s();
    let transit = integrate_segment(
        model,
        |t| profile.at(t),
        0.0,
        tf_s,
        angles(started),
        opts.samples,
        opts.tol,
    )?;
    let mut samples = to_samples(model, &transit, |t| profile.at(t));
    let tf_index = samples.len() - 1;
    let last = samples[tf_index];
    let before_stop = state(last.angles, last.profile);
    let after_stop = model.velocity_step(&before_stop, 0.0);
    let mut evaluations = transit.evaluations;

    if opts.observe_s > 0.0 {
        let dt = tf_s / (opts.samples.max(2) - 1) as f64;
        let n_obs = (opts.observe_s / dt).ceil().max(1.0) as usize + 1;
        let rest = ProfilePoint {
            l1_m: last.profile.l1_m,
            l1dot_mps: 0.0,
            l1ddot_mps2: 0.0,
        };
        let observe = integrate_segment(
            model,
            |_| rest,
            tf_s,
            tf_s + opts.observe_s,
            angles(&after_stop),
            n_obs,
            opts.tol,
        )?;
        evaluations += observe.evaluations;
        samples.extend(to_samples(model, &observe, |_| rest).into_iter().skip(1));
    }
    Ok(Trajectory {
        samples,
        tf_index,
        tf_s,
        before_stop,
        after_stop,
        evaluations,
    })
}

fn to_samples(model: &Model, seg: &Segment, law: impl Fn(f64) -> ProfilePoint) -> Vec<Sample> {
    seg.t_s
        .iter()
        .zip(&seg.angles)
        .map(|(&t_s, &a)| {
            let profile = law(t_s);
            let out = model.prescribed(&state(a, profile), profile.l1ddot_mps2);
            Sample {
                t_s,
                profile,
                angles: a,
                t_n: out.t_n,
                t2_n: out.t2_n,
            }
        })
        .collect()
}

fn state(a: Angles, p: ProfilePoint) -> State {
    State {
        q: Vector3::new(a[0], a[1], p.l1_m),
        qd: Vector3::new(a[2], a[3], p.l1dot_mps),
    }
}

fn angles(s: &State) -> Angles {
    [s.q[0], s.q[1], s.qd[0], s.qd[1]]
}
