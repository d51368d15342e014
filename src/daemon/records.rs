//! What flows between the run's tasks: a tracked frame on the run's time
//! axis (capture to estimator and logger) and what the logger writes. Its own
//! module, so the capture and the logger depend on it and not on each other.

use crate::link::events::Telemetry;
use crate::vision::source::FrameTruth;
use crate::vision::track::FrameTrack;

/// One tracked frame on the run's time axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CaptureRow {
    /// Tracking (its `t_s` is run time).
    pub track: FrameTrack,
    /// Raw th1, th2 [rad].
    pub raw: [Option<f64>; 2],
    /// What the frame showed, in truth (a simulated camera).
    pub truth: Option<FrameTruth>,
    /// Exposure in host seconds (for latency).
    pub exposure_host_s: f64,
}

/// What the logger writes.
#[derive(Debug, Clone, Copy)]
pub enum LogMsg {
    /// A telemetry sample with its run time [s], L1 [m] and table angle [rad].
    Telemetry(Telemetry, f64, f64, f64),
    /// A tracked frame.
    Frame(CaptureRow),
    /// A row of the executed motion (`motion.csv`).
    Motion(crate::csv_rows::run::MotionRow),
}
