//! The suite's own host: the protocol crate's link layer over a
//! [`Transport`], with switches for what a good host never does.

use std::collections::VecDeque;
use std::time::Duration;

use firmware_protocol::frame::{encode, encode_reset, Decoder, Frame};
use firmware_protocol::link::{Link, Received};
use firmware_protocol::message::{self, HostMessage, McuMessage};
use firmware_protocol::{MAX_FRAME, PROTOCOL_VERSION};

use crate::link::session::McuInfo;

use super::Transport;

/// What the MCU reported in the handshake: the session's [`McuInfo`].
pub type Identity = McuInfo;

/// The suite's host on one transport.
pub struct Probe<'t> {
    t: &'t mut dyn Transport,
    /// The link state (public for checks that craft frames by hand).
    pub link: Link<64>,
    decoder: Decoder,
    /// Messages delivered, with their arrival [host s].
    pub inbox: VecDeque<(f64, McuMessage)>,
    /// Every intact frame from the MCU, with its arrival [host s].
    pub frames: Vec<(f64, Frame)>,
    /// Feed MCU frames to the link and acknowledge them (off: the MCU's
    /// frames go unacknowledged, as from a host that stopped listening).
    pub acking: bool,
    /// Send a heartbeat after 50 ms of silence (off: total silence).
    pub keepalive: bool,
    /// Receive the MCU's data as the link does (in order, once) but
    /// acknowledge none of it: every frame sent carries the ack of this value
    /// (the moment holding began), as from a slow or careless host.
    pub held_ack: Option<u8>,
    /// Faults injected on the wire, both ways (data and ack frames; never resets).
    pub faults: Option<WireFaults>,
    last_sent_s: f64,
    nonce: u8,
    /// The nonce of the link reset whose echo is awaited (see [`Probe::reset`]).
    awaiting_echo: Option<u8>,
    /// The handshake's answer, once connected.
    pub id: Option<Identity>,
}

impl std::fmt::Debug for Probe<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Probe").field("id", &self.id).finish_non_exhaustive()
    }
}

impl<'t> Probe<'t> {
    /// A host that has not spoken yet.
    pub fn new(t: &'t mut dyn Transport) -> Self {
        Self {
            t,
            link: Link::new(),
            decoder: Decoder::new(),
            inbox: VecDeque::new(),
            frames: Vec::new(),
            acking: true,
            keepalive: true,
            held_ack: None,
            faults: None,
            last_sent_s: 0.0,
            nonce: 0,
            awaiting_echo: None,
            id: None,
        }
    }

    /// Host time [s].
    pub fn now_s(&self) -> f64 {
        self.t.now_s()
    }

    /// The target's timing tolerance [s].
    pub fn jitter_s(&self) -> f64 {
        self.t.jitter_s()
    }

    /// How long the PC was frozen within `[from_s, to_s]` [s] (see [`Transport::frozen_s`]).
    pub fn frozen_s(&self, from_s: f64, to_s: f64) -> f64 {
        self.t.frozen_s(from_s, to_s)
    }

    /// Presses or releases the e-stop input, if the target can.
    pub fn set_estop(&mut self, pressed: bool) -> bool {
        self.t.set_estop(pressed)
    }

    /// Raw bytes to the MCU.
    pub fn write(&mut self, bytes: &[u8]) -> Result<(), String> {
        self.last_sent_s = self.t.now_s();
        let mut bytes = std::borrow::Cow::Borrowed(bytes);
        if let Some(ack) = self.held_ack {
            if let Some(restamped) = with_ack(&bytes, ack) {
                bytes = std::borrow::Cow::Owned(restamped);
            }
        }
        let copies = match self.faults.as_mut() {
            Some(f) if is_link_frame(&bytes) => f.outgoing(bytes.to_mut()),
            _ => 1,
        };
        for _ in 0..copies {
            self.t.write(&bytes).map_err(|e| format!("write failed: {e}"))?;
        }
        Ok(())
    }

    /// Stops acknowledging the MCU's data (see [`Probe::held_ack`]).
    pub fn hold_acks(&mut self) {
        self.held_ack = Some(self.link.expected());
    }

    /// A frame with `seq`, the current ack and `payload`, built by hand.
    pub fn craft(&self, seq: u8, payload: &[u8]) -> Vec<u8> {
        let mut buf = [0u8; MAX_FRAME];
        let n = encode(seq, self.link.expected(), payload, &mut buf);
        buf[..n].to_vec()
    }

    /// The link reset of spec section 3.1: returns once the MCU echoed the nonce.
    pub fn reset(&mut self) -> Result<(), String> {
        // No session until the echo: no heartbeat may go out meanwhile (it would
        // take seq 0 of a session the MCU is about to forget, spec section 3.1).
        let keepalive = std::mem::replace(&mut self.keepalive, false);
        let r = self.reset_link();
        self.keepalive = keepalive;
        r
    }

