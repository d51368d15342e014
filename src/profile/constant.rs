//! The constant-speed transit: the paper's ideal one, whose speed steps at
//! 0 and tf, and the one a real reel can run, which ramps at its
//! acceleration limit.

use super::{Direction, Profile, ProfilePoint};
use crate::dynamics::Model;

/// L1 moves from `l1_start_m` to `l1_end_m` in `duration_s` at one speed.
///
/// - `ramp_mps2: None` is the paper's profile: L1 linear in time; its
///   velocity steps at t = 0 and t = tf are events for the integrator (the
///   impulse rule). The orbit model uses it.
/// - `ramp_mps2: Some(a)` is the reel's: it accelerates at `a` to the cruise
///   speed that covers the same distance in the same tf, cruises, and brakes
///   at `a` to rest at tf (a trapezoid). An acceleration-limited reel cannot
///   step its speed, so this is what the rig runs; the rig model, the
///   simulated rig and `check-profile` then all see the same motion.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ConstantSpeed {
    /// L1 at t = 0 [m].
    pub l1_start_m: f64,
    /// L1 at t = tf [m].
    pub l1_end_m: f64,
    /// tf [s].
    pub duration_s: f64,
    /// The ramps' acceleration [m/s^2], or `None` for ideal steps.
    pub ramp_mps2: Option<f64>,
}

/// A trapezoid that cannot cover its distance in its time.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[error(
    "a constant-speed transit of {distance_m} m in {duration_s} s needs an acceleration of at least \
     {needed_mps2:.4} m/s^2 to ramp up and down; the reel's limit is {ramp_mps2} m/s^2"
)]
pub struct RampError {
    /// |L1 end - L1 start| [m].
    pub distance_m: f64,
    /// tf [s].
    pub duration_s: f64,
    /// The ramp asked for [m/s^2].
    pub ramp_mps2: f64,
    /// The least that works, 4 D / tf^2 [m/s^2].
    pub needed_mps2: f64,
}

impl ConstantSpeed {
    /// A transit; with `ramp_mps2`, checked to be feasible at that acceleration.
    pub fn new(l1_start_m: f64, l1_end_m: f64, duration_s: f64, ramp_mps2: Option<f64>) -> Result<Self, RampError> {
        let distance_m = (l1_end_m - l1_start_m).abs();
        if let Some(a) = ramp_mps2 {
            let needed_mps2 = 4.0 * distance_m / (duration_s * duration_s);
            if a.is_nan() || a < needed_mps2 {
                return Err(RampError {
                    distance_m,
                    duration_s,
                    ramp_mps2: a,
                    needed_mps2,
                });
            }
        }
        Ok(Self {
            l1_start_m,
            l1_end_m,
            duration_s,
            ramp_mps2,
        })
    }

    /// The constant-speed transit of `direction` in `duration_s` on `model`:
    /// the paper's ideal steps on the orbit, ramps at the reel's limit on the rig.
    pub fn for_model(model: &Model, direction: Direction, duration_s: f64) -> Result<Self, RampError> {
        let (a, b) = direction.endpoints_m(model.l_m, model.e_m);
        Self::new(a, b, duration_s, model.reel_accel_mps2)
    }

    /// Speed while cruising [m/s] (signed: L1's direction). With ramps it is
    /// the root of `v^2 / a - v tf + D = 0` that does not exceed `a tf / 2`.
    pub fn speed_mps(&self) -> f64 {
        let d = self.l1_end_m - self.l1_start_m;
        let tf = self.duration_s;
        match self.ramp_mps2 {
            None => d / tf,
            Some(a) => {
                let disc = (a * a * tf * tf - 4.0 * a * d.abs()).max(0.0);
                d.signum() * (a * tf - disc.sqrt()) / 2.0
            }
        }
    }

    /// Duration of each ramp [s] (0 for ideal steps).
    pub fn ramp_s(&self) -> f64 {
        self.ramp_mps2.map_or(0.0, |a| self.speed_mps().abs() / a)
    }
}

impl Profile for ConstantSpeed {
    fn duration_s(&self) -> f64 {
        self.duration_s
    }

    fn at(&self, t_s: f64) -> ProfilePoint {
        let v = self.speed_mps();
        let Some(a) = self.ramp_mps2 else {
            return ProfilePoint {
                l1_m: self.l1_start_m + v * t_s,
                l1dot_mps: v,
                l1ddot_mps2: 0.0,
            };
        };
        let (s, tau, tf) = (v.signum(), self.ramp_s(), self.duration_s);
        let t = t_s.clamp(0.0, tf);
        let (dist, speed, accel) = if t < tau {
            (a * t * t / 2.0, a * t, a)
        } else if t <= tf - tau {
            (v.abs() * (t - tau / 2.0), v.abs(), 0.0)
        } else {
            let u = tf - t;
            ((self.l1_end_m - self.l1_start_m).abs() - a * u * u / 2.0, a * u, -a)
        };
        ProfilePoint {
            l1_m: self.l1_start_m + s * dist,
            l1dot_mps: s * speed,
            l1ddot_mps2: s * accel,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_reels_trapezoid_covers_the_distance_in_the_time_and_starts_and_ends_at_rest() {
        for (a0, a1) in [(0.04, 1.06), (1.06, 0.04)] {
            let p = ConstantSpeed::new(a0, a1, 12.0, Some(2.0)).expect("feasible");
            let (start, end) = (p.at(0.0), p.at(12.0));
            assert!((start.l1_m - a0).abs() < 1e-12 && (end.l1_m - a1).abs() < 1e-12);
            assert!(start.l1dot_mps.abs() < 1e-12 && end.l1dot_mps.abs() < 1e-12);
            // Position, speed and acceleration agree: integrate the
            // acceleration and the speed numerically.
            let n = 120_000;
            let dt = 12.0 / f64::from(n);
            let (mut x, mut v) = (a0, 0.0);
            for k in 0..n {
                let pt = p.at((f64::from(k) + 0.5) * dt);
                v += pt.l1ddot_mps2 * dt;
                x += pt.l1dot_mps * dt;
                // Within one step's worth of the ramp's acceleration (a cell
                // that holds a kink is off by up to a dt).
                assert!((v - p.at(f64::from(k + 1) * dt).l1dot_mps).abs() < 2.0 * dt + 1e-9);
            }
            assert!((x - a1).abs() < 1e-6, "integrated {x}");
            // The cruise is a little faster than the ideal D / tf.
            let ideal = (a1 - a0) / 12.0;
            assert!(p.speed_mps().abs() > ideal.abs() && p.speed_mps().signum() == ideal.signum());
            assert!((p.ramp_s() - p.speed_mps().abs() / 2.0).abs() < 1e-12);
        }
    }

    #[test]
    fn without_ramps_it_is_the_papers_linear_profile_and_an_infeasible_ramp_is_refused() {
        let p = ConstantSpeed::new(0.0, 1.0, 10.0, None).expect("ideal");
        assert_eq!(p.at(5.0).l1_m, 0.5);
        assert_eq!(p.at(0.0).l1dot_mps, 0.1);
        let e = ConstantSpeed::new(0.0, 1.0, 1.0, Some(2.0)).expect_err("needs 4 m/s^2");
        assert!((e.needed_mps2 - 4.0).abs() < 1e-12);
        assert!(e.to_string().contains("at least 4.0000 m/s^2"), "{e}");
    }
}
