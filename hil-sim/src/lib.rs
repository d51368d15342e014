//! The software rig: an emulation of the motion firmware that implements
//! `firmware-protocol/README.md` step-exactly on its own MCU clock, with its
//! fail-safes ([`firmware`]); a pseudo-terminal transport with fault
//! injection ([`runtime`]); and the rig dynamics of `tetherlab::dynamics`
//! driven by the executed reel steps, which give the true th1, th2 ([`physics`]);
//! a synthetic camera that renders the markers through a calibration ([`camera`]);
//! and that camera as a live device streaming JPEG frames on a Unix socket ([`stream`]).

pub mod axis;
pub mod camera;
pub mod firmware;
pub mod physics;
pub mod runtime;
pub mod stream;
