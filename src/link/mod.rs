//! The host side of the rig link: turning motion into step segments, keeping
//! the host and MCU clocks in step, and (over a serial device) the protocol
//! of `firmware-protocol/README.md`.

pub mod clock;
pub mod steps;
