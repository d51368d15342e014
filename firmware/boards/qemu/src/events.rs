//! The step-event stream on UART1: what the emulated pins did, for the
//! simulated rig's physics. Each event is 10 bytes `kind, arg, clock: u64 LE`,
//! COBS-encoded and followed by `0x00`, so a reader that starts mid-stream
//! resynchronises at the next delimiter.
//!
//! | kind | event | arg |
//! |---|---|---|
//! | 1 | step | axis (0 reel, 1 shaft, 2 slider) + 0x80 if forward |
//! | 2 | drivers | 1 on, 0 off |
//! | 3 | clamp | 1 hold, 0 release |
//! | 4 | shutdown | the `ShutdownReason` index |
//! | 5 | clock | 0 (the MCU clock, every 10 ms, so the reader knows the time between steps) |
//! | 6 | load | 0: `clock` holds the timer ticks spent in `advance` over the last second; 1: the steps in it; 2: the longest `advance` [ticks] |

use firmware_protocol::message::{Axis, ShutdownReason};

/// One pin event.
pub enum Event {
    Step { axis: Axis, forward: bool, clock: u64 },
    Drivers { on: bool, clock: u64 },
    Clamp { hold: bool, clock: u64 },
    Shutdown { reason: ShutdownReason, clock: u64 },
    Clock { clock: u64 },
    Load { what: u8, value: u64 },
}

impl Event {
    /// The event on the wire: at most 12 bytes.
    pub fn encode(&self) -> heapless_bytes::Bytes {
        let (kind, arg, clock) = match *self {
            Event::Step { axis, forward, clock } => (1, axis as u8 | if forward { 0x80 } else { 0 }, clock),
            Event::Drivers { on, clock } => (2, u8::from(on), clock),
            Event::Clamp { hold, clock } => (3, u8::from(hold), clock),
            Event::Shutdown { reason, clock } => (4, reason as u8, clock),
            Event::Clock { clock } => (5, 0, clock),
            Event::Load { what, value } => (6, what, value),
        };
        let mut raw = [0u8; 10];
        raw[0] = kind;
        raw[1] = arg;
        raw[2..].copy_from_slice(&clock.to_le_bytes());
        let mut out = heapless_bytes::Bytes::default();
        let n = cobs::encode(&raw, &mut out.buf[..11]);
        out.buf[n] = 0;
        out.len = n + 1;
        out
    }
}

pub mod heapless_bytes {
    /// A small byte buffer.
    #[derive(Default)]
    pub struct Bytes {
        pub buf: [u8; 12],
        pub len: usize,
    }

    impl core::ops::Deref for Bytes {
        type Target = [u8];
        fn deref(&self) -> &[u8] {
            &self.buf[..self.len]
        }
    }
}
