//! Arbitrary bytes into the frame decoder and the message parsers: no panic,
//! and every frame that decodes re-encodes to itself.
#![no_main]

use firmware_protocol::frame::{encode, encode_reset, Decoder};
use firmware_protocol::message::{decode, HostMessage, McuMessage};
use firmware_protocol::MAX_FRAME;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let mut d = Decoder::new();
    for &b in data {
        if let Some(Ok(f)) = d.push(b) {
            let mut buf = [0u8; MAX_FRAME];
            let n = if f.reset { encode_reset(f.seq, f.ack, &mut buf) } else { encode(f.seq, f.ack, &f.payload, &mut buf) };
            let mut again = Decoder::new();
            let back: Vec<_> = buf[..n].iter().filter_map(|&b| again.push(b)).collect();
            assert_eq!(back, vec![Ok(f.clone())]);
            let _ = decode::<HostMessage>(&f.payload);
            let _ = decode::<McuMessage>(&f.payload);
        }
    }
});
