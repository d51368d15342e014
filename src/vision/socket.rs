//! A camera stream over a Unix socket: how the simulated rig's synthetic
//! camera reaches the daemon (a real camera is opened through OpenCV by
//! [`super::live`]). The frames are JPEG images, each behind a fixed
//! 84-byte little-endian header:
//!
//! | offset | field | type | meaning |
//! |---|---|---|---|
//! | 0 | magic | `b"TLF2"` | |
//! | 4 | index | u64 | frame number; a gap means dropped frames |
//! | 12 | t_s | f64 | exposure time on the motion controller's clock [s] |
//! | 20 | flags | u32 | bit 0: the truth fields are valid; bits 1, 2: the climber, the subsatellite in view |
//! | 24 | l1_m, theta1_rad, theta2_rad | 3 x f64 | the true state shown (simulator only) |
//! | 48 | climber_x_m, climber_y_m, sub_x_m, sub_y_m | 4 x f64 | the markers on the table (simulator only) |
//! | 80 | len | u32 | JPEG bytes that follow |

use std::io::{ErrorKind, Read};
use std::os::unix::net::UnixStream;
use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

use super::jpeg::JpegDecoder;
use super::source::{EncodedFrame, Fetched, Frame, FrameClock, FrameSource, FrameTruth, SourceError};

/// Header size [bytes].
pub const HEADER_LEN: usize = 84;
const MAGIC: &[u8; 4] = b"TLF2";
/// No frame for this long is a failed camera.
const READ_TIMEOUT: Duration = Duration::from_secs(5);
/// Largest JPEG accepted [bytes] (a corrupt length must not allocate gigabytes).
const MAX_JPEG: u32 = 32 << 20;

/// One frame's header.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameHeader {
    /// Frame number.
    pub index: u64,
    /// Exposure time on the MCU clock [s].
    pub t_s: f64,
    /// What the frame shows, when known (a simulator).
    pub truth: Option<FrameTruth>,
    /// JPEG bytes that follow.
    pub len: u32,
}

/// The header's bytes.
pub fn encode_header(h: &FrameHeader) -> [u8; HEADER_LEN] {
    let mut b = [0u8; HEADER_LEN];
    b[..4].copy_from_slice(MAGIC);
    b[4..12].copy_from_slice(&h.index.to_le_bytes());
    b[12..20].copy_from_slice(&h.t_s.to_le_bytes());
    let t = h.truth.unwrap_or_default();
    let flags = u32::from(h.truth.is_some()) | u32::from(t.visible[0]) << 1 | u32::from(t.visible[1]) << 2;
    b[20..24].copy_from_slice(&flags.to_le_bytes());
    let values = [
        t.l1_m,
        t.theta_rad[0],
        t.theta_rad[1],
        t.climber_m[0],
        t.climber_m[1],
        t.sub_m[0],
        t.sub_m[1],
    ];
    for (i, v) in values.iter().enumerate() {
        b[24 + 8 * i..32 + 8 * i].copy_from_slice(&v.to_le_bytes());
    }
    b[80..84].copy_from_slice(&h.len.to_le_bytes());
    b
}

/// Parses a header; `None` if the magic is wrong.
pub fn decode_header(b: &[u8; HEADER_LEN]) -> Option<FrameHeader> {
    if &b[..4] != MAGIC {
        return None;
    }
    let f64_at = |i: usize| f64::from_le_bytes(b[i..i + 8].try_into().unwrap_or_default());
    let flags = u32::from_le_bytes(b[20..24].try_into().unwrap_or_default());
    Some(FrameHeader {
        index: u64::from_le_bytes(b[4..12].try_into().unwrap_or_default()),
        t_s: f64_at(12),
        truth: (flags & 1 == 1).then(|| FrameTruth {
            l1_m: f64_at(24),
            theta_rad: [f64_at(32), f64_at(40)],
            climber_m: [f64_at(48), f64_at(56)],
            sub_m: [f64_at(64), f64_at(72)],
            visible: [flags & 2 != 0, flags & 4 != 0],
        }),
        len: u32::from_le_bytes(b[80..84].try_into().unwrap_or_default()),
    })
}

/// The client end of a frame stream.
#[derive(Debug)]
pub struct SocketCamera {
    path: String,
    /// The same, shared by the frames it hands out encoded.
    origin: Arc<str>,
    conn: UnixStream,
    jpeg: JpegDecoder,
}

