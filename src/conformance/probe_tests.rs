//! The probe's link reset against a scripted MCU that answers in one burst.

use std::collections::VecDeque;
use std::time::Duration;

use firmware_protocol::frame::{encode, encode_reset, Decoder};
use firmware_protocol::message::{self, McuMessage};
use firmware_protocol::MAX_FRAME;

use super::probe::Probe;
use super::Transport;

/// An MCU that answers a reset frame with its echo and, in the same read, the
/// first data frame of the new session (a telemetry sample due just then).
struct EagerMcu {
    decoder: Decoder,
    pending: VecDeque<u8>,
    t_s: f64,
}

impl Transport for EagerMcu {
    fn write(&mut self, bytes: &[u8]) -> std::io::Result<()> {
        let mut buf = [0u8; MAX_FRAME];
        for &b in bytes {
            let Some(Ok(f)) = self.decoder.push(b) else { continue };
            if f.reset {
                let n = encode_reset(0, f.seq, &mut buf);
                self.pending.extend(&buf[..n]);
                let payload = message::encode(&McuMessage::Clock { clock: 7 }).expect("encodes");
                let n = encode(0, 0, &payload, &mut buf);
                self.pending.extend(&buf[..n]);
            }
        }
        Ok(())
    }

    fn read(&mut self, out: &mut Vec<u8>, wait: Duration) -> std::io::Result<()> {
        self.t_s += wait.as_secs_f64();
        out.extend(self.pending.drain(..));
        Ok(())
    }

    fn now_s(&self) -> f64 {
        self.t_s
    }

    fn jitter_s(&self) -> f64 {
        0.0
    }
}

#[test]
fn the_new_sessions_first_frame_in_the_echos_read_is_delivered() {
    let mut mcu = EagerMcu {
        decoder: Decoder::new(),
        pending: VecDeque::new(),
        t_s: 0.0,
    };
    let mut p = Probe::new(&mut mcu);
    for round in 0..3 {
        p.reset().expect("the scripted MCU echoes every reset");
        let got: Vec<_> = p.inbox.iter().map(|m| m.1).collect();
        assert_eq!(
            got,
            [McuMessage::Clock { clock: 7 }],
            "round {round}: the frame after the echo belongs to the new session"
        );
        assert_eq!(p.link.expected(), 1, "round {round}: seq 0 taken, seq 1 next");
    }
}
