//! What a running stream reports: the placed plan, its phases, MCU
//! telemetry, timed actions, clock fits and its own timing health.

use firmware_protocol::message::{Action, PerAxis};

use super::session::StreamReport;

/// What a stream reports while it runs.
#[derive(Debug, Clone)]
pub enum StreamEvent {
    /// The motion is planned; all clocks are known. Sent before anything moves.
    Planned(StreamReport),
    /// The experiment entered `phase` (the stream core's view of its state).
    Phase {
        /// The new phase.
        phase: super::session::Phase,
        /// Its scheduled start on the MCU clock [ticks], for a motion phase
        /// entered on the clock (not for a stop or the end).
        start_clock: Option<f64>,
    },
    /// A stop was requested at MCU clock `clock` [ticks]: the reel halts,
    /// the table ramps down behind its queued segments.
    Stopping {
        /// MCU clock [ticks].
        clock: u64,
    },
    /// The streamer's latest wake-up since the telemetry sample before, sent
    /// before each sample: the live view's streaming jitter.
    Jitter {
        /// Lateness [s].
        late_max_s: f64,
    },
    /// An MCU telemetry sample.
    Telemetry(Telemetry),
    /// A new clock fit.
    ClockFit(crate::clock::ClockFit),
    /// The MCU ran a timed action.
    ActionRan {
        /// What.
        action: Action,
        /// Its scheduled MCU clock (0: at once) [ticks].
        scheduled: u64,
        /// When it ran [ticks].
        clock: u64,
    },
    /// The table rate measured before release [rad/s].
    Steady {
        /// Rate [rad/s].
        measured_radps: f64,
    },
    /// A closed-loop re-plan took over the reel from its cut.
    Replaced {
        /// The cut [ticks].
        cut_clock: u64,
        /// The last step kept [ticks].
        last_step_clock: u64,
        /// The reel's position after it [steps].
        position: i32,
        /// Segments of the re-plan.
        segments: usize,
    },
    /// The MCU refused a re-plan as too late: the plan runs on.
    ReplaceRefused {
        /// The cut [ticks].
        cut_clock: u64,
    },
}

/// One telemetry message and when it arrived.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Telemetry {
    /// Arrival, host seconds since the link opened.
    pub host_s: f64,
    /// MCU clock of the sample [ticks].
    pub clock: u64,
    /// Positions [steps] per axis (reel, shaft, slider).
    pub position: PerAxis<i32>,
    /// Segments queued per axis.
    pub queue_depth: PerAxis<u16>,
    /// Fault flag bits.
    pub faults: u8,
    /// The clamp holds the subsatellite.
    pub clamp_hold: bool,
}

/// How a stream ended without an error.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StreamEnd {
    /// The whole plan ran.
    Completed,
    /// A stop was requested: reel halted, shaft ramped down.
    Stopped,
}

/// Streaming health.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct StreamStats {
    /// Lateness of each 2 ms streamer wake-up [s].
    pub lateness_s: Vec<f64>,
    /// Smallest lead of a segment over its first step [s] (time left when sent).
    pub min_lead_s: f64,
    /// Smallest motion queued in the MCU ahead of its clock while more was to come [s].
    pub min_ahead_s: f64,
    /// The least time a full MCU queue covers on this plan [s]: the longest host stall it bridges.
    pub queue_cover_s: f64,
    /// Segments sent.
    pub segments_sent: u64,
    /// The clamp release: scheduled and executed MCU clock.
    pub release: Option<Release>,
}

/// The clamp release as scheduled and as the MCU reported it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Release {
    /// Scheduled MCU clock [ticks].
    pub scheduled: u64,
    /// Executed MCU clock [ticks], once reported.
    pub clock: Option<u64>,
}

impl Release {
    /// Executed minus scheduled [s], once reported.
    pub fn error_s(&self, clock_hz: f64) -> Option<f64> {
        self.clock
            .map(|c| crate::clock::McuHz(clock_hz).secs(c as f64 - self.scheduled as f64))
    }
}