impl SocketCamera {
    /// Connects to the socket at `path`, retrying until `wait` has passed
    /// (the simulator may still be starting).
    pub fn connect(path: &Path, wait: Duration) -> Result<Self, SourceError> {
        let name = path.display().to_string();
        let start = crate::clock::Stopwatch::start();
        loop {
            match UnixStream::connect(path) {
                Ok(conn) => {
                    // A stream that stops sending is an error, not a hang.
                    conn.set_read_timeout(Some(READ_TIMEOUT))
                        .map_err(|e| SourceError::Device {
                            device: name.clone(),
                            reason: e.to_string(),
                        })?;
                    let jpeg = JpegDecoder::new().map_err(|e| SourceError::Decode {
                        path: name.clone(),
                        frame: 0,
                        source: e,
                    })?;
                    return Ok(Self {
                        origin: name.as_str().into(),
                        path: name,
                        conn,
                        jpeg,
                    });
                }
                Err(e) if start.elapsed() >= wait => {
                    return Err(SourceError::Device {
                        device: name,
                        reason: format!("no frame stream within {:.0} s ({e})", wait.as_secs_f64()),
                    })
                }
                Err(_) => std::thread::sleep(Duration::from_millis(20)),
            }
        }
    }

    fn fail(&self, reason: impl Into<String>) -> SourceError {
        SourceError::Device {
            device: self.path.clone(),
            reason: reason.into(),
        }
    }
}

impl SocketCamera {
    /// The next frame's header and JPEG bytes, not decoded; `None` at the end.
    fn read_raw(&mut self) -> Result<Option<(FrameHeader, Vec<u8>)>, SourceError> {
        let mut hb = [0u8; HEADER_LEN];
        match self.conn.read_exact(&mut hb) {
            Ok(()) => {}
            Err(e) if e.kind() == ErrorKind::UnexpectedEof => return Ok(None),
            Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {
                return Err(self.fail(format!("no frame for {} s", READ_TIMEOUT.as_secs())))
            }
            Err(e) => return Err(self.fail(e.to_string())),
        }
        let h = decode_header(&hb).ok_or_else(|| self.fail("bad frame header (magic is not TLF1)"))?;
        if h.len == 0 || h.len > MAX_JPEG {
            return Err(self.fail(format!("frame {} declares {} JPEG bytes", h.index, h.len)));
        }
        let mut jpeg = vec![0u8; h.len as usize];
        self.conn
            .read_exact(&mut jpeg)
            .map_err(|e| self.fail(format!("frame {}: {e}", h.index)))?;
        Ok(Some((h, jpeg)))
    }
}

impl FrameSource for SocketCamera {
    fn skip_frame(&mut self) -> Result<bool, SourceError> {
        Ok(self.read_raw()?.is_some())
    }

    fn next_frame(&mut self) -> Result<Option<Frame>, SourceError> {
        self.fetch()?.map(|f| f.into_frame(&mut self.jpeg)).transpose()
    }

    fn fetch(&mut self) -> Result<Option<Fetched>, SourceError> {
        let Some((h, jpeg)) = self.read_raw()? else {
            return Ok(None);
        };
        Ok(Some(Fetched::Encoded(EncodedFrame {
            jpeg,
            index: h.index,
            t_s: h.t_s,
            truth: h.truth,
            origin: self.origin.clone(),
        })))
    }

    fn len_hint(&self) -> Option<u64> {
        None
    }

    fn clock(&self) -> FrameClock {
        FrameClock::Mcu
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_round_trips_and_rejects_a_bad_magic() {
        let h = FrameHeader {
            index: 1234,
            t_s: 5.25,
            truth: Some(FrameTruth {
                l1_m: 0.1,
                theta_rad: [-0.02, 0.03],
                climber_m: [0.6, -0.01],
                sub_m: [0.3, 0.02],
                visible: [true, false],
            }),
            len: 999,
        };
        let b = encode_header(&h);
        assert_eq!(decode_header(&b), Some(h));
        let none = FrameHeader { truth: None, ..h };
        assert_eq!(decode_header(&encode_header(&none)), Some(none));
        let mut bad = b;
        bad[0] = b'X';
        assert_eq!(decode_header(&bad), None);
    }
}
