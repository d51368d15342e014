//! Framing and messages: round trips, corruption, resynchronisation.

use firmware_protocol::frame::{encode, encode_reset, Decoder, Frame, FrameError, RESET_FLAG};
use firmware_protocol::message::{
    self, Action, Axis, AxisCaps, Direction, HostMessage, McuMessage, PerAxis, RefuseReason, ShutdownReason,
};
use firmware_protocol::{CRC, MAX_FRAME, MAX_PAYLOAD};
use proptest::prelude::*;

fn wire(seq: u8, ack: u8, payload: &[u8]) -> Vec<u8> {
    let mut buf = [0u8; MAX_FRAME];
    let n = encode(seq, ack, payload, &mut buf);
    buf[..n].to_vec()
}

fn decode_all(bytes: &[u8]) -> Vec<Result<Frame, FrameError>> {
    let mut d = Decoder::new();
    bytes.iter().filter_map(|&b| d.push(b)).collect()
}

fn sample_frames() -> Vec<Vec<u8>> {
    let long: Vec<u8> = (0..MAX_PAYLOAD).map(|i| (i * 37 % 256) as u8).collect();
    let zeros = vec![0u8; 40];
    vec![
        wire(
            0,
            0,
            &message::encode(&HostMessage::Identify { protocol_version: 1 }).expect("message fits"),
        ),
        wire(
            200,
            17,
            &message::encode(&HostMessage::QueueStep {
                axis: Axis::MainShaft,
                dir: Direction::Backward,
                interval: 123_456,
                count: 65_535,
                add: -77,
                more: false,
            })
            .expect("message fits"),
        ),
        wire(9, 8, &[]),
        wire(255, 255, &long),
        wire(3, 0, &zeros),
    ]
}

#[test]
fn crc_is_crc16_mcrf4xx() {
    assert_eq!(CRC.checksum(b"123456789"), 0x6F91);
}

#[test]
fn frames_fit_the_mcu_buffer() {
    // len <= 120 gives at most 127 bytes on the wire, delimiter included.
    assert_eq!(MAX_FRAME, 127);
    let full = wire(1, 2, &[0xFF; MAX_PAYLOAD]);
    assert_eq!(full.len(), 127);
    let zeros = wire(1, 2, &[0x00; MAX_PAYLOAD]);
    assert!(zeros.len() <= MAX_FRAME);
}

/// A frame whose `len` is 121 (126 bytes raw) as a careless encoder would make it.
fn frame_with_len(len: u8) -> Vec<u8> {
    let mut raw = vec![len, 1, 2];
    raw.extend((0..len).map(|i| i.wrapping_mul(7) | 1));
    let crc = CRC.checksum(&raw);
    raw.extend_from_slice(&crc.to_le_bytes());
    let mut out = vec![0u8; raw.len() + 2];
    let n = cobs::encode(&raw, &mut out);
    out.truncate(n);
    out.push(0);
    out
}

#[test]
fn a_121_byte_payload_is_dropped_and_the_next_frame_decodes() {
    let mut bytes = frame_with_len(121);
    assert_eq!(bytes.len(), 128, "one byte over the limit");
    bytes.extend(wire(3, 4, b"ok"));
    let got = decode_all(&bytes);
    assert_eq!(got[0], Err(FrameError::TooLong));
    assert_eq!(got[1].as_ref().expect("frame").payload.as_slice(), b"ok");
    // 120 still decodes.
    let ok = decode_all(&frame_with_len(120));
    assert_eq!(ok[0].as_ref().expect("frame").payload.len(), 120);
}

