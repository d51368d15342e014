//! The firmware core on QEMU's `mps2-an386` (Cortex-M4F at 25 MHz). A thin
//! board: the CMSDK registers it needs, nothing of the firmware's logic.
//!
//! | what | where | use |
//! |---|---|---|
//! | APB timer 0 | 0x4000_0000 | the MCU clock: counts down at 25 MHz, extended to 64 bits |
//! | UART0 | 0x4000_4000 | the protocol (`-serial pty`, first) |
//! | UART1 | 0x4000_5000 | executed step and pin events for the simulated rig's physics (second) |
//! | FPGAIO LEDs | 0x4002_8000 | the two general outputs |
//!
//! Run: `qemu-system-arm -M mps2-an386 -nographic -monitor none -serial pty -serial pty -kernel firmware-qemu`.
#![no_std]
#![no_main]

mod events;
mod irq;
mod mmio;

use core::cell::Cell;

use cortex_m_rt::entry;
use firmware_core::hal::{ClampServo, Indicator, Inputs, Monotonic, Outputs, Steppers, Transmit};
use firmware_core::{Firmware, FirmwareConfig};
use firmware_protocol::message::{Axis, ShutdownReason};
use mmio::Reg;
use panic_halt as _;

/// The APB clock of mps2-an386 [Hz]: the MCU clock the firmware reports.
const CLOCK_HZ: u32 = 25_000_000;
/// QEMU's timer interrupt can come up to about 0.5 ms late: the board wakes
/// this early for a timed action and polls the rest [ticks] (1 ms).
const ACTION_EARLY: u64 = CLOCK_HZ as u64 / 1000;
/// A clock event on UART1 at least this often [ticks] (10 ms).
const CLOCK_EVERY: u64 = CLOCK_HZ as u64 / 100;
const TIMER0: usize = 0x4000_0000;
const UART0: usize = 0x4000_4000;
const UART1: usize = 0x4000_5000;
const FPGAIO_LED: Reg = Reg(0x4002_8000);

/// A CMSDK APB UART, polled.
struct Uart(usize);

impl Uart {
    fn init(&self) {
        Reg(self.0 + 0x10).write(16); // BAUDDIV: the smallest QEMU accepts
        Reg(self.0 + 0x08).write(0b1011); // CTRL: TX and RX enabled, RX interrupt
    }

    fn rx_ready(&self) -> bool {
        Reg(self.0 + 0x04).read() & 0b10 != 0
    }

    fn try_read(&self) -> Option<u8> {
        (Reg(self.0 + 0x04).read() & 0b10 != 0).then(|| Reg(self.0).read() as u8)
    }

    fn tx_full(&self) -> bool {
        Reg(self.0 + 0x04).read() & 0b01 != 0
    }

    /// Reads what has arrived, up to `buf`'s length; the count read.
    fn read_burst(&self, buf: &mut [u8]) -> usize {
        let mut n = 0;
        while n < buf.len() {
            match self.try_read() {
                Some(b) => buf[n] = b,
                None => break,
            }
            n += 1;
        }
        n
    }
}

/// Bytes waiting for a UART: the firmware never waits on its reader. When the
/// reader falls 4 KiB behind, whole frames or events are dropped and counted.
///
/// On UART0 (the host link) this is what keeps the link alive: QEMU's UART
/// holds the guest's writes while the pty's reader does not read, and the
/// reader (a host busy writing) may be waiting for the guest to read. A
/// firmware spinning on "TX full" then never reads its RX again, and both
/// ends wait on each other for ever (the lock-up of issue 21). A frame that
/// does not fit is dropped whole: the link layer resends it.
struct EventQueue {
    bytes: heapless::Deque<u8, 4096>,
    dropped: u32,
}

impl EventQueue {
    const fn new() -> Self {
        Self {
            bytes: heapless::Deque::new(),
            dropped: 0,
        }
    }

    fn push(&mut self, e: &[u8]) {
        if self.bytes.capacity() - self.bytes.len() < e.len() {
            self.dropped = self.dropped.wrapping_add(1);
            return;
        }
        for &b in e {
            let _ = self.bytes.push_back(b);
        }
    }

    fn drain(&mut self, uart: &Uart) {
        while !uart.tx_full() {
            let Some(b) = self.bytes.pop_front() else { break };
            Reg(uart.0).write(u32::from(b));
        }
    }
}

/// Timer 0 free-running from 0xFFFF_FFFF down, extended to a 64-bit tick count.
struct Clock {
    last: Cell<u32>,
    ticks: Cell<u64>,
}

impl Clock {
    fn start() -> Self {
        Reg(TIMER0 + 0x08).write(u32::MAX); // RELOAD
        Reg(TIMER0 + 0x04).write(u32::MAX); // VALUE
        Reg(TIMER0).write(1); // CTRL: enable
        Self {
            last: Cell::new(u32::MAX),
            ticks: Cell::new(0),
        }
    }
}

