//! Motion-JPEG AVI, the rig's recording format, both ways: the daemon writes
//! the camera's JPEG frames as they are ([`AviWriter`]), and replay reads them
//! back as JPEG bytes ([`MjpegAvi`]) for the same decoder as the live path
//! ([`super::jpeg`]), so a replay sees exactly the images the live tracker saw.

mod read;
mod write;

#[cfg(test)]
mod tests;

pub use read::{AviError, MjpegAvi};
pub use write::AviWriter;
