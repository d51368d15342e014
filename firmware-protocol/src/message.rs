//! Messages, serialised with postcard (varint integers, enum variants by
//! index in declaration order: the order is part of the wire format).
//!
//! Times are MCU clock ticks (`clock_hz` from the handshake); positions are
//! steps; an axis index is 0 = reel (L1), 1 = main shaft (table), 2 = slider (R).

use serde::{Deserialize, Serialize};

use crate::MAX_PAYLOAD;

/// Number of axes the protocol knows.
pub const AXES: usize = 3;

/// One value per axis, indexed by [`Axis`]. On the wire it is the three
/// values in axis order (reel, main shaft, slider), as an array would be.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Hash, Serialize, Deserialize)]
#[serde(transparent)]
pub struct PerAxis<T>(pub [T; AXES]);

impl<T> PerAxis<T> {
    /// The values in axis order.
    pub fn iter(&self) -> core::slice::Iter<'_, T> {
        self.0.iter()
    }

    /// Each value mapped by `f`.
    pub fn map<U>(self, f: impl FnMut(T) -> U) -> PerAxis<U> {
        PerAxis(self.0.map(f))
    }

    /// `f` of each axis.
    pub fn from_fn(mut f: impl FnMut(Axis) -> T) -> Self {
        Self(core::array::from_fn(|i| f(Axis::ALL[i])))
    }
}

impl<T> core::ops::Index<Axis> for PerAxis<T> {
    type Output = T;
    fn index(&self, axis: Axis) -> &T {
        &self.0[axis.index()]
    }
}

impl<T> core::ops::IndexMut<Axis> for PerAxis<T> {
    fn index_mut(&mut self, axis: Axis) -> &mut T {
        &mut self.0[axis.index()]
    }
}

impl<T> IntoIterator for PerAxis<T> {
    type Item = T;
    type IntoIter = core::array::IntoIter<T, AXES>;
    fn into_iter(self) -> Self::IntoIter {
        self.0.into_iter()
    }
}

impl<'a, T> IntoIterator for &'a PerAxis<T> {
    type Item = &'a T;
    type IntoIter = core::slice::Iter<'a, T>;
    fn into_iter(self) -> Self::IntoIter {
        self.0.iter()
    }
}

impl<T> From<[T; AXES]> for PerAxis<T> {
    fn from(a: [T; AXES]) -> Self {
        Self(a)
    }
}

impl Axis {
    /// Every axis, in wire order.
    pub const ALL: [Axis; AXES] = [Axis::Reel, Axis::MainShaft, Axis::Slider];

    /// The axis's index on the wire (0 reel, 1 main shaft, 2 slider).
    pub const fn index(self) -> usize {
        self as usize
    }

    /// The axis's bit in a per-axis mask (`limit_switches`, present axes):
    /// bit [`Axis::index`].
    pub const fn bit(self) -> u8 {
        1 << self as u8
    }
}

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

/// Host to MCU. The variant order is the wire index (section 4.1 of the spec).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum HostMessage {
    /// Start of a session: the MCU answers [`McuMessage::Identify`], or
    /// [`McuMessage::Refused`] with [`RefuseReason::VersionMismatch`].
    Identify {
        /// The host's [`crate::PROTOCOL_VERSION`].
        protocol_version: u16,
    },
    /// Ask for the MCU clock: answered by [`McuMessage::Clock`].
    GetClock,
    /// Keeps the session alive; any frame from the host does, this one carries nothing else.
    Heartbeat,
    /// Sets the time of the axis's last step (the base for the next segment);
    /// only while the axis is idle.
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
    /// Run `action` at MCU clock `clock` (0: at once); reported by [`McuMessage::ActionRan`].
    Schedule {
        /// MCU clock [ticks]; 0 means now.
        clock: u64,
        /// What to do.
        action: Action,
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
    /// Drop every waiting timed action equal to `action` (none waiting: no effect).
    /// A controlled stop before the release cancels the scheduled clamp release this way.
    CancelAction {
        /// The action to cancel.
        action: Action,
    },
    /// Homes an idle axis against its limit switch (section 6.3 of the spec):
    /// steps toward `dir` every `interval` ticks until the switch closes,
    /// then back until it opens again, and sets the position there to 0.
    /// Answered by [`McuMessage::Homed`]; the axis's own switch does not shut
    /// the MCU down meanwhile. At most `max_steps` steps in all.
    Home {
        /// Axis.
        axis: Axis,
        /// Toward the switch.
        dir: Direction,
        /// Ticks between steps.
        interval: u32,
        /// Largest number of steps, both ways together.
        max_steps: u32,
    },
    /// Drops every queued or running step of `axis` due after `clock`
    /// (section 6.2 of the spec): the `QueueStep`s that follow continue from
    /// the last step kept. Answered by [`McuMessage::Replaced`];
    /// [`RefuseReason::TooLate`] if `clock` is less than 1 ms ahead.
    ReplaceAfter {
        /// Axis.
        axis: Axis,
        /// MCU clock [ticks]: steps at or before it stay.
        clock: u64,
    },
}

