//! Everything about this board in one place: the pin map, the motion limits
//! it advertises, the servo pulses and the link speed. `Identify` reports the
//! [`firmware`] configuration built from it.
//!
//! Pin map (Nucleo-F446RE Arduino headers → Arduino CNC Shield V3):
//!
//! | board pin | Arduino | shield | drives |
//! |---|---|---|---|
//! | PA10 | D2 | X.STEP | reel driver STEP |
//! | PB4 | D5 | X.DIR | reel driver DIR |
//! | PB3 | D3 | Y.STEP | main-shaft driver STEP |
//! | PB10 | D6 | Y.DIR | main-shaft driver DIR |
//! | PB5 | D4 | Z.STEP | slider driver STEP |
//! | PA8 | D7 | Z.DIR | slider driver DIR |
//! | PA9 | D8 | EN | all drivers' ENABLE (active low) |
//! | PC7 | D9 | X-/X+ end stop | reel limit switch (to GND, closed = low) |
//! | PB6 | D10 | Y-/Y+ end stop | main-shaft limit switch (unused on the rig: leave open) |
//! | PA7 | D11 | Z-/Z+ end stop | slider limit switch |
//! | PA6 | D12 | SpnEn | clamp servo signal (TIM3 CH1, 50 Hz) |
//! | PA0 | A0 | Abort | e-stop (normally closed to GND; open = stop) |
//! | PA1 | A1 | Hold | general output 0 (camera trigger) |
//! | PA4 | A2 | Resume | general output 1 |
//! | PA5 | D13 | SpnDir / LD2 | status LED (on = shut down) |
//! | PA2 / PA3 | — | — | USART2 TX / RX to the ST-LINK: `/dev/ttyACM0` on the host |

use firmware_core::FirmwareConfig;
use firmware_protocol::message::{Axis, AxisCaps};

/// UART speed of the link to the host (8N1): exact from the 45 MHz APB1 clock.
pub const BAUD: u32 = 250_000;

/// The MCU clock the protocol uses: embassy-time's tick [Hz].
pub const CLOCK_HZ: u32 = embassy_time::TICK_HZ as u32;

/// Servo pulse holding the subsatellite [µs].
pub const CLAMP_HOLD_US: u32 = 1_000;
/// Servo pulse releasing it [µs].
pub const CLAMP_RELEASE_US: u32 = 2_000;

/// STEP pulse high time [CPU cycles at 180 MHz]: 2 µs, above the DRV8825's 1.9 µs.
pub const STEP_PULSE_CYCLES: u32 = 360;

/// Largest step rate per axis [steps/s]; all three at once fit the CPU
/// budget measured for one step event (firmware/README.md, "Step timing").
pub const MAX_STEP_RATE_HZ: u32 = 20_000;

/// The firmware's configuration as `Identify` reports it.
pub fn firmware() -> FirmwareConfig {
    let mut cfg = FirmwareConfig::paper_rig();
    cfg.clock_hz = CLOCK_HZ;
    cfg.firmware_version = 2;
    let reel = AxisCaps {
        present: true,
        // 200-step motor, 1/16 microstepping, 80 mm of tether per turn of the reel drum.
        steps_per_unit: 40_000.0,
        max_step_rate_hz: MAX_STEP_RATE_HZ,
        queue_capacity: 128,
        min_position: -20_000,
        max_position: 20_000,
    };
    cfg.axes[Axis::Reel] = reel;
    // 200-step motor, 1/16 microstepping, a 10:1 belt to the table: 32000 steps per revolution.
    cfg.axes[Axis::MainShaft] = AxisCaps {
        steps_per_unit: 32_000.0,
        min_position: i32::MIN,
        max_position: i32::MAX,
        ..reel
    };
    cfg.axes[Axis::Slider].present = false;
    cfg
}
