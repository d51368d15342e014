//! The two interrupts the board uses, both only to wake the main loop from
//! WFI: UART0 received a byte, and timer 1 reached the core's next deadline
//! (the one alarm serving every axis's next step, Klipper style).

use cortex_m::peripheral::NVIC;

use crate::mmio::Reg;

/// mps2-an386 interrupt numbers (QEMU `hw/arm/mps2.c`).
#[derive(Clone, Copy)]
pub enum Irq {
    Uart0Rx = 0,
    Timer1 = 9,
}

// SAFETY: the numbers are the machine's NVIC lines for these devices.
unsafe impl cortex_m::interrupt::InterruptNumber for Irq {
    fn number(self) -> u16 {
        self as u16
    }
}

const UART0_INTCLEAR: Reg = Reg(0x4000_4000 + 0x0C);
const TIMER1: usize = 0x4000_1000;

/// Enables both lines.
pub fn enable() {
    // SAFETY: the handlers below only clear their device's flag; no shared state.
    unsafe {
        NVIC::unmask(Irq::Uart0Rx);
        NVIC::unmask(Irq::Timer1);
    }
}

/// Arms timer 1 to interrupt `ticks` from now (0: disarmed).
pub fn alarm_in(ticks: u64) {
    Reg(TIMER1).write(0);
    if ticks > 0 {
        let t = ticks.min(u64::from(u32::MAX)) as u32;
        Reg(TIMER1 + 0x08).write(u32::MAX); // RELOAD after firing: far away
        Reg(TIMER1 + 0x04).write(t); // VALUE
        Reg(TIMER1).write(0b1001); // enable, interrupt enable
    }
}

unsafe extern "C" fn uart0_rx() {
    UART0_INTCLEAR.write(0b10);
}

unsafe extern "C" fn timer1() {
    Reg(TIMER1 + 0x0C).write(1);
    Reg(TIMER1).write(0);
}

unsafe extern "C" fn unused() {}

#[repr(C)]
pub union Vector {
    handler: unsafe extern "C" fn(),
}

#[unsafe(link_section = ".vector_table.interrupts")]
#[unsafe(no_mangle)]
pub static __INTERRUPTS: [Vector; 10] = [
    Vector { handler: uart0_rx },
    Vector { handler: unused },
    Vector { handler: unused },
    Vector { handler: unused },
    Vector { handler: unused },
    Vector { handler: unused },
    Vector { handler: unused },
    Vector { handler: unused },
    Vector { handler: unused },
    Vector { handler: timer1 },
];
