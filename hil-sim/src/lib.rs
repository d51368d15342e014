//! The software rig: the one firmware core (`firmware-core`, the code a
//! board runs) on emulated pins ([`board`]), behind a pseudo-terminal with
//! fault injection and a wall-clock or virtual MCU clock ([`runtime`]); the
//! rig dynamics of `tetherlab::dynamics` driven by the executed reel steps,
//! which give the true th1, th2 ([`physics`]); a synthetic camera that
//! renders the markers through a calibration ([`camera`]); and that camera as
//! a live device streaming JPEG frames on a Unix socket ([`stream`]).
//! [`inprocess`] runs the core on a manual clock for the conformance suite;
//! [`external`] feeds the physics from an external MCU's pin events (QEMU).

pub mod board;
pub mod camera;
pub mod external;
pub mod inprocess;
pub mod inprocess_link;
mod mcu_loop;
pub mod physics;
pub mod runtime;
pub mod stream;