    fn reset_link(&mut self) -> Result<(), String> {
        // Nothing of the old session goes out meanwhile (no retransmission).
        self.link = Link::new();
        self.inbox.clear();
        let start = self.now_s();
        let mut buf = [0u8; MAX_FRAME];
        while self.now_s() - start < 2.0 {
            self.nonce = self.nonce % 255 + 1;
            self.awaiting_echo = Some(self.nonce);
            let n = encode_reset(self.nonce, 0, &mut buf);
            self.write(&[0])?;
            self.write(&buf[..n])?;
            let sent = self.now_s();
            while self.now_s() - sent < 0.05 {
                // `pump` starts the new session at the echo, where it is in the byte stream.
                self.pump(Duration::from_millis(5))?;
                if self.awaiting_echo.is_none() {
                    return Ok(());
                }
            }
        }
        self.awaiting_echo = None;
        Err("no answer to a link reset within 2 s".into())
    }

    /// Reset, `Identify`, and the window it advertises.
    pub fn connect(&mut self) -> Result<Identity, String> {
        self.reset()?;
        self.send(HostMessage::Identify {
            protocol_version: PROTOCOL_VERSION,
        })?;
        // How fast a target answers after a reset is `dead-link-recovery`'s
        // check, with its own bound; this only waits for the handshake.
        let reply = self.expect("Identify", 2.0, |m| matches!(m, McuMessage::Identify { .. }))?;
        let id = McuInfo::of(&reply).ok_or("the reply to Identify is not an Identify")?;
        self.link.set_peer_window(id.receive_window);
        self.id = Some(id);
        Ok(id)
    }

    /// Queues `msg` as a data frame (waiting for room in the window); returns its seq.
    pub fn send(&mut self, msg: HostMessage) -> Result<u8, String> {
        let payload = message::encode(&msg).map_err(|e| format!("{e:?}"))?;
        self.send_payload(&payload)
    }

    /// Sends any payload as the next data frame; returns its seq.
    pub fn send_payload(&mut self, payload: &[u8]) -> Result<u8, String> {
        let start = self.now_s();
        while !self.link.can_send() {
            if self.now_s() - start > 2.0 {
                return Err(format!(
                    "the send window stayed full for 2 s ({} frames in flight, {} retransmitted, {} frames from the MCU in the last second)",
                    self.link.in_flight(),
                    self.link.stats().retransmitted,
                    self.frames.iter().filter(|f| f.0 > self.now_s() - 1.0).count()
                ));
            }
            self.pump(Duration::from_millis(2))?;
        }
        let seq = self.link.next_seq();
        let mut buf = [0u8; MAX_FRAME];
        let n = self
            .link
            .send(payload, (self.now_s() * 1e6) as u64, &mut buf)
            .map_err(|e| format!("{e:?}"))?;
        self.write(&buf[..n])?;
        Ok(seq)
    }

    /// Reads what the MCU sent within `wait`, then acknowledges and keeps alive as configured.
    pub fn pump(&mut self, wait: Duration) -> Result<(), String> {
        let mut bytes = Vec::new();
        self.t.read(&mut bytes, wait).map_err(|e| format!("read failed: {e}"))?;
        let now = self.now_s();
        for b in bytes {
            let Some(Ok(frame)) = self.decoder.push(b) else {
                continue;
            };
            if frame.reset && self.awaiting_echo == Some(frame.ack) {
                // Both ends start at seq 0 here, whatever went before: the MCU's
                // first frames of the new session may follow in this very read.
                self.link = Link::new();
                self.inbox.clear();
                self.awaiting_echo = None;
                self.frames.push((now, frame));
                continue;
            }
            if !frame.reset && self.faults.as_mut().is_some_and(WireFaults::drop_incoming) {
                continue;
            }
            self.frames.push((now, frame.clone()));
            if !self.acking {
                // Not acknowledging: the MCU's acks of our frames are taken,
                // its data is read but never acknowledged.
                if !frame.payload.is_empty() && !frame.reset {
                    if let Ok(m) = message::decode::<McuMessage>(&frame.payload) {
                        self.inbox.push_back((now, m));
                    }
                }
                let mut ack_only = frame;
                ack_only.payload.clear();
                let _ = self.link.receive(&ack_only, (now * 1e6) as u64);
                continue;
            }
            if let Received::Data(p) = self.link.receive(&frame, (now * 1e6) as u64) {
                let m = message::decode::<McuMessage>(p).map_err(|_| "a malformed MCU message".to_string())?;
                self.inbox.push_back((now, m));
            }
        }
        // Retransmissions go out also while not acknowledging (their ack is
        // stale then: the MCU's data never reached the link's `expected`).
        let mut buf = [0u8; MAX_FRAME];
        while let Some(n) = self.link.poll((now * 1e6) as u64, &mut buf) {
            self.write(&buf[..n])?;
        }
        if self.keepalive && self.now_s() - self.last_sent_s >= 0.05 {
            if self.link.can_send() {
                self.send(HostMessage::Heartbeat)?;
            } else {
                let n = self.link.keepalive(&mut buf);
                self.write(&buf[..n])?;
            }
        }
        Ok(())
    }

