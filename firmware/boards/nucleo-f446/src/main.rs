//! The firmware core on a Nucleo-F446RE with an Arduino CNC Shield V3 (pin
//! map in `config.rs`). A thin board: pins, the clamp servo's PWM, the UART
//! to the host and embassy-time's single timer alarm, which wakes the main
//! loop at the core's next deadline (the next due step of every axis, a timed
//! action, telemetry, the watchdog), as Klipper's one timer does.
#![no_std]
#![no_main]

mod config;

use embassy_executor::Spawner;
use embassy_futures::select::{select, Either};
use embassy_stm32::gpio::{AnyPin, Input, Level, Output, OutputType, Pull, Speed};
use embassy_stm32::time::hz;
use embassy_stm32::timer::simple_pwm::{PwmPin, SimplePwm};
use embassy_stm32::usart::{self, BufferedUart, BufferedUartTx};
use embassy_stm32::Peri;
use embassy_stm32::{bind_interrupts, peripherals, Config};
use embassy_time::{Instant, Timer};
use firmware_core::hal::{ClampServo, Indicator, Inputs, Outputs, Steppers, Transmit};
use firmware_core::Firmware;
use firmware_protocol::message::{Axis, ShutdownReason};
use panic_halt as _;

bind_interrupts!(struct Irqs {
    USART2 => usart::BufferedInterruptHandler<peripherals::USART2>;
});

/// One stepper driver's STEP and DIR lines.
struct Driver {
    step: Output<'static>,
    dir: Output<'static>,
}

struct Board {
    drivers: [Driver; 3],
    /// Active low on the CNC shield.
    enable_n: Output<'static>,
    servo: SimplePwm<'static, peripherals::TIM3>,
    outputs: [Output<'static>; 2],
    estop: Input<'static>,
    limits: [Input<'static>; 3],
    led: Output<'static>,
    tx: BufferedUartTx<'static>,
}

/// A push-pull output, low, at full speed (STEP and DIR lines).
fn out(pin: Peri<'static, AnyPin>) -> Output<'static> {
    Output::new(pin, Level::Low, Speed::VeryHigh)
}

fn now() -> u64 {
    Instant::now().as_ticks()
}

impl Steppers for Board {
    fn step(&mut self, axis: Axis, forward: bool, _due: u64) {
        let d = &mut self.drivers[axis as usize];
        d.dir.set_level(if forward { Level::High } else { Level::Low });
        d.step.set_high();
        cortex_m::asm::delay(config::STEP_PULSE_CYCLES);
        d.step.set_low();
    }

    fn set_drivers(&mut self, on: bool, _due: u64) -> u64 {
        self.enable_n.set_level(if on { Level::Low } else { Level::High });
        now()
    }
}

impl ClampServo for Board {
    fn set_clamp(&mut self, hold: bool, _due: u64) -> u64 {
        let us = if hold {
            config::CLAMP_HOLD_US
        } else {
            config::CLAMP_RELEASE_US
        };
        let mut ch = self.servo.ch1();
        // 50 Hz: a period of 20000 µs.
        let max = ch.max_duty_cycle();
        ch.set_duty_cycle(max * us / 20_000);
        now()
    }
}

impl Outputs for Board {
    fn output_count(&self) -> u8 {
        2
    }

    fn set_output(&mut self, index: u8, high: bool, _due: u64) -> u64 {
        if let Some(o) = self.outputs.get_mut(usize::from(index)) {
            o.set_level(if high { Level::High } else { Level::Low });
        }
        now()
    }
}

impl Inputs for Board {
    fn estop_active(&mut self) -> bool {
        // Normally closed to GND: open (pulled high) means stop, a cut wire too.
        self.estop.is_high()
    }

    fn limit_switches(&mut self) -> u8 {
        self.limits
            .iter()
            .enumerate()
            .fold(0, |m, (i, p)| if p.is_low() { m | 1 << i } else { m })
    }
}

impl Transmit for Board {
    fn transmit(&mut self, bytes: &[u8]) {
        let _ = embedded_io::Write::write_all(&mut self.tx, bytes);
    }
}

impl Indicator for Board {
    fn shutdown(&mut self, _reason: ShutdownReason, _clock: u64) {
        self.led.set_high();
    }

    fn cleared(&mut self) {
        self.led.set_low();
    }
}

fn clocks() -> Config {
    use embassy_stm32::rcc::{AHBPrescaler, APBPrescaler, Pll, PllMul, PllPDiv, PllPreDiv, PllSource, Sysclk};
    let mut c = Config::default();
    // HSI 16 MHz / 8 * 180 / 2 = 180 MHz; APB1 45 MHz (USART2), APB2 90 MHz.
    c.rcc.hsi = true;
    c.rcc.pll_src = PllSource::HSI;
    c.rcc.pll = Some(Pll {
        prediv: PllPreDiv::DIV8,
        mul: PllMul::MUL180,
        divp: Some(PllPDiv::DIV2),
        divq: None,
        divr: None,
    });
    c.rcc.ahb_pre = AHBPrescaler::DIV1;
    c.rcc.apb1_pre = APBPrescaler::DIV4;
    c.rcc.apb2_pre = APBPrescaler::DIV2;
    c.rcc.sys = Sysclk::PLL1_P;
    c
}

#[embassy_executor::main]
async fn main(_spawner: Spawner) {
    let p = embassy_stm32::init(clocks());
    let mut ucfg = usart::Config::default();
    ucfg.baudrate = config::BAUD;
    let tx_buf = cortex_m::singleton!(: [u8; 1024] = [0; 1024]).expect("once");
    let rx_buf = cortex_m::singleton!(: [u8; 1024] = [0; 1024]).expect("once");
    let uart = BufferedUart::new(p.USART2, p.PA3, p.PA2, tx_buf, rx_buf, Irqs, ucfg).expect("USART2");
    let (tx, mut rx) = uart.split();
    let mut servo = SimplePwm::new(
        p.TIM3,
        Some(PwmPin::new(p.PA6, OutputType::PushPull)),
        None,
        None,
        None,
        hz(50),
        Default::default(),
    );
    servo.ch1().enable();
    let mut board = Board {
        drivers: [
            Driver {
                step: out(p.PA10.into()),
                dir: out(p.PB4.into()),
            },
            Driver {
                step: out(p.PB3.into()),
                dir: out(p.PB10.into()),
            },
            Driver {
                step: out(p.PB5.into()),
                dir: out(p.PA8.into()),
            },
        ],
        enable_n: Output::new(p.PA9, Level::High, Speed::Low),
        servo,
        outputs: [out(p.PA1.into()), out(p.PA4.into())],
        estop: Input::new(p.PA0, Pull::Up),
        limits: [
            Input::new(p.PC7, Pull::Up),
            Input::new(p.PB6, Pull::Up),
            Input::new(p.PA7, Pull::Up),
        ],
        led: Output::new(p.PA5, Level::High, Speed::Low),
        tx,
    };
    board.set_clamp(true, 0);
    let fw: &'static mut Firmware =
        cortex_m::singleton!(: Firmware = Firmware::boot(config::firmware(), now())).expect("once");
    let mut buf = [0u8; 64];
    loop {
        let read = embedded_io_async::Read::read(&mut rx, &mut buf);
        let got = match fw.next_wake() {
            Some(t) => match select(read, Timer::at(Instant::from_ticks(t))).await {
                Either::First(r) => r.ok(),
                Either::Second(()) => None,
            },
            None => read.await.ok(),
        };
        let t = now();
        if let Some(n) = got {
            fw.receive(&buf[..n], t, &mut board);
        }
        fw.advance(t, &mut board);
    }
}
