//! What the firmware is: clock, watchdog, axes. A board builds one
//! [`FirmwareConfig`] from its own documented constants, and `Identify`
//! reports exactly this.

use firmware_protocol::message::{AxisCaps, PerAxis};

/// Largest `queue_capacity` of an axis [segments] (static storage per axis).
pub const MAX_QUEUE: usize = 128;

/// Largest `receive_window` [data frames buffered from the host].
pub const MAX_RECEIVE_WINDOW: usize = 16;

/// Timed actions that can wait at once.
pub const MAX_ACTIONS: usize = 16;

/// The firmware's fixed properties.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FirmwareConfig {
    /// MCU clock [Hz].
    pub clock_hz: u32,
    /// Host silence that stops all motion [ms].
    pub heartbeat_timeout_ms: u16,
    /// Firmware build number reported in the handshake.
    pub firmware_version: u16,
    /// Data frames buffered from the host, 1..=[`MAX_RECEIVE_WINDOW`]: the host's send window.
    pub receive_window: u8,
    /// Axes: reel, main shaft, slider; `queue_capacity` at most [`MAX_QUEUE`].
    pub axes: PerAxis<AxisCaps>,
    /// Watchdog in ticks when it is not `heartbeat_timeout_ms` of this clock
    /// (the simulator's fast mode keeps the watchdog in wall time).
    pub watchdog_ticks: Option<u64>,
}

impl FirmwareConfig {
    /// The paper's rig: a 1 MHz MCU clock; the reel at 40000 steps/m over
    /// +-0.5 m at up to 20 kHz; the main shaft at 32000 steps/rev; no slider.
    pub const fn paper_rig() -> Self {
        let reel = AxisCaps {
            present: true,
            steps_per_unit: 40_000.0,
            max_step_rate_hz: 20_000,
            queue_capacity: 128,
            min_position: -20_000,
            max_position: 20_000,
        };
        let shaft = AxisCaps {
            present: true,
            steps_per_unit: 32_000.0,
            max_step_rate_hz: 20_000,
            queue_capacity: 128,
            min_position: i32::MIN,
            max_position: i32::MAX,
        };
        let slider = AxisCaps {
            present: false,
            steps_per_unit: 1.0,
            max_step_rate_hz: 1,
            queue_capacity: 1,
            min_position: 0,
            max_position: 0,
        };
        Self {
            clock_hz: 1_000_000,
            heartbeat_timeout_ms: 250,
            firmware_version: 2,
            receive_window: 16,
            axes: PerAxis([reel, shaft, slider]),
            watchdog_ticks: None,
        }
    }

    /// The watchdog [ticks].
    pub fn watchdog(&self) -> u64 {
        self.watchdog_ticks
            .unwrap_or(u64::from(self.heartbeat_timeout_ms) * u64::from(self.clock_hz) / 1000)
    }

    /// The receive window actually used (clamped to the static buffer).
    pub fn window(&self) -> usize {
        usize::from(self.receive_window).clamp(1, MAX_RECEIVE_WINDOW)
    }
}
