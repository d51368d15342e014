//! Framing: `COBS(len | seq | ack | payload | crc16_le) 0x00`.
//!
//! `len` is the payload length in bits 0..=6 and the link-reset flag in bit 7
//! ([`RESET_FLAG`]); `seq` the frame's sequence number (mod 256);
//! `ack` the next sequence number the sender expects from its peer
//! (cumulative). A frame with `len = 0` is a pure acknowledgement and does
//! not consume a sequence number. The CRC covers `len | seq | ack | payload`.

use crate::{CRC, CRC_LEN, HEADER_LEN, MAX_FRAME, MAX_PAYLOAD};

/// Bit 7 of the `len` byte: a link-reset frame (always without payload).
pub const RESET_FLAG: u8 = 0x80;

/// A frame that arrived intact.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Frame {
    /// Sequence number.
    pub seq: u8,
    /// Cumulative acknowledgement: next sequence number expected by the sender.
    pub ack: u8,
    /// A link-reset frame (section 3.1 of the spec); its payload is empty.
    pub reset: bool,
    /// Payload (empty for a pure ack).
    pub payload: heapless::Vec<u8, MAX_PAYLOAD>,
}

/// Why bytes were dropped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameError {
    /// More than `MAX_FRAME - 1` (126) bytes without a delimiter.
    TooLong,
    /// The bytes are not valid COBS.
    Cobs,
    /// Shorter than a header and CRC, `len` disagrees with the frame size,
    /// `len` > [`MAX_PAYLOAD`], or a reset frame with a payload.
    Length,
    /// The CRC does not match.
    Crc,
}

/// Largest raw (unencoded) frame: header, payload, CRC.
const MAX_RAW: usize = HEADER_LEN + MAX_PAYLOAD + CRC_LEN;

/// Encodes a frame into `out` (delimiter included); returns its length.
///
/// # Panics
/// If `payload` is longer than [`MAX_PAYLOAD`].
pub fn encode(seq: u8, ack: u8, payload: &[u8], out: &mut [u8; MAX_FRAME]) -> usize {
    encode_raw(payload.len() as u8, seq, ack, payload, out)
}

/// Encodes a link-reset frame (no payload) into `out`; returns its length.
/// The host sends `seq` = its nonce (1..=255), `ack` = 0; the MCU answers
/// `seq` = 0, `ack` = the nonce it obeyed, or 0 when it has no session.
pub fn encode_reset(seq: u8, ack: u8, out: &mut [u8; MAX_FRAME]) -> usize {
    encode_raw(RESET_FLAG, seq, ack, &[], out)
}

fn encode_raw(len_byte: u8, seq: u8, ack: u8, payload: &[u8], out: &mut [u8; MAX_FRAME]) -> usize {
    assert!(payload.len() <= MAX_PAYLOAD, "payload too long");
    let mut raw = [0u8; MAX_RAW];
    raw[0] = len_byte;
    raw[1] = seq;
    raw[2] = ack;
    let end = HEADER_LEN + payload.len();
    raw[HEADER_LEN..end].copy_from_slice(payload);
    let crc = CRC.checksum(&raw[..end]);
    raw[end..end + CRC_LEN].copy_from_slice(&crc.to_le_bytes());
    let n = cobs::encode(&raw[..end + CRC_LEN], &mut out[..MAX_FRAME - 1]);
    out[n] = 0;
    n + 1
}

/// Reassembles frames from a byte stream, one byte at a time. Garbage is
/// discarded up to the next delimiter, so the decoder resynchronises by itself.
#[derive(Debug, Clone)]
pub struct Decoder {
    buf: [u8; MAX_FRAME],
    len: usize,
    overflow: bool,
}

impl Default for Decoder {
    fn default() -> Self {
        Self::new()
    }
}

impl Decoder {
    /// An empty decoder.
    pub const fn new() -> Self {
        Self {
            buf: [0; MAX_FRAME],
            len: 0,
            overflow: false,
        }
    }

    /// Feeds one byte; at a delimiter, returns the frame or why it was dropped.
    /// Empty frames (two delimiters in a row) are ignored.
    pub fn push(&mut self, byte: u8) -> Option<Result<Frame, FrameError>> {
        if byte != 0 {
            if self.len < MAX_FRAME - 1 {
                self.buf[self.len] = byte;
                self.len += 1;
            } else {
                self.overflow = true;
            }
            return None;
        }
        let (len, overflow) = (self.len, self.overflow);
        self.len = 0;
        self.overflow = false;
        if overflow {
            return Some(Err(FrameError::TooLong));
        }
        if len == 0 {
            return None;
        }
        Some(parse(&mut self.buf[..len]))
    }
}

fn parse(encoded: &mut [u8]) -> Result<Frame, FrameError> {
    let n = cobs::decode_in_place(encoded).map_err(|_| FrameError::Cobs)?;
    let raw = &encoded[..n];
    if n < HEADER_LEN + CRC_LEN {
        return Err(FrameError::Length);
    }
    let reset = raw[0] & RESET_FLAG != 0;
    let len = usize::from(raw[0] & !RESET_FLAG);
    if len != n - HEADER_LEN - CRC_LEN || len > MAX_PAYLOAD || (reset && len > 0) {
        return Err(FrameError::Length);
    }
    let body = n - CRC_LEN;
    let crc = u16::from_le_bytes([raw[body], raw[body + 1]]);
    if CRC.checksum(&raw[..body]) != crc {
        return Err(FrameError::Crc);
    }
    let payload = heapless::Vec::from_slice(&raw[HEADER_LEN..body]).map_err(|_| FrameError::Length)?;
    Ok(Frame {
        seq: raw[1],
        ack: raw[2],
        reset,
        payload,
    })
}
