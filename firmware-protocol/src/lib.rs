//! Wire protocol between the tetherlab host and the rig's motion firmware.
//!
//! `#![no_std]`, no allocator: the same code can run on the MCU. Three layers,
//! specified for firmware authors in `firmware-protocol/README.md`:
//!
//! - [`frame`]: COBS-delimited frames `len | seq | ack | payload | crc16`, at most
//!   [`MAX_FRAME`] bytes on the wire, CRC-16/MCRF4XX (Klipper's), and a
//!   byte-at-a-time decoder that resynchronises after garbage;
//! - [`message`]: the host and MCU messages, serialised with postcard;
//! - [`link`]: reliable delivery: cumulative acks, go-back-N retransmission on
//!   an RFC 6298 timer, a send window bounded by the peer's receive window,
//!   duplicate suppression.
#![no_std]

pub mod frame;
pub mod link;
pub mod message;
mod rto;

pub use rto::RtoEstimator;

/// Protocol version sent in the handshake; bump on any incompatible change.
pub const PROTOCOL_VERSION: u16 = 2;

/// Largest frame on the wire, delimiter included [bytes]: 3 header bytes, at
/// most [`MAX_PAYLOAD`] payload bytes and 2 CRC bytes are 125 bytes, which
/// COBS encodes to at most 126, plus the `0x00` delimiter.
pub const MAX_FRAME: usize = 127;

/// Data frames the host buffers from the MCU: the MCU's send window.
pub const HOST_RECEIVE_WINDOW: u8 = 16;

/// Largest payload of one frame [bytes].
pub const MAX_PAYLOAD: usize = 120;

/// Header bytes before the payload: `len`, `seq`, `ack`.
pub const HEADER_LEN: usize = 3;

/// CRC bytes after the payload.
pub const CRC_LEN: usize = 2;

/// The CRC: CRC-16/MCRF4XX (poly 0x1021 reflected, init 0xFFFF, no final xor), as Klipper.
pub const CRC: crc::Crc<u16> = crc::Crc::<u16>::new(&crc::CRC_16_MCRF4XX);
