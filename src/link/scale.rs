//! Motor steps ↔ physical units, the one place they convert. Each axis's
//! scale is built once: its steps per unit from the MCU's `Identify` (steps
//! per metre for the reel and the slider, per revolution for the main shaft),
//! its origin from the placement (for the reel: L1 at position 0, the home
//! switch's or the profile's start where the climber was placed by hand).

use std::f64::consts::TAU;

use firmware_protocol::message::{Axis, AxisCaps, PerAxis};

/// One axis: `value = origin + steps / steps_per_unit` (metres, or radians for the shaft).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisScale {
    /// Steps per metre, or per radian.
    steps_per_unit: f64,
    /// The value at position 0 [m or rad].
    origin: f64,
}

impl AxisScale {
    /// A linear axis of `steps_per_m`, at `origin_m` at position 0.
    pub fn linear(steps_per_m: f64, origin_m: f64) -> Self {
        Self {
            steps_per_unit: steps_per_m,
            origin: origin_m,
        }
    }

    /// An axis as a record states it: `steps_per_unit` (per metre or per
    /// radian) and the value at position 0 (`motion.csv`'s `scale` rows).
    pub fn recorded(steps_per_unit: f64, value_at_zero: f64) -> Self {
        Self {
            steps_per_unit,
            origin: value_at_zero,
        }
    }

    /// A rotary axis of `steps_per_rev`, at angle 0 at position 0.
    pub fn rotary(steps_per_rev: f64) -> Self {
        Self {
            steps_per_unit: steps_per_rev / TAU,
            origin: 0.0,
        }
    }

    /// The axis as its MCU reports it (`caps.steps_per_unit`: per metre or per
    /// revolution), at `origin` at position 0.
    pub fn of(axis: Axis, caps: &AxisCaps, origin: f64) -> Self {
        let spu = f64::from(caps.steps_per_unit);
        match axis {
            Axis::MainShaft => Self {
                origin,
                ..Self::rotary(spu)
            },
            Axis::Reel | Axis::Slider => Self::linear(spu, origin),
        }
    }

    /// Steps per metre, or per radian.
    pub fn steps_per_unit(&self) -> f64 {
        self.steps_per_unit
    }

    /// The value at position `steps` [m or rad].
    pub fn value(&self, steps: f64) -> f64 {
        self.origin + steps / self.steps_per_unit
    }

    /// The position of `value` [steps, fractional].
    pub fn steps(&self, value: f64) -> f64 {
        (value - self.origin) * self.steps_per_unit
    }

    /// A distance, speed or acceleration in steps (no origin): [m/s] to [steps/s].
    pub fn steps_of(&self, amount: f64) -> f64 {
        amount * self.steps_per_unit
    }

    /// A step count, speed or acceleration in units (no origin): [steps/s] to [m/s].
    pub fn units_of(&self, steps: f64) -> f64 {
        steps / self.steps_per_unit
    }
}

/// The rig's three axes as the handshake (and, for the reel, the placement) gives them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RigScale {
    /// The reel: L1 [m].
    pub reel: AxisScale,
    /// The main shaft: table angle [rad].
    pub shaft: AxisScale,
    /// The slider: R [m] from its position 0.
    pub slider: AxisScale,
}

impl RigScale {
    /// From the MCU's axes; the reel at `reel_origin_l1_m` at position 0.
    pub fn new(axes: &PerAxis<AxisCaps>, reel_origin_l1_m: f64) -> Self {
        Self {
            reel: AxisScale::of(Axis::Reel, &axes[Axis::Reel], reel_origin_l1_m),
            shaft: AxisScale::of(Axis::MainShaft, &axes[Axis::MainShaft], 0.0),
            slider: AxisScale::of(Axis::Slider, &axes[Axis::Slider], 0.0),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_scale_converts_both_ways_and_a_revolution_is_tau() {
        let reel = AxisScale::linear(40_000.0, 0.04);
        assert!((reel.value(4_000.0) - 0.14).abs() < 1e-12);
        assert!((reel.steps(0.14) - 4_000.0).abs() < 1e-9);
        assert!((reel.steps_of(0.5) - 20_000.0).abs() < 1e-9);
        let shaft = AxisScale::rotary(32_000.0);
        assert!((shaft.value(32_000.0) - TAU).abs() < 1e-12);
        assert!((shaft.steps(std::f64::consts::PI) - 16_000.0).abs() < 1e-9);
    }
}
