//! The rig's motion firmware, written once for every board: the protocol
//! session of `firmware-protocol/README.md` (link reset, dispatch,
//! refusals), per-axis step queues and the step-time generator, the
//! timed-action queue, the watchdog and every fail-safe of the spec's
//! section 6, and telemetry on a fixed grid of the MCU clock.
//!
//! `#![no_std]`, no allocator, no `unsafe`, no global state. The hardware is
//! behind the small traits of [`hal`], and time is always passed in:
//!
//! ```text
//! on bytes from the host:  fw.receive(bytes, clock.now(), &mut board);
//! on the alarm, and after: fw.advance(clock.now(), &mut board);
//!                          alarm.set_alarm(fw.next_wake());
//! ```
//!
//! ([`service`] is that second line.) The simulated rig (`hil-sim`) runs it
//! on emulated pins, the boards in `firmware/boards/` on real ones; its
//! tests run on the host with a manual clock.
#![no_std]

mod actions;
mod axis;
pub mod config;
mod dispatch;
mod firmware;
pub mod hal;

pub use config::FirmwareConfig;
pub use firmware::{Firmware, Stats};

/// Advances `fw` to `clock.now()` and arms `alarm` for its next deadline.
pub fn service<B: hal::Board>(
    fw: &mut Firmware,
    board: &mut B,
    clock: &impl hal::Monotonic,
    alarm: &mut impl hal::Alarm,
) {
    fw.advance(clock.now(), board);
    alarm.set_alarm(fw.next_wake());
}