    /// Lets `seconds` pass, pumping.
    pub fn wait(&mut self, seconds: f64) -> Result<(), String> {
        let until = self.now_s() + seconds;
        while self.now_s() < until {
            let left = (until - self.now_s()).clamp(0.0, 0.005);
            self.pump(Duration::from_secs_f64(left))?;
        }
        Ok(())
    }

    /// The first message (oldest first) matching `pred` within `timeout_s`, taken out of the inbox.
    pub fn expect(
        &mut self,
        what: &str,
        timeout_s: f64,
        pred: impl Fn(&McuMessage) -> bool,
    ) -> Result<McuMessage, String> {
        let until = self.now_s() + timeout_s;
        loop {
            if let Some(i) = self.inbox.iter().position(|m| pred(&m.1)) {
                return Ok(self.inbox.remove(i).map(|m| m.1).expect("index found"));
            }
            if self.now_s() >= until {
                let seen: Vec<String> = self.inbox.iter().rev().take(3).map(|m| format!("{:?}", m.1)).collect();
                return Err(format!(
                    "no {what} within {timeout_s} s (last seen: {})",
                    seen.join("; ")
                ));
            }
            self.pump(Duration::from_millis(2))?;
        }
    }

    /// `true` if a message matching `pred` arrives within `seconds`.
    pub fn arrives(&mut self, seconds: f64, pred: impl Fn(&McuMessage) -> bool) -> Result<bool, String> {
        match self.expect("", seconds, pred) {
            Ok(_) => Ok(true),
            Err(e) if e.starts_with("no ") => Ok(false),
            Err(e) => Err(e),
        }
    }

    /// The MCU clock now (a `GetClock` round trip).
    pub fn mcu_clock(&mut self) -> Result<u64, String> {
        self.send(HostMessage::GetClock)?;
        match self.expect("Clock", 1.0, |m| matches!(m, McuMessage::Clock { .. }))? {
            McuMessage::Clock { clock } => Ok(clock),
            _ => unreachable!("matched above"),
        }
    }
}

/// Faults on the wire, drawn from a seeded generator (the same seed gives the
/// same faults): host frames dropped, duplicated or corrupted on the way
/// out, MCU frames dropped on the way in. Resets are never touched.
#[derive(Debug, Clone)]
pub struct WireFaults {
    /// Probability a frame is lost, each way.
    pub drop: f64,
    /// Probability a host frame is sent twice.
    pub duplicate: f64,
    /// Probability a host frame has a byte flipped (its CRC fails).
    pub corrupt: f64,
    state: u64,
    /// Faults injected: dropped out, dropped in, duplicated, corrupted.
    pub injected: [u32; 4],
}

impl WireFaults {
    /// Faults at these rates, from `seed`.
    pub fn new(drop: f64, duplicate: f64, corrupt: f64, seed: u64) -> Self {
        Self {
            drop,
            duplicate,
            corrupt,
            state: seed.max(1),
            injected: [0; 4],
        }
    }

    /// A uniform draw in [0, 1) (xorshift64*).
    fn uniform(&mut self) -> f64 {
        self.state ^= self.state >> 12;
        self.state ^= self.state << 25;
        self.state ^= self.state >> 27;
        (self.state.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11) as f64 / (1u64 << 53) as f64
    }

    /// How many copies of an outgoing frame go out (0: lost), corrupting it in place.
    fn outgoing(&mut self, bytes: &mut [u8]) -> usize {
        if self.uniform() < self.drop {
            self.injected[0] += 1;
            return 0;
        }
        if self.uniform() < self.corrupt && bytes.len() > 2 {
            self.injected[3] += 1;
            let k = bytes.len() / 2;
            // Non-zero either way, so the frame's COBS framing survives and its CRC fails.
            bytes[k] = if bytes[k] == 0x55 { 0xAA } else { 0x55 };
        }
        if self.uniform() < self.duplicate {
            self.injected[2] += 1;
            return 2;
        }
        1
    }

    /// Whether an incoming frame is lost.
    fn drop_incoming(&mut self) -> bool {
        let lost = self.uniform() < self.drop;
        self.injected[1] += u32::from(lost);
        lost
    }
}

/// Whether `bytes` are one intact data or ack frame (not a reset, not crafted garbage).
fn is_link_frame(bytes: &[u8]) -> bool {
    decode_one(bytes).is_some_and(|f| !f.reset)
}

/// The frame in `bytes` with its ack replaced by `ack` (a reset: `None`).
fn with_ack(bytes: &[u8], ack: u8) -> Option<Vec<u8>> {
    let f = decode_one(bytes).filter(|f| !f.reset)?;
    let mut buf = [0u8; MAX_FRAME];
    let n = encode(f.seq, ack, &f.payload, &mut buf);
    Some(buf[..n].to_vec())
}

/// `bytes` as exactly one intact frame.
fn decode_one(bytes: &[u8]) -> Option<Frame> {
    let mut d = Decoder::new();
    let (last, body) = bytes.split_last()?;
    if *last != 0 || body.contains(&0) {
        return None;
    }
    bytes.iter().find_map(|&b| d.push(b)).and_then(Result::ok)
}