#[test]
fn reset_frames_carry_the_flag_and_no_payload() {
    let mut buf = [0u8; MAX_FRAME];
    let n = encode_reset(7, 0, &mut buf);
    let got = decode_all(&buf[..n]);
    let f = got[0].as_ref().expect("intact");
    assert!(f.reset && f.payload.is_empty() && f.seq == 7 && f.ack == 0);
    assert!(!decode_all(&wire(7, 0, &[]))[0].as_ref().expect("intact").reset);
    // A reset flag with a payload is not a frame.
    let mut raw = vec![RESET_FLAG | 1, 0, 0, 9];
    let crc = CRC.checksum(&raw);
    raw.extend_from_slice(&crc.to_le_bytes());
    let mut out = [0u8; 16];
    let k = cobs::encode(&raw, &mut out);
    let mut bytes = out[..k].to_vec();
    bytes.push(0);
    assert_eq!(decode_all(&bytes), vec![Err(FrameError::Length)]);
}

#[test]
fn every_single_bit_flip_is_rejected() {
    for frame in sample_frames() {
        for i in 0..frame.len() {
            for bit in 0..8 {
                let mut bad = frame.clone();
                bad[i] ^= 1 << bit;
                let got = decode_all(&bad);
                assert!(
                    got.iter().all(Result::is_err),
                    "flip of bit {bit} in byte {i} of {frame:02x?} accepted: {got:?}"
                );
            }
        }
    }
}

#[test]
fn every_single_byte_replacement_is_rejected() {
    for frame in sample_frames() {
        for i in 0..frame.len() {
            for v in 0..=255u8 {
                if v == frame[i] {
                    continue;
                }
                let mut bad = frame.clone();
                bad[i] = v;
                // A trailing delimiter flushes a frame whose own delimiter was replaced.
                bad.push(0);
                let got = decode_all(&bad);
                assert!(
                    got.iter().all(Result::is_err),
                    "byte {i} = {v:#04x} in {frame:02x?} accepted: {got:?}"
                );
            }
        }
    }
}

#[test]
fn decoder_resynchronises_after_a_corrupted_frame() {
    let good = wire(4, 5, b"hello");
    let mut stream = good.clone();
    stream[3] ^= 0x40;
    stream.extend_from_slice(&good);
    let got = decode_all(&stream);
    assert_eq!(got.len(), 2);
    assert!(got[0].is_err());
    assert_eq!(
        got[1].as_ref().expect("second frame intact").payload.as_slice(),
        b"hello"
    );
}

#[test]
fn overlong_garbage_is_dropped_and_the_next_frame_decodes() {
    let mut stream = vec![0x55; 500];
    stream.push(0);
    stream.extend(wire(1, 1, b"x"));
    let got = decode_all(&stream);
    assert_eq!(got[0], Err(FrameError::TooLong));
    assert_eq!(got[1].as_ref().expect("frame").payload.as_slice(), b"x");
}