impl HostMessage {
    /// The name of wire index `index` (for messages about a [`McuMessage::Refused`]).
    pub fn name_of(index: u8) -> &'static str {
        const NAMES: [&str; 13] = [
            "Identify",
            "GetClock",
            "Heartbeat",
            "ResetStepClock",
            "QueueStep",
            "Schedule",
            "EmergencyStop",
            "ClearShutdown",
            "ConfigureTelemetry",
            "Halt",
            "CancelAction",
            "Home",
            "ReplaceAfter",
        ];
        NAMES.get(usize::from(index)).copied().unwrap_or("an unparsed message")
    }

    /// The wire index of the variant (the `command` of a [`McuMessage::Refused`]).
    pub fn index(&self) -> u8 {
        match self {
            Self::Identify { .. } => 0,
            Self::GetClock => 1,
            Self::Heartbeat => 2,
            Self::ResetStepClock { .. } => 3,
            Self::QueueStep { .. } => 4,
            Self::Schedule { .. } => 5,
            Self::EmergencyStop => 6,
            Self::ClearShutdown => 7,
            Self::ConfigureTelemetry { .. } => 8,
            Self::Halt { .. } => 9,
            Self::CancelAction { .. } => 10,
            Self::Home { .. } => 11,
            Self::ReplaceAfter { .. } => 12,
        }
    }
}

/// An output change the MCU makes at a scheduled clock.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Action {
    /// Power the stepper drivers of all axes on or off.
    EnableDrivers {
        /// On.
        on: bool,
    },
    /// The subsatellite clamp servo.
    Clamp {
        /// `true` holds the subsatellite, `false` releases it.
        hold: bool,
    },
    /// A general-purpose output (camera trigger, strobe), `index < outputs` of `Identify`.
    Output {
        /// Output number.
        index: u8,
        /// Level.
        high: bool,
    },
}

/// `command` of a [`McuMessage::Refused`] whose payload did not parse.
pub const UNPARSED_COMMAND: u8 = 0xFF;

