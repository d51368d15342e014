//! The software rig: an emulation of the motion firmware that implements
//! `firmware-protocol/README.md` step-exactly on its own MCU clock, with its
//! fail-safes. The pseudo-terminal transport, the coupling to the rig
//! dynamics of `tetherlab::dynamics` and fault injection are not written yet.

pub mod axis;
pub mod firmware;
pub mod runtime;