#[test]
fn every_message_round_trips() {
    let caps = AxisCaps {
        present: true,
        steps_per_unit: 40_000.0,
        max_step_rate_hz: 20_000,
        queue_capacity: 32,
        min_position: 0,
        max_position: 16_000,
    };
    let host = [
        HostMessage::Identify { protocol_version: 2 },
        HostMessage::GetClock,
        HostMessage::Heartbeat,
        HostMessage::ResetStepClock {
            axis: Axis::Slider,
            clock: u64::MAX,
        },
        HostMessage::QueueStep {
            axis: Axis::Reel,
            dir: Direction::Forward,
            interval: u32::MAX,
            count: 1,
            add: i32::MIN,
            more: true,
        },
        HostMessage::Schedule {
            clock: 0,
            action: Action::EnableDrivers { on: true },
        },
        HostMessage::Schedule {
            clock: u64::MAX,
            action: Action::Clamp { hold: false },
        },
        HostMessage::Schedule {
            clock: 5,
            action: Action::Output { index: 1, high: true },
        },
        HostMessage::EmergencyStop,
        HostMessage::ClearShutdown,
        HostMessage::ConfigureTelemetry {
            period_ticks: 1_000_000,
        },
        HostMessage::Halt { axis: Axis::Reel },
        HostMessage::CancelAction {
            action: Action::Clamp { hold: false },
        },
    ];
    for m in host {
        let p = message::encode(&m).expect("fits");
        assert_eq!(message::decode::<HostMessage>(&p), Ok(m));
        assert_eq!(p[0], m.index(), "index() is the wire variant of {m:?}");
    }
    let mcu = [
        McuMessage::Identify {
            protocol_version: 2,
            firmware_version: 3,
            clock_hz: 1_000_000,
            receive_window: 8,
            heartbeat_timeout_ms: 250,
            shutdown: Some(ShutdownReason::Reset),
            outputs: 2,
            axes: PerAxis([caps; 3]),
        },
        McuMessage::Clock { clock: 42 },
        McuMessage::Telemetry {
            clock: u64::MAX,
            position: PerAxis([i32::MIN, 0, i32::MAX]),
            queue_depth: PerAxis([u16::MAX, 0, 1]),
            faults: 7,
            limit_switches: 2,
            clamp_hold: true,
        },
        McuMessage::Shutdown {
            reason: ShutdownReason::QueueUnderrun,
            clock: 9,
        },
        McuMessage::Refused {
            seq: 200,
            command: 4,
            reason: RefuseReason::ShutDown,
        },
        McuMessage::ActionRan {
            action: Action::Clamp { hold: false },
            scheduled: 1_000_000,
            clock: 1_000_003,
        },
    ];
    for m in mcu {
        let p = message::encode(&m).expect("fits");
        assert!(p.len() <= MAX_PAYLOAD);
        assert_eq!(message::decode::<McuMessage>(&p), Ok(m));
    }
    assert!(
        message::decode::<HostMessage>(&[2, 0]).is_err(),
        "trailing bytes are malformed"
    );
    assert!(message::decode::<HostMessage>(&[42]).is_err(), "unknown variant");
    assert!(
        message::decode::<HostMessage>(&[9, 7]).is_err(),
        "bad enum value (axis 7)"
    );
    assert!(message::decode::<HostMessage>(&[3, 0]).is_err(), "missing bytes");
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    #[test]
    fn frames_round_trip(seq in any::<u8>(), ack in any::<u8>(), payload in proptest::collection::vec(any::<u8>(), 0..=MAX_PAYLOAD)) {
        let bytes = wire(seq, ack, &payload);
        prop_assert!(bytes.len() <= MAX_FRAME);
        prop_assert_eq!(bytes.iter().filter(|&&b| b == 0).count(), 1);
        let got = decode_all(&bytes);
        prop_assert_eq!(got.len(), 1);
        let f = got[0].clone().expect("intact");
        prop_assert_eq!((f.seq, f.ack, f.payload.as_slice()), (seq, ack, payload.as_slice()));
    }

    #[test]
    fn queue_step_round_trips(interval in any::<u32>(), count in any::<u16>(), add in any::<i32>(), axis in 0usize..3, fwd in any::<bool>()) {
        let axis = [Axis::Reel, Axis::MainShaft, Axis::Slider][axis];
        let dir = if fwd { Direction::Forward } else { Direction::Backward };
        let m = HostMessage::QueueStep { axis, dir, interval, count, add, more: fwd };
        let p = message::encode(&m).expect("fits");
        prop_assert_eq!(message::decode::<HostMessage>(&p), Ok(m));
    }

    /// Bounded fuzz of the decoder (the cargo-fuzz target runs the same
    /// property unbounded): arbitrary bytes never panic, and whatever decodes
    /// re-encodes to a frame that decodes to itself.
    #[test]
    fn decoder_fuzz(bytes in proptest::collection::vec(any::<u8>(), 0..600)) {
        for f in decode_all(&bytes).into_iter().flatten() {
            let bytes = if f.reset {
                let mut buf = [0u8; MAX_FRAME];
                let n = encode_reset(f.seq, f.ack, &mut buf);
                buf[..n].to_vec()
            } else {
                wire(f.seq, f.ack, &f.payload)
            };
            let again = decode_all(&bytes);
            prop_assert_eq!(again, vec![Ok(f.clone())]);
            let _ = message::decode::<HostMessage>(&f.payload);
            let _ = message::decode::<McuMessage>(&f.payload);
        }
    }
}
