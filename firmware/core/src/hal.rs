//! The hardware boundary: what a board gives the core. Each trait is small
//! and has one job, embedded-hal style; a board implements them on its pins,
//! timers and UART, the simulator on emulated pins that feed its physics.
//!
//! Times are MCU clock ticks. The core never reads a clock itself: every call
//! passes `now` in, and outputs are told the clock they are *due* at; an
//! output returns the clock at which it actually changed (a board reads its
//! timer, an emulated pin returns `due`), which the core reports to the host.

use firmware_protocol::message::{Axis, ShutdownReason};

/// Step/direction/enable outputs of the stepper drivers.
pub trait Steppers {
    /// One step pulse on `axis`, `forward` = position increases; due at `due`.
    fn step(&mut self, axis: Axis, forward: bool, due: u64);
    /// Drivers of all axes on or off; returns the clock of the change.
    fn set_drivers(&mut self, on: bool, due: u64) -> u64;
}

/// The subsatellite clamp (an RC servo on the rig).
pub trait ClampServo {
    /// Hold (`true`) or release; returns the clock of the change.
    fn set_clamp(&mut self, hold: bool, due: u64) -> u64;
}

/// General-purpose outputs (camera trigger, strobe).
pub trait Outputs {
    /// Outputs fitted; `Identify` reports it.
    fn output_count(&self) -> u8;
    /// Sets output `index` (< `output_count`); returns the clock of the change.
    fn set_output(&mut self, index: u8, high: bool, due: u64) -> u64;
}

/// Safety inputs, read on every [`crate::Firmware::advance`].
pub trait Inputs {
    /// The hardware e-stop is pressed (active).
    fn estop_active(&mut self) -> bool;
    /// Closed limit switches, bit i = axis i.
    fn limit_switches(&mut self) -> u8;
}

/// The byte stream to the host (UART, USB CDC-ACM, a pty).
pub trait Transmit {
    /// Queues `bytes` for sending; a board must not drop them.
    fn transmit(&mut self, bytes: &[u8]);
}

/// A status indicator (the board's LED); both methods may do nothing.
pub trait Indicator {
    /// The MCU shut down.
    fn shutdown(&mut self, _reason: ShutdownReason, _clock: u64) {}
    /// The shutdown was cleared.
    fn cleared(&mut self) {}
}

/// A monotonic MCU clock [ticks at `clock_hz`].
pub trait Monotonic {
    /// The clock now.
    fn now(&self) -> u64;
}

/// One hardware alarm: the core's next deadline (Klipper's single timer
/// serving every axis's next step).
pub trait Alarm {
    /// Wake the main loop at `at`; `None`: only on input.
    fn set_alarm(&mut self, at: Option<u64>);
}

/// Everything the core drives.
pub trait Board: Steppers + ClampServo + Outputs + Inputs + Transmit + Indicator {}

impl<T: Steppers + ClampServo + Outputs + Inputs + Transmit + Indicator> Board for T {}
