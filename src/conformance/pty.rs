//! The conformance suite's transport to a real serial device (a board, or a
//! pty of `tetherlab-sim` or QEMU), through the serialport crate.

use std::io::{ErrorKind, Read, Write};
use std::path::Path;
use std::time::Duration;

use crate::clock::Stopwatch;

use super::stalls::StallWatch;
use super::Transport;

/// A serial device opened for the suite.
#[derive(Debug)]
pub struct SerialTransport {
    port: Box<dyn serialport::SerialPort>,
    start: Stopwatch,
    stalls: StallWatch,
    jitter_s: f64,
}

/// Timing tolerance of a board on its port, or of `tetherlab-sim` on its pty [s].
pub const JITTER_S: f64 = 0.03;

/// Timing tolerance of QEMU on its pty [s]. Beside a busy loop a frame
/// reached the host up to 96 ms after the previous one was due, and idle the
/// emulated timer once fired 40 ms late, with QEMU and the suite at
/// SCHED_FIFO and the PC not frozen: Linux moves pty bytes in a kworker at
/// normal priority, and QEMU's timers follow the host's. An emulator's
/// timing, not the firmware's: the firmware core's own timing is held to 0
/// in process, on a manual clock.
pub const QEMU_JITTER_S: f64 = 0.1;

impl SerialTransport {
    /// Opens `path` at `baud` (ignored by a pty or USB CDC-ACM).
    pub fn open(path: &Path, baud: u32) -> Result<Self, serialport::Error> {
        let port = serialport::new(path.display().to_string(), baud)
            .timeout(Duration::from_millis(1))
            .open()?;
        let start = Stopwatch::start();
        Ok(Self {
            port,
            start,
            stalls: StallWatch::start(start),
            jitter_s: JITTER_S,
        })
    }

    /// Sets the timing tolerance the checks allow this target [s].
    pub fn with_jitter_s(mut self, jitter_s: f64) -> Self {
        self.jitter_s = jitter_s;
        self
    }
}

impl Transport for SerialTransport {
    fn write(&mut self, bytes: &[u8]) -> std::io::Result<()> {
        self.port.write_all(bytes)
    }

    fn read(&mut self, out: &mut Vec<u8>, wait: Duration) -> std::io::Result<()> {
        let reading = Stopwatch::start();
        let mut buf = [0u8; 1024];
        loop {
            match self.port.read(&mut buf) {
                Ok(0) => return Err(ErrorKind::UnexpectedEof.into()),
                Ok(n) => {
                    out.extend_from_slice(&buf[..n]);
                    return Ok(());
                }
                Err(e)
                    if matches!(
                        e.kind(),
                        ErrorKind::TimedOut | ErrorKind::WouldBlock | ErrorKind::Interrupted
                    ) => {}
                Err(e) => return Err(e),
            }
            if reading.elapsed() >= wait {
                return Ok(());
            }
        }
    }

    fn now_s(&self) -> f64 {
        self.start.elapsed_s()
    }

    fn jitter_s(&self) -> f64 {
        self.jitter_s
    }

    fn frozen_s(&self, from_s: f64, to_s: f64) -> f64 {
        self.stalls.frozen_s(from_s, to_s)
    }
}
