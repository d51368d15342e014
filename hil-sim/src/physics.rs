//! The rig's physics driven by the executed steps: once the clamp releases
//! the subsatellite, th1 and th2 follow the rig model of `tetherlab::dynamics`
//! (friction included) with L1(t) reconstructed from the reel's step times.
//!
//! L1, L1dot and L1ddot at time t come from the executed reel steps around
//! t: a quadratic fit of the step times against position (the MCU's step
//! timing is such a quadratic within each segment, so the fit is exact up to
//! the clock's tick), inverted; for slow or reversing motion, a least-squares
//! quadratic through the positions within +-20 ms. The physics runs 20 ms
//! behind the MCU clock. The table is assumed at its constant rate after release (the
//! host releases the clamp only once the spin-up is over). Before release the
//! clamp holds both angles at zero and truth is still sampled (L1 from the
//! reel), so the synthetic camera has a state for every frame.

use nalgebra::Vector3;
use tetherlab::dynamics::{Model, State};
use tetherlab::link::scale::AxisScale;

/// Half-width of the step window used to reconstruct L1(t) [s].
const WINDOW_S: f64 = 0.02;
/// Integration step [s].
const DT_S: f64 = 5e-4;

/// One truth sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Truth {
    /// MCU time [s].
    pub t_s: f64,
    /// Tether-1 length [m].
    pub l1_m: f64,
    /// th1 [rad].
    pub theta1_rad: f64,
    /// th2 [rad].
    pub theta2_rad: f64,
}

/// The physics integrator.
#[derive(Debug, Clone)]
pub struct Physics {
    model: Model,
    /// The reel: L1 [m] at its true position 0, and its steps per metre.
    reel: AxisScale,
    started_s: Option<f64>,
    t_s: f64,
    angles: [f64; 4],
    /// Recent reel steps `(t [s], position)`.
    steps: Vec<(f64, i32)>,
    /// Truth samples, one per `every_s`.
    pub truth: Vec<Truth>,
    every_s: f64,
    next_sample_s: f64,
    /// The slider: R [m] at its true position 0, and its steps per metre.
    slider: Option<AxisScale>,
}

impl Physics {
    /// Physics of `model` with the reel's position 0 at `l1_at_zero_m` [m].
    pub fn new(model: Model, l1_at_zero_m: f64, steps_per_m: f64) -> Self {
        Self {
            model,
            reel: AxisScale::linear(steps_per_m, l1_at_zero_m),
            started_s: None,
            t_s: 0.0,
            angles: [0.0; 4],
            steps: Vec::new(),
            truth: Vec::new(),
            every_s: 0.01,
            next_sample_s: 0.0,
            slider: None,
        }
    }

    /// A misaligned clamp: it holds, and releases, the tethers at these
    /// angles `[th1, th2]` [rad] (at rest) instead of 0.
    pub fn with_clamp_angles(mut self, theta_rad: [f64; 2]) -> Self {
        self.angles = [theta_rad[0], theta_rad[1], 0.0, 0.0];
        self
    }

    /// With a slider that sets R: `r_at_zero_m` at its true position 0.
    pub fn with_slider(mut self, r_at_zero_m: f64, steps_per_m: f64) -> Self {
        self.slider = Some(AxisScale::linear(steps_per_m, r_at_zero_m));
        self.model.r_m = r_at_zero_m;
        self
    }

    /// The R [m] the physics uses.
    pub fn r_m(&self) -> f64 {
        self.model.r_m
    }

    /// Executed slider steps `(clock, position after)`: R follows them until
    /// the clamp releases (the slider is set before a transit, then stays).
    pub fn move_slider(&mut self, slider_steps: &[(u64, i32)]) {
        if let (Some(slider), Some(&(_, p)), None) = (self.slider, slider_steps.last(), self.started_s) {
            self.model.r_m = slider.value(f64::from(p));
        }
    }

    /// Records executed reel steps `(t [s], position after)`.
    pub fn add_steps(&mut self, steps: impl IntoIterator<Item = (f64, i32)>) {
        self.steps.extend(steps);
    }

    /// Takes what the MCU did up to `now` [ticks at `hz`]: the reel's steps
    /// `(clock, position)`, the clamp's release clock if it came; runs the
    /// physics to it and returns the new truth samples.
    pub fn feed(&mut self, reel_steps: &[(u64, i32)], release: Option<u64>, now: u64, hz: f64) -> Vec<Truth> {
        self.add_steps(reel_steps.iter().map(|&(t, p)| (t as f64 / hz, p)));
        if let Some(at) = release {
            self.release(at as f64 / hz);
        }
        self.advance(now as f64 / hz);
        std::mem::take(&mut self.truth)
    }

