//! Marker tracking from the rig's camera: calibration files, OpenCV marker
//! detection, two-marker tracking with identities and honest gaps, frame
//! sources, and offline replay into angle time series.

pub mod avi;
pub mod bands;
pub mod board;
pub mod calibrate;
pub mod calibration;
pub mod detect;
pub mod fixed;
pub mod jpeg;
pub mod live;
mod motion;
pub mod paced;
pub mod pipeline;
pub mod pixels;
pub mod pose;
pub mod replay;
pub mod restart;
mod search;
pub mod socket;
pub mod source;
pub mod track;

pub use calibration::{angles, Calibration, CalibrationError, Mounting};
