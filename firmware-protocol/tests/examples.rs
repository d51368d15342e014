//! Prints the example frames of the spec (run with --nocapture) and checks them.
use firmware_protocol::frame::{encode, encode_reset};
use firmware_protocol::message::{
    self, Action, Axis, Direction, HostMessage, McuMessage, RefuseReason, ShutdownReason,
};
use firmware_protocol::MAX_FRAME;

fn hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect::<Vec<_>>().join(" ")
}

pub fn examples() -> Vec<(&'static str, String, String)> {
    let mut out = Vec::new();
    let mut buf = [0u8; MAX_FRAME];
    let n = encode_reset(1, 0, &mut buf);
    out.push(("host link reset, nonce 1", "(none)".into(), hex(&buf[..n])));
    let n = encode_reset(0, 1, &mut buf);
    out.push(("MCU answer to the reset with nonce 1", "(none)".into(), hex(&buf[..n])));
    let mut push = |name: &'static str, seq: u8, ack: u8, payload: &[u8]| {
        let n = encode(seq, ack, payload, &mut buf);
        out.push((name, hex(payload), hex(&buf[..n])));
    };
    push(
        "host Identify { protocol_version: 2 }, seq 0, ack 0",
        0,
        0,
        &message::encode(&HostMessage::Identify { protocol_version: 2 }).expect("message fits"),
    );
    push(
        "host Heartbeat, seq 5, ack 3",
        5,
        3,
        &message::encode(&HostMessage::Heartbeat).expect("message fits"),
    );
    push(
        "host QueueStep { Reel, Forward, interval 1000, count 200, add -3, more }, seq 7, ack 4",
        7,
        4,
        &message::encode(&HostMessage::QueueStep {
            axis: Axis::Reel,
            dir: Direction::Forward,
            interval: 1000,
            count: 200,
            add: -3,
            more: true,
        })
        .expect("message fits"),
    );
    push(
        "host Schedule { clock 2000000, Clamp { hold: false } }, seq 8, ack 4",
        8,
        4,
        &message::encode(&HostMessage::Schedule {
            clock: 2_000_000,
            action: Action::Clamp { hold: false },
        })
        .expect("message fits"),
    );
    push("pure ack from the MCU: next seq 9, ack 8", 9, 8, &[]);
    push(
        "mcu Refused { seq 8, command 5, ShutDown }, seq 3, ack 9",
        3,
        9,
        &message::encode(&McuMessage::Refused {
            seq: 8,
            command: 5,
            reason: RefuseReason::ShutDown,
        })
        .expect("message fits"),
    );
    push(
        "mcu Shutdown { HeartbeatTimeout, clock 123456789 }, seq 2, ack 8",
        2,
        8,
        &message::encode(&McuMessage::Shutdown {
            reason: ShutdownReason::HeartbeatTimeout,
            clock: 123_456_789,
        })
        .expect("message fits"),
    );
    out
}

#[test]
fn spec_examples_are_in_the_readme() {
    let readme = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/README.md")).expect("README");
    let mut missing = Vec::new();
    for (name, payload, wire) in examples() {
        println!("{name}\n  payload: {payload}\n  wire:    {wire}");
        if !readme.contains(&wire) {
            missing.push(name);
        }
    }
    assert!(missing.is_empty(), "README lacks the wire bytes of {missing:?}");
}
