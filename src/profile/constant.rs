//! The paper's constant-speed transit: L1 linear in time.

use super::{Profile, ProfilePoint};

/// L1 moves at constant speed from `l1_start_m` to `l1_end_m` in `duration_s`.
/// Its velocity steps at t = 0 and t = tf are events for the integrator.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ConstantSpeed {
    /// L1 at t = 0 [m].
    pub l1_start_m: f64,
    /// L1 at t = tf [m].
    pub l1_end_m: f64,
    /// tf [s].
    pub duration_s: f64,
}

impl ConstantSpeed {
    /// Speed during the transit [m/s].
    pub fn speed_mps(&self) -> f64 {
        (self.l1_end_m - self.l1_start_m) / self.duration_s
    }
}

impl Profile for ConstantSpeed {
    fn duration_s(&self) -> f64 {
        self.duration_s
    }

    fn at(&self, t_s: f64) -> ProfilePoint {
        let v = self.speed_mps();
        ProfilePoint {
            l1_m: self.l1_start_m + v * t_s,
            l1dot_mps: v,
            l1ddot_mps2: 0.0,
        }
    }
}