    /// The clamp released at `t_s`: the angles start at rest there.
    pub fn release(&mut self, t_s: f64) {
        if self.started_s.is_none() {
            self.started_s = Some(t_s);
        }
    }

    /// Integrates up to `now_s - WINDOW_S` (held at zero while clamped).
    pub fn advance(&mut self, now_s: f64) {
        let until = now_s - WINDOW_S;
        while self.t_s + DT_S <= until {
            if self.t_s >= self.next_sample_s {
                let (l1, _, _) = self.reel(self.t_s);
                self.truth.push(Truth {
                    t_s: self.t_s,
                    l1_m: l1,
                    theta1_rad: self.angles[0],
                    theta2_rad: self.angles[1],
                });
                self.next_sample_s += self.every_s;
            }
            if self.started_s.is_some_and(|r| self.t_s >= r) {
                self.rk4_step();
            } else {
                self.t_s += DT_S;
            }
        }
        // Steps older than the window are no longer needed.
        let keep_from = self.t_s - 2.0 * WINDOW_S;
        let drop = self.steps.partition_point(|s| s.0 < keep_from).saturating_sub(3);
        self.steps.drain(..drop);
    }

    fn rk4_step(&mut self) {
        let (t, h) = (self.t_s, DT_S);
        let y = self.angles;
        let k1 = self.rhs(t, &y);
        let k2 = self.rhs(t + h / 2.0, &add(&y, &k1, h / 2.0));
        let k3 = self.rhs(t + h / 2.0, &add(&y, &k2, h / 2.0));
        let k4 = self.rhs(t + h, &add(&y, &k3, h));
        for i in 0..4 {
            self.angles[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
        }
        self.t_s += h;
    }

    fn rhs(&self, t: f64, y: &[f64; 4]) -> [f64; 4] {
        let (l1, v, a) = self.reel(t);
        let s = State {
            q: Vector3::new(y[0], y[1], l1),
            qd: Vector3::new(y[2], y[3], v),
        };
        let thdd = self.model.prescribed(&s, a).thdd_radps2;
        [y[2], y[3], thdd[0], thdd[1]]
    }

    /// L1, L1dot, L1ddot at `t`: from the step times around `t` where the reel
    /// runs one way ([`Physics::reel_from_step_times`]), else from a quadratic
    /// through the positions of the steps within +-20 ms.
    fn reel(&self, t: f64) -> (f64, f64, f64) {
        self.reel_from_step_times(t)
            .unwrap_or_else(|| self.reel_from_positions(t))
    }

    /// The MCU times its steps as Klipper's `queue_step` does: within a
    /// segment, step k comes at `t0 + k interval + k(k-1)/2 add`, a quadratic
    /// in the step number. So the steps' times, as a function of position,
    /// are fitted exactly by a quadratic `t(p)`, with no position quantisation
    /// (the clock's tick is the only rounding). L1 at `t` is its inverse, and
    /// L1dot, L1ddot are that inverse's derivatives: one curve, consistent
    /// with itself, through the executed steps. `None` when the nearby steps
    /// are too few or change direction.
    fn reel_from_step_times(&self, t: f64) -> Option<(f64, f64, f64)> {
        const HALF: usize = 12;
        // Only steps within +-20 ms: the physics runs 20 ms behind the MCU,
        // so every one of them has been executed, whatever the simulator's
        // passes were (a lockstep dry-run stays deterministic).
        let k = self.steps.partition_point(|s| s.0 < t);
        let lo = k
            .saturating_sub(HALF)
            .max(self.steps.partition_point(|s| s.0 < t - WINDOW_S));
        let hi = (k + HALF).min(self.steps.partition_point(|s| s.0 <= t + WINDOW_S));
        let window = &self.steps[lo..hi.max(lo)];
        if window.len() < 6 || k < lo + 3 || hi < k + 3 {
            return None;
        }
        let dir = window[1].1 - window[0].1;
        if dir.abs() != 1 || window.windows(2).any(|w| w[1].1 - w[0].1 != dir) {
            return None;
        }
        // t(u) = c0 + c1 u + c2 u^2 with u the position relative to the step nearest t.
        let p_ref = self.steps[k.min(self.steps.len() - 1)].1;
        let mut m = nalgebra::Matrix3::<f64>::zeros();
        let mut r = Vector3::<f64>::zeros();
        for &(ti, p) in window {
            let u = f64::from(p - p_ref);
            let x = Vector3::new(1.0, u, u * u);
            m += x * x.transpose();
            r += x * (ti - t);
        }
        let c = m.lu().solve(&r)?;
        // The root u of c0 + c1 u + c2 u^2 = 0 nearest the reference step
        // (the form without cancellation, also for c2 = 0).
        let disc = c[1] * c[1] - 4.0 * c[2] * c[0];
        if disc < 0.0 {
            return None;
        }
        let u = -2.0 * c[0] / (c[1] + c[1].signum() * disc.sqrt());
        let dtdu = c[1] + 2.0 * c[2] * u;
        if !(u.is_finite() && dtdu.abs() > 1e-12) {
            return None;
        }
        let v = 1.0 / dtdu;
        let a = -2.0 * c[2] * v * v * v;
        let r = &self.reel;
        Some((r.value(f64::from(p_ref) + u), r.units_of(v), r.units_of(a)))
    }

    /// L1, L1dot, L1ddot at `t` from a least-squares quadratic through the
    /// positions of the steps within +-20 ms (slow or reversing motion).
    fn reel_from_positions(&self, t: f64) -> (f64, f64, f64) {
        let lo = self.steps.partition_point(|s| s.0 < t - WINDOW_S);
        let hi = self.steps.partition_point(|s| s.0 <= t + WINDOW_S);
        let window = &self.steps[lo..hi];
        let last_pos = self.steps[..lo].last().map_or(0, |s| s.1);
        if window.len() < 3 {
            let pos = self.steps[..hi].last().map_or(last_pos, |s| s.1);
            return (self.reel.value(f64::from(pos)), 0.0, 0.0);
        }
        // Fit pos(t) = c0 + c1 dt + c2 dt^2 by least squares, dt = t_i - t.
        let mut m = nalgebra::Matrix3::<f64>::zeros();
        let mut r = Vector3::<f64>::zeros();
        for &(ti, p) in window {
            let d = ti - t;
            let x = Vector3::new(1.0, d, d * d);
            m += x * x.transpose();
            r += x * f64::from(p);
        }
        let c = m.lu().solve(&r).unwrap_or_default();
        let r = &self.reel;
        (r.value(c[0]), r.units_of(c[1]), r.units_of(2.0 * c[2]))
    }
}

fn add(y: &[f64; 4], k: &[f64; 4], h: f64) -> [f64; 4] {
    std::array::from_fn(|i| y[i] + h * k[i])
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Steps timed as the MCU times one segment: step k at
    /// `t0 + k interval + k(k-1)/2 add` [s].
    fn segment(t0: f64, interval: f64, add: f64, n: i32) -> Vec<(f64, i32)> {
        (1..=n)
            .map(|k| {
                let k_f = f64::from(k);
                (t0 + k_f * interval + k_f * (k_f - 1.0) / 2.0 * add, k)
            })
            .collect()
    }

    #[test]
    fn the_reel_follows_the_mcus_step_timing_exactly() {
        let model = Model::new(&tetherlab::dynamics::ModelParams::preset("rig-paper").expect("preset"));
        let spm = 40_000.0;
        let mut ph = Physics::new(model, 0.04, spm);
        // Accelerating: 400 us between the first steps, 20 ns shorter each step.
        let (interval, add) = (400e-6, -20e-9);
        ph.add_steps(segment(1.0, interval, add, 2000));
        for k in [300.0_f64, 900.0, 1500.0] {
            let t = 1.0 + k * interval + k * (k - 1.0) / 2.0 * add;
            let (l1, v, a) = ph.reel(t);
            let dtdk = interval + (k - 0.5) * add;
            let (v_want, a_want) = (1.0 / dtdk / spm, -add / dtdk.powi(3) / spm);
            assert!((l1 - (0.04 + k / spm)).abs() < 1e-9, "L1 {l1} at step {k}");
            assert!((v / v_want - 1.0).abs() < 1e-6, "L1dot {v} vs {v_want}");
            assert!((a / a_want - 1.0).abs() < 1e-3, "L1ddot {a} vs {a_want}");
        }
    }
}