/// MCU to host. The variant order is the wire index (section 4.2 of the spec).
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
        /// Data frames the MCU buffers: the host's send window.
        receive_window: u8,
        /// Host silence that stops all motion [ms].
        heartbeat_timeout_ms: u16,
        /// Why the MCU is shut down, if it is (`Reset` after boot).
        shutdown: Option<ShutdownReason>,
        /// General-purpose outputs fitted.
        outputs: u8,
        /// Per-axis capabilities, indexed as [`Axis`].
        axes: PerAxis<AxisCaps>,
    },
    /// The MCU clock when the frame was built [ticks].
    Clock {
        /// Ticks.
        clock: u64,
    },
    /// Periodic state, sampled exactly on the grid `first + k period`.
    Telemetry {
        /// MCU clock of the sample [ticks].
        clock: u64,
        /// Executed position per axis [steps].
        position: PerAxis<i32>,
        /// Segments queued per axis, the executing one included.
        queue_depth: PerAxis<u16>,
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
    /// One host message was ignored, without a shutdown.
    Refused {
        /// `seq` of the host frame that carried it.
        seq: u8,
        /// Its wire index ([`HostMessage::index`]), [`UNPARSED_COMMAND`] if it did not parse.
        command: u8,
        /// Why.
        reason: RefuseReason,
    },
    /// A scheduled [`Action`] was executed.
    ActionRan {
        /// The action.
        action: Action,
        /// The clock it was scheduled for (0: at once) [ticks].
        scheduled: u64,
        /// The clock at which the output changed [ticks].
        clock: u64,
    },
    /// A [`HostMessage::Home`] ended.
    Homed {
        /// Axis.
        axis: Axis,
        /// The switch was found and left: the axis's position is now 0.
        /// `false`: `max_steps` ran out first, the position is unchanged.
        found: bool,
        /// Steps made, both ways.
        steps: u32,
        /// MCU clock of the end [ticks].
        clock: u64,
    },
    /// A [`HostMessage::ReplaceAfter`] was applied.
    Replaced {
        /// Axis.
        axis: Axis,
        /// The clock of the last step kept: the next segment counts from it [ticks].
        last_step_clock: u64,
        /// The position after the last step kept [steps].
        position: i32,
    },
}

/// Why the MCU shut down: it stopped all motion, cancelled every queue and
/// timed action, and switched the drivers off.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum ShutdownReason {
    /// No host frame within the heartbeat timeout.
    HeartbeatTimeout,
    /// A segment's first step was already in the past when it was received on an idle axis.
    SegmentInPast,
    /// An axis ran out of segments while moving.
    QueueUnderrun,
    /// A segment would take the axis outside `[min_position, max_position]`.
    PositionLimit,
    /// The host asked for it.
    EmergencyStop,
    /// A limit switch closed.
    LimitSwitch,
    /// An axis queue was full.
    QueueOverflow,
    /// The MCU booted (reported in `Identify` until cleared).
    Reset,
    /// A segment would step faster than `max_step_rate_hz`.
    StepRate,
    /// A segment for an axis that is not fitted.
    AxisAbsent,
    /// A segment with `count = 0`.
    EmptySegment,
    /// The hardware e-stop input is active.
    EStopInput,
    /// The host stopped acknowledging the MCU's frames (link dead).
    LinkDead,
    /// A new session started while motion was queued or running.
    SessionReset,
    /// An action was scheduled for a clock already past.
    ActionInPast,
    /// The timed-action queue was full.
    ActionQueueFull,
    /// A step came due while the drivers were off.
    DriversOff,
}

/// Why the MCU refused one message (nothing changed; no shutdown).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum RefuseReason {
    /// `Identify` asked for a protocol version this firmware does not speak.
    VersionMismatch,
    /// Motion or driver enable requested while shut down.
    ShutDown,
    /// The payload is not a valid host message (unknown variant, bad enum
    /// value, trailing or missing bytes).
    Malformed,
    /// A command other than `Identify`, `GetClock` or `Heartbeat` before a successful `Identify`.
    NotIdentified,
    /// `ResetStepClock` while the axis has segments queued or running.
    AxisBusy,
    /// An `Output` index that is not fitted.
    NoSuchOutput,
    /// `ClearShutdown` while the hardware e-stop is still pressed.
    EStopActive,
    /// `ReplaceAfter` for a clock less than 1 ms ahead: the replacement could
    /// not be seamless (the current motion continues).
    TooLate,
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
    /// The hardware e-stop input is active.
    pub const ESTOP_INPUT: u8 = 1 << 3;
}

/// A message that does not fit or does not parse.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MessageError {
    /// Larger than [`MAX_PAYLOAD`] (cannot happen for the messages above).
    TooLong,
    /// Not a valid message of the expected direction.
    Malformed,
}

impl core::fmt::Display for MessageError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(match self {
            Self::TooLong => "longer than a frame's payload",
            Self::Malformed => "not a valid message",
        })
    }
}

impl core::error::Error for MessageError {}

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
