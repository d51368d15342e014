//! The firmware core in-process on a manual clock, as a conformance
//! [`Transport`]: bytes go straight into the core, time passes only when the
//! suite waits, and every wait runs the core to each of its deadlines in
//! turn. Deterministic: no threads, no sleeps, host time = MCU time.

use std::time::Duration;

use firmware_core::{Firmware, FirmwareConfig, Stats};
use tetherlab::conformance::Transport;

use crate::board::SimBoard;

/// The core on the simulated board, on a manual clock.
#[derive(Debug)]
pub struct InProcess {
    fw: Firmware,
    /// The emulated pins (steps, clamp, e-stop button).
    pub board: SimBoard,
    now: u64,
    hz: f64,
}

impl InProcess {
    /// A freshly booted MCU at clock 0.
    pub fn boot(cfg: FirmwareConfig) -> Self {
        Self {
            fw: Firmware::boot(cfg, 0),
            board: SimBoard::default(),
            now: 0,
            hz: f64::from(cfg.clock_hz),
        }
    }

    /// The core's counters.
    pub fn stats(&self) -> Stats {
        self.fw.stats()
    }
}

impl Transport for InProcess {
    fn write(&mut self, bytes: &[u8]) -> std::io::Result<()> {
        self.fw.receive(bytes, self.now, &mut self.board);
        crate::board::advance_due(&mut self.fw, self.now, &mut self.board);
        Ok(())
    }

    fn read(&mut self, out: &mut Vec<u8>, wait: Duration) -> std::io::Result<()> {
        if !self.board.out.is_empty() {
            out.append(&mut self.board.out);
            return Ok(());
        }
        let until = self.now + (wait.as_secs_f64() * self.hz).ceil().max(1.0) as u64;
        loop {
            let next = self.fw.next_wake().map_or(until, |t| t.clamp(self.now + 1, until));
            self.now = next;
            self.fw.advance(self.now, &mut self.board);
            if !self.board.out.is_empty() {
                out.append(&mut self.board.out);
                return Ok(());
            }
            if self.now >= until {
                return Ok(());
            }
        }
    }

    fn now_s(&self) -> f64 {
        self.now as f64 / self.hz
    }

    fn set_estop(&mut self, pressed: bool) -> bool {
        self.board.estop = pressed;
        true
    }

    fn jitter_s(&self) -> f64 {
        0.0
    }
}
