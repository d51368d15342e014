//! The firmware core in a bare Cortex-M4F image: a board whose pins do
//! nothing observable but are not optimised away (`black_box`), the core in
//! a static, and the main loop a board runs. `llvm-size` on the result gives
//! the core's flash and RAM (scripts/firmware-size).
#![no_std]
#![no_main]

use core::hint::black_box;

use cortex_m_rt::entry;
use firmware_core::hal::{ClampServo, Indicator, Inputs, Outputs, Steppers, Transmit};
use firmware_core::{Firmware, FirmwareConfig};
use firmware_protocol::message::Axis;
use panic_halt as _;

struct Pins;

impl Steppers for Pins {
    fn step(&mut self, axis: Axis, forward: bool, due: u64) {
        black_box((axis, forward, due));
    }
    fn set_drivers(&mut self, on: bool, due: u64) -> u64 {
        black_box(on);
        black_box(due)
    }
}
impl ClampServo for Pins {
    fn set_clamp(&mut self, hold: bool, due: u64) -> u64 {
        black_box(hold);
        black_box(due)
    }
}
impl Outputs for Pins {
    fn output_count(&self) -> u8 {
        black_box(2)
    }
    fn set_output(&mut self, index: u8, high: bool, due: u64) -> u64 {
        black_box((index, high));
        black_box(due)
    }
}
impl Inputs for Pins {
    fn estop_active(&mut self) -> bool {
        black_box(false)
    }
    fn limit_switches(&mut self) -> u8 {
        black_box(0)
    }
}
impl Transmit for Pins {
    fn transmit(&mut self, bytes: &[u8]) {
        black_box(bytes);
    }
}
impl Indicator for Pins {}

#[entry]
fn main() -> ! {
    let fw: &'static mut Firmware =
        cortex_m::singleton!(: Firmware = Firmware::boot(FirmwareConfig::paper_rig(), 0)).expect("once");
    let mut pins = Pins;
    let mut now = 0u64;
    loop {
        let byte = black_box(0u8);
        fw.receive(&[byte], now, &mut pins);
        fw.advance(now, &mut pins);
        now = black_box(fw.next_wake().unwrap_or(now + 1));
    }
}
