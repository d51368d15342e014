//! The conformance suite's transport to a real serial device (a board, or a
//! pty of `tetherlab-sim` or QEMU), through the serialport crate.

use std::io::{ErrorKind, Read, Write};
use std::path::Path;
use std::time::{Duration, Instant};

use super::Transport;

/// A serial device opened for the suite.
#[derive(Debug)]
pub struct SerialTransport {
    port: Box<dyn serialport::SerialPort>,
    start: Instant,
}

impl SerialTransport {
    /// Opens `path` at `baud` (ignored by a pty or USB CDC-ACM).
    pub fn open(path: &Path, baud: u32) -> Result<Self, serialport::Error> {
        let port = serialport::new(path.display().to_string(), baud)
            .timeout(Duration::from_millis(1))
            .open()?;
        Ok(Self {
            port,
            start: Instant::now(),
        })
    }
}

impl Transport for SerialTransport {
    fn write(&mut self, bytes: &[u8]) -> std::io::Result<()> {
        self.port.write_all(bytes)
    }

    fn read(&mut self, out: &mut Vec<u8>, wait: Duration) -> std::io::Result<()> {
        let until = Instant::now() + wait;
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
            if Instant::now() >= until {
                return Ok(());
            }
        }
    }

    fn now_s(&self) -> f64 {
        self.start.elapsed().as_secs_f64()
    }

    fn jitter_s(&self) -> f64 {
        0.03
    }
}
