//! The simulated rig's board: emulated pins around the one firmware core
//! (`firmware-core`), as `firmware/boards/<board>` are real ones. Steps move
//! the emulated motors (a stalled step moves nothing: the core, like a real
//! MCU without an encoder, still counts it); the clamp pin tells the physics
//! when the subsatellite is free; bytes go to the pty. Its timer is perfect:
//! every output changes exactly at the clock it is due.

use firmware_core::hal::{ClampServo, Indicator, Inputs, Outputs, Steppers, Transmit};
use firmware_core::Firmware;
use firmware_protocol::message::{Axis, ShutdownReason, AXES};

/// The fault generator of the simulator: xorshift64, uniform in [0, 1).
#[derive(Debug, Clone)]
pub struct Rng(pub u64);

impl Rng {
    /// The next uniform number in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// Advances the core to `now`, and again while it has work due at `now`
/// (buffered host frames, which it takes a few at a time), as a board's
/// alarm would wake it at once; bounded, in case a deadline never moves.
pub fn advance_due(fw: &mut Firmware, now: u64, board: &mut SimBoard) {
    fw.advance(now, board);
    for _ in 0..64 {
        if fw.next_wake().is_none_or(|w| w > now) {
            break;
        }
        fw.advance(now, board);
    }
}

/// General-purpose outputs the simulated board has.
pub const SIM_OUTPUTS: u8 = 2;

/// Emulated pins.
#[derive(Debug, Clone)]
pub struct SimBoard {
    /// Bytes for the host, not yet taken.
    pub out: Vec<u8>,
    /// Where each motor really is [steps] (stalls included; survives an MCU reboot).
    pub position: [i32; AXES],
    /// Executed steps since last taken, per axis: `(MCU clock, motor position after it)`.
    pub steps: [Vec<(u64, i32)>; AXES],
    /// Pin changes since last taken: `(pin, level, MCU clock)`.
    pub pins: Vec<(Pin, bool, u64)>,
    /// Shutdowns the core reported (the status LED), `(reason, clock)`.
    pub shutdowns: Vec<(ShutdownReason, u64)>,
    /// The clamp holds.
    pub clamp_hold: bool,
    /// The drivers are powered.
    pub drivers_on: bool,
    /// The e-stop button is pressed.
    pub estop: bool,
    /// Limit switches held closed, bit i = axis i (a fault, or a test).
    pub limit_switches: u8,
    /// Home switches at the low end of the axes: axis i's switch is closed
    /// while its true position is at or below this [steps].
    pub home_switch_at: [Option<i32>; AXES],
    /// Probability that a reel step is lost (the motor stalls).
    pub stall_rate: f64,
    /// Reel steps lost to stalls.
    pub stalled: u64,
    rng: Rng,
}

/// An emulated output pin.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pin {
    /// Stepper driver enable.
    Drivers,
    /// Clamp servo: `true` = hold.
    Clamp,
    /// General-purpose output.
    Output(u8),
}

impl Default for SimBoard {
    fn default() -> Self {
        Self {
            out: Vec::new(),
            position: [0; AXES],
            steps: Default::default(),
            pins: Vec::new(),
            shutdowns: Vec::new(),
            clamp_hold: true,
            drivers_on: false,
            estop: false,
            limit_switches: 0,
            home_switch_at: [None; AXES],
            stall_rate: 0.0,
            stalled: 0,
            rng: Rng(0x9E37_79B9_7F4A_7C15),
        }
    }
}

impl SimBoard {
    /// Stalls drawn from `seed` (the simulator's fault seed), so one seed gives one set of faults.
    pub fn seed_stalls(&mut self, seed: u64) {
        self.rng = Rng(seed.max(1) ^ 0x9E37_79B9_7F4A_7C15);
    }

    /// Takes the bytes for the host.
    pub fn take_output(&mut self) -> Vec<u8> {
        std::mem::take(&mut self.out)
    }

    /// What the motors and the clamp did since last taken, for the physics:
    /// the executed steps per axis, and the clock of the first clamp release.
    pub fn take_motion(&mut self) -> ([Vec<(u64, i32)>; AXES], Option<u64>) {
        let steps = std::mem::take(&mut self.steps);
        let release = self
            .pins
            .drain(..)
            .find(|&(pin, hold, _)| pin == Pin::Clamp && !hold)
            .map(|p| p.2);
        (steps, release)
    }
}

impl Steppers for SimBoard {
    fn step(&mut self, axis: Axis, forward: bool, due: u64) {
        let i = axis as usize;
        if i == 0 && self.stall_rate > 0.0 && self.rng.uniform() < self.stall_rate {
            self.stalled += 1;
        } else {
            self.position[i] += if forward { 1 } else { -1 };
        }
        self.steps[i].push((due, self.position[i]));
    }

    fn set_drivers(&mut self, on: bool, due: u64) -> u64 {
        self.drivers_on = on;
        self.pins.push((Pin::Drivers, on, due));
        due
    }
}

impl ClampServo for SimBoard {
    fn set_clamp(&mut self, hold: bool, due: u64) -> u64 {
        self.clamp_hold = hold;
        self.pins.push((Pin::Clamp, hold, due));
        due
    }
}

impl Outputs for SimBoard {
    fn output_count(&self) -> u8 {
        SIM_OUTPUTS
    }

    fn set_output(&mut self, index: u8, high: bool, due: u64) -> u64 {
        self.pins.push((Pin::Output(index), high, due));
        due
    }
}

impl Inputs for SimBoard {
    fn estop_active(&mut self) -> bool {
        self.estop
    }

    fn limit_switches(&mut self) -> u8 {
        (0..AXES)
            .filter(|&i| self.home_switch_at[i].is_some_and(|at| self.position[i] <= at))
            .fold(self.limit_switches, |m, i| m | 1 << i)
    }
}

impl Transmit for SimBoard {
    fn transmit(&mut self, bytes: &[u8]) {
        self.out.extend_from_slice(bytes);
    }
}

impl Indicator for SimBoard {
    fn shutdown(&mut self, reason: ShutdownReason, clock: u64) {
        self.shutdowns.push((reason, clock));
    }
}
