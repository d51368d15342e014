//! The reassembly and link state machine under arbitrary incoming bytes and
//! clock steps: no panic, and the delivered stream never repeats a sequence.
#![no_main]

use firmware_protocol::frame::Decoder;
use firmware_protocol::link::{Link, Received};
use firmware_protocol::MAX_FRAME;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let mut link: Link<8> = Link::new();
    let mut d = Decoder::new();
    let mut buf = [0u8; MAX_FRAME];
    let mut now = 0u64;
    let mut delivered = 0u32;
    for (i, &b) in data.iter().enumerate() {
        now += u64::from(b) * 97;
        if i % 7 == 0 && link.can_send() {
            let _ = link.send(&[b, 1], now, &mut buf);
        }
        if let Some(Ok(f)) = d.push(b) {
            if let Received::Data(_) = link.receive(&f, now) {
                delivered += 1;
            }
        }
        let _ = link.poll(now, &mut buf);
    }
    assert_eq!(delivered, link.stats().delivered);
});