impl Monotonic for Clock {
    fn now(&self) -> u64 {
        let v = Reg(TIMER0 + 0x04).read();
        let t = self.ticks.get() + u64::from(self.last.get().wrapping_sub(v));
        self.last.set(v);
        self.ticks.set(t);
        t
    }
}

struct Board<'c> {
    clock: &'c Clock,
    host: Uart,
    events: Uart,
    queue: EventQueue,
    /// Frames for the host, drained into UART0 as it has room.
    host_tx: EventQueue,
    leds: u32,
    /// Steps since the last load report.
    steps: u64,
}

impl Board<'_> {
    fn event(&mut self, e: events::Event) {
        self.queue.push(&e.encode());
    }
}

impl Steppers for Board<'_> {
    fn step(&mut self, axis: Axis, forward: bool, due: u64) {
        self.steps += 1;
        self.event(events::Event::Step {
            axis,
            forward,
            clock: due,
        });
    }

    fn set_drivers(&mut self, on: bool, _due: u64) -> u64 {
        let clock = self.clock.now();
        self.event(events::Event::Drivers { on, clock });
        clock
    }
}

impl ClampServo for Board<'_> {
    fn set_clamp(&mut self, hold: bool, _due: u64) -> u64 {
        let clock = self.clock.now();
        self.event(events::Event::Clamp { hold, clock });
        clock
    }
}

impl Outputs for Board<'_> {
    fn output_count(&self) -> u8 {
        2
    }

    fn set_output(&mut self, index: u8, high: bool, _due: u64) -> u64 {
        let bit = 1 << index;
        self.leds = if high { self.leds | bit } else { self.leds & !bit };
        FPGAIO_LED.write(self.leds);
        self.clock.now()
    }
}

impl Inputs for Board<'_> {
    fn estop_active(&mut self) -> bool {
        false
    }

    fn limit_switches(&mut self) -> u8 {
        0
    }
}

impl Transmit for Board<'_> {
    fn transmit(&mut self, bytes: &[u8]) {
        self.host_tx.push(bytes);
        self.host_tx.drain(&self.host);
    }
}

impl Indicator for Board<'_> {
    fn shutdown(&mut self, reason: ShutdownReason, clock: u64) {
        self.event(events::Event::Shutdown { reason, clock });
    }
}

#[entry]
fn main() -> ! {
    let clock = Clock::start();
    let (host, events) = (Uart(UART0), Uart(UART1));
    host.init();
    events.init();
    let mut cfg = FirmwareConfig::paper_rig();
    cfg.clock_hz = CLOCK_HZ;
    let fw: &'static mut Firmware = cortex_m::singleton!(: Firmware = Firmware::boot(cfg, 0)).expect("main runs once");
    let mut board = Board {
        clock: &clock,
        host,
        events,
        queue: EventQueue::new(),
        host_tx: EventQueue::new(),
        leds: 0,
        steps: 0,
    };
    // The CPU load of the core, reported once a second on UART1 (a QEMU run
    // with -icount turns timer ticks into instruction counts).
    let (mut busy, mut longest, mut next_load) = (0u64, 0u64, u64::from(CLOCK_HZ));
    irq::enable();
    let mut rx = [0u8; 64];
    let mut wake = None;
    let mut next_tick = 0u64;
    loop {
        let n = board.host.read_burst(&mut rx);
        let now = clock.now();
        if n > 0 {
            fw.receive(&rx[..n], now, &mut board);
        }
        if n > 0 || wake.is_some_and(|w| now >= w) {
            fw.advance(now, &mut board);
            wake = fw.next_wake();
            let took = clock.now() - now;
            busy += took;
            longest = longest.max(took);
        }
        if now >= next_load {
            for (what, value) in [(0, busy), (1, board.steps), (2, longest)] {
                board.event(events::Event::Load { what, value });
            }
            (busy, longest, board.steps) = (0, 0, 0);
            next_load = now + u64::from(CLOCK_HZ);
        }
        if now >= next_tick {
            board.event(events::Event::Clock { clock: now });
            next_tick = now + CLOCK_EVERY;
        }
        board.host_tx.drain(&board.host);
        board.queue.drain(&board.events);
        // Sleep until a byte or the next deadline; with interrupts masked, so
        // one that comes between the checks and the WFI still wakes it.
        cortex_m::interrupt::free(|_| {
            let now = clock.now();
            let due = wake.is_some_and(|w| now >= w);
            let action_near = fw.next_action().is_some_and(|a| a <= now + ACTION_EARLY);
            let idle = board.queue.bytes.is_empty() && board.host_tx.bytes.is_empty();
            if !due && !action_near && idle && !board.host.rx_ready() {
                let wake = match fw.next_action() {
                    Some(a) => wake.map(|w| w.min(a - ACTION_EARLY)),
                    None => wake,
                };
                let wake = Some(wake.map_or(next_tick, |w| w.min(next_tick)).min(next_load));
                irq::alarm_in(wake.map_or(0, |w| w.saturating_sub(now).max(1)));
                cortex_m::asm::wfi();
            }
        });
    }
}
