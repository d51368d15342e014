//! Wire protocol between the tetherlab host and the rig's motion firmware.
//!
//! `#![no_std]` and allocation-free, so real firmware can link it. The
//! framing, messages and fail-safes are not written yet; nothing in this
//! crate is usable for motion until they are.
#![no_std]
