//! Messages, serialised with postcard (varint integers, enum variants by
//! index in declaration order: the order is part of the wire format).
//!
//! Times are MCU clock ticks (`clock_hz` from the handshake); positions are
//! steps; an axis index is 0 = reel (L1), 1 = main shaft (table), 2 = slider (R).

use serde::{Deserialize, Serialize};

use crate::MAX_PAYLOAD;

/// Number of axes the protocol knows.
pub const AXES: usize = 3;

/// One motion axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Axis {
    /// The reel stepper: tether-1 length L1.
    Reel,
    /// The main shaft: table rotation.
    MainShaft,
    /// The optional slider: orbital radius R.
    Slider,
}

/// Step direction.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Direction {
    /// Step count increases.
    Forward,
    /// Step count decreases.
    Backward,
}

/// What one axis can do, reported in the handshake.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AxisCaps {
    /// The axis is fitted.
    pub present: bool,
    /// Steps per unit (per metre for the reel and slider, per revolution for the shaft).
    pub steps_per_unit: f32,
    /// Largest step rate [steps/s].
    pub max_step_rate_hz: u32,
    /// Segments the axis queue holds.
    pub queue_capacity: u16,
    /// Lowest allowed position [steps].
    pub min_position: i32,
    /// Highest allowed position [steps].
    pub max_position: i32,
}

/// Host to MCU.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum HostMessage {
    /// Start of a session: the MCU answers [`McuMessage::Identify`].
    Identify {
        /// The host's [`crate::PROTOCOL_VERSION`].
        protocol_version: u16,
    },
    /// Ask for the MCU clock: answered by [`McuMessage::Clock`].
    GetClock,
    /// Keeps the session alive; any frame from the host does, this one carries nothing else.
    Heartbeat,
    /// Sets the time of the axis's last step (the base for the next segment).
    ResetStepClock {
        /// Axis.
        axis: Axis,
        /// MCU clock [ticks].
        clock: u64,
    },
    /// Queue `count` steps: step i (1-based) comes `interval + (i - 1) add` ticks
    /// after step i - 1 (the first after the axis's step clock), as Klipper's `queue_step`.
    QueueStep {
        /// Axis.
        axis: Axis,
        /// Direction of all steps of the segment.
        dir: Direction,
        /// Ticks before the first step.
        interval: u32,
        /// Steps in the segment (> 0).
        count: u16,
        /// Change of the interval from one step to the next [ticks].
        add: i32,
        /// More segments follow: running out of segments after this one is an underrun.
        more: bool,
    },
    /// Power the stepper drivers on or off (all axes).
    EnableDrivers {
        /// On.
        on: bool,
    },
    /// The subsatellite clamp servo.
    Clamp {
        /// `true` holds the subsatellite, `false` releases it.
        hold: bool,
    },
    /// Stop everything now and shut down with [`ShutdownReason::EmergencyStop`].
    EmergencyStop,
    /// Leave the shutdown state (queues empty, drivers off, positions kept).
    ClearShutdown,
    /// Send [`McuMessage::Telemetry`] every `period_ticks` (0 stops it).
    ConfigureTelemetry {
        /// Period [ticks].
        period_ticks: u32,
    },
    /// Controlled stop of one axis: cancel its queued and running segments
    /// after the last executed step; drivers, position and the other axes are
    /// untouched, no shutdown. (The reel stops at once on Ctrl-C; the main
    /// shaft instead gets a ramp-down queued behind its segments.)
    Halt {
        /// Axis.
        axis: Axis,
    },
}

/// MCU to host.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum McuMessage {
    /// Answer to [`HostMessage::Identify`].
    Identify {
        /// The firmware's [`crate::PROTOCOL_VERSION`].
        protocol_version: u16,
        /// Firmware build.
        firmware_version: u16,
        /// MCU clock rate [Hz].
        clock_hz: u32,
        /// Data frames the MCU can buffer: the host's send window.
        receive_window: u8,
        /// Host silence that stops all motion [ms].
        heartbeat_timeout_ms: u16,
        /// Per-axis capabilities, indexed as [`Axis`].
        axes: [AxisCaps; AXES],
    },
    /// The MCU clock when the frame was built [ticks].
    Clock {
        /// Ticks.
        clock: u64,
    },
    /// Periodic state.
    Telemetry {
        /// MCU clock of the sample [ticks].
        clock: u64,
        /// Executed position per axis [steps].
        position: [i32; AXES],
        /// Segments queued per axis.
        queue_depth: [u16; AXES],
        /// [`FaultFlags`] bits.
        faults: u8,
        /// Limit switches, bit i = axis i.
        limit_switches: u8,
        /// Clamp holds the subsatellite.
        clamp_hold: bool,
    },
    /// The MCU stopped all motion, disabled the drivers and refuses motion until `ClearShutdown`.
    Shutdown {
        /// Why.
        reason: ShutdownReason,
        /// MCU clock when it happened [ticks].
        clock: u64,
    },
    /// A message was refused without shutting down (e.g. motion while shut down).
    Refused {
        /// Why.
        reason: ShutdownReason,
    },
}

/// Why the MCU shut down or refused a message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum ShutdownReason {
    /// No host frame within the heartbeat timeout.
    HeartbeatTimeout,
    /// A segment's first step was already in the past when it became due.
    SegmentInPast,
    /// An axis ran out of segments while moving.
    QueueUnderrun,
    /// A segment would exceed the axis's position or rate limits.
    LimitViolation,
    /// The host asked for it.
    EmergencyStop,
    /// A limit switch closed.
    LimitSwitch,
    /// An axis queue was full.
    QueueOverflow,
    /// The MCU restarted (sent once after boot).
    Reset,
    /// The host's protocol version is not supported.
    VersionMismatch,
    /// Motion requested while shut down.
    ShutDown,
}

/// Bits of [`McuMessage::Telemetry::faults`].
#[derive(Debug)]
pub struct FaultFlags;

impl FaultFlags {
    /// The MCU is shut down.
    pub const SHUTDOWN: u8 = 1 << 0;
    /// Drivers are enabled.
    pub const DRIVERS_ON: u8 = 1 << 1;
    /// A driver reports a fault (stall, over-temperature).
    pub const DRIVER_FAULT: u8 = 1 << 2;
}

/// A message that does not fit or does not parse.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MessageError {
    /// Larger than [`MAX_PAYLOAD`] (cannot happen for the messages above).
    TooLong,
    /// Not a valid message of the expected direction.
    Malformed,
}

/// Serialises `msg` into a payload.
pub fn encode<T: Serialize>(msg: &T) -> Result<heapless::Vec<u8, MAX_PAYLOAD>, MessageError> {
    let mut buf = [0u8; MAX_PAYLOAD];
    let used = postcard::to_slice(msg, &mut buf).map_err(|_| MessageError::TooLong)?;
    heapless::Vec::from_slice(used).map_err(|_| MessageError::TooLong)
}

/// Parses a payload; trailing bytes are an error.
pub fn decode<'a, T: Deserialize<'a>>(payload: &'a [u8]) -> Result<T, MessageError> {
    let (msg, rest) = postcard::take_from_bytes(payload).map_err(|_| MessageError::Malformed)?;
    if rest.is_empty() {
        Ok(msg)
    } else {
        Err(MessageError::Malformed)
    }
}
