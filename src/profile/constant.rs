//! The constant-speed transit: the paper's ideal one, whose speed steps at
//! 0 and tf, and one a real reel can run, which ramps its speed up and down
//! smoothly within its acceleration limit.

use std::f64::consts::PI;

use super::{Profile, ProfilePoint};

/// L1 moves from `l1_start_m` to `l1_end_m` in `duration_s` at one speed.
///
/// - `ramp_mps2: None` is the paper's profile: L1 linear in time; its
///   velocity steps at t = 0 and t = tf are events for the integrator (the
///   impulse rule). The orbit model uses it.
/// - `ramp_mps2: Some(a)` is what a reel can run: the speed rises from rest
///   to the cruise speed with a raised-cosine acceleration of peak `a`
///   (`a (1 - cos(2 pi t / tau)) / 2` over the ramp's `tau`), cruises, and
///   falls back to rest at tf the same way, covering the same distance in the
///   same tf. The acceleration is continuous, so the profile's CSV samples
///   describe it exactly enough to be checked and streamed, and the tension
///   changes smoothly. [`crate::check::reel_constant_speed`] picks `a`.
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

/// Ramps that cannot cover its distance in its time.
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
    /// The least that works, 8 D / tf^2 [m/s^2].
    pub needed_mps2: f64,
}

impl ConstantSpeed {
    /// A transit; with `ramp_mps2`, checked to be feasible at that acceleration.
    pub fn new(l1_start_m: f64, l1_end_m: f64, duration_s: f64, ramp_mps2: Option<f64>) -> Result<Self, RampError> {
        let distance_m = (l1_end_m - l1_start_m).abs();
        if let Some(a) = ramp_mps2 {
            let needed_mps2 = 8.0 * distance_m / (duration_s * duration_s);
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

    /// Speed while cruising [m/s] (signed: L1's direction). A ramp of peak
    /// `a` to speed `v` takes `tau = 2 v / a` and covers `v tau / 2`, so `v` is
    /// the smaller root of `2 v^2 / a - v tf + D = 0`.
    pub fn speed_mps(&self) -> f64 {
        let d = self.l1_end_m - self.l1_start_m;
        let tf = self.duration_s;
        match self.ramp_mps2 {
            None => d / tf,
            Some(a) => {
                let disc = (tf * tf - 8.0 * d.abs() / a).max(0.0);
                d.signum() * (tf - disc.sqrt()) * a / 4.0
            }
        }
    }

    /// Duration of each ramp [s] (0 for ideal steps).
    pub fn ramp_s(&self) -> f64 {
        self.ramp_mps2.map_or(0.0, |a| 2.0 * self.speed_mps().abs() / a)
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
        let w = 2.0 * PI / tau;
        // Distance, speed and acceleration `u` into a ramp from rest.
        let ramp = |u: f64| {
            (
                a / 2.0 * (u * u / 2.0 + ((w * u).cos() - 1.0) / (w * w)),
                a / 2.0 * (u - (w * u).sin() / w),
                a / 2.0 * (1.0 - (w * u).cos()),
            )
        };
        let t = t_s.clamp(0.0, tf);
        let (dist, speed, accel) = if t < tau {
            ramp(t)
        } else if t <= tf - tau {
            (v.abs() * (t - tau / 2.0), v.abs(), 0.0)
        } else {
            let (x, v, acc) = ramp(tf - t);
            ((self.l1_end_m - self.l1_start_m).abs() - x, v, -acc)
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
    fn the_reels_ramps_cover_the_distance_in_the_time_and_start_and_end_at_rest() {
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
                assert!((v - p.at(f64::from(k + 1) * dt).l1dot_mps).abs() < 1e-4);
                assert!(pt.l1ddot_mps2.abs() <= 2.0 + 1e-12, "peak acceleration");
            }
            assert!((x - a1).abs() < 1e-6, "integrated {x}");
            // The cruise is a little faster than the ideal D / tf.
            let ideal = (a1 - a0) / 12.0;
            assert!(p.speed_mps().abs() > ideal.abs() && p.speed_mps().signum() == ideal.signum());
            assert!((p.ramp_s() - p.speed_mps().abs()).abs() < 1e-12, "tau = 2 v / a");
            // Continuous acceleration: no jump across the ramps' ends.
            for t in [p.ramp_s(), 12.0 - p.ramp_s()] {
                let (before, after) = (p.at(t - 1e-9).l1ddot_mps2, p.at(t + 1e-9).l1ddot_mps2);
                assert!((before - after).abs() < 1e-6, "at {t}: {before} vs {after}");
            }
        }
    }

    #[test]
    fn without_ramps_it_is_the_papers_linear_profile_and_an_infeasible_ramp_is_refused() {
        let p = ConstantSpeed::new(0.0, 1.0, 10.0, None).expect("ideal");
        assert_eq!(p.at(5.0).l1_m, 0.5);
        assert_eq!(p.at(0.0).l1dot_mps, 0.1);
        let e = ConstantSpeed::new(0.0, 1.0, 1.0, Some(2.0)).expect_err("needs 8 m/s^2");
        assert!((e.needed_mps2 - 8.0).abs() < 1e-12);
        assert!(e.to_string().contains("at least 8.0000 m/s^2"), "{e}");
    }
}
